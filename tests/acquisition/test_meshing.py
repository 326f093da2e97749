"""Meshing: real gmsh meshes loaded into DOLFINx, checked against closed forms.

Every scene here is small (a few thousand cells). Volumes are compared with closed forms
written out in this file (Steiner's formula for the rounded box, Pappus's theorem with a
numerical section integral for the meniscus), not with the library's own helpers.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from ddenrich.acquisition._fenics import MPI, dolfinx
from ddenrich.acquisition.mesh import files as mesh_files
from ddenrich.acquisition.mesh import meshing
from ddenrich.acquisition.mesh import views as mesh_views
from ddenrich.acquisition.mesh.files import MeshError
from ddenrich.acquisition.scene.config import load_scene, parse_scene
from tests.meshfiles import bad_mesh_file, tet_block, tet_volumes, write_mesh

pytestmark = pytest.mark.fenics

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"
COMM = MPI.COMM_SELF


# -- helpers -----------------------------------------------------------------------


def _scene(tmp_path, obj: dict, mesh: dict | None = None, **sections) -> object:
    """A small scene config (parse_scene of a dict), output under tmp_path."""
    with (CONFIGS / "pillow.toml").open("rb") as fh:
        d = tomllib.load(fh)
    d["scene"]["output"] = str(tmp_path / "run")
    d["object"] = {"support": "bottom", "material": {"model": "neo-hookean", "E": 1e5, "nu": 0.4}, **obj}
    d["sites"].pop("restrict")  # the pillow's (z >= 0.06): these objects are others, some 7 mm tall
    d["mesh"] = {"degree": 2, **(mesh or {})}
    for k, v in sections.items():
        d[k] = v
    return parse_scene(d, tmp_path / "scene.toml")


def _edge_lengths(nodes, tets):
    e = nodes[tets[:, [1, 2, 3, 2, 3, 3]]] - nodes[tets[:, [0, 0, 0, 1, 1, 2]]]
    return np.linalg.norm(e, axis=2).mean(axis=1)


def _cell_volume_by_group(sm) -> dict[str, float]:
    msh = sm.mesh
    nodes = msh.geometry.x
    tets = msh.geometry.dofmaps[0]
    vol = np.abs(tet_volumes(nodes, tets))
    out = {}
    for name, (dim, tag) in sm.physical_groups.items():
        if dim == 3:
            cells = sm.cell_tags.find(tag)
            out[name] = float(vol[cells].sum())
    return out


def _facet_area(sm, name) -> float:
    msh = sm.mesh
    dim, tag = sm.physical_groups[name]
    assert dim == 2
    msh.topology.create_connectivity(2, 3)
    facets = sm.facet_tags.find(tag)
    g = dolfinx.mesh.entities_to_geometry(msh, 2, facets)
    x = msh.geometry.x[g]
    return float(0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1).sum())


def steiner_rounded_box(a, b, c, r):
    """Volume and area of a box with every edge rounded by r (Minkowski sum with a ball)."""
    a, b, c = a - 2 * r, b - 2 * r, c - 2 * r
    volume = a * b * c + 2 * r * (a * b + b * c + c * a) + math.pi * r**2 * (a + b
                                                                             + c) + 4 / 3 * math.pi * r**3
    area = 2 * (a * b + b * c + c * a) + 2 * math.pi * r * (a + b + c) + 4 * math.pi * r**2
    return volume, area


def pappus_meniscus(outer_radius, width, height, rim_height, opening, aspect, concavity, n=4000):
    """V = aspect * theta * int r dA by a dense polygon of the section (shoelace-type sums).

    The section: bottom z = 0 from r_i to R, outer wall r = R up to `height`, a concave
    quadratic Bezier down to (r_i, rim_height), the inner rim back to (r_i, 0).
    """
    ri, ro = outer_radius - width, outer_radius
    ctrl = (ri + 0.5 * width, 0.5 * (height + rim_height) - concavity * (height - rim_height))
    t = np.linspace(0.0, 1.0, n)
    br = (1 - t) ** 2 * ro + 2 * t * (1 - t) * ctrl[0] + t**2 * ri
    bz = (1 - t) ** 2 * height + 2 * t * (1 - t) * ctrl[1] + t**2 * rim_height
    r = np.concatenate([[ri, ro], br])
    z = np.concatenate([[0.0, 0.0], bz])
    r1, z1 = np.roll(r, -1), np.roll(z, -1)
    # int r dA over a polygon = sum over edges of (z1 - z0) (r0^2 + r0 r1 + r1^2) / 6
    moment = np.sum((z1 - z) * (r * r + r * r1 + r1 * r1) / 6.0)
    return aspect * math.radians(360.0 - opening) * moment


def faceting_bound(a, b, c, r, h):
    """Volume lost by faceting the rounded parts with chords of length h: their area
    times the sagitta h^2 / (8 r)."""
    curved = 2 * math.pi * r * (a + b + c - 6 * r) + 4 * math.pi * r**2
    return curved * h**2 / (8 * r)


# -- shapes ------------------------------------------------------------------------


def test_rounded_box_with_skin_has_the_exact_volumes_and_groups(tmp_path):
    a, b, c, r, t = 0.2, 0.15, 0.06, 0.02, 0.005
    cfg = _scene(
        tmp_path,
        {"shape": "pillow", "size": [a, b, c], "fillet": r,
         "layers": [{"name": "skin", "thickness": t, "material": {"E": 1e6, "nu": 0.4}}]},
        {"coarse_size": 0.02, "fine_size": 0.01},
    )
    gaps = []
    for h in (0.02, 0.01):
        cfg_h = dataclasses.replace(cfg, mesh=dataclasses.replace(cfg.mesh, coarse_size=h))
        sm = meshing.build_coarse_mesh(cfg_h, tmp_path / f"m{h}", COMM)
        assert {"skin", "core", "free", "support"} <= set(sm.physical_groups)
        vols = _cell_volume_by_group(sm)
        exact, area = steiner_rounded_box(a, b, c, r)
        core, _ = steiner_rounded_box(a - 2 * t, b - 2 * t, c - 2 * t, r - t)
        total = vols["skin"] + vols["core"]
        # inscribed polyhedron of a convex body: smaller, by O(h^2)
        assert total < exact
        gaps.append(exact - total)
        # ... by at most the curved area times the sagitta h^2 / (8 r) of a chord of length h
        assert exact - total < faceting_bound(a, b, c, r, h)
        assert 0 < core - vols["core"] < faceting_bound(a - 2 * t, b - 2 * t, c - 2 * t, r - t, h)
        assert vols["skin"] == pytest.approx(exact - core, rel=0.1)
        # the flat bottom is the supported face, exactly (a - 2r) x (b - 2r)
        assert _facet_area(sm, "support") == pytest.approx((a - 2 * r) * (b - 2 * r), rel=1e-9)
        assert _facet_area(sm, "support") + _facet_area(sm, "free") == pytest.approx(area, rel=0.05)
        # the support lies on z = 0, the free surface reaches the top
        dim, tag = sm.physical_groups["support"]
        g = dolfinx.mesh.entities_to_geometry(sm.mesh, 2, sm.facet_tags.find(tag))
        assert np.allclose(sm.mesh.geometry.x[g][..., 2], 0.0)
    # second-order convergence of the faceting error: halving h cuts the gap ~4x
    assert gaps[1] < gaps[0] / 2.5


def test_pillow_with_a_slot_cut_through_its_skin(tmp_path):
    """object.cut: the slot box is removed from skin and core, the mesh stays conforming."""
    a, b, c, r, t = 0.2, 0.15, 0.06, 0.02, 0.005
    cx, L, w, d = 0.02, 0.08, 0.01, 0.03
    cfg = _scene(
        tmp_path,
        {"shape": "pillow", "size": [a, b, c], "fillet": r,
         "cut": {"centre": [cx, 0.0], "length": L, "width": w, "depth": d},
         "layers": [{"name": "skin", "thickness": t, "material": {"E": 1e6, "nu": 0.4}}]},
        {"coarse_size": 0.01, "fine_size": 0.01},
    )
    sm = meshing.build_coarse_mesh(cfg, tmp_path / "m", COMM)
    assert {"skin", "core", "free", "support"} <= set(sm.physical_groups)
    vols = _cell_volume_by_group(sm)
    exact, area = steiner_rounded_box(a, b, c, r)
    core, _ = steiner_rounded_box(a - 2 * t, b - 2 * t, c - 2 * t, r - t)
    h = cfg.mesh.coarse_size
    # the slot lies in the flat part of the top: it removes L w t of skin and L w (d - t) of core,
    # exactly (plane faces); the rest is the faceting of the rounded edges
    assert 0 < (exact - core - L * w * t) - vols["skin"] < faceting_bound(a, b, c, r, h)
    assert 0 < (core - L * w * (d - t)) - vols["core"] < faceting_bound(a - 2 * t, b - 2 * t, c - 2 * t,
                                                                        r - t, h)
    # the free surface gained the slot's walls (its floor replaces the removed top); no
    # internal faces (a non-conforming skin/core interface would add about the core's area)
    assert _facet_area(sm, "support") + _facet_area(sm, "free") == pytest.approx(area + 2 * (L + w) * d,
                                                                                 rel=0.02)
    x = sm.mesh.geometry.x
    inside = (np.abs(x[:, 0] - cx) < L / 2 - 1e-9) & (np.abs(x[:, 1]) < w / 2 - 1e-9) & (x[:, 2] > c - d
                                                                                         + 1e-9)
    assert not inside.any()
    meta = json.loads(sm.path.with_name(sm.path.name + ".json").read_text())
    assert meta["exact_volume"] == pytest.approx(exact - L * w * d, rel=1e-12)


def test_pillow_cut_is_validated(tmp_path):
    from ddenrich.acquisition import ConfigError

    obj = {"shape": "pillow", "size": [0.2, 0.15, 0.06], "fillet": 0.01}
    for cut, key in (({"centre": [0.0, 0.0], "length": 0.05, "width": 0.01, "depth": 0.06},
                      "object.cut.depth"),
                     ({"centre": [0.15, 0.0], "length": 0.05, "width": 0.01, "depth": 0.02},
                      "object.cut.centre"),
                     ({"centre": [0.0, 0.0], "length": 0.05, "width": 0.2, "depth": 0.02},
                      "object.cut.width"),
                     # a bad key inside the optional table is reported at the table (the schema's
                     # `X | None` conversion keeps only "expected a table")
                     ({"centre": [0.0, 0.0], "length": -0.05, "width": 0.01, "depth": 0.02}, "object.cut")):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            _scene(tmp_path, {**obj, "cut": cut}, {"coarse_size": 0.02, "fine_size": 0.01})


def test_cube_of_edge_two_is_exact(tmp_path):
    cfg = _scene(tmp_path, {"shape": "cube"}, {"coarse_size": 0.5, "fine_size": 0.25})
    sm = meshing.build_coarse_mesh(cfg, None, COMM)
    assert sm.path == tmp_path / "run" / "meshes" / "coarse.msh"
    nodes, tets = mesh_views.mesh_arrays(sm.mesh)
    assert tet_volumes(nodes, tets).sum() == pytest.approx(8.0, rel=1e-12)
    assert np.allclose(nodes.min(axis=0), [-1, -1, 0]) and np.allclose(nodes.max(axis=0), [1, 1, 2])
    assert _facet_area(sm, "support") == pytest.approx(4.0, rel=1e-12)
    assert _facet_area(sm, "free") == pytest.approx(20.0, rel=1e-12)
    assert set(sm.physical_groups) == {"core", "free", "support"}
    s = sm.stats
    assert s.cells == len(tets) and s.vertices == len(nodes)
    assert s.p1_dofs == 3 * len(nodes)
    pairs = tets[:, [0, 0, 0, 1, 1, 2, 1, 2, 3, 2, 3, 3]].reshape(-1, 2, 6).transpose(0, 2, 1).reshape(-1, 2)
    edges = np.unique(np.sort(pairs, axis=1), axis=0)
    assert s.edges == len(edges)
    assert s.p2_dofs == 3 * (len(nodes) + s.edges)


def test_support_none_leaves_the_whole_boundary_free(tmp_path):
    cfg = _scene(tmp_path, {"shape": "cube", "support": "none"}, {"coarse_size": 0.5, "fine_size": 0.25})
    sm = meshing.build_coarse_mesh(cfg, None, COMM)
    assert "support" not in sm.physical_groups
    assert _facet_area(sm, "free") == pytest.approx(24.0, rel=1e-12)


@pytest.mark.parametrize("opening, aspect", [(120.0, 1.0), (40.0, 1.25)])
def test_meniscus_volume_and_shape(tmp_path, opening, aspect):
    params = dict(outer_radius=0.02, width=0.009, height=0.007, rim_height=0.0012, opening=opening,
                  aspect=aspect, concavity=0.3)
    cfg = _scene(tmp_path, {"shape": "meniscus", **params}, {"coarse_size": 0.0015, "fine_size": 0.0005},
                 stamp={"radius": 0.005}, tool={"shape": "sphere", "radius": 0.0015},
                 patterns=[{"kind": "press", "depths": [0.0005]}])
    sm = meshing.build_coarse_mesh(cfg, None, COMM)
    nodes, tets = mesh_views.mesh_arrays(sm.mesh)
    exact = pappus_meniscus(**params)
    assert tet_volumes(nodes, tets).sum() == pytest.approx(exact, rel=0.01)
    # plan: the C's gap (centred on +x) holds no node; the ring lies between the walls
    x, y, z = nodes.T
    ys = y / aspect
    rho = np.hypot(x, ys)
    angle = np.degrees(np.abs(np.arctan2(ys, x)))
    assert angle.min() >= 0.5 * opening - 1e-6
    assert rho.min() == pytest.approx(0.02 - 0.009, rel=1e-6) and rho.max() == pytest.approx(0.02, rel=1e-6)
    # section: tall at the outer wall, thin at the inner rim
    outer = rho > 0.02 - 1e-7
    inner = rho < 0.011 + 1e-7
    assert z[outer].max() == pytest.approx(0.007, rel=1e-9)
    assert z[inner].max() == pytest.approx(0.0012, rel=1e-9)
    assert z.min() == pytest.approx(0.0, abs=1e-12)
    assert _facet_area(sm, "support") > 0


def test_occ_geometry_of_the_meniscus_matches_pappus():
    import gmsh

    from ddenrich.acquisition.scene.shapes import MeniscusParams, build_meniscus

    p = MeniscusParams(outer_radius=0.02, width=0.009, height=0.007, rim_height=0.0012, opening=110.0)
    with mesh_files._gmsh_model("occ"):
        geo = build_meniscus(p)
        mass = sum(gmsh.model.occ.getMass(3, t) for t in geo.volumes["core"])
    assert mass == pytest.approx(pappus_meniscus(0.02, 0.009, 0.007, 0.0012, 110.0, 1.0, 0.3), rel=1e-6)


def test_shipped_menisci_differ_plausibly():
    med = load_scene(CONFIGS / "meniscus-medial.toml").object.params
    lat = load_scene(CONFIGS / "meniscus-lateral.toml").object.params
    assert (med.side, lat.side) == ("medial", "lateral")
    assert lat.opening < med.opening  # the lateral C is more closed
    v_med = pappus_meniscus(med.outer_radius, med.width, med.height, med.rim_height, med.opening, med.aspect,
                            med.concavity)
    v_lat = pappus_meniscus(lat.outer_radius, lat.width, lat.height, lat.rim_height, lat.opening, lat.aspect,
                            lat.concavity)
    assert v_lat < v_med  # and smaller


# -- the fine mesh -------------------------------------------------------------------


def _graded_scene(tmp_path, **mesh):
    return _scene(tmp_path, {"shape": "cube", "edge": 1.0}, {"coarse_size": 0.25, "fine_size": 0.07, **mesh},
                  stamp={"radius": 0.2}, tool={"shape": "sphere", "radius": 0.05},
                  patterns=[{"kind": "press", "depths": [0.05]}])


def test_fine_mesh_is_graded_around_the_point(tmp_path):
    cfg = _graded_scene(tmp_path)
    p = np.array([0.1, -0.1, 1.0])
    fine = meshing.build_fine_mesh(cfg, p, None, COMM)
    assert fine.path.name == f"fine-{meshing.point_tag(p)}.msh"
    nodes, tets = mesh_views.mesh_arrays(fine.mesh)
    assert tet_volumes(nodes, tets).sum() == pytest.approx(1.0, rel=1e-12)
    d = np.linalg.norm(nodes[tets].mean(axis=1) - p, axis=1)
    h = _edge_lengths(nodes, tets)
    near, far = h[d < 0.1], h[d > 0.2 + 0.2 + 0.05]
    assert near.size > 20 and far.size > 5
    assert near.mean() < 1.5 * 0.07
    assert far.mean() > 0.6 * 0.25
    assert near.mean() < far.mean() / 2.5
    uniform = meshing.build_fine_mesh(_graded_scene(tmp_path, uniform_fine=True), p, None, COMM)
    assert uniform.path.name == "fine-uniform.msh"
    un, ut = mesh_views.mesh_arrays(uniform.mesh)
    assert _edge_lengths(un, ut).mean() < 1.5 * 0.07
    assert fine.stats.cells < 0.5 * uniform.stats.cells
    assert {"core", "free", "support"} == set(fine.physical_groups)


def test_reruns_reuse_meshes_whose_inputs_are_unchanged(tmp_path):
    cfg = _graded_scene(tmp_path)
    p = (0.0, 0.0, 1.0)
    first = meshing.build_fine_mesh(cfg, p, None, COMM, tag="site00")
    assert not first.reused and first.path.name == "fine-site00.msh"
    meta = json.loads(first.path.with_name("fine-site00.msh.json").read_text())
    assert meta["inputs"]["point"] == list(p)
    stamp = first.path.stat().st_mtime_ns
    again = meshing.build_fine_mesh(cfg, p, None, COMM, tag="site00")
    assert again.reused and again.path.stat().st_mtime_ns == stamp
    assert again.stats.cells == first.stats.cells
    # a material change does not touch the mesh; a mesh size or the point does
    soft = dataclasses.replace(cfg, object=dataclasses.replace(
        cfg.object, material=dataclasses.replace(cfg.object.material, E=1.0)))
    assert meshing.build_fine_mesh(soft, p, None, COMM, tag="site00").reused
    finer = dataclasses.replace(cfg, mesh=dataclasses.replace(cfg.mesh, fine_size=0.06))
    assert not meshing.build_fine_mesh(finer, p, None, COMM, tag="site00").reused
    assert not meshing.build_fine_mesh(finer, (0.1, 0.0, 1.0), None, COMM, tag="site00").reused


def test_point_off_the_surface_is_refused(tmp_path):
    cfg = _graded_scene(tmp_path)
    with pytest.raises(MeshError, match=r"is 0\.5 from the surface"):
        meshing.build_fine_mesh(cfg, (0.0, 0.0, 0.5), None, COMM)
    with pytest.raises(MeshError, match="point: expected 3 finite"):
        meshing.build_fine_mesh(cfg, (0.0, np.nan, 1.0), None, COMM)


def test_gmsh_is_quiet_unless_verbose(tmp_path, capfd):
    cfg = _scene(tmp_path, {"shape": "cube"}, {"coarse_size": 1.0, "fine_size": 0.5})
    meshing.build_coarse_mesh(cfg, tmp_path / "q", COMM)
    assert "Info" not in capfd.readouterr().out
    meshing.build_coarse_mesh(cfg, tmp_path / "v", COMM, verbose=True)
    assert "Info" in capfd.readouterr().out


def test_quality_below_the_threshold_is_refused(tmp_path):
    cfg = _scene(tmp_path, {"shape": "cube"}, {"coarse_size": 0.5, "fine_size": 0.25, "min_quality": 0.99})
    with pytest.raises(MeshError,
                       match=r"scene 'pillow' \(cube\), coarse mesh: \d+ of \d+ cells have a quality .* "
                             r"below mesh.min_quality = 0.99 \(worst 0\.\d+"):
        meshing.build_coarse_mesh(cfg, None, COMM)
    assert not (tmp_path / "run" / "meshes" / "coarse.msh").exists()


# -- files: .msh and meshio formats, bad inputs -----------------------------------------


def test_msh_and_meshio_copies_load_to_the_same_mesh(tmp_path):
    cfg = _scene(tmp_path, {"shape": "pillow", "size": [0.2, 0.15, 0.06], "fillet": 0.02},
                 {"coarse_size": 0.03, "fine_size": 0.01})
    sm = meshing.build_coarse_mesh(cfg, None, COMM)
    nodes, tets = mesh_views.mesh_arrays(sm.mesh)
    vtu = write_mesh(tmp_path / "copy.vtu", nodes, [("tetra", tets)])
    xdmf = write_mesh(tmp_path / "copy.xdmf", nodes, [("tetra", tets)])
    ref = tet_volumes(nodes, tets).sum()
    for f in (sm.path, vtu, xdmf):
        data = mesh_files.load_mesh(f, COMM)
        n2, t2 = mesh_views.mesh_arrays(data.mesh)
        assert len(t2) == len(tets)
        assert tet_volumes(n2, t2).sum() == pytest.approx(ref, rel=1e-12)
        assert {"free", "support"} <= set(data.physical_groups)
    # a user-mesh scene: the file is its coarse mesh, with the standard groups
    user = _scene(tmp_path, {"shape": "mesh", "path": str(vtu), "scale": 2.0},
                  {"coarse_size": 0.03, "fine_size": 0.01})
    um = meshing.build_coarse_mesh(user, tmp_path / "user", COMM)
    n3, t3 = mesh_views.mesh_arrays(um.mesh)
    assert tet_volumes(n3, t3).sum() == pytest.approx(8 * ref, rel=1e-12)
    assert _facet_area(um, "support") == pytest.approx(4 * _facet_area(sm, "support"), rel=1e-12)


def test_named_support_group_of_a_meshio_file(tmp_path):
    import meshio

    nodes, tets = tet_block()
    bottom = np.array([[0, 3, 1], [0, 2, 3]])  # z = 0, split along the Kuhn diagonal 0-3
    m = meshio.Mesh(nodes, [("tetra", tets), ("triangle", bottom)],
                    cell_sets={"base": [np.array([], dtype=int), np.array([0, 1])]})
    path = tmp_path / "block.vtu"
    m.write(str(path))
    data = mesh_files.load_mesh(path, COMM, support="base")
    assert data.facet_tags.find(data.physical_groups["support"].tag).size == 2
    with pytest.raises(MeshError,
                       match=r"'lid' is not a physical surface group; valid: 'bottom', 'none', 'base'"):
        mesh_files.load_mesh(path, COMM, support="lid")


@pytest.mark.parametrize(
    "kind, error, pattern",
    [
        ("missing", FileNotFoundError, r"mesh file '.*nothere\.msh' does not exist"),
        ("empty-msh", MeshError, r"'.*empty\.msh' is empty \(0 bytes\)"),
        ("empty-vtu", MeshError, r"'.*empty\.vtu' is empty \(0 bytes\)"),
        ("surface-vtu", MeshError, r"surface\.vtu'.*not a volume mesh \(no tetrahedra; found triangle\)"),
        ("surface-msh", MeshError, r"surface\.msh'.*not a volume mesh \(no tetrahedra; \d+ surface cells\)"),
        ("inverted", MeshError,
         r"inverted\.vtu'.*1 of 6 cells are inverted \(negative volume; worst -0\.1667, cell 2\)"),
        ("degenerate", MeshError, r"degenerate\.vtu'.*1 of 7 cells are degenerate \(zero volume"),
        ("bowtie", MeshError,
         r"bowtie\.vtu'.*non-manifold boundary: 1 boundary edge\(s\) are shared by \[4\] boundary faces"),
        ("three-on-a-face", MeshError,
         r"three\.vtu'.*non-manifold: 1 face\(s\) are shared by more than two cells"),
        ("hexahedra", MeshError, r"hex\.vtu'.*(expected linear tetrahedra|no tetrahedra)"),
        ("unknown-format", MeshError, r"mesh\.foo'.*unknown format '\.foo'; valid: \.msh, \.vtu"),
        ("garbage-msh", MeshError, r"garbage\.msh'.*(gmsh cannot read it|holds no nodes)"),
    ],
)
def test_bad_mesh_files_give_specific_errors(tmp_path, kind, error, pattern):
    path = bad_mesh_file(tmp_path, kind)
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(error, match=pattern):
        mesh_files.load_mesh(path, COMM)
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written


def test_user_mesh_fine_mesh_refines_near_the_point(tmp_path):
    nodes, tets = tet_block()
    write_mesh(tmp_path / "block.vtu", nodes * [2.0, 2.0, 1.0], [("tetra", tets)])
    cfg = _scene(tmp_path, {"shape": "mesh", "path": "block.vtu"}, {"coarse_size": 1.0, "fine_size": 0.15},
                 stamp={"radius": 0.3}, tool={"shape": "sphere", "radius": 0.05},
                 patterns=[{"kind": "press", "depths": [0.05]}])
    coarse = meshing.build_coarse_mesh(cfg, None, COMM)
    assert coarse.stats.cells == 6
    p = np.array([0.5, 0.5, 1.0])
    fine = meshing.build_fine_mesh(cfg, p, None, COMM)
    n, t = mesh_views.mesh_arrays(fine.mesh)
    vol = tet_volumes(n, t)
    assert vol.min() > 0 and vol.sum() == pytest.approx(4.0, rel=1e-12)
    assert set(fine.physical_groups) == {"core", "free", "support"}
    assert _facet_area(fine, "support") == pytest.approx(4.0, rel=1e-12)
    assert _facet_area(fine, "free") == pytest.approx(4.0 + 4 * 2.0, rel=1e-12)
    d = np.linalg.norm(n[t].mean(axis=1) - p, axis=1)
    h = _edge_lengths(n, t)
    assert h[d < 0.15].mean() < 1.5 * 0.15
    assert h[d > 1.2].mean() > 3 * h[d < 0.15].mean()
    assert fine.stats.cells > 50 * coarse.stats.cells
    # on the surface far from any vertex of the 6-tet block: accepted; inside: refused
    meshing.build_fine_mesh(dataclasses.replace(cfg, mesh=dataclasses.replace(cfg.mesh, fine_size=0.5)),
                            (1.0, 1.0, 1.0), None, COMM)
    with pytest.raises(MeshError,
                       match=r"is 0\.5 from the surface.*within a quarter of mesh.coarse_size = 1\)"):
        meshing.build_fine_mesh(cfg, (1.0, 1.3, 0.5), None, COMM)


def test_bad_user_mesh_scene_names_the_file(tmp_path):
    path = bad_mesh_file(tmp_path, "inverted")
    cfg = _scene(tmp_path, {"shape": "mesh", "path": str(path)}, {"coarse_size": 0.5, "fine_size": 0.25})
    with pytest.raises(MeshError, match="inverted.vtu.*inverted"):
        meshing.build_coarse_mesh(cfg, None, COMM)


# -- parallel ----------------------------------------------------------------------

_MPI_SCRIPT = """
import sys
import numpy as np
from mpi4py import MPI
from ddenrich.acquisition.mesh import files as mesh_files, views as mesh_views
data = mesh_files.load_mesh(sys.argv[1], MPI.COMM_WORLD)
assert data.mesh.topology.index_map(3).size_local < {cells}, "not distributed"
nodes, tets = mesh_views.mesh_arrays(data.mesh)
both = mesh_views.mesh_arrays(data.mesh, all_ranks=True)
assert both[0].shape == (len(np.unique(both[1])), 3)
stats = mesh_views.mesh_stats(data.mesh)
if MPI.COMM_WORLD.rank == 0:
    np.savez(sys.argv[2], nodes=nodes, tets=tets, p2=stats.p2_dofs)
else:
    assert nodes is None and tets is None
"""


@pytest.mark.mpi
def test_mesh_arrays_agree_on_two_ranks(tmp_path):
    cfg = _scene(tmp_path, {"shape": "cube"}, {"coarse_size": 0.4, "fine_size": 0.2})
    sm = meshing.build_coarse_mesh(cfg, None, COMM)
    nodes, tets = mesh_views.mesh_arrays(sm.mesh)
    script = tmp_path / "arrays.py"
    script.write_text(_MPI_SCRIPT.format(cells=len(tets)))
    out = tmp_path / "arrays.npz"
    mpiexec = Path(sys.executable).parent / "mpiexec"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PMI_", "MPI", "HYDRA"))}
    run = subprocess.run([str(mpiexec), "-n", "2", sys.executable, str(script), str(sm.path), str(out)],
                         capture_output=True, text=True, timeout=120, env=env)
    assert run.returncode == 0, run.stdout + run.stderr
    got = np.load(out)
    np.testing.assert_array_equal(got["tets"], tets)
    np.testing.assert_array_equal(got["nodes"], nodes)
    assert int(got["p2"]) == sm.stats.p2_dofs


# -- command line ----------------------------------------------------------------------


def test_cli_mesh_writes_the_coarse_and_fine_meshes(tmp_path, capsys, monkeypatch):
    from ddenrich.acquisition.cli import main

    text = (CONFIGS / "cube.toml").read_text()
    text = text.replace('output = "runs/cube"', f'output = "{tmp_path / "cube"}"')
    text = text.replace("coarse_size = 0.25", "coarse_size = 0.5").replace("fine_size = 0.05",
                                                                           "fine_size = 0.2")
    scene = tmp_path / "cube.toml"
    scene.write_text(text)
    assert main(["mesh", str(scene), "--point", "0,0,2"]) == 0
    out = capsys.readouterr().out
    folder = tmp_path / "cube" / "meshes"
    tag = meshing.point_tag((0, 0, 2))
    for name in ("coarse.msh", f"fine-{tag}.msh", "coarse.xdmf", f"fine-{tag}.xdmf"):
        assert (folder / name).is_file(), name
    assert "P2 DOFs" in out and f"fine-{tag}" in out
    assert out.strip().splitlines()[-1].startswith("cube: coarse")
    assert main(["mesh", str(scene), "--point", "0,0,2"]) == 0
    assert "(reused)" in capsys.readouterr().out
    # without --point: the top centre of the object
    assert main(["mesh", str(scene)]) == 0
    assert (folder / "fine-top.msh").is_file()
    assert main(["mesh", str(scene), "--point", "0,0"]) == 2
    assert "--point: expected X,Y,Z" in capsys.readouterr().err
    assert main(["mesh", str(scene), "--point", "0,0,1"]) == 2  # a point off the surface: bad input
    assert "from the surface" in capsys.readouterr().err
