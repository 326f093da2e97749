"""The segmentation's outputs for people: the coloured surface for ParaView and the figure.

:func:`write_segmentation_vtu` writes the regions, the acquisition points and the frames
on the coarse surface (VTU, meshio); :func:`plot_segmentation` draws the regions from three
views (PNG, matplotlib). Both take the :class:`~ddenrich.acquisition.sites.segmentation.Segmentation` of
:func:`~ddenrich.acquisition.sites.segmentation.segment_sites`; meshio and matplotlib are imported inside
them.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ._arrays import _array, _triangles

if TYPE_CHECKING:
    from .segmentation import Segmentation

__all__ = ["write_segmentation_vtu", "plot_segmentation"]



def write_segmentation_vtu(path, surface_points, triangles, seg: Segmentation) -> Path:
    """Write the coloured surface for ParaView (VTU, meshio).

    Point data: ``region`` (int), ``rho_0``, ``acquisition`` (the acquisition point's
    index at its vertex, -1 elsewhere), ``allowed`` (0/1), ``b_x`` and ``normal`` (the
    frame's first and third columns). Cell data: ``region`` (the majority label of the
    triangle's vertices).

    Parameters
    ----------
    path : str or Path
        Output file (``.vtu``); parent folders are created.
    surface_points : ndarray of shape (S, 3)
    triangles : ndarray of int, shape (T, 3)
    seg : Segmentation

    Returns
    -------
    Path
    """
    import meshio

    P = _array(surface_points, "surface_points", (seg.labels.shape[0], 3))
    tri = _triangles(triangles, P.shape[0])
    acq = np.full(P.shape[0], -1, dtype=np.int64)
    acq[seg.acquisition_vertices] = np.arange(len(seg.acquisition_vertices))
    mesh = meshio.Mesh(
        points=P,
        cells=[("triangle", tri)],
        point_data={
            "region": seg.labels.astype(np.int64),
            "rho_0": seg.vectors[:, 0],
            "acquisition": acq,
            "allowed": seg.allowed.astype(np.int64),
            "b_x": seg.frames[:, :, 0],
            "normal": seg.frames[:, :, 2],
        },
        cell_data={"region": [_face_labels(tri, seg.labels)]},
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meshio.write(path, mesh, file_format="vtu")
    return path


def plot_segmentation(path, surface_points, triangles, seg: Segmentation, *, title: str = "") -> Path:
    """Draw the regions from three views into a PNG (matplotlib, Agg backend).

    Each vertex's share of its triangles (the quads between the vertex, the edge
    midpoints and the centroid) is coloured by its region (tab10/tab20 colours), so region
    borders run along the dual edges; acquisition points are numbered black markers. Views: from (+x, -y,
    +z), (-x, +y, +z) and from below.

    Parameters
    ----------
    path : str or Path
        Output ``.png``; parent folders are created.
    surface_points : ndarray of shape (S, 3)
    triangles : ndarray of int, shape (T, 3)
    seg : Segmentation
    title : str

    Returns
    -------
    Path
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    P = _array(surface_points, "surface_points", (seg.labels.shape[0], 3))
    tri = _triangles(triangles, P.shape[0])
    cmap = matplotlib.colormaps["tab20" if seg.k > 10 else "tab10"]
    # Each triangle is drawn as three quads (vertex, edge midpoints, centroid), each
    # coloured by its vertex's region: region borders run along the dual edges.
    c = P[tri].mean(axis=1)
    quads, qlabel, qnormal = [], [], []
    fn = np.cross(P[tri[:, 1]] - P[tri[:, 0]], P[tri[:, 2]] - P[tri[:, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    # outward side from the vertex normals (robust to the triangles' orientation)
    fn *= np.where(np.einsum("ij,ij->i", fn, seg.frames[tri, :, 2].sum(axis=1)) < 0, -1.0, 1.0)[:, None]
    for v in range(3):
        a_, b_, c_ = tri[:, v], tri[:, (v + 1) % 3], tri[:, (v + 2) % 3]
        quads.append(np.stack([P[a_], 0.5 * (P[a_] + P[b_]), c, 0.5 * (P[a_] + P[c_])], axis=1))
        qlabel.append(seg.labels[a_])
        qnormal.append(fn)
    quads, qlabel, qnormal = np.concatenate(quads), np.concatenate(qlabel), np.concatenate(qnormal)
    base = np.array([cmap(r % cmap.N) for r in range(seg.k)])[qlabel]
    lo, hi = P.min(0), P.max(0)
    # equal scaling on all axes; a flat object keeps a flat box (at least 1/4 of the largest side)
    centre = 0.5 * (lo + hi)
    half = 0.5 * np.maximum(hi - lo, 0.25 * (hi - lo).max()) * 1.02

    fig = Figure(figsize=(15, 5.4), dpi=110)
    FigureCanvasAgg(fig)
    views = [(25, -60, "from +x -y +z"), (25, 120, "from -x +y +z"), (-35, -60, "from below")]
    for n, (elev, azim, name) in enumerate(views):
        ax = fig.add_subplot(1, 3, n + 1, projection="3d")
        ax.computed_zorder = False  # markers on top of the (internally depth-sorted) surface
        e, a = np.radians(elev), np.radians(azim)
        eye = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        facing = qnormal @ eye
        front = facing > 0  # back-face culling: matplotlib's depth sort fails on concave shapes
        colors = base[front].copy()
        colors[:, :3] *= np.clip(0.4 + 0.6 * facing[front], 0, 1)[:, None]
        ax.add_collection3d(Poly3DCollection(quads[front], facecolors=colors, edgecolors="none"))
        for i, (v, x) in enumerate(zip(seg.acquisition_vertices, seg.acquisition_points)):
            if seg.frames[v, :, 2] @ eye < -0.05:
                continue  # on the far side (markers are drawn over the surface)
            ax.scatter(*x, color="k", edgecolors="w", s=36, depthshade=False, zorder=10)
            ax.text(*x, f" {i}", color="k", fontsize=8, zorder=11)
        ax.set_xlim(centre[0] - half[0], centre[0] + half[0])
        ax.set_ylim(centre[1] - half[1], centre[1] + half[1])
        ax.set_zlim(centre[2] - half[2], centre[2] + half[2])
        ax.set_box_aspect(tuple(half))
        ax.view_init(elev=elev, azim=azim)
        ax.set_title(name, fontsize=9)
        ax.set_axis_off()
    handles = [matplotlib.patches.Patch(color=cmap(r % cmap.N), label=f"region {r} ({s})")
               for r, s in enumerate(seg.sizes)]
    fig.legend(handles=handles, loc="lower center", ncol=min(seg.k, 8), fontsize=8, frameon=False)
    head = title or f"site segmentation, k = {seg.k}"
    how = f" (k chosen by {seg.criterion})" if seg.criterion else ""
    fig.suptitle(f"{head}{how}; numbered dots: acquisition points", fontsize=10)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def _face_labels(tri: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Majority label of each triangle's vertices (ties: the lowest label)."""
    L = labels[tri]
    a, b, c = L[:, 0], L[:, 1], L[:, 2]
    out = np.minimum(np.minimum(a, b), c)
    out = np.where(a == b, a, np.where(a == c, a, np.where(b == c, b, out)))
    return out
