"""Interaction patterns: how the rigid tool loads the object (a registry).

A pattern's parameters sit in one ``[[patterns]]`` table of the scene config, next to its
``kind``. Every converged load step can become an example.

A pattern's builder turns its parameters and the acquisition point into a
:class:`LoadPath`: the rigid tool's centre as a piecewise-linear function of a load
parameter, in :class:`Stage` s. The tool starts touching the surface at the acquisition
point p with outward unit normal n, centre c_0 = p + R n (R the tool radius), and

- ``press``/``probe``: one stage c(t) = p + (R - t d_max) n, t in [0, 1], recorded at
  t = d_i / d_max (the depths d_i);
- ``shear``: a press stage to the depth d (not recorded), then one drag stage per
  direction, each starting from the pressed state: c(t) = c_d + t s_max e_k, recorded at
  t = s_j / s_max (the drags s_j), e_k = cos(2 pi k / K) b_x + sin(2 pi k / K) b_y with
  b_x the given in-plane axis projected on the tangent plane and b_y = n x b_x.

Nothing here imports anything heavy: the solver (``solve.py``) drives the stages.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ._schema import Registry, both, in_range, increasing, non_empty, option, positive

PATTERNS = Registry("interaction pattern")
TOOLS = Registry("tool shape")


@dataclass(frozen=True, kw_only=True)
class PressParams:
    depths: tuple[float, ...] = option(doc="indentation depths along the inward normal; one example at each",
                                       unit="length", check=both(non_empty, positive, increasing))


@dataclass(frozen=True, kw_only=True)
class ShearParams:
    depth: float = option(doc="indentation depth before the drag", unit="length", check=positive)
    drags: tuple[float, ...] = option(doc="tangential drag distances; one example at each", unit="length",
                                      check=both(non_empty, positive, increasing))
    directions: int = option(4, doc="number of drag directions, evenly spaced in the tangent plane from the "
                                    "frame's b_x", check=in_range(1, 64))
    friction: Literal["tied", "coulomb"] = option("tied", doc="tied: the contact patch sticks to the tool; "
                                                              "coulomb: regularised Coulomb slip")
    mu: float = option(0.5, doc="Coulomb friction coefficient (friction = 'coulomb')",
                       check=in_range(0.0, 10.0))
    slip: float = option(0.05, doc="regularisation slip length of the Coulomb law, as a fraction of "
                                   "mesh.fine_size (the tangential traction is mu p_N w/sqrt(|w|^2 + "
                                   "eps^2))", check=in_range(1e-6, 10.0))


@dataclass(frozen=True, kw_only=True)
class ProbeParams:
    tip_radius: float = option(doc="radius of the probe's spherical tip (replaces tool.radius)",
                               unit="length", check=positive)
    depths: tuple[float, ...] = option(doc="indentation depths; one example at each", unit="length",
                                       check=both(non_empty, positive, increasing))


@dataclass(frozen=True, kw_only=True)
class SphereParams:
    radius: float = option(doc="radius of the rigid sphere", unit="length", check=positive)



# -- load paths ------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Stage:
    """One piece of a load path: the tool centre moves linearly from ``start`` to ``end``.

    Attributes
    ----------
    name : str
        ``"press"`` or ``"drag"``.
    quantity : str
        The physical load this stage ramps: ``"depth"`` or ``"drag"`` (length).
    start, end : ndarray of shape (3,)
        Tool centre at t = 0 and t = 1.
    value_start, value_end : float
        The quantity at t = 0 and t = 1 (the load value is linear in t).
    records : tuple of float
        Load fractions t in (0, 1] whose converged states are examples (increasing).
    friction : str
        Tangential contact law during the stage: ``"none"`` (frictionless), ``"tied"``
        (the patch in contact at the stage start sticks to the tool), ``"coulomb"``.
    mu, slip : float
        Coulomb coefficient and regularisation slip length (fraction of the fine size).
    branch : int or None
        Index of the stage whose final state this stage starts from (None: the previous
        stage). Lets several drags share one press.
    direction : ndarray of shape (3,) or None
        Unit drag direction (drag stages).
    """

    name: str
    quantity: str
    start: np.ndarray
    end: np.ndarray
    value_start: float
    value_end: float
    records: tuple[float, ...] = ()
    friction: str = "none"
    mu: float = 0.0
    slip: float = 0.05
    branch: int | None = None
    direction: np.ndarray | None = None

    def centre(self, t: float) -> np.ndarray:
        """Tool centre at load fraction t: c(t) = start + t (end - start)."""
        return self.start + t * (self.end - self.start)

    def value(self, t: float) -> float:
        """The stage's physical load (depth or drag) at load fraction t."""
        return self.value_start + t * (self.value_end - self.value_start)


@dataclass(frozen=True, eq=False)
class LoadPath:
    """The tool (radius) and the stages its centre moves through."""

    kind: str
    radius: float
    point: np.ndarray
    normal: np.ndarray
    stages: tuple[Stage, ...] = field(default_factory=tuple)

    @property
    def n_records(self) -> int:
        return sum(len(s.records) for s in self.stages)


def tangent_frame(normal, axis=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right-handed frame (b_x, b_y, n): b_x is ``axis`` projected on the plane normal to n.

    Parameters
    ----------
    normal : array of shape (3,)
        Outward surface normal (need not be unit).
    axis : array of shape (3,), optional
        In-plane axis; when missing or parallel to n, the world axis least aligned with n.
    """
    n = _unit(normal, "normal")
    a = None if axis is None else np.asarray(axis, dtype=float)
    if a is not None:
        a = a - (a @ n) * n
    if a is None or np.linalg.norm(a) < 1e-8:
        e = np.eye(3)[int(np.argmin(np.abs(n)))]
        a = e - (e @ n) * n
    bx = a / np.linalg.norm(a)
    return bx, np.cross(n, bx), n


def _unit(v, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: expected a finite vector of shape (3,), got {v!r}")
    norm = np.linalg.norm(v)
    if norm < 1e-12:
        raise ValueError(f"{name}: expected a non-zero vector, got {v!r}")
    return v / norm


def _press_stage(point, n, radius, depths) -> Stage:
    d_max = float(depths[-1])
    c0 = point + radius * n
    return Stage(
        name="press",
        quantity="depth",
        start=c0,
        end=c0 - d_max * n,
        value_start=0.0,
        value_end=d_max,
        records=tuple(float(d) / d_max for d in depths),
    )


@PATTERNS.register("press", PressParams)
def press_path(params: PressParams, *, point, normal, radius: float, axis=None, **kw) -> LoadPath:
    """Normal indentation to each depth: c(t) = p + (R - t d_max) n, one example per depth."""
    p = np.asarray(point, dtype=float)
    n = _unit(normal, "normal")
    return LoadPath("press", float(radius), p, n, (_press_stage(p, n, radius, params.depths),))


@PATTERNS.register("shear", ShearParams)
def shear_path(params: ShearParams, *, point, normal, radius: float, axis=None, **kw) -> LoadPath:
    """Press to a depth, then drag tangentially in each direction (one example per drag)."""
    p = np.asarray(point, dtype=float)
    bx, by, n = tangent_frame(normal, axis)
    press = _press_stage(p, n, radius, (params.depth,))
    press = Stage(**{**press.__dict__, "records": ()})
    s_max = float(params.drags[-1])
    stages = [press]
    for k in range(params.directions):
        angle = 2.0 * np.pi * k / params.directions
        e = np.cos(angle) * bx + np.sin(angle) * by
        stages.append(
            Stage(
                name="drag",
                quantity="drag",
                start=press.end,
                end=press.end + s_max * e,
                value_start=0.0,
                value_end=s_max,
                records=tuple(float(s) / s_max for s in params.drags),
                friction=params.friction,
                mu=params.mu,
                slip=params.slip,
                branch=0,
                direction=e,
            )
        )
    return LoadPath("shear", float(radius), p, n, tuple(stages))


@PATTERNS.register("probe", ProbeParams)
def probe_path(params: ProbeParams, *, point, normal, radius: float | None = None, axis=None,
               **kw) -> LoadPath:
    """A small tip (radius ``tip_radius``, replacing the tool's) pressed to each depth."""
    p = np.asarray(point, dtype=float)
    n = _unit(normal, "normal")
    r = float(params.tip_radius)
    return LoadPath("probe", r, p, n, (_press_stage(p, n, r, params.depths),))


@dataclass(frozen=True)
class Sphere:
    """A rigid sphere of radius ``radius``; the gap of a point x is g = |x - c| - R."""

    radius: float

    def gap(self, x: np.ndarray, centre: np.ndarray) -> np.ndarray:
        """Signed distance of points x (M, 3) to the sphere of centre c (3,): (M,)."""
        return np.linalg.norm(np.asarray(x) - np.asarray(centre), axis=-1) - self.radius


@TOOLS.register("sphere", SphereParams)
def sphere_tool(params: SphereParams, **kw) -> Sphere:
    """A rigid sphere."""
    return Sphere(float(params.radius))


def build_load_path(pattern, tool_params, *, point, normal, axis=None) -> LoadPath:
    """The load path of a ``[[patterns]]`` entry (a PatternConfig) for a tool config.

    Parameters
    ----------
    pattern : PatternConfig
        ``kind`` and ``params`` of the pattern.
    tool_params : SphereParams
        The tool's parameters (``cfg.tool.params``); a probe replaces its radius.
    point, normal : array of shape (3,)
        Acquisition point on the surface (rest configuration) and outward normal there.
    axis : array of shape (3,), optional
        In-plane axis b_x from which drag directions are counted.
    """
    tool = sphere_tool(tool_params)
    entry = PATTERNS[pattern.kind]
    return entry.builder(pattern.params, point=point, normal=normal, axis=axis, radius=tool.radius)
