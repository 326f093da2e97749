"""Render surfaces and the report's pictures: enriched frames, the held-out cut, the fit's
leave-one-out error surface (numpy; matplotlib and meshio inside).

A real-time simulator draws a surface finer than its simulation mesh; the enrichment adds
detail to that surface (eq. 1: s~ = s + e). :func:`subdivide_surface` makes such a render
surface from the coarse surface by midpoint subdivision: each new vertex is a convex
combination of the three vertices of one coarse triangle, so a P1 coarse displacement is
interpolated exactly (:meth:`RenderSurface.interpolate`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["RenderSurface", "subdivide_surface", "subdivision_levels", "write_surface_series",
           "plot_enriched_frame", "plot_heldout_cut"]


@dataclass(frozen=True)
class RenderSurface:
    """A triangulated surface embedded in a coarse surface.

    Attributes
    ----------
    points : ndarray of shape (R, 3)
        Rest positions.
    triangles : ndarray of shape (T, 3)
        Outward-oriented triangles into ``points``.
    normals : ndarray of shape (R, 3)
        Unit outward normals, interpolated from the coarse vertex normals.
    parent : ndarray of shape (R, 3), int
        The three coarse surface vertices each point is a combination of.
    weights : ndarray of shape (R, 3)
        The barycentric weights (rows sum to 1).
    """

    points: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray
    parent: np.ndarray
    weights: np.ndarray

    def interpolate(self, values: np.ndarray) -> np.ndarray:
        """A field (S, k) at the coarse surface vertices, at the render points: (R, k)."""
        values = np.asarray(values)
        return np.einsum("rj,rj...->r...", self.weights, values[self.parent])


def subdivision_levels(points, triangles, cell: float, *, most: int = 3) -> int:
    """Midpoint subdivisions that bring the median edge of a surface to at most ``cell``: ceil(log2(edge /
    cell)), 0..most."""
    P = np.asarray(points)
    T = np.asarray(triangles)
    edge = float(np.median(np.linalg.norm(P[T[:, 0]] - P[T[:, 1]], axis=1))) if len(T) else 0.0
    return int(np.clip(np.ceil(np.log2(max(edge / cell, 1.0))), 0, most))


def subdivide_surface(points, triangles, normals, levels: int) -> RenderSurface:
    """Refine a triangulated surface: each triangle split into 4**levels similar ones.

    Every triangle (a, b, c) gets the lattice points with barycentric weights
    (n - i - j, i, j) / n, n = 2**levels; points on shared edges and vertices are merged,
    so the render surface is watertight and keeps the triangles' orientation.

    Parameters
    ----------
    points : ndarray of shape (S, 3)
    triangles : ndarray of shape (T, 3), int
    normals : ndarray of shape (S, 3)
        Vertex normals; the render normals are their normalised interpolation.
    levels : int >= 0

    Returns
    -------
    RenderSurface
    """
    if not isinstance(levels, (int, np.integer)) or levels < 0:
        raise ValueError(f"levels: expected an integer >= 0, got {levels!r}")
    P = np.asarray(points, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64)
    n = 2 ** int(levels)
    ij = np.array([(i, j) for i in range(n + 1) for j in range(n + 1 - i)], dtype=np.int64)
    index = {tuple(v): k for k, v in enumerate(ij)}
    up = [(index[(i, j)], index[(i + 1, j)], index[(i, j + 1)]) for i, j in ij if i + j <= n - 1]
    down = [(index[(i + 1, j)], index[(i + 1, j + 1)], index[(i, j + 1)]) for i, j in ij if i + j <= n - 2]
    local = np.array(up + down, dtype=np.int64).reshape(-1, 3)

    W = np.column_stack([n - ij.sum(axis=1), ij[:, 0], ij[:, 1]])  # (L, 3) integer weights
    T, L = len(tri), len(ij)
    par = np.broadcast_to(tri[:, None, :], (T, L, 3)).reshape(-1, 3)
    w = np.broadcast_to(W[None, :, :], (T, L, 3)).reshape(-1, 3)
    par = np.where(w > 0, par, -1)
    order = np.argsort(par, axis=1)
    par = np.take_along_axis(par, order, axis=1)
    w = np.take_along_axis(w, order, axis=1)
    keys = np.concatenate([par, w], axis=1)
    uniq, first, inv = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    parent = np.where(uniq[:, :3] >= 0, uniq[:, :3], uniq[:, 2:3])  # padding -> any real vertex (weight 0)
    weights = uniq[:, 3:].astype(np.float64) / n
    X = np.einsum("rj,rjk->rk", weights, P[parent])
    tris = inv.reshape(T, L)[:, local].reshape(-1, 3)
    N = np.asarray(normals, dtype=np.float64)
    nrm = np.einsum("rj,rjk->rk", weights, N[parent])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    return RenderSurface(points=X, triangles=tris, normals=nrm, parent=parent, weights=weights)


def write_surface_series(path: Path, points, triangles, frames: list[dict]) -> Path:
    """Write a ParaView time series (.pvd + one .vtu per frame) of a deforming surface.

    ``frames``: dicts with "positions" (R, 3) and any point fields (R,) or (R, 3).
    """
    import meshio

    path = Path(path)
    folder = path.with_suffix("")
    folder.mkdir(parents=True, exist_ok=True)
    entries = []
    for i, frame in enumerate(frames):
        data = {k: np.asarray(v) for k, v in frame.items() if k != "positions"}
        name = folder / f"frame{i:04d}.vtu"
        meshio.write(str(name), meshio.Mesh(np.asarray(frame["positions"]), [("triangle",
                                                                              np.asarray(triangles))],
                                             point_data=data))
        entries.append(f'    <DataSet timestep="{i}" file="{folder.name}/{name.name}"/>')
    path.write_text('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n'
                    + "\n".join(entries) + "\n  </Collection>\n</VTKFile>\n")
    return path


def plot_enriched_frame(path: Path, rest, coarse, enriched, triangles, contact, normal, radius, *,
                        title: str = "") -> Path:
    """A picture of one frame: the coarse and the enriched surface around the contact.

    Left: the enriched surface near the contact, coloured by the enrichment's size.
    Right: a cut through the contact along b_x: coarse vs enriched surface height.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rest, coarse, enriched = (np.asarray(a) for a in (rest, coarse, enriched))
    n = np.asarray(normal) / np.linalg.norm(normal)
    e = np.eye(3)[int(np.argmin(np.abs(n)))]
    bx = e - (e @ n) * n
    bx /= np.linalg.norm(bx)
    by = np.cross(n, bx)
    rel = rest - contact
    near = (np.abs(rel @ bx) < 1.5 * radius) & (np.abs(rel @ by) < 1.5 * radius) & (np.abs(rel @ n) < radius)
    tri = np.asarray(triangles)
    keep = near[tri].all(axis=1)
    off = np.linalg.norm(enriched - coarse, axis=1)
    fig = plt.figure(figsize=(11, 4.6), dpi=100)
    try:
        ax = fig.add_subplot(1, 2, 1, projection="3d")
        if keep.any():
            t = tri[keep]
            surf = ax.plot_trisurf(enriched[:, 0], enriched[:, 1], enriched[:, 2], triangles=t,
                                   cmap="viridis", linewidth=0, antialiased=False)
            surf.set_array(off[t].mean(axis=1))
            surf.autoscale()
            fig.colorbar(surf, ax=ax, shrink=0.6, label="|enrichment|")
        ax.set_title("enriched surface near the contact", fontsize=9)
        ax.set_box_aspect((1, 1, 0.5))
        ax2 = fig.add_subplot(1, 2, 2)
        band = near & (np.abs(rel @ by) < 0.08 * radius)
        order = np.argsort(rel[band] @ bx)
        s = (rel[band] @ bx)[order]
        ax2.plot(s, ((coarse - contact)[band] @ n)[order], "-", color="0.5", label="coarse s = x + u")
        ax2.plot(s, ((enriched - contact)[band] @ n)[order], "-", color="C3", label="enriched s + e")
        ax2.set_xlabel("distance along b_x from the contact")
        ax2.set_ylabel("height along the normal")
        ax2.legend(fontsize=8)
        ax2.set_title("cut through the contact", fontsize=9)
        if title:
            fig.suptitle(title, fontsize=10)
        fig.tight_layout()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    finally:
        plt.close(fig)
    return path


def plot_heldout_cut(path: Path, render, score: dict, radius: float, *, title: str = "",
                     dpi: int = 110) -> Path:
    """A cut through a held-out contact along b_x (coarse, enriched, fine) and top views of each.

    ``score``: what :meth:`~ddenrich.acquisition.pipeline.heldout.Yardstick.score` returns (the
    offsets, coarse and fine displacements at the render points, the stamp area, frame and
    contact, the ratio and errors). Returns ``path``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p, B = np.asarray(score["contact_point"], dtype=np.float64), np.asarray(score["frame"])
    area = score["area"]
    X = render.points
    local = (X - p) @ B
    if area.any() and float(np.abs(local[area][:, :2]).max()) > 1.01 * radius:
        raise ValueError(f"score['contact_point'] = {p.tolist()}: the stamp area does not lie within the "
                         f"stamp radius {radius:g} of it (a score of another contact?)")
    cell = np.median(np.linalg.norm(X[render.triangles[:, 0]] - X[render.triangles[:, 1]], axis=1))
    band = area & (np.abs(local[:, 1]) <= 0.6 * cell)
    order = np.flatnonzero(band)[np.argsort(local[band, 0])]
    coarse = X + score["coarse"]
    enriched = coarse + score["offsets"]
    fine = X + np.where(np.isfinite(score["truth"]), score["truth"], score["coarse"])
    fig = plt.figure(figsize=(13, 7.5))
    ax = fig.add_subplot(2, 1, 1)
    for pos, style, label in ((coarse, "C0--", "coarse s"), (enriched, "C3-", "enriched s + e"),
                              (fine, "k:", "fine")):
        loc = (pos[order] - p) @ B
        ax.plot(1e3 * loc[:, 0], 1e3 * loc[:, 2], style, lw=1.8, label=label)
    ax.set_xlabel("b_x (mm)")
    ax.set_ylabel("b_z (mm)")
    ax.set_title(title + f"; ratio {score['ratio']:.2f}, error {1e3 * score['error']:.2f} mm "
                 f"(coarse {1e3 * score['coarse_error']:.2f} mm)", fontsize=10)
    ax.legend(loc="lower right")
    ax.set_aspect("equal", adjustable="datalim")
    vals = [((pos - X) @ B)[:, 2] for pos in (coarse, enriched, fine)]
    lim = max(float(np.nanmax(np.abs(v[area]))) for v in vals) if area.any() else 1.0
    for k, (v, name) in enumerate(zip(vals, ("coarse", "enriched", "fine"))):
        a = fig.add_subplot(2, 3, 4 + k)
        tri = render.triangles[area[render.triangles].all(axis=1)]
        tpc = a.tripcolor(1e3 * local[:, 0], 1e3 * local[:, 1], tri, 1e3 * v, shading="gouraud",
                          cmap="viridis", vmin=-1e3 * lim, vmax=1e3 * lim)
        a.set_title(f"{name}: displacement along b_z (mm)", fontsize=9)
        a.set_aspect("equal")
        a.set_xlim(-1e3 * radius, 1e3 * radius)
        a.set_ylim(-1e3 * radius, 1e3 * radius)
        fig.colorbar(tpc, ax=a, shrink=0.8)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def plot_error_surface(kw, path: Path, *, title: str = "") -> Path:
    """Draw ``kw.loo_errors_`` over the (sigma_u, sigma_rho) grid as a log-log colour map.

    Parameters
    ----------
    kw : KernelWidths
        Fitted.
    path : pathlib.Path
        The PNG to write (its folder is created).

    Returns
    -------
    pathlib.Path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    err = np.asarray(kw.loo_errors_, dtype=float)
    shown = np.ma.masked_invalid(np.where(np.isfinite(err) & (err > 0), np.log10(np.where(err > 0, err, 1.0)),
                                          np.nan))
    fig, ax = plt.subplots(figsize=(6.4, 5.6), dpi=120)
    try:
        mesh = ax.pcolormesh(kw.grid_u_, kw.grid_rho_, shown, shading="nearest", cmap="viridis")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(r"$\sigma_u$")
        ax.set_ylabel(r"$\sigma_\rho$")
        notes = []
        lam_grid = getattr(kw, "regularization_grid_", None)
        bound = getattr(kw, "max_amplification", None)
        if lam_grid is not None and kw.blend == "rbf":
            raised = np.asarray(lam_grid) > kw.regularization * (1 + 1e-12)
            if raised.any():  # hatched: lambda raised by the guard to keep the amplification <= bound
                ax.contourf(kw.grid_u_, kw.grid_rho_, raised.astype(float), levels=[0.5, 1.5], colors="none",
                            hatches=["////"])
                ax.contour(kw.grid_u_, kw.grid_rho_, raised.astype(float), levels=[0.5], colors="white",
                           linewidths=0.8)
            if bound is not None:
                notes.append(f"stability guard: coefficient amplification <= {bound:g}; hatched: lambda "
                             f"raised above {kw.regularization:g} ({int(raised.sum())} of {raised.size} "
                             "points)")
                notes.append(f"chosen: lambda {kw.regularization_:.3g}, amplification "
                             f"{kw.amplification_:.3g}")
            else:
                notes.append(f"no stability guard: amplification {kw.amplification_:.3g} at the chosen "
                             "widths")
        ax.plot([kw.sigma_u_], [kw.sigma_rho_], marker="*", color="red", markersize=14, linestyle="none",
                label=f"chosen: LOO {kw.loo_error_:.3g}")
        finite = np.isfinite(err)
        if finite.any():
            a, b = np.unravel_index(np.argmin(np.where(finite, err, np.inf)), err.shape)
            if (kw.grid_rho_[a], kw.grid_u_[b]) != (kw.sigma_rho_, kw.sigma_u_):
                ax.plot([kw.grid_u_[b]], [kw.grid_rho_[a]], marker="o", color="orange", markersize=8,
                        linestyle="none", label=f"LOO minimum {err[a, b]:.3g}")
        if not finite.all():
            notes.append("blank: singular (inf)")
        fig.colorbar(mesh, ax=ax, label="log10 leave-one-out RMS stamp error")
        ax.legend(loc="lower right", fontsize=7, framealpha=0.8)
        kernel = getattr(kw, "kernel", "chordal")
        score = getattr(kw, "score", "loo")
        if score == "runtime" and getattr(kw, "top_k", None) is not None:
            notes.append(f"chosen by LOO + top-{kw.top_k} truncation error at the keys "
                         f"({kw.top_k_error_:.3g} there)")
        ax.set_title(title or f"leave-one-out error, {kw.n_examples_} examples\n({kw.blend}, {kw.metric}, "
                     f"{kernel} kernel)", fontsize=9)
        if notes:
            fig.text(0.01, 0.01, "\n".join(notes), fontsize=6.5, va="bottom", ha="left")
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.tight_layout(rect=(0, 0.02 + 0.025 * len(notes), 1, 1))
        fig.savefig(path)
    finally:
        plt.close(fig)
    return path
