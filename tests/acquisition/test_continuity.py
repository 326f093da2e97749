"""Temporal coherence: a contact sliding over a foreign mesh gives continuous offsets.

Examples are keyed by real coarse states (the stand-in simulator under the scene's
coupling on the acquisition mesh: presses and drags at a face-centre, a near-fillet and a
fillet site of a small pillow) and carry anisotropic stamps (odd in both stamp
coordinates), so any turn of the stamping frame shows in the offsets. A press then slides
across the top face, over the fillet and down the side of *another* mesh of the same
pillow (another element size: the simulator's own mesh), 1 % of the stamp radius per
frame. The largest frame-to-frame change of the offsets must stay below a quarter of the
largest offset (a frame flip moves them by up to twice their amplitude).
"""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.acquisition.scene.config import parse_scene

pytestmark = pytest.mark.fenics

R_STAMP = 0.05


def pillow(tmp_path, coarse_size):
    return parse_scene({
        "scene": {"name": "pillow", "output": str(tmp_path / f"out{coarse_size}")},
        "object": {"shape": "pillow", "size": [0.3, 0.2, 0.1], "fillet": 0.03, "support": "bottom",
                   "material": {"model": "neo-hookean", "E": 5.0e4, "nu": 0.45}},
        "mesh": {"coarse_size": coarse_size, "fine_size": 0.01, "degree": 1},
        "descriptors": {"window": 0.03},
        "tool": {"radius": 0.02},
        "patterns": [{"kind": "press", "depths": [0.01, 0.02]}],
        "stamp": {"radius": R_STAMP, "resolution": 24},
        "output": {"paraview": False, "figures": False},
    })


def anisotropic_stamp(G, amplitude, drag):
    """Odd in phi and in varphi: a half-turn of the frame reverses it."""
    from ddenrich.runtime import stamp_coordinates

    phi = stamp_coordinates(R_STAMP, G)
    X, Y = np.meshgrid(phi, phi, indexing="ij")
    env = np.clip(1 - np.sqrt(X**2 + Y**2) / R_STAMP, 0, None) ** 2
    out = np.zeros((G, G, 3))
    out[..., 0] = amplitude * (0.5 + drag) * np.sin(np.pi * X / R_STAMP) * env
    out[..., 1] = amplitude * 0.3 * np.sin(np.pi * Y / R_STAMP) * env
    out[..., 2] = amplitude * (X + 0.5 * Y) / R_STAMP * env
    return out


class Object:
    """A coarse mesh with its quadrature, surface and stand-in simulator."""

    def __init__(self, cfg):
        from ddenrich.acquisition._fenics import MPI
        from ddenrich.acquisition._rows import index_of_rows
        from ddenrich.acquisition.coarse.simulate import CoarseSimulator
        from ddenrich.acquisition.mesh.meshing import build_coarse_mesh
        from ddenrich.acquisition.mesh.views import mesh_arrays
        from ddenrich.acquisition.pipeline.task import vertex_to_quadrature
        from ddenrich.descriptors import boundary_surface, mesh_quadrature

        mesh = build_coarse_mesh(cfg, comm=MPI.COMM_SELF)
        nodes, self.tets = mesh_arrays(mesh.mesh)
        self.points, self.volumes, _ = mesh_quadrature(nodes, self.tets)
        self.surf = boundary_surface(nodes, self.tets)
        self.sim = CoarseSimulator(mesh, cfg)
        self.rows = index_of_rows(self.sim.vertex_points, self.surf.points, "surface")
        self.to_q = lambda u: vertex_to_quadrature(u, self.tets, "vertex")
        self.cfg = cfg

    def press(self, p, depth, drag=None):
        """(q, n, u at the quadrature points, u at the surface vertices, the tool's motion)."""
        from ddenrich.runtime import tool_motion

        q, n, _, _ = self.sim.surface.locate(p)
        motion = tool_motion(n, depth, drag)
        u = self.sim.apply(q, motion)
        return q, n, self.to_q(u), u[self.rows], motion


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return build_scene(tmp_path_factory.mktemp("continuity"))


def build_scene(tmp):
    """(model of 12 synthetic examples on the acquisition mesh, the foreign Object, the examples)."""
    from ddenrich.descriptors import deformation_descriptor, site_descriptor, stamping_frame
    from ddenrich.runtime import BlendModel, ExampleSet

    acq = Object(pillow(tmp, 0.02))
    h, thr = 0.03, acq.cfg.descriptors.frame_threshold
    sites, defs, stamps = [], [], []
    for p in ([0.0, 0.0, 0.1], [0.1, 0.02, 0.1], [0.15, 0.0, 0.08]):
        for depth, drag in ((0.01, None), (0.02, None), (0.015, (0.01, 0.0, 0.0)), (0.015, (0.0, 0.01, 0.0))):
            q, n, u_q, _, motion = acq.press(np.array(p), depth, None if drag is None else np.array(drag))
            s = site_descriptor(acq.points, acq.volumes, q, h)
            m = deformation_descriptor(acq.points, acq.volumes, u_q, q, h)
            B = stamping_frame(n, s, m, threshold=thr, mode="blend", motion=motion)
            sites.append(s.in_frame(B).vector)
            defs.append(m.in_frame(B).vector)
            stamps.append(anisotropic_stamp(24, 0.2 * depth, 0.0 if drag is None else 1.0))
    ex = ExampleSet.from_arrays(np.array(sites), np.array(defs), np.array(stamps), stamp_radius=R_STAMP, h=h,
                                descriptor={"frame_threshold": thr, "frame_mode": "blend"})
    d_rho = np.median(np.linalg.norm(ex.site[:, None] - ex.site[None], axis=-1))
    model = BlendModel.fit(ex, d_rho, 0.5, metric="ncc+magnitude", regularization=1e-6, top_k=None)
    foreign = Object(pillow(tmp, 0.016))
    return model, foreign, ex


def slide(foreign, bound, path, depth, results=None, drag=0.0):
    """Enrich every point of ``path``; ``drag``: a drag of that length along the path's direction."""
    offsets, rules = [], []
    for k, p in enumerate(path):
        ahead = path[min(k + 1, len(path) - 1)] - path[max(k - 1, 0)]
        q, _, u_q, u_s, motion = foreign.press(p, depth,
                                               drag * ahead / np.linalg.norm(ahead) if drag else None)
        res = bound.enrich(q, u_q, surface_displacement=u_s, motion=motion)
        offsets.append(res.offsets.copy())
        rules.append(res.rule)
        if results is not None:
            results.append(res)
    return np.array(offsets), rules


def path_over_the_fillet(step):
    """From the top face across the +x fillet (centre x = 0.12, z = 0.07) down the side face."""
    top = [np.array([x, 0.013, 0.1]) for x in np.arange(-0.02, 0.12, step)]
    arc = [np.array([0.12 + 0.03 * np.sin(t), 0.013, 0.07 + 0.03 * np.cos(t)])
           for t in np.arange(0.0, np.pi / 2, step / 0.03)]
    side = [np.array([0.15, 0.013, z]) for z in np.arange(0.07, 0.05, -step)]
    return top + arc + side


@pytest.mark.parametrize("drag", [0.0, 0.01], ids=["press", "drag"])
def test_a_contact_sliding_over_face_and_fillet_of_a_foreign_mesh_gives_continuous_offsets(scene, drag):
    """A press, and a press dragged 1 cm along the path (the drag rule then sets the frame)."""
    from ddenrich.runtime import Enricher

    model, foreign, _ = scene
    bound = Enricher(model).bind(foreign.points, foreign.volumes, foreign.surf.points, foreign.surf.normals,
                                 foreign.surf.triangles)
    results = []
    offsets, rules = slide(foreign, bound, path_over_the_fillet(0.01 * R_STAMP), 0.015, results, drag=drag)
    largest = np.linalg.norm(offsets, axis=2).max()
    assert largest > 0
    change = np.linalg.norm(np.diff(offsets, axis=0), axis=2).max(axis=1) / largest
    worst = int(np.argmax(change))
    assert change.max() <= 0.25, (f"frame {worst}: offsets moved by {change.max():.2f} of the largest offset "
                                  f"(rules {rules[worst]} -> {rules[worst + 1]})")
    turns = np.array([np.degrees(np.arccos(np.clip(a.frame[:, 0] @ b.frame[:, 0], -1, 1)))
                      for a, b in zip(results, results[1:])])
    assert max(turns) < 45.0, max(turns)
    # No frame stands out of the slide's own pace where the frame turns less than 2 degrees
    # (vertices entering the stamp's depth range fade in: the depth taper, docs/METHOD.md §8.4):
    # 2x the median change. Where the frame turns through the site/deformation transitions on
    # the fillet (up to 14 degrees a frame without a drag, docs/METHOD.md §5.5), 5x.
    median = np.median(change)
    steady = turns < 2.0
    assert steady.sum() > 0.5 * len(turns)
    assert change[steady].max() <= 2.0 * median, (
        f"frame {int(np.flatnonzero(steady)[np.argmax(change[steady])])}: "
        f"{change[steady].max() / median:.2f} x the median change")
    assert change.max() <= 5.0 * median, f"frame {worst}: {change.max() / median:.2f} x the median change"
    if drag:
        assert set(rules) == {"drag"}
    else:
        assert {"site", "reference"} <= set(rules)  # the path crosses both kinds of neighbourhood


def test_the_switching_frame_rule_flickers_on_the_same_slide(scene):
    """The same examples and slide with the paper's switching rule (mode "switch"): the
    run-time frame flips on the flat face, where the press's anisotropy is mesh noise (the
    examples keep their blended frames: only the run-time rule differs)."""
    from ddenrich.runtime import BlendModel, Enricher

    model, foreign, _ = scene
    switching = BlendModel(model.keys, model.coefficients, model.masks, model.stamp_radius, model.sigma_rho,
                           model.sigma_u, model.blend, model.regularization, model.top_k, model.example_keys,
                           model.h, model.site_order, model.deformation_order,
                           {**model.descriptor, "frame_mode": "switch"}, model.info, model.extra)
    bound = Enricher(switching).bind(foreign.points, foreign.volumes, foreign.surf.points,
                                     foreign.surf.normals, foreign.surf.triangles)
    offsets, _ = slide(foreign, bound, path_over_the_fillet(0.01 * R_STAMP)[:200], 0.015)
    largest = np.linalg.norm(offsets, axis=2).max()
    assert np.linalg.norm(np.diff(offsets, axis=0), axis=2).max() / largest > 0.5


def ramp(foreign, bound, p, largest_depth, step=0.0005):
    """A press at ``p`` from 0 to ``largest_depth`` and back to 0, ``step`` a frame: the
    offsets of every frame (F, S, 3)."""
    up = np.arange(0.0, largest_depth + 0.5 * step, step)
    out = []
    for depth in np.concatenate([up, up[-2::-1]]):
        q, _, u_q, u_s, motion = foreign.press(p, depth)
        out.append(bound.enrich(q, u_q, surface_displacement=u_s, motion=motion).offsets.copy())
    return np.array(out)


@pytest.mark.parametrize("where", [[0.031, -0.012, 0.1], [0.128, 0.005, 0.095]], ids=["top", "fillet"])
def test_a_press_ramped_from_rest_and_released_starts_and_ends_at_zero(scene, where):
    """The load scaling (docs/METHOD.md §7.7) on the foreign mesh: a press 0 -> 2 cm -> 0,
    0.5 mm a frame. At rest the offsets are 0 (<= 1 % of the largest), no frame changes them
    by more than 0.1 of the largest, and the release retraces the press (the runtime is
    stateless in the load). The plain blend shows the pop the scaling removes: at rest it
    already adds the shallowest example's detail."""
    from ddenrich.runtime import BlendModel, Enricher

    model, foreign, ex = scene
    model = BlendModel.fit(ex, model.sigma_rho, model.sigma_u, blend="shepard", metric="ncc+magnitude",
                           top_k=None)
    scaled = model.with_settings(load_scaling="below")
    args = (foreign.points, foreign.volumes, foreign.surf.points, foreign.surf.normals,
            foreign.surf.triangles)
    offsets = ramp(foreign, Enricher(scaled).bind(*args), np.array(where), 0.02)
    size = np.linalg.norm(offsets, axis=2).max(axis=1)
    largest = size.max()
    assert largest > 0
    assert size[0] <= 0.01 * largest and size[-1] <= 0.01 * largest
    change = np.linalg.norm(np.diff(offsets, axis=0), axis=2).max(axis=1) / largest
    assert change.max() <= 0.1, f"frame {int(np.argmax(change))}: {change.max():.3f} of the largest offset"
    np.testing.assert_allclose(offsets[::-1], offsets, rtol=0, atol=1e-12 * largest)
    plain = ramp(foreign, Enricher(model).bind(*args), np.array(where), 0.02)
    assert np.linalg.norm(plain[0], axis=1).max() > 0.2 * largest
