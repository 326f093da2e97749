"""Tiny real objects and synthetic example sets for the runtime tests (numpy only).

A "slab": the box [0, Lx] x [0, Ly] x [-Lz, 0] as a structured tet mesh, its boundary
surface and vertex quadrature (ddenrich.descriptors). Examples are taken on its top face
with a family of smooth coarse displacements (Gaussian dents and drags of varying depth,
width and direction); their stamps are a known smooth function of the load parameters
("ripple" detail), written in the example's frame. Everything is deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ddenrich.descriptors import (
    boundary_surface,
    deformation_descriptor,
    mesh_quadrature,
    site_descriptor,
    stamping_frame,
)
from ddenrich.descriptors.synthetic import box_tet_mesh
from ddenrich.runtime import ExampleSet, stamp_coordinates


@dataclass
class Slab:
    points: np.ndarray  # (M, 3) nodes = quadrature points
    volumes: np.ndarray  # (M,)
    surface_points: np.ndarray  # (S, 3)
    surface_normals: np.ndarray  # (S, 3)
    surface_triangles: np.ndarray  # (T, 3)
    surface_vertices: np.ndarray  # (S,) into points
    h: float


def slab(size=(1.0, 1.0, 0.4), divisions=(14, 14, 5), h=0.12, origin=(0.0, 0.0, 0.0)) -> Slab:
    lo = np.asarray(origin, float) + np.array([0.0, 0.0, -size[2]])
    hi = np.asarray(origin, float) + np.array([size[0], size[1], 0.0])
    nodes, tets = box_tet_mesh(lo, hi, divisions)
    points, volumes, _ = mesh_quadrature(nodes, tets)
    surf = boundary_surface(nodes, tets)
    return Slab(points, volumes, surf.points, surf.normals, surf.triangles, surf.vertices, h)


def dent(points, centre, depth, width, drag=(0.0, 0.0)):
    """A smooth coarse displacement: a Gaussian dent of ``depth`` at ``centre`` (top face z=0)
    with an in-plane drag ``drag`` of the same footprint; decays with depth below the face."""
    r = points - np.asarray(centre, float)
    g = np.exp(-(r[:, 0] ** 2 + r[:, 1] ** 2) / (2 * width**2)) * np.exp(r[:, 2] / (2 * width))
    u = np.zeros_like(points)
    u[:, 0] = drag[0] * g
    u[:, 1] = drag[1] * g
    u[:, 2] = -depth * g
    return u


def ripple_stamp(radius, G, depth, width, drag=(0.0, 0.0)):
    """A detail stamp (G, G, 3) that is a smooth function of the load parameters."""
    phi = stamp_coordinates(radius, G)
    X, Y = np.meshgrid(phi, phi, indexing="ij")
    rr = np.sqrt(X**2 + Y**2) / radius
    env = np.clip(1.0 - rr, 0.0, None) ** 2
    out = np.zeros((G, G, 3))
    out[..., 2] = depth * 0.3 * np.cos(6.0 * rr / max(width, 1e-3) * 0.1) * env
    out[..., 0] = (drag[0] + 0.1 * depth) * np.sin(3 * X / radius) * env
    out[..., 1] = drag[1] * np.sin(3 * Y / radius) * env
    return out


def example_set(obj: Slab, contacts, loads, *, radius=0.3, G=16, order=(3, 2)) -> tuple[ExampleSet, list]:
    """Examples on ``obj`` at (contact, load) pairs; load = (depth, width, drag).

    Returns the ExampleSet (descriptors in their frames, ripple stamps) and per example
    (p, displacement, B) for reproduction tests.
    """
    sites, defs, stamps, extra = [], [], [], []
    normal = np.array([0.0, 0.0, 1.0])
    for p, (depth, width, drag) in zip(contacts, loads):
        p = np.asarray(p, float)
        u = dent(obj.points, p, depth, width, drag)
        s = site_descriptor(obj.points, obj.volumes, p, obj.h, order=order[0])
        m = deformation_descriptor(obj.points, obj.volumes, u, p, obj.h, order=order[1])
        B = stamping_frame(normal, s, m)
        sites.append(s.in_frame(B).vector)
        defs.append(m.in_frame(B).vector)
        local_drag = (B.T @ np.array([drag[0], drag[1], 0.0]))[:2]  # the load seen in the example's frame
        stamps.append(ripple_stamp(radius, G, depth, width, local_drag))
        extra.append((p, u, B))
    ex = ExampleSet.from_arrays(np.array(sites), np.array(defs), np.array(stamps), stamp_radius=radius,
                                h=obj.h, site_order=order[0], deformation_order=order[1])
    return ex, extra


def random_example_set(rng, n=12, G=6, d_rho=40, d_u=36, mask_fraction=0.3, scale=0.1) -> ExampleSet:
    """Unstructured random keys and stamps (for the algebra tests)."""
    site = rng.normal(size=(n, d_rho)) * scale
    de = rng.normal(size=(n, d_u))
    st = rng.normal(size=(n, G, G, 3))
    mk = rng.random((n, G, G)) > mask_fraction
    return ExampleSet.from_arrays(site, de, st, mk, stamp_radius=0.5)


def default_grid():
    """4 contact points on mesh vertices of the slab's top face x 3 loads of distinct shape
    (width and drag differ, so the examples are distinct under either metric)."""
    contacts = [(5 / 14, 5 / 14, 0.0), (9 / 14, 5 / 14, 0.0), (5 / 14, 9 / 14, 0.0), (1 / 14, 7 / 14, 0.0)]
    loads = [(0.02, 0.08, (0.0, 0.0)), (0.03, 0.12, (0.015, 0.0)), (0.025, 0.10, (0.0, -0.02))]
    cs, ls = [], []
    for c in contacts:
        for l in loads:
            cs.append(c)
            ls.append(l)
    return cs, ls


def make_database(path, obj: Slab, ex: ExampleSet, extra, *, fit: bool = False, failed: int = 0,
                  **fit_kwargs):
    """A scene database written with the database API: the slab object and the examples
    (optionally ``failed`` failed examples and a fitted model). Returns the path."""
    from ddenrich.database import Example, ExampleDatabase, ObjectRecord
    from ddenrich.runtime import KernelWidths

    scene = {"scene": {"name": "slab", "units": "m"},
             "descriptors": {"window": obj.h, "site_order": ex.site_order,
                             "deformation_order": ex.deformation_order, "normalization": "quadrature",
                             "cutoff": 5.0, "frame_threshold": 1e-3},
             # the coupling the examples' coarse states stand for (a simulator reads it back)
             "coarse": {"coupling": "kernel", "kernel_width": 1.5}, "mesh": {"coarse_size": 1.0 / 14},
             "tool": {"shape": "sphere", "radius": 0.1}}
    with ExampleDatabase.create(path, scene=scene, fsync=False) as db:
        db.write_object(ObjectRecord(
            name="slab", points=obj.points, volumes=obj.volumes, density=np.ones(len(obj.volumes)),
            surface_points=obj.surface_points, surface_triangles=obj.surface_triangles,
            surface_normals=obj.surface_normals, surface_vertices=obj.surface_vertices))
        for i in range(ex.n):
            p, _, B = extra[i]
            db.add_example(Example(
                key=f"slab/p{i // 3:02d}/press/l{i % 3}", object="slab", pattern="press",
                params={"load": i % 3}, contact_point=p, normal=B[:, 2], frame=B, frame_rule="site",
                site=ex.site[i], deformation=ex.deformation[i], h=obj.h, site_order=ex.site_order,
                deformation_order=ex.deformation_order, stamp=ex.stamps[i], mask=ex.masks[i],
                stamp_radius=ex.stamp_radius))
        for j in range(failed):
            p, _, B = extra[0]
            db.add_example(Example(
                key=f"slab/failed/{j}", object="slab", pattern="press", params={}, contact_point=p,
                normal=B[:, 2], frame=B, frame_rule="site", site=ex.site[0], deformation=None, h=obj.h,
                site_order=ex.site_order, deformation_order=ex.deformation_order, status="failed",
                diagnostics={"reason": "newton diverged"}))
        if fit:
            KernelWidths(**fit_kwargs).fit(db).save(db)
    return path
