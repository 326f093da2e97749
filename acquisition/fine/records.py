"""What a fine solve returns: every attempted load step, the steps that are examples, the result.

:func:`ddenrich.acquisition.fine.solve.solve_fine` returns a :class:`FineSolve`: its
:class:`StepRecord` list (every attempted step, rejected ones included) and its
:class:`RecordedStep` list (the converged recorded loads, the examples). Re-exported by
:mod:`ddenrich.acquisition.fine.solve`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..scene.patterns import LoadPath

__all__ = ["FineSolve", "RecordedStep", "StepRecord"]


@dataclass
class StepRecord:
    """One attempted load step (accepted or rejected).

    Attributes
    ----------
    stage : int
        Index of the stage in the load path; ``stage_name`` "press" or "drag".
    quantity : str
        "depth" or "drag"; ``value`` its value at this step (length), ``t`` the stage's
        load fraction, ``increment`` the fraction tried.
    centre : ndarray of shape (3,)
        Tool centre.
    converged : bool
        SNES converged, the solution is finite and min det F > 0 (the step was accepted).
    reason : str
        SNES converged reason (e.g. CONVERGED_FNORM_RELATIVE, DIVERGED_MAX_IT, or
        "det F <= 0").
    iterations : int
        Newton iterations; ``residuals`` the residual norm history (iterations + 1 values).
    time : float
        Wall time of the step (s).
    linear_iterations : int
        Krylov iterations of the step (1 per Newton iteration for a direct solve).
    penetration : float
        Largest penetration max(0, -g) into the tool over the contact quadrature points
        and facet corners of the free surface (length).
    force : ndarray of shape (3,)
        Force the tool exerts on the body (N); ``normal_force`` = -force . n (>0 pressing).
    min_det_F : float
        Smallest det F at the quadrature points.
    """

    stage: int
    stage_name: str
    quantity: str
    t: float
    value: float
    increment: float
    centre: np.ndarray
    converged: bool
    reason: str
    iterations: int
    residuals: list
    time: float
    linear_iterations: int = 0
    penetration: float = float("nan")
    force: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    normal_force: float = float("nan")
    min_det_F: float = float("nan")

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["centre"] = np.asarray(self.centre).tolist()
        d["force"] = np.asarray(self.force).tolist()
        d["residuals"] = [float(r) for r in self.residuals]
        return d


@dataclass
class RecordedStep:
    """A converged step that is an example.

    Attributes
    ----------
    stage : int
        Stage index; ``quantity`` ("depth"/"drag") and ``value`` its load.
    params : dict
        The pattern's load of this example: {"depth": d} for a press/probe,
        {"depth": d, "drag": s, "direction": [e_x, e_y, e_z], "direction_index": k} for a
        shear.
    centre : ndarray of shape (3,)
        Tool centre.
    displacement : ndarray of shape (S, 3)
        Fine displacement at the fine surface vertices (``FineSolve.surface_points``).
    contact : ndarray of shape (S,), bool
        The contact patch: vertices of the free facets with a quadrature point (or a
        corner) inside the tool, g <= 0.
    force, normal_force, penetration, min_det_F
        As in :class:`StepRecord`.
    step : int
        Index of its :class:`StepRecord` in ``FineSolve.steps``.
    """

    stage: int
    quantity: str
    value: float
    params: dict
    centre: np.ndarray
    displacement: np.ndarray
    contact: np.ndarray
    force: np.ndarray
    normal_force: float
    penetration: float
    min_det_F: float
    step: int


@dataclass
class FineSolve:
    """Result of :func:`~ddenrich.acquisition.fine.solve.solve_fine`.

    Attributes
    ----------
    status : str
        "ok" when every recorded load of the pattern converged, else "failed" (some stage
        reached the step floor; its converged examples are still in ``recorded``, the
        unreached ones in ``missing``, the reason in ``diagnostics``).
    pattern : str
        The pattern kind; ``path`` the :class:`LoadPath`.
    steps : list of StepRecord
        Every attempted load step in order (rejected ones included).
    recorded : list of RecordedStep
        The examples (converged recorded loads) in path order.
    missing : list of dict
        The recorded loads not reached: {"stage", "quantity", "value", "params"}.
    surface_nodes : ndarray of shape (S,), int64
        Input (mesh-file) indices of the fine surface vertices, increasing.
    surface_vertices : ndarray of shape (S,), int64
        The same vertices as rows of ``mesh_views.mesh_arrays(fine mesh)``'s nodes.
    surface_points : ndarray of shape (S, 3)
        Their rest positions.
    dofs : int
        Global number of unknowns.
    diagnostics : dict
        For a failed solve: "stage", "quantity", "last_converged_load",
        "attempted_load", "increment", "reason", "residuals" (last attempt's history),
        "min_det_F" (last attempt, nan when not computed), "last_converged_min_det_F".
    wall_time : float
        Seconds for the whole solve (setup included).
    penalty : float
        The contact penalty k (Pa/m).
    fields : list
        The displacement Functions of the recorded steps (live DOLFINx objects, for the
        coarse counterpart and the ParaView output in the same process), on the solved
        mesh (the ball of a truncated domain).
    fine_extent : float or None
        r of the truncated domain (``mesh.fine_extent``), None when the whole fine mesh
        was solved; ``solved_cells`` its cells.
    """

    status: str
    pattern: str
    path: LoadPath
    steps: list
    recorded: list
    missing: list
    surface_nodes: np.ndarray
    surface_vertices: np.ndarray
    surface_points: np.ndarray
    dofs: int
    diagnostics: dict
    wall_time: float
    penalty: float
    formulation: str = "displacement"
    degree: int = 2
    fields: list = field(default_factory=list, repr=False)
    fine_extent: float | None = None
    solved_cells: int = 0

    @property
    def newton_iterations(self) -> int:
        """Newton iterations of all attempted steps."""
        return sum(s.iterations for s in self.steps)

    @property
    def max_penetration(self) -> float:
        """Largest penetration of the accepted steps (length)."""
        ok = [s.penetration for s in self.steps if s.converged]
        return max(ok) if ok else float("nan")

    @property
    def max_relative_penetration(self) -> float:
        """Largest penetration / depth over the recorded steps (the < 1 % criterion)."""
        rel = [r.penetration / r.params["depth"] for r in self.recorded if r.params.get("depth", 0) > 0]
        return max(rel) if rel else float("nan")

    def summary(self) -> str:
        """One line: pattern, DOFs, steps (cuts), Newton iterations, time, contact, status."""
        ok = [s for s in self.steps if s.converged]
        cuts = len(self.steps) - len(ok)
        last = ok[-1] if ok else None
        pen = self.max_penetration
        rel = self.max_relative_penetration
        text = (
            f"fine {self.pattern} at {np.array2string(self.path.point, precision=4)}: "
            f"{self.dofs} DOFs ({self.formulation}, P{self.degree}"
            + (f", ball r {self.fine_extent:g}" if self.fine_extent is not None else "")
            + f"), {len(ok)} steps ({cuts} cut), "
            f"{self.newton_iterations} Newton its, {self.wall_time:.1f} s, "
            f"{len(self.recorded)}/{len(self.recorded) + len(self.missing)} examples, "
            f"max penetration {pen:.3g} (max {100 * rel:.2f} % of the depth)"
        )
        if last is not None:
            text += f", |F| {np.linalg.norm(last.force):.4g} N, min det F {min(s.min_det_F for s in ok):.3f}"
        text += f": {self.status}"
        if self.status != "ok":
            d = self.diagnostics
            text += (
                f" ({d.get('reason')} at {d.get('quantity')} {d.get('attempted_load', float('nan')):.4g}, "
                f"last converged {d.get('last_converged_load', float('nan')):.4g})"
            )
        return text
