"""The solver's speed options give the answer of the reference option, on a small real block.

Each option changes how the fine solve gets to the solution, not the solution: the
truncated domain with the exact far field of a full solve on its cut reproduces the full
solve inside (and reports the far field outside); a kept problem and a warm-started shear
give the fresh solves' examples; the lagged LU (GMRES), the L D L^T factorisation of a
block-assembled tangent and a looser Newton tolerance agree with a fresh LU to the tolerance. The block and scene are those of ``test_solve.py``, at P1
(seconds a solve).
"""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest

_spec = importlib.util.spec_from_file_location("_test_solve_helpers", Path(__file__).with_name("test_solve.py"))
_ts = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_ts)
TOP, fine_block, scene = _ts.TOP, _ts.fine_block, _ts.scene

pytestmark = pytest.mark.fenics

P1 = {"coarse_size": 0.025, "fine_size": 0.004, "degree": 1}
#: The reference solver: every speed option off (a fresh LU of an AIJ tangent each Newton
#: iteration, rtol 1e-8, a new problem per solve).
REFERENCE = {"factorization": "lu", "matrix": "aij", "rtol": 1e-8, "reuse_problem": False, "warm_start": False}
#: A press and a shear whose press depth (6 mm) is not one of the press's depths.
PATTERNS = [{"kind": "press", "depths": [0.004, 0.008]},
            {"kind": "shear", "depth": 0.006, "drags": [0.004], "directions": 1}]


def with_keys(cfg, **sections):
    """A copy of the scene with ``section={key: value}`` replaced."""
    for name, keys in sections.items():
        cfg = dataclasses.replace(cfg, **{name: dataclasses.replace(getattr(cfg, name), **keys)})
    return cfg


def relative_difference(a, b) -> float:
    """max |a - b| / max |b| over the surface vertices."""
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max())


@pytest.fixture(scope="module")
def block():
    return fine_block()


@pytest.fixture(scope="module")
def full_press(block):
    from ddenrich.acquisition.solve import release_problems, solve_fine

    release_problems()
    cfg = scene(mesh=P1, patterns=PATTERNS, solver={"penalty": 100.0, **REFERENCE})
    return cfg, solve_fine(block, cfg, cfg.patterns[0], TOP, [0, 0, 1])


def exact_far_field(full):
    """far(points, path, centre, depth): the full solve's field at its recorded depths,
    linear in the depth between them (and 0 at rest) for the steps in between."""
    from ddenrich.acquisition.solve import eval_at_points

    depths = np.array([0.0] + [r.params["depth"] for r in full.recorded])

    def far(points, path, centre, depth):
        values = np.stack([np.zeros((len(points), 3))] + [eval_at_points(u, points) for u in full.fields])
        k = int(np.clip(np.searchsorted(depths, depth), 1, len(depths) - 1))
        w = (depth - depths[k - 1]) / (depths[k] - depths[k - 1])
        return (1.0 - w) * values[k - 1] + w * values[k]

    return far


def test_truncated_domain_with_the_exact_far_field_reproduces_the_full_solve(block, full_press):
    from ddenrich.acquisition.solve import solve_fine

    cfg, full = full_press
    ball = with_keys(cfg, mesh={"fine_extent": 0.03})
    tr = solve_fine(block, ball, ball.patterns[0], TOP, [0, 0, 1], far_field=exact_far_field(full))
    assert tr.status == "ok" and tr.fine_extent == 0.03
    assert tr.solved_cells < 0.8 * block.mesh.topology.index_map(3).size_global
    np.testing.assert_array_equal(tr.surface_points, full.surface_points)  # reported on the whole surface
    for a, b in zip(tr.recorded, full.recorded):
        assert a.params == b.params
        # inside: the same equilibrium (Newton converged to rtol 1e-8); outside: the far field itself
        assert relative_difference(a.displacement, b.displacement) < 1e-6
        assert a.normal_force == pytest.approx(b.normal_force, rel=1e-6)
        np.testing.assert_array_equal(a.contact, b.contact)


def test_truncation_without_a_far_field_solves_the_whole_mesh(block, full_press):
    from ddenrich.acquisition.solve import solve_fine

    cfg, full = full_press
    ball = with_keys(cfg, mesh={"fine_extent": 0.03})
    whole = solve_fine(block, ball, ball.patterns[0], TOP, [0, 0, 1])
    assert whole.fine_extent is None and whole.dofs == full.dofs
    assert relative_difference(whole.recorded[-1].displacement, full.recorded[-1].displacement) < 1e-9


def test_a_ball_holding_no_cell_is_refused(block, full_press):
    from ddenrich.acquisition.solve import solve_fine

    cfg, full = full_press
    ball = with_keys(cfg, mesh={"fine_extent": 1e-4})
    with pytest.raises(ValueError, match="mesh.fine_extent"):
        solve_fine(block, ball, ball.patterns[0], [0.07, 0.07, -0.04], [0, 0, 1], far_field=exact_far_field(full))


def test_kept_problem_and_warm_start_give_the_fresh_solves_examples(block, full_press):
    from ddenrich.acquisition import solve

    cfg, press = full_press
    solve.release_problems()
    shear = solve.solve_fine(block, cfg, cfg.patterns[1], TOP, [0, 0, 1], [1, 0, 0])

    fast = with_keys(cfg, solver={"reuse_problem": True, "warm_start": True})
    solve.release_problems()
    press2 = solve.solve_fine(block, fast, fast.patterns[0], TOP, [0, 0, 1])
    kept = solve._KEPT[0].problem
    shear2 = solve.solve_fine(block, fast, fast.patterns[1], TOP, [0, 0, 1], [1, 0, 0])
    assert solve._KEPT[0].problem is kept  # one problem for both patterns
    # the press landed on the shear's depth (6 mm, between its records) and the shear's
    # press stage started from that state: no Newton iteration in stage 0
    assert any(abs(s.value - 0.006) < 1e-12 for s in press2.steps if s.converged)
    assert sum(s.iterations for s in shear2.steps if s.stage == 0) == 0
    assert sum(s.iterations for s in shear.steps if s.stage == 0) > 0
    for new, old in ((press2, press), (shear2, shear)):
        assert new.status == "ok" and len(new.recorded) == len(old.recorded)
        for a, b in zip(new.recorded, old.recorded):
            assert a.params == b.params
            assert relative_difference(a.displacement, b.displacement) < 1e-6
            assert a.normal_force == pytest.approx(b.normal_force, rel=1e-5)
    solve.release_problems()


def test_warm_start_needs_the_kept_problem():
    from ddenrich.acquisition.config import ConfigError

    with pytest.raises(ConfigError, match="solver.warm_start"):
        scene(mesh=P1, solver={"warm_start": True, "reuse_problem": False})


@pytest.mark.parametrize("keys, tol", [({"lag_jacobian": 2}, 1e-6), ({"rtol": 1e-6}, 1e-4),
                                       ({"factorization": "ldlt", "matrix": "baij"}, 1e-9)])
def test_lagged_lu_ldlt_and_a_looser_tolerance_agree_with_a_fresh_lu(block, full_press, keys, tol):
    from ddenrich.acquisition.solve import release_problems, solve_fine

    cfg, full = full_press
    release_problems()
    other = solve_fine(block, with_keys(cfg, solver=keys), cfg.patterns[0], TOP, [0, 0, 1])
    assert other.status == "ok"
    for a, b in zip(other.recorded, full.recorded):
        assert relative_difference(a.displacement, b.displacement) < tol
