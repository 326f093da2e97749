"""Tiny, deterministic records for the database tests (and the crash-test writer script).

Everything is derived from an integer seed, so a writer process and the test that checks
its file build identical records independently.
"""

from __future__ import annotations

import numpy as np

from ddenrich.database import Example, ObjectRecord, deformation_vector_length, site_vector_length


def rotation(seed: int) -> np.ndarray:
    """A proper rotation (3, 3) drawn from ``seed``."""
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def make_object(name: str = "pillow", n_points: int = 40, seed: int = 0, **extra) -> ObjectRecord:
    """A small object: n_points quadrature points, the first 20 of which are surface vertices."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1, 1, size=(n_points, 3))
    S = 20
    tris = np.array([[i, (i + 1) % S, (i + 2) % S] for i in range(S)])
    normals = rng.normal(size=(S, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    fields = dict(
        name=name, points=pts, volumes=rng.uniform(0.1, 1, n_points), density=np.ones(n_points),
        surface_points=pts[:S], surface_triangles=tris, surface_normals=normals,
        surface_vertices=np.arange(S),
    )
    fields.update(extra)
    return ObjectRecord(**fields)


def make_example(i: int, *, G: int = 8, status: str = "ok", obj: str = "pillow",
                 pattern: str | None = None, key: str | None = None, site_order: int = 3,
                 deformation_order: int = 2) -> Example:
    """Example number ``i`` (deterministic in ``i``), with a G x G stamp when status is 'ok'."""
    rng = np.random.default_rng(1000 + i)
    B = rotation(i)
    pattern = pattern or ("press" if i % 3 else "shear")
    key = key or f"{obj}/site{i // 4:02d}/{pattern}/d{0.005 * (1 + i % 4):.4f}"
    stamp = mask = radius = None
    deformation = rng.normal(size=deformation_vector_length(deformation_order))
    if status == "ok":
        mask = np.ones((G, G), bool)
        mask[0, :] = False
        stamp = rng.normal(size=(G, G, 3)) * 1e-3
        stamp[~mask] = 0.0
        radius = 0.05
    else:
        deformation = None
    return Example(
        key=key, object=obj, pattern=pattern,
        params={"depth": 0.005 * (1 + i % 4), "step": i % 4, "direction": [1.0, 0.0, 0.0]},
        contact_point=rng.uniform(-1, 1, 3), normal=B[:, 2], frame=B,
        frame_rule=("site", "deformation", "reference")[i % 3],
        site=rng.normal(size=site_vector_length(site_order)), deformation=deformation,
        h=0.03, site_order=site_order, deformation_order=deformation_order,
        stamp=stamp, mask=mask, stamp_radius=radius,
        solver={"steps": 4, "newton_iterations": [3, 4, 4, 5], "residuals": [[1.0, 1e-3, 1e-9]],
                "time_s": 1.5 + i, "penetration": 1e-6, "converged": status == "ok"},
        status=status,
        diagnostics={} if status == "ok" else {"reason": "newton diverged", "last_converged_load": 0.004,
                                               "min_det_F": float("nan")},
    )
