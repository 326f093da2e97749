"""The held-out yardstick (acquisition/pipeline/heldout.py) and its experiment, on the tiny cube.

Checked: the draw is seeded, inside the allowed triangles and not at vertices; the truth at
the render points is the fine solve's own field where the points are fine vertices; an
acquired contact predicted through the simulator's path with its own load is reproduced
(ratio far below 1: the yardstick itself adds no error); unseen contacts give finite scores,
no vertex inside the tool after `enrich`; the experiment writes its tables and figure.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.scenes import press, tiny_cube

pytestmark = pytest.mark.fenics


@pytest.fixture(scope="module")
def acquired(tmp_path_factory):
    """The tiny cube acquired (kernel coupling) and fitted; (cfg, record, tets, coarse mesh)."""
    from ddenrich.acquisition._fenics import MPI
    from ddenrich.acquisition.mesh.meshing import build_coarse_mesh
    from ddenrich.acquisition.mesh.views import mesh_arrays
    from ddenrich.acquisition.pipeline.job import fit_stage
    from ddenrich.acquisition.pipeline.run import acquire
    from ddenrich.acquisition.scene.config import load_scene
    from ddenrich.database import ExampleDatabase

    folder = tmp_path_factory.mktemp("heldout")
    cfg = load_scene(tiny_cube(folder, patterns=[press(0.05, 0.1)], **{"fit.grid": 6}))
    acquire(cfg, progress=False, log=lambda *a: None)
    fit_stage(cfg, cfg.database_path, log=lambda *a: None)
    with ExampleDatabase.open(cfg.database_path, "r") as db:
        record = db.object("tiny")
    coarse = build_coarse_mesh(cfg, comm=MPI.COMM_SELF)
    _, tets = mesh_arrays(coarse.mesh)
    return cfg, record, tets, coarse


def _yardstick(acquired, enricher=None):
    from ddenrich.acquisition.coarse.simulate import CoarseSimulator
    from ddenrich.acquisition.pipeline.heldout import Yardstick
    from ddenrich.acquisition.sites.render import subdivide_surface
    from ddenrich.runtime import Enricher

    cfg, record, tets, coarse = acquired
    enricher = enricher if enricher is not None else Enricher.load(cfg.database_path)
    render = subdivide_surface(record.surface_points, record.surface_triangles, record.surface_normals, 1)
    return Yardstick(enricher, record, tets, CoarseSimulator(coarse, cfg, coupling=enricher.coupling), render)


def test_the_draw_is_seeded_off_vertex_and_inside_the_allowed_triangles(acquired):
    from ddenrich.acquisition.pipeline.heldout import draw_contacts

    cfg, record, _, _ = acquired
    a = draw_contacts(record, cfg, {0: 3, 1: 2}, top=4, seed=5)
    b = draw_contacts(record, cfg, {0: 3, 1: 2}, top=4, seed=5)
    c = draw_contacts(record, cfg, {0: 3, 1: 2}, top=4, seed=6)
    assert [x.point for x in a] == [x.point for x in b] and [x.point for x in a] != [x.point for x in c]
    assert len(a) == 9 and sum(x.top for x in a) == 4
    P = record.surface_points
    for x in a:
        assert np.linalg.norm(P - np.array(x.point), axis=1).min() > 1e-6  # not a vertex
        assert np.isclose(np.linalg.norm(x.normal), 1.0)
        lo, hi = cfg.patterns[0].params.depths[0], cfg.patterns[0].params.depths[-1]
        assert lo <= x.load["depth"] <= hi
    for x in a:
        if x.top:
            assert x.point[2] == pytest.approx(2.0) and x.normal[2] > 0.99  # the cube's top face


def test_an_acquired_contact_is_reproduced_through_the_simulators_path(acquired):
    """The yardstick adds little error of its own: at an acquired contact and load, with
    kernels so narrow that only the example itself counts (interpolation, no regulariser),
    the prediction is the example's stamp, and what remains is the discretisation (the stamp
    grid and the render surface against the fine surface)."""
    from ddenrich.acquisition._fenics import MPI
    from ddenrich.acquisition.pipeline.run import plan_tasks
    from ddenrich.acquisition.pipeline.task import solve_task_fine
    from ddenrich.runtime import Enricher, ExampleSet

    cfg, record, _, _ = acquired
    examples = ExampleSet.from_database(cfg.database_path)
    exact = Enricher.from_examples(examples, 1e-4, 1e-4, regularization=0.0, top_k=None,
                                   metric=cfg.fit.metric)
    yard = _yardstick(acquired, exact)
    task = plan_tasks(cfg, record)[0]
    fine = solve_task_fine(task, cfg, MPI.COMM_SELF)  # the acquisition's own (cached) solve
    for step in range(len(fine.steps)):
        sc = yard.score(fine, step)
        assert sc["coarse_error"] > 0 and np.isfinite(sc["ratio"])
        assert sc["largest_weight"] == pytest.approx(1.0)
        assert sc["ratio"] < 0.3, sc["ratio"]
        assert sc["oracle"] <= sc["ratio"] + 1e-9  # its own stamp is among the single ones
        assert sc["penetration_after"] <= 1e-12
    # where the render points are fine surface vertices, the truth is the fine field itself
    from ddenrich.acquisition.pipeline.heldout import fine_at_points

    np.testing.assert_allclose(fine_at_points(fine, fine.surface_points[:20], near=0),
                               fine.steps[0]["displacement"][:20], atol=1e-12)


def test_heldout_experiment_reports_ratios_tables_and_a_figure(experiments, tmp_path):
    scene = tiny_cube(tmp_path, patterns=[press(0.05, 0.1)], **{"fit.grid": 5})
    res = experiments.run("heldout", f'''
kind = "heldout"
scene = "{scene.as_posix()}"
top = 2
counts = [1, 0]
seed = 3
dpi = 40
phase_point = [0.1, 0.1, 2.0]
phase_shifts = [0.0, 0.5]

[[experiment.variants]]
name = "tool"
set = {{ "coarse.coupling" = "tool" }}

[[experiment.variants]]
name = "kernel"
set = {{ "coarse.coupling" = "kernel" }}
''')
    rows = res["tables"]["contacts"]["rows"]
    assert len(rows) == 2 * 3  # two variants x three contacts
    cols = res["tables"]["contacts"]["columns"]
    ratio, after = cols.index("ratio"), cols.index("penetration after (mm)")
    assert all(np.isfinite(r[ratio]) and r[ratio] >= 0 for r in rows)
    assert all(r[after] <= 1e-9 for r in rows)
    assert {r[0].split(" / ")[0] for r in res["tables"]["summary"]["rows"]} == {"tool", "kernel"}
    phase = res["tables"]["phase"]["rows"]
    assert len(phase) == 2 * 2 and all(np.isfinite(r[3]) and np.isfinite(r[4]) for r in phase)
    assert (experiments.output("heldout") / "contact_kernel.png").is_file()


def test_loads_from_zero_are_shallow_in_range_and_beyond_and_keep_away_from_the_examples(acquired):
    """Yardstick v2's draw: every press records a shallow depth (below half the smallest
    acquired) and one up to 1.2 x the largest; no contact within the exclusion radius of
    an acquisition point; seeded."""
    from ddenrich.acquisition.pipeline.heldout import BEYOND, SHALLOW, draw_contacts, heldout_task
    from ddenrich.acquisition.pipeline.run import plan_tasks

    cfg, record, _, _ = acquired
    points = np.array([t.point for t in plan_tasks(cfg, record)])
    radius = cfg.mesh.coarse_size
    kw = dict(top=6, seed=2, loads="zero", exclude=points, exclude_radius=radius)
    a = draw_contacts(record, cfg, {0: 4, 1: 4}, **kw)
    b = draw_contacts(record, cfg, {0: 4, 1: 4}, **kw)
    assert [x.point for x in a] == [x.point for x in b] and [x.load for x in a] == [x.load for x in b]
    lo, hi = min(cfg.patterns[0].params.depths), max(cfg.patterns[0].params.depths)
    for x in a:
        assert np.linalg.norm(points - np.array(x.point), axis=1).min() >= radius
        shallow, other = x.load["depths"]
        assert SHALLOW[0] * lo <= shallow <= SHALLOW[1] * lo < other <= BEYOND * hi or (
            SHALLOW[1] * lo <= other <= shallow)  # sorted: the other may fall below the shallow one
        task = heldout_task(x, "tiny")
        assert [load["depth"] for load in task.loads] == sorted(x.load["depths"]) and len(set(task.keys)) == 2
    with pytest.raises(ValueError, match="exclude_radius"):
        draw_contacts(record, cfg, {0: 1}, seed=2, exclude=points, exclude_radius=100.0)
    with pytest.raises(ValueError, match="loads: expected one of"):
        draw_contacts(record, cfg, {0: 1}, seed=2, loads="random")


def test_yardstick_v2_scores_a_test_draw_against_the_simulators_own_contact(experiments, tmp_path):
    """Two disjoint draws (validation: every variant; test: the first), loads from zero with
    their releases, and the native contacts' errors beside the kernel coarse surface's."""
    scene = tiny_cube(tmp_path, patterns=[press(0.05, 0.1)], **{"fit.grid": 5})
    res = experiments.run("heldout", f'''
kind = "heldout"
scene = "{scene.as_posix()}"
top = 2
counts = [1, 0]
seed = 3
test_seed = 4
loads = "zero"
exclude = 0.5
baselines = ["tool", "contact"]
release = true
dpi = 40

[[experiment.variants]]
name = "kernel"
set = {{ "fit.load_scaling" = "below" }}

[[experiment.variants]]
name = "plain"
set = {{ "fit.load_scaling" = "none" }}
''')
    tables = res["tables"]
    rows = tables["contacts"]["rows"]
    cols = tables["contacts"]["columns"]
    assert {"native tool (mm)", "native contact (mm)"} <= set(cols)
    variants = [r[0] for r in rows]
    # 3 contacts x 2 depths + 3 releases of the shallower depth, per variant and set
    assert variants.count("kernel") == variants.count("plain") == variants.count("kernel [test]") == 9
    assert "plain [test]" not in variants
    native = tables["native_test"]["rows"]
    assert native[0][0] == "kernel [test]" and native[0][2] in ("tool", "contact")
    assert all(np.isfinite(r[3]) and r[3] > 0 for r in native)
    pattern, scale = cols.index("pattern"), cols.index("load scale")
    releases = [r for r in rows if r[pattern].endswith("(release)")]
    assert len(releases) == 9
    # the release retraces the press up to the frame's history (where no frame rule is confident
    # the coherent runtime keeps the deeper press's b_x): close to the same error at the same depth
    err = cols.index("error (mm)")
    for r in releases:
        twin = [q for q in rows if q[:2] == r[:2] and q[4] == r[4] and not q[pattern].endswith("(release)")]
        assert len(twin) == 1 and twin[0][err] == pytest.approx(r[err], rel=0.1)
    # the plain blend never scales; with the scaling the shallow loads are scaled down
    assert all(r[scale] == 1.0 for r in rows if r[0] == "plain")
    assert min(r[scale] for r in rows if r[0] == "kernel") < 1.0


def test_a_stamp_scored_the_runtime_way(acquired):
    """Yardstick.stamp_error: a zero stamp leaves exactly the coarse error; a full turn is no
    turn; with a model that reproduces its examples, the acquired contact's own stamp gives
    the runtime's error (the enriched surface is that stamp) up to the projection out of the tool."""
    from ddenrich.acquisition._fenics import MPI
    from ddenrich.acquisition.coarse.model import CoarseModel
    from ddenrich.acquisition.pipeline.object_stage import prepare_object
    from ddenrich.acquisition.pipeline.run import plan_tasks
    from ddenrich.acquisition.pipeline.task import build_examples, coarse_counterparts, solve_task_fine
    from ddenrich.runtime import Enricher, ExampleSet

    cfg, record, _, coarse = acquired
    exact = Enricher.from_examples(ExampleSet.from_database(cfg.database_path), 1e-4, 1e-4,
                                   regularization=0.0, top_k=None, metric=cfg.fit.metric)
    yard = _yardstick(acquired, exact)
    task = plan_tasks(cfg, record)[0]
    fine = solve_task_fine(task, cfg, MPI.COMM_SELF)
    info, _, _ = prepare_object(cfg, None, MPI.COMM_SELF, log=lambda *a: None)
    own = build_examples(task, fine, coarse_counterparts(fine, cfg, CoarseModel(coarse.data, cfg)), cfg, info)
    sc = yard.score(fine, 1)
    G = cfg.stamp.resolution
    assert yard.stamp_error(sc, np.zeros((G, G, 3))) == pytest.approx(sc["coarse_error"], rel=1e-12)
    ex = own[1]
    a, b = yard.stamp_error(sc, ex.stamp, ex.mask), yard.stamp_error(sc, ex.stamp, ex.mask, angle=2 * np.pi)
    assert a == pytest.approx(b, rel=1e-9)
    assert a == pytest.approx(sc["error"], rel=0.05) and a < 0.5 * sc["coarse_error"]
    assert yard.stamp_error(sc, ex.stamp, ex.mask, angle=np.pi) > a  # a half turn of a real stamp is worse


def test_error_budget_experiment_splits_the_error(experiments, tmp_path):
    scene = tiny_cube(tmp_path, patterns=[press(0.05, 0.1)], **{"fit.grid": 5})
    res = experiments.run("error_budget", f'''
kind = "error_budget"
scene = "{scene.as_posix()}"
top = 2
counts = [1, 0]
seed = 4
exclude = 0.5
local = 2
rotations = 8
''')
    budget = {r[0]: r for r in res["tables"]["budget"]["rows"]}
    for term in ("own stamp", "local examples", "blend", "best turn of the blend", "runtime",
                 "native contact"):
        assert np.isfinite(budget[term][2]) and budget[term][2] >= 0
    assert budget["best turn of the blend"][2] <= budget["blend"][2] + 1e-12  # the turns include 0
    assert budget["local examples"][1] == 4  # two contacts with local examples, two depths each
    loads = res["tables"]["loads"]["rows"]
    assert len(loads) == 6
