"""Geometry of the experiments' objects: where contacts go, and geometric ground truth.

Contacts on a box-shaped object (the pillow and the cube span ``[-a/2, a/2] x [-b/2, b/2]
x [0, c]``):

* :func:`top_face` -- the flat part of the top face (inside the fillet) and its height;
* :func:`grid_points` -- a jittered grid of points over a rectangle (one per cell, seeded);
* :func:`on_top_face` -- (x, y) points lifted onto the top face, ``(P, 3)``;
* :func:`surface_samples` -- points drawn uniformly by area on a triangulated surface
  (optionally on the triangles of some vertices only, e.g. one region): contacts that are
  not vertices.

Ground truth that does not use the descriptors, to score a segmentation against:

* :func:`cube_classes` -- corner / edge / face class of the surface points of a box;
* :func:`vertical_thickness` -- the vertical extent of a height-field object through each
  surface vertex (the meniscus' thin rim);
* :func:`purity` -- how well a region labelling keeps classes apart.
"""

from __future__ import annotations

import numpy as np

from ..scene._schema import ConfigError

__all__ = ["top_face", "grid_points", "on_top_face", "surface_samples", "cube_classes", "vertical_thickness",
           "purity"]


def top_face(cfg) -> tuple[np.ndarray, np.ndarray, float]:
    """(lower (2,), upper (2,), z) of the flat part of a box-shaped object's top face.

    Raises ConfigError at ``experiment.scene`` for an object that is not a pillow or a cube.
    """
    extent = cfg.object.params.extent()
    if extent is None or cfg.object.shape not in ("pillow", "cube"):
        raise ConfigError("experiment.scene", f"expected a pillow or cube scene (a box with a flat top), "
                                              f"got object.shape = {cfg.object.shape!r}")
    a, b, c = (float(v) for v in extent)
    f = float(getattr(cfg.object.params, "fillet", 0.0))
    return np.array([-a / 2 + f, -b / 2 + f]), np.array([a / 2 - f, b / 2 - f]), c


def grid_points(lower, upper, grid, jitter: float, rng) -> np.ndarray:
    """Jittered grid: one point per cell of a ``grid[0] x grid[1]`` grid over the rectangle.

    Each point is its cell's centre moved by ``U(-jitter/2, jitter/2)`` cell widths in x
    and in y.

    Returns
    -------
    ndarray of shape (grid[0] * grid[1], 2)
        Row-major in (x, y): x varies fastest.
    """
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    nx, ny = int(grid[0]), int(grid[1])
    cell = (upper - lower) / np.array([nx, ny])
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    centres = lower + (np.stack([ix.ravel(), iy.ravel()], axis=1) + 0.5) * cell
    shift = rng.uniform(-0.5 * jitter, 0.5 * jitter, size=centres.shape) * cell
    return centres + shift


def on_top_face(cfg, points_xy) -> np.ndarray:
    """(x, y) points on a box's top face as (P, 3) points at its height (:func:`top_face`)."""
    _, _, z = top_face(cfg)
    xy = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    return np.column_stack([xy, np.full(len(xy), z)])


def surface_samples(points, triangles, count: int, rng, *, allowed=None) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points drawn uniformly by area on a triangulated surface.

    A triangle is drawn with probability proportional to its area, then a point uniformly
    inside it (``A + u (B - A) + v (C - A)`` with ``(u, v)`` uniform on the unit square,
    folded into the triangle when ``u + v > 1``).

    Parameters
    ----------
    points : ndarray of shape (V, 3)
    triangles : ndarray of int, shape (T, 3)
    count : int
    rng : numpy.random.Generator
    allowed : ndarray of bool, shape (V,), optional
        Only triangles whose three vertices are allowed (e.g. ``record.labels == r``).

    Returns
    -------
    samples : ndarray of shape (count, 3)
    triangle : ndarray of int, shape (count,)
        The triangle each sample lies in.

    Raises
    ------
    ValueError
        When no triangle of positive area is allowed.
    """
    P = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    A, B, C = P[tri[:, 0]], P[tri[:, 1]], P[tri[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(B - A, C - A), axis=1)
    if allowed is not None:
        area = np.where(np.asarray(allowed, dtype=bool)[tri].all(axis=1), area, 0.0)
    if not area.sum() > 0:
        raise ValueError("surface_samples: no allowed triangle with a positive area")
    t = rng.choice(len(tri), size=int(count), p=area / area.sum())
    u, v = rng.random(int(count)), rng.random(int(count))
    fold = u + v > 1.0
    u[fold], v[fold] = 1.0 - u[fold], 1.0 - v[fold]
    samples = A[t] + u[:, None] * (B[t] - A[t]) + v[:, None] * (C[t] - A[t])
    return samples, t


def cube_classes(surface_points, lower, upper, radius):
    """Corner (2), edge (1) or face (0) class of points on the surface of a box.

    Parameters
    ----------
    surface_points : ndarray of shape (S, 3)
    lower, upper : array_like of shape (3,)
        The box's opposite corners.
    radius : float
        A point is a corner point when its two larger plane distances are both below
        ``radius``, an edge point when only the middle one is.

    Returns
    -------
    ndarray of int, shape (S,)
    """
    P = np.asarray(surface_points, dtype=np.float64)
    d = np.minimum(P - np.asarray(lower, float), np.asarray(upper, float) - P)
    d = np.sort(np.abs(d), axis=1)  # d[:, 0] ~ 0 on the surface
    edge = d[:, 1] < radius
    corner = edge & (d[:, 2] < radius)
    return np.where(corner, 2, np.where(edge, 1, 0)).astype(np.int64)


def vertical_thickness(surface_points, surface_normals, triangles, *, chunk=256):
    """The object's vertical extent through each surface vertex (a height-field thickness).

    A vertical line through each vertex, moved inward by a small distance along the
    vertex normal's horizontal part (so that vertices on vertical walls are not grazing),
    is intersected with every surface triangle (2-D point-in-triangle test in the x-y
    plane, barycentric z); the thickness is the largest minus the smallest z hit.

    Parameters
    ----------
    surface_points : ndarray of shape (S, 3)
    surface_normals : ndarray of shape (S, 3)
        Outward unit normals.
    triangles : ndarray of int, shape (T, 3)
    chunk : int
        Vertices per vectorised block.

    Returns
    -------
    ndarray of shape (S,)
        0 where the line hits fewer than two triangles.
    """
    P = np.asarray(surface_points, dtype=np.float64)
    N = np.asarray(surface_normals, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    scale = float(np.ptp(P, axis=0).max())
    shift = N.copy()
    shift[:, 2] = 0.0
    q = P[:, :2] - 1e-4 * scale * shift[:, :2]
    A, B, C = P[tri[:, 0]], P[tri[:, 1]], P[tri[:, 2]]
    e1, e2 = (B - A)[:, :2], (C - A)[:, :2]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    ok = np.abs(det) > 1e-14 * scale * scale  # vertical triangles are never hit
    A, B, C, e1, e2, det = A[ok], B[ok], C[ok], e1[ok], e2[ok], det[ok]
    out = np.zeros(P.shape[0])
    for s in range(0, P.shape[0], chunk):
        w = q[s:s + chunk, None, :] - A[None, :, :2]  # (c, T, 2)
        b1 = (w[..., 0] * e2[:, 1] - w[..., 1] * e2[:, 0]) / det
        b2 = (e1[:, 0] * w[..., 1] - e1[:, 1] * w[..., 0]) / det
        hit = (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1)
        z = A[:, 2] + b1 * (B[:, 2] - A[:, 2]) + b2 * (C[:, 2] - A[:, 2])
        top = np.where(hit, z, -np.inf).max(axis=1)
        bottom = np.where(hit, z, np.inf).min(axis=1)
        both = hit.sum(axis=1) >= 2
        out[s:s + chunk] = np.where(both, top - bottom, 0.0)
    return out


def purity(labels, classes) -> float:
    """``sum_regions max_class |region ∩ class| / S``: 1 when no region mixes classes.

    Parameters
    ----------
    labels, classes : ndarray of int, shape (S,)
    """
    labels = np.asarray(labels)
    classes = np.asarray(classes)
    total = 0
    for r in np.unique(labels):
        total += np.bincount(classes[labels == r]).max()
    return float(total / labels.size)
