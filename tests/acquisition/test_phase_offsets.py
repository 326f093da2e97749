"""``sites.offsets``: every acquisition point also acquired at sub-element phases.

The planned contacts are checked against the geometry they claim (on a flat face the offset
point is p + h (a b_x + b b_y) exactly, its normal the face's), the keys stay unique and
leave the point's own keys as they were, the object stage's digest ignores the offsets, the
config refuses [0, 0] and repeats, and a real acquisition on the tiny cube stores the
offset examples at their own contact points.
"""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.acquisition import ConfigError
from ddenrich.acquisition.cli import main
from ddenrich.acquisition.pipeline.object_stage import OBJECT_INPUTS
from ddenrich.acquisition.pipeline.run import phase_points, plan_tasks
from ddenrich.acquisition.scene.config import load_scene, scene_hash
from ddenrich.database import ExampleDatabase, ObjectRecord
from tests.scenes import tiny_cube

#: The module imports the acquisition library (DOLFINx, gmsh) at top: every test needs them.
pytestmark = pytest.mark.fenics


def _flat_record(h: float = 0.5) -> ObjectRecord:
    """A flat square z = 2 of 5 x 5 vertices at spacing h, normals +z, site frames turned 30°."""
    g = np.arange(5) * h - 2 * h
    X, Y = np.meshgrid(g, g, indexing="ij")
    P = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, 2.0)])
    tris = []
    for i in range(4):
        for j in range(4):
            a, b, c, d = 5 * i + j, 5 * (i + 1) + j, 5 * (i + 1) + j + 1, 5 * i + j + 1
            tris += [[a, b, c], [a, c, d]]
    t = np.deg2rad(30.0)
    frame = np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])
    S = len(P)
    return ObjectRecord(name="tiny", points=P, volumes=np.ones(S), density=np.ones(S), surface_points=P,
                        surface_triangles=np.array(tris), surface_normals=np.tile([0.0, 0.0, 1.0], (S, 1)),
                        surface_vertices=np.arange(S), site_frames=np.tile(frame, (S, 1, 1)),
                        acquisition_vertices=np.array([12, 6]))


def test_offsets_on_a_flat_face_move_the_contact_along_the_site_frame(tmp_path):
    offsets = [[0.5, 0.0], [0.0, 0.5], [0.25, -0.4]]
    cfg = load_scene(tiny_cube(tmp_path, **{"sites.offsets": offsets}))
    rec = _flat_record(h=cfg.mesh.coarse_size)
    contacts = phase_points(cfg, rec, 12)
    assert len(contacts) == 4
    p = rec.surface_points[12]
    bx, by = rec.site_frames[12][:, 0], rec.site_frames[12][:, 1]
    np.testing.assert_allclose(contacts[0][0], p)
    for (a, b), (q, n, axis) in zip(offsets, contacts[1:]):
        np.testing.assert_allclose(q, p + cfg.mesh.coarse_size * (a * bx + b * by), atol=1e-12)
        np.testing.assert_allclose(n, [0.0, 0.0, 1.0], atol=1e-12)
        np.testing.assert_allclose(axis, bx, atol=1e-12)  # every phase drags the same way


def test_offset_tasks_have_unique_keys_and_leave_the_points_own_keys(tmp_path):
    plain = load_scene(tiny_cube(tmp_path / "a"))
    cfg = load_scene(tiny_cube(tmp_path / "b", **{"sites.offsets": [[0.5, 0.0], [0.0, 0.5]]}))
    rec = _flat_record(h=cfg.mesh.coarse_size)
    before, after = plan_tasks(plain, rec), plan_tasks(cfg, rec)
    assert len(after) == 3 * len(before)
    keys = [k for t in after for k in t.keys]
    assert len(set(keys)) == len(keys)
    assert [t.keys for t in after if t.offset == 0] == [t.keys for t in before]
    assert {t.label for t in after} >= {"site00o1/p0-press", "site01o2/p0-press"}
    assert all("/v00012o1/" in k for t in after if t.offset == 1 and t.vertex == 12 for k in t.keys)
    # the offsets change which contacts are solved, not the object or its segmentation
    assert scene_hash(cfg, *OBJECT_INPUTS, plan=False) == scene_hash(plain, *OBJECT_INPUTS, plan=False)
    assert scene_hash(cfg, "sites") != scene_hash(plain, "sites")  # an experiment's settings folder differs


@pytest.mark.parametrize("offsets, message", [
    ([[0.0, 0.0]], r"offsets\[0\] = \[0, 0\] is the acquisition point itself"),
    ([[0.5, 0.0], [0.5, 0.0]], r"offsets\[1\] = \[0.5, 0\] is given twice"),
    ([[1.5, 0.0]], r"sites.offsets: expected a value in \[-1.0, 1.0\]"),
])
def test_bad_offsets_are_refused_by_name(tmp_path, offsets, message):
    with pytest.raises(ConfigError, match=message):
        load_scene(tiny_cube(tmp_path, **{"sites.offsets": offsets}))


@pytest.mark.fenics
def test_an_acquisition_with_an_offset_stores_its_examples_at_the_offset_point(tmp_path, capsys):
    scene = tiny_cube(tmp_path, **{"sites.points": [[0.0, 0.0, 2.0]], "sites.offsets": [[0.5, 0.0]]})
    assert main(["acquire", str(scene), "--no-progress"]) == 0
    assert "2 tasks solved, 0 failed" in capsys.readouterr().out
    with ExampleDatabase.open(tmp_path / "out" / "tiny.h5") as db:
        rec = db.object("tiny")
        v = int(rec.acquisition_vertices[0])
        examples = db.examples()
        by_phase = {}
        for e in examples:
            by_phase.setdefault(e.key.split("/")[1], []).append(e)
        assert sorted(by_phase) == [f"v{v:05d}", f"v{v:05d}o1"]
        p = rec.surface_points[v]
        n = np.array([0.0, 0.0, 1.0])
        bx = rec.site_frames[v][:, 0]
        bx = (bx - (bx @ n) * n) / np.linalg.norm(bx - (bx @ n) * n)
        for e in by_phase[f"v{v:05d}o1"]:
            assert e.status == "ok"
            np.testing.assert_allclose(e.contact_point, p + 0.5 * 0.5 * bx, atol=1e-9)  # on the top face
        # the two phases are different coarse states: their deformation keys differ at each depth
        for e in by_phase[f"v{v:05d}"]:
            (o,) = [x for x in by_phase[f"v{v:05d}o1"] if x.params["depth"] == e.params["depth"]]
            a, b = np.asarray(e.deformation), np.asarray(o.deformation)
            assert np.linalg.norm(a - b) > 1e-3 * np.linalg.norm(a)
