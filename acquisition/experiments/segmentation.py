"""Experiment ``segmentation``: k-means regions of site descriptors (paper 6.1, Fig. 6).

For every scene listed in the config (by default the cube, the pillow and the medial
meniscus) the coarse mesh is built (gmsh, ``MPI.COMM_SELF``), the site descriptor of
order N_rho (default 3) is evaluated at every surface vertex in its own stamping frame and
the in-frame vectors are clustered with k-means
(:func:`ddenrich.acquisition.sites.segmentation.segment_sites`, docs/METHOD.md §3.5, §12.1).
Each region map is then scored against a geometric ground truth that does not use the descriptor at all:

``role = "cube"``
    Every surface vertex of the (axis-aligned, box-shaped) object is classed as a
    *corner*, *edge* or *face* vertex from its distances to the planes of the bounding
    box: with ``s_1 <= s_2`` the two larger of the three plane distances, a vertex is a
    corner vertex if ``s_2 < r``, an edge vertex if only ``s_1 < r``, a face vertex
    otherwise, ``r = class_radius * h``. The **purity** of the clustering is
    ``sum_regions max_class |region ∩ class| / S`` (1: no region mixes classes); the
    normalised mutual information (sklearn) is reported beside it (it also penalises
    splitting a class over several regions).
``role = "pillow"``
    The paper's point (Fig. 6a) is the large flat interior that one example can serve.
    *Flat* vertices have a unit normal within 8 degrees of +-z and lie at least
    ``flat_margin * h`` inside the bounding box in x and y. The *flat-interior region* is
    the region holding most of them; reported: the **fraction of the flat vertices in
    it** (flat recall), its share of the surface and mean rho_0 (1/2 on a flat face), and
    whether it is the largest region (with the largest region's share and rho_0).
``role = "meniscus"``
    The thin inner rim (Fig. 6b, paper 6.5): the object is a height field over its flat
    support (z = z_min), so the **local thickness** at a vertex is the object's vertical
    extent through it (a vertical ray cast against the surface triangles, a little inside
    the surface). Rim vertices have thickness ``< rim_thickness * h``. A region is a
    *rim region* when most of its vertices are rim vertices; the **rim recall** is the
    fraction of rim vertices that lie in rim regions ("a region of their own"), the
    **rim precision** the fraction of the rim regions' vertices that are rim vertices.

For every scene the silhouette (k = 2..max_regions) and the elbow score (the kneedle
distance below the inertia chord, k = 1..max_regions) are tabulated, and the k each
criterion would choose is reported. Figures: one per object
(:func:`~ddenrich.acquisition.sites.segmentation_output.plot_segmentation`, three views), one combined figure
(regions above, geometric classes below) and the silhouette/elbow curves; ParaView VTU
files of the regions stay in the run folder.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ddenrich.descriptors import DescriptorWarning

from ..scene._schema import in_range, non_empty, option, positive
from ..scene.config import load_scene
from ..sites.segmentation import _elbow_scores, choose_k, segment_sites
from ..sites.segmentation_output import _face_labels, plot_segmentation, write_segmentation_vtu
from ._figures import figure, save, shrink_png
from ._geometry import cube_classes, purity, vertical_thickness
from ._runner import EXPERIMENTS, Context, Result, Table
from ._scenes import coarse_scene, override_scene

__all__ = ["SceneEntry", "SegmentationParams", "k_scores", "run"]

#: Names of the cube's geometric classes (``cube_classes`` codes 0, 1, 2).
CUBE_CLASSES = ("face", "edge", "corner")


@dataclass(frozen=True, kw_only=True)
class SceneEntry:
    config: str = option(doc="scene config (TOML): relative to the working directory if it exists there, "
                             "else to this file")
    role: Literal["cube", "pillow", "meniscus", "other"] = option(
        doc="which geometric check scores the regions: cube (corner/edge/face purity), pillow (flat "
            "interior), meniscus (thin inner rim), other (none)")
    label: str | None = option(None, doc="name in tables and figures (default: the scene's name)")
    regions: int | Literal["auto"] | None = option(None, doc="override sites.regions (k, or 'auto')",
                                                   check=lambda v: (None if v == "auto" or v >= 1
                                                                    else "an integer >= 1 or 'auto'"))
    window: float | None = option(None, doc="override descriptors.window (h)", unit="length", check=positive)
    coarse_size: float | None = option(None, doc="override mesh.coarse_size", unit="length", check=positive)
    site_order: int | None = option(None, doc="override descriptors.site_order (N_rho)", check=in_range(0, 6))


_DEFAULT_SCENES = (
    SceneEntry(config="configs/cube.toml", role="cube"),
    SceneEntry(config="configs/pillow.toml", role="pillow"),
    SceneEntry(config="configs/meniscus-medial.toml", role="meniscus"),
)


@dataclass(frozen=True, kw_only=True)
class SegmentationParams:
    scenes: tuple[SceneEntry, ...] = option(
        _DEFAULT_SCENES, doc="the objects to segment ([[experiment.scenes]] tables)", check=non_empty)
    max_regions: int = option(10, doc="largest k of the silhouette / elbow sweep", check=in_range(2, 50))
    class_radius: float = option(1.0, doc="cube: corner/edge vertices lie within class_radius * h of a "
                                          "corner/edge", check=positive)
    flat_margin: float = option(3.0, doc="pillow: flat vertices lie at least flat_margin * h inside the "
                                         "bounding box in x and y", check=positive)
    rim_thickness: float = option(1.0, doc="meniscus: rim vertices have a local (vertical) thickness below "
                                           "rim_thickness * h", check=positive)
    paraview: bool = option(True, doc="write a VTU of each object's regions into the run folder")
    dpi: int = option(100, doc="resolution of the figures", check=in_range(30, 300))

    def _validate(self):
        labels = [s.label for s in self.scenes if s.label is not None]
        if len(set(labels)) != len(labels):
            yield "scenes", f"expected distinct scene labels, got {labels}"



def _majority_regions(labels, truth):
    """Regions in which more than half of the vertices satisfy ``truth``."""
    out = []
    for r in np.unique(labels):
        if truth[labels == r].mean() > 0.5:
            out.append(int(r))
    return out


# -- the experiment ---------------------------------------------------------------------


@EXPERIMENTS.register("segmentation", SegmentationParams,
                      doc="k-means regions of the cube, pillow and meniscus (Fig. 6), scored against "
                          "geometric classes")
def run(params: SegmentationParams, ctx: Context) -> Result:
    """Segment every scene, score the regions, draw the figures (module docstring).

    k-means runs on one thread (threadpoolctl): scikit-learn's OpenMP threads make it up to
    ~70x slower on a machine whose cores are busy with other work, and single-threaded
    k-means of a few thousand descriptors takes well under a second.
    """
    # load its OpenMP runtime first: threadpoolctl limits loaded libraries
    import sklearn.cluster  # noqa: F401
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        return _run(params, ctx)


def _run(params: SegmentationParams, ctx: Context) -> Result:
    from sklearn.metrics import normalized_mutual_info_score

    metrics: dict = {}
    objects = []
    rows, score_rows = [], {}
    for i, entry in enumerate(params.scenes):
        where = f"experiment.scenes[{i}]"
        path = ctx.resolve(entry.config)
        base = load_scene(path)
        cfg = override_scene(base, regions=entry.regions, window=entry.window, coarse_size=entry.coarse_size,
                             site_order=entry.site_order, where=where)
        label = entry.label or cfg.scene.name
        ctx.log(f"[{label}] {entry.config}: h = {cfg.descriptors.window:g}, coarse_size = "
                f"{cfg.mesh.coarse_size:g}, k = {cfg.sites.regions}")
        scene = coarse_scene(cfg, ctx.out_dir / "meshes" / label, log=ctx.log)
        surf = scene.surface
        h = cfg.descriptors.window
        t0 = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", DescriptorWarning)
            seg = segment_sites(scene.points, scene.volumes, surf.points, surf.normals, cfg.descriptors,
                                cfg.sites, scene.density)
        seg_seconds = time.perf_counter() - t0
        first: dict = {}
        for w in caught:
            if issubclass(w.category, DescriptorWarning):
                first.setdefault(w.category.__name__, f"{w.category.__name__}: {w.message}")
        notes = sorted(first.values())
        for note in notes:
            ctx.log(f"  warning: {note}")
        sil_k, sil, elb_k, elb, inertias = k_scores(seg.vectors, params.max_regions, cfg.sites.seed)
        score_rows[label] = (sil, elb, inertias)

        P = surf.points
        lo, hi = scene.nodes.min(axis=0), scene.nodes.max(axis=0)
        truth = None
        truth_names: tuple = ()
        row_metrics: dict = {}
        if entry.role == "cube":
            classes = cube_classes(P, lo, hi, params.class_radius * h)
            truth, truth_names = classes, CUBE_CLASSES
            row_metrics["purity"] = purity(seg.labels, classes)
            row_metrics["nmi"] = float(normalized_mutual_info_score(classes, seg.labels))
            row_metrics["class_counts"] = {n: int((classes == c).sum()) for c, n in enumerate(CUBE_CLASSES)}
            # Which class dominates each region (and its share), for the table.
            dom = []
            for r in range(seg.k):
                cnt = np.bincount(classes[seg.labels == r], minlength=3)
                dom.append(f"{CUBE_CLASSES[int(cnt.argmax())]} {cnt.max() / max(cnt.sum(), 1):.0%}")
            row_metrics["regions"] = dom
            metrics[f"{label}_purity"] = row_metrics["purity"]
            metrics[f"{label}_nmi"] = row_metrics["nmi"]
        elif entry.role == "pillow":
            sizes = seg.sizes
            big = int(np.argmax(sizes))
            flat = (np.abs(surf.normals[:, 2]) > np.cos(np.radians(8.0)))
            margin = params.flat_margin * h
            flat &= np.all((P[:, :2] >= lo[:2] + margin) & (P[:, :2] <= hi[:2] - margin), axis=1)
            truth, truth_names = flat.astype(np.int64), ("other", "flat interior")
            counts = np.bincount(seg.labels[flat], minlength=seg.k)
            fr = int(np.argmax(counts))  # the region that holds most flat-interior vertices
            row_metrics.update(
                largest_share=float(sizes[big] / sizes.sum()),
                largest_rho0=float(seg.vectors[seg.labels == big, 0].mean()),
                flat_region=fr,
                flat_region_share=float(sizes[fr] / sizes.sum()),
                flat_region_rho0=float(seg.vectors[seg.labels == fr, 0].mean()),
                flat_recall=float(counts[fr] / max(flat.sum(), 1)),
                flat_is_largest=bool(fr == big),
                flat_vertices=int(flat.sum()),
                regions=[f"flat interior {flat[seg.labels == r].mean():.0%} of the region"
                         for r in range(seg.k)],
            )
            for key in ("largest_share", "largest_rho0", "flat_region_share", "flat_region_rho0",
                        "flat_recall", "flat_is_largest"):
                metrics[f"{label}_{key}"] = row_metrics[key]
        elif entry.role == "meniscus":
            thick = vertical_thickness(P, surf.normals, surf.triangles)
            rim = thick < params.rim_thickness * h
            truth, truth_names = rim.astype(np.int64), ("other", "thin rim")
            rim_regions = _majority_regions(seg.labels, rim)
            in_rim = np.isin(seg.labels, rim_regions)
            recall = float((in_rim & rim).sum() / max(rim.sum(), 1))
            precision = float((in_rim & rim).sum() / max(in_rim.sum(), 1))
            row_metrics.update(rim_vertices=int(rim.sum()), rim_regions=rim_regions, rim_recall=recall,
                               rim_precision=precision,
                               regions=[f"thin rim {rim[seg.labels == r].mean():.0%}, thickness "
                                        f"{thick[seg.labels == r].mean() / h:.2f} h" for r in range(seg.k)])
            metrics[f"{label}_rim_recall"] = recall
            metrics[f"{label}_rim_precision"] = precision
        metrics[f"{label}_k"] = int(seg.k)
        metrics[f"{label}_silhouette"] = float(seg.scores.get(seg.k, float("nan"))) if seg.k >= 2 else 0.0
        metrics[f"{label}_k_by_silhouette"] = int(sil_k)
        metrics[f"{label}_k_by_elbow"] = int(elb_k)

        fig = shrink_png(plot_segmentation(ctx.path(f"{label}.png"), P, surf.triangles, seg,
                                           title=f"{label} (h = {h:g} {cfg.scene.units}, coarse size "
                                                 f"{cfg.mesh.coarse_size:g})"))
        if params.paraview:
            write_segmentation_vtu(ctx.path(f"{label}.vtu"), P, surf.triangles, seg)
        objects.append(dict(label=label, role=entry.role, cfg=cfg, surf=surf, seg=seg, truth=truth,
                            truth_names=truth_names, figure=fig, metrics=row_metrics, notes=notes,
                            seconds=scene.seconds + seg_seconds))

        score = {"cube": lambda m: f"purity {m['purity']:.3f}, NMI {m['nmi']:.3f}",
                 "pillow": lambda m: (f"flat-interior region {m['flat_region']}: {m['flat_recall']:.1%} of "
                                      f"{m['flat_vertices']} flat vertices, {m['flat_region_share']:.1%} of "
                                      f"the surface (rho_0 {m['flat_region_rho0']:.3f}), "
                                      + ("the largest region" if m["flat_is_largest"] else
                                         f"not the largest ({m['largest_share']:.1%}, rho_0 "
                                         f"{m['largest_rho0']:.3f})")),
                 "meniscus": lambda m: (f"rim recall {m['rim_recall']:.1%}, precision "
                                        f"{m['rim_precision']:.1%} ({m['rim_vertices']} rim vertices, rim "
                                        f"regions {m['rim_regions']})"),
                 "other": lambda m: ""}[entry.role](row_metrics)
        rows.append([label, len(scene.nodes), len(P), f"{h:g}", f"{cfg.mesh.coarse_size:g}", int(seg.k),
                     metrics[f"{label}_silhouette"], score, "; ".join(f"{r}: {int(s)}" for r,
                                                                      s in enumerate(seg.sizes)),
                     ", ".join(sorted({n.split(':')[0] for n in notes})) or "none"])
        ctx.log(f"  k = {seg.k}: {score}")

    tables = {
        "regions": Table(
            ["object", "nodes", "surface vertices", "h", "coarse size", "k", "silhouette", "geometric score",
             "region sizes", "warnings"],
            rows, caption="Regions per object and their score against the geometric classes."),
        "scores": _score_table(score_rows, params.max_regions),
    }
    tables["region_detail"] = Table(
        ["object", "region", "vertices", "mean rho_0", "ground truth in the region"],
        [[o["label"], r, int(o["seg"].sizes[r]), float(o["seg"].vectors[o["seg"].labels == r, 0].mean()),
          o["metrics"]["regions"][r] if "regions" in o["metrics"] else ""]
         for o in objects for r in range(o["seg"].k)],
        caption=("Every region: size, mean rho_0 (1/2 flat, 1/4 straight 90 degree edge, 1/8 cube corner) "
                 f"and the geometric classes it holds (cube: corner/edge within {params.class_radius:g} h; "
                 f"pillow: flat interior; meniscus: thin rim, thickness < {params.rim_thickness:g} h, and "
                 "the mean thickness)."))
    figures = {o["label"]: o["figure"] for o in objects}
    figures["overview"] = _overview_figure(ctx.path("overview.png"), objects, params.dpi)
    figures["k_scores"] = _scores_figure(ctx.path("k_scores.png"), score_rows, params.dpi)
    return Result(metrics=metrics, tables=tables, figures=figures, summary=_summary(objects, params))


def k_scores(vectors, max_regions: int, seed: int = 0):
    """Silhouette (k = 2..max) and elbow (k = 1..max) scores from one k-means sweep.

    The same numbers as ``choose_k(..., "silhouette")`` and ``choose_k(..., "elbow")``
    (:mod:`ddenrich.acquisition.sites.segmentation`), without fitting every k twice: the elbow's
    inertia at k = 1 is the total sum of squares about the mean.

    Returns
    -------
    k_silhouette : int
    silhouette : dict of int to float
    k_elbow : int
    elbow : dict of int to float
    inertias : dict of int to float
        k = 1..max.
    """
    Y = np.asarray(vectors, dtype=np.float64)
    k_sil, sil, inertias, _ = choose_k(Y, max_regions, "silhouette", seed)
    inertias = {1: float(((Y - Y.mean(axis=0)) ** 2).sum()), **inertias}
    elb = _elbow_scores(inertias)
    k_elb = max(elb, key=lambda k: (elb[k], -k))
    return k_sil, sil, k_elb, elb, inertias



def _score_table(score_rows: dict, max_regions: int) -> Table:
    labels = list(score_rows)
    cols = ["k"]
    for label in labels:
        cols += [f"{label} silhouette", f"{label} elbow", f"{label} inertia"]
    rows = []
    for k in range(1, max_regions + 1):
        row = [k]
        for label in labels:
            sil, elb, inertias = score_rows[label]
            row += [float(sil[k]) if k in sil else "", float(elb[k]) if k in elb else "",
                    float(inertias[k]) if k in inertias else ""]
        rows.append(row)
    return Table(cols, rows,
                 caption="Per k: mean silhouette (higher is better), elbow score (normalised distance below "
                         "the inertia chord; the largest marks the elbow) and k-means inertia.")


# -- figures ----------------------------------------------------------------------------


def _draw_surface(ax, P, tri, face_values, colors, *, elev=28, azim=-60):
    """Shaded triangles coloured per face (colors[face_values]) on a 3-D axis."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fn = np.cross(P[tri[:, 1]] - P[tri[:, 0]], P[tri[:, 2]] - P[tri[:, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    e, a = np.radians(elev), np.radians(azim)
    eye = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    light = np.clip(0.35 + 0.65 * np.abs(fn @ eye), 0, 1)[:, None]
    c = np.asarray(colors)[face_values].copy()
    c[:, :3] *= light
    edge = (0, 0, 0, 0.12 if len(tri) < 4000 else 0.05)
    ax.add_collection3d(Poly3DCollection(P[tri], facecolors=c, edgecolors=edge, linewidths=0.15))
    lo, hi = P.min(0), P.max(0)
    centre, span = 0.5 * (lo + hi), 0.5 * (hi - lo).max() * 1.02
    ax.set_xlim(centre[0] - span, centre[0] + span)
    ax.set_ylim(centre[1] - span, centre[1] + span)
    ax.set_zlim(centre[2] - span, centre[2] + span)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()


def _face_values(tri, values):
    return _face_labels(tri, np.asarray(values, dtype=np.int64))


def _overview_figure(path, objects, dpi):
    import matplotlib
    from matplotlib.patches import Patch

    n = len(objects)
    fig = figure(4.2 * n, 8.0, dpi)
    region_cmaps = {False: matplotlib.colormaps["tab10"], True: matplotlib.colormaps["tab20"]}
    truth_colors = np.array([(0.78, 0.78, 0.78, 1.0), (0.85, 0.33, 0.10, 1.0), (0.15, 0.35, 0.75, 1.0)])
    for j, o in enumerate(objects):
        P, tri, seg = o["surf"].points, o["surf"].triangles, o["seg"]
        elev = 55 if o["role"] == "meniscus" else 28
        ax = fig.add_subplot(2, n, j + 1, projection="3d")
        cmap = region_cmaps[seg.k > 10]
        colors = np.array([cmap(r % cmap.N) for r in range(seg.k)])
        _draw_surface(ax, P, tri, _face_values(tri, seg.labels), colors, elev=elev)
        ax.set_title(f"{o['label']}: k = {seg.k} regions", fontsize=10)
        ax.legend(handles=[Patch(color=colors[r], label=f"{r} ({int(s)})") for r, s in enumerate(seg.sizes)],
                  loc="lower left", fontsize=6, ncol=2, frameon=False)
        ax2 = fig.add_subplot(2, n, n + j + 1, projection="3d")
        if o["truth"] is not None:
            _draw_surface(ax2, P, tri, _face_values(tri, o["truth"]), truth_colors, elev=elev)
            ax2.legend(handles=[Patch(color=truth_colors[c], label=name) for c,
                                name in enumerate(o["truth_names"])],
                       loc="lower left", fontsize=7, frameon=False)
            ax2.set_title(f"{o['label']}: geometric classes", fontsize=10)
        else:
            ax2.set_axis_off()
    fig.suptitle("Site-descriptor regions (top) against geometric classes (bottom)", fontsize=11)
    fig.subplots_adjust(left=0.01, right=0.99, top=0.92, bottom=0.02, wspace=0.02, hspace=0.08)
    return save(fig, path, tight=False)


def _scores_figure(path, score_rows, dpi):
    fig = figure(9.0, 3.4, dpi)
    ax1, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    for label, (sil, elb, inertias) in score_rows.items():
        ks = sorted(sil)
        ax1.plot(ks, [sil[k] for k in ks], "o-", ms=3, label=label)
        ks = sorted(inertias)
        top = max(inertias.values())
        ax2.plot(ks, [inertias[k] / top for k in ks], "o-", ms=3, label=label)
    ax1.set_xlabel("k")
    ax1.set_ylabel("mean silhouette")
    ax1.set_title("silhouette (higher: better separated)", fontsize=9)
    ax2.set_xlabel("k")
    ax2.set_ylabel("k-means inertia / inertia at k = 1")
    ax2.set_title("elbow curve", fontsize=9)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    return save(fig, path)


def _summary(objects, params) -> str:
    parts = []
    for o in objects:
        m = o["metrics"]
        if o["role"] == "cube":
            parts.append(f"on the **{o['label']}** the {o['seg'].k} regions have purity {m['purity']:.2f} "
                         f"against the corner/edge/face classes (NMI {m['nmi']:.2f})")
        elif o["role"] == "pillow":
            parts.append(f"on the **{o['label']}** one region holds {m['flat_recall']:.0%} of the "
                         f"flat-interior vertices; it covers {m['flat_region_share']:.0%} of the surface "
                         f"with mean rho_0 {m['flat_region_rho0']:.3f} and "
                         "is " + ("the largest region" if m["flat_is_largest"] else
                                                                   "not the largest "
                                                                   f"({m['largest_share']:.0%})"))
        elif o["role"] == "meniscus":
            parts.append(f"on the **{o['label']}** {m['rim_recall']:.0%} of the thin-rim vertices lie in "
                         f"regions of their own (precision {m['rim_precision']:.0%})")
    text = ("Site descriptors (order N_rho, each in its vertex's stamping frame) clustered with k-means. "
            + "; ".join(parts) + ". ")
    notes = [f"{o['label']}: {', '.join(sorted({n.split(':')[0] for n in o['notes']}))}" for o in objects
             if o["notes"]]
    if notes:
        text += ("Descriptor warnings (the window is at or below the coarse point spacing somewhere): "
                 + "; ".join(notes) + ". ")
    return text


#: The hand-written reading of the results (kept beside the numbers in the report).
