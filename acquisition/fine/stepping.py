"""Adaptive load stepping of one stage of a load path (the step controller of ``solve.py``).

A stage's load fraction t runs from its start to 1. The controller proposes the next
fraction, lands exactly on the stage's targets (the recorded loads, whose converged states
are examples, and the landings other patterns at the same point start from), and adapts the
increment:

- the first increment of a stage is min(``solver.initial_step``,
  ``solver.first_increment`` x ``mesh.fine_size`` / load span): without a predictor, a
  first press deeper than an element inverts cells (docs/METHOD.md §11);
- an accepted step that took at most ``solver.easy_iterations`` Newton iterations grows
  the next increment by ``solver.grow``, up to ``solver.max_step``;
- a rejected step halves the increment; below ``solver.min_step`` the stage fails;
- a step that would leave less than 0.2 increments before a target goes to the target.
"""

from __future__ import annotations

__all__ = ["StepController"]

#: A step ending within this fraction of an increment before a target goes to the target.
SLIVER = 0.2
_EPS = 1e-12


class StepController:
    """Load fractions of one stage.

    Parameters
    ----------
    solver_cfg : SolverConfig
        ``initial_step``, ``first_increment``, ``min_step``, ``max_step``, ``grow``,
        ``easy_iterations``.
    fine_size : float
        ``mesh.fine_size`` (length).
    span : float
        |load at t = 1 - load at t = 0| (length).
    targets : iterable of float
        Fractions in (0, 1] the steps must land on (1 is always one).
    start : float
        The fraction the stage starts from (0, or a warm start's).
    """

    def __init__(self, solver_cfg, fine_size: float, span: float, targets, *, start: float = 0.0):
        s = solver_cfg
        self.cfg = s
        self.t = float(start)
        self.targets = sorted({float(x) for x in targets if x > start + _EPS} | {1.0})
        dt = min(s.initial_step, s.first_increment * fine_size / span) if span > 0 else s.initial_step
        self.dt = max(dt, s.min_step)

    @property
    def done(self) -> bool:
        return self.t >= 1.0 - _EPS

    def propose(self) -> float:
        """The next fraction to try."""
        target = next((r for r in self.targets if r > self.t + _EPS), 1.0)
        t_try = min(self.t + self.dt, target)
        if target - t_try < SLIVER * self.dt:  # do not leave a sliver before a target
            t_try = target
        return t_try

    def accept(self, t_try: float, iterations: int) -> None:
        """A converged step to ``t_try`` after ``iterations`` Newton iterations."""
        self.t = t_try
        s = self.cfg
        self.dt = (min(self.dt * s.grow, s.max_step) if iterations <= s.easy_iterations
                   else min(self.dt, s.max_step))

    def reject(self, t_try: float) -> bool:
        """A failed step to ``t_try``: halve the increment. False when it falls below ``min_step``."""
        self.dt = (t_try - self.t) / 2.0
        return self.dt >= self.cfg.min_step * (1 - 1e-12)
