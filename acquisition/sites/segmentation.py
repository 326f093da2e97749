"""Site segmentation of the coarse surface and the choice of acquisition points.

docs/METHOD.md §3.5, §5, §12.1 and the paper's 6.1 / Fig. 6: the site descriptor (eq. 7, quadrature of
docs/METHOD.md §3.1) is evaluated at every surface vertex from the coarse mesh's material
quadrature, written in that vertex's own stamping frame ``B`` (so faces of different
orientation compare equal), and the flat in-frame vectors are clustered with k-means; the
Euclidean distance of the flat vectors is d_rho of eq. 9, so k-means minimises exactly

    sum_s d_rho(rho_s, c_label(s))^2

over centroids ``c``. Regions are only a guide for where to acquire examples (the run-time
method never uses them): per region the acquisition point is the surface vertex whose
descriptor is nearest the region's centroid, optionally restricted to a box or a named
surface group; explicit points in the config override the choice and are snapped to the
nearest surface vertex. Explicit points that snap to the same vertex (the same point given
twice, or two points closer together than the mesh) are one acquisition point: the first is
kept and a :class:`DuplicateSiteWarning` names the others.

Choosing k (``sites.regions = "auto"``), ``sites.criterion``:

- ``"silhouette"``: the k in 2..max_regions with the largest mean silhouette coefficient
  (sklearn's ``silhouette_score`` on d_rho; a seeded subsample of 4000 vertices on large
  surfaces).
- ``"elbow"``: the k in 1..max_regions whose point on the within-cluster sum-of-squares
  (inertia) curve lies farthest below the chord from k = 1 to k = max_regions, both axes
  scaled to [0, 1] (the "kneedle" rule).

Labels are made deterministic: regions are numbered by decreasing size, ties by the
centroid's components. scikit-learn is imported inside the functions that need it. The
outputs for people, :func:`write_segmentation_vtu` and :func:`plot_segmentation`, are
:mod:`ddenrich.acquisition.sites.segmentation_output`. The transfer floor of
the fit (:func:`apply_transfer_floor`, docs/METHOD.md §10.3) is the regions' site spread.
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass, field

import numpy as np

from ddenrich.descriptors import TIE_RTOL, first_nearest, site_descriptor, stamping_frame

from ._arrays import _array

__all__ = [
    "Segmentation",
    "segment_sites",
    "choose_k",
    "moment_polynomial_angle",
    "snap_to_vertices",
    "merge_duplicate_points",
    "DuplicateSiteWarning",
]


class DuplicateSiteWarning(UserWarning):
    """Explicit ``sites.points`` that snap to one surface vertex: it is acquired once."""


#: Silhouette scores are estimated on at most this many vertices (seeded subsample).
SILHOUETTE_SAMPLE = 4000
#: k-means restarts (best inertia kept).
N_INIT = 10


@dataclass(frozen=True, eq=False)
class Segmentation:
    """The regions of one object's surface and its acquisition points.

    Attributes
    ----------
    labels : ndarray of int, shape (S,)
        Region of each surface vertex, 0..k-1, numbered by decreasing region size.
    vectors : ndarray of shape (S, D_rho)
        Flat site descriptor of each vertex in its own stamping frame
        (D_rho = sum_{n=0..N} 3^n).
    frames : ndarray of shape (S, 3, 3)
        The frame each vector is written in, columns [b_x b_y b_z]: the stamping frame
        (docs/METHOD.md §5) where the site fixes b_x (rule "site"); where the stamping frame
        fell back to its fixed reference axis, that frame turned about b_z to the
        maximiser of the moment polynomial (:func:`moment_polynomial_angle`), so that
        the vector does not depend on the object's orientation (``reoriented``).
    rules : tuple of str, length S
        Which rule of :func:`ddenrich.descriptors.stamping_frame` chose b_x: "site" or
        "reference".
    k : int
        Number of regions.
    centroids : ndarray of shape (k, D_rho)
        k-means centroids (mean in-frame vector of each region).
    inertia : float
        sum_s d_rho(vector_s, centroid_label(s))^2 of the chosen clustering.
    criterion : str or None
        "silhouette" or "elbow" when k was chosen automatically, None when it was given.
    scores : dict of int to float
        Per k tried: the criterion's score (mean silhouette, or the elbow's normalised
        distance below the chord); for a given k its silhouette (when 2 <= k < S).
    inertias : dict of int to float
        Per k tried: the k-means inertia.
    acquisition_vertices : ndarray of int, shape (A,)
        Surface vertex indices (0..S-1) of the acquisition points, in region order.
    acquisition_points : ndarray of shape (A, 3)
        Their rest positions.
    acquisition_regions : ndarray of int, shape (A,)
        The region of each acquisition point.
    snap_distances : ndarray of shape (A,)
        Distance from an explicit ``sites.points`` entry to the vertex it was snapped to
        (0 for points chosen by the clustering).
    point_indices : ndarray of int, shape (A,), or None
        The ``sites.points`` entry of each acquisition point (entries that snapped to an
        earlier entry's vertex are merged into it); None when the clustering chose them.
    allowed : ndarray of bool, shape (S,)
        The vertices acquisition points could be chosen from (the restriction).
    skipped_regions : tuple of int
        Regions without an allowed vertex (no acquisition point).
    reoriented : ndarray of bool, shape (S,)
        Vertices whose reference frame was turned to the moment-polynomial maximiser.
    """

    labels: np.ndarray
    vectors: np.ndarray
    frames: np.ndarray
    rules: tuple
    k: int
    centroids: np.ndarray
    inertia: float
    criterion: str | None
    scores: dict = field(default_factory=dict)
    inertias: dict = field(default_factory=dict)
    acquisition_vertices: np.ndarray = None
    acquisition_points: np.ndarray = None
    acquisition_regions: np.ndarray = None
    snap_distances: np.ndarray = None
    point_indices: np.ndarray | None = None
    allowed: np.ndarray = None
    skipped_regions: tuple = ()
    reoriented: np.ndarray = None

    @property
    def sizes(self) -> np.ndarray:
        """Number of vertices per region, shape (k,)."""
        return np.bincount(self.labels, minlength=self.k)

    def summary(self) -> str:
        """Plain-text tables: region sizes and mean rho_0; the acquisition points."""
        lines = [f"{'region':>6} {'vertices':>8} {'rho_0':>8} {'acquire':>7}"]
        n_acq = np.bincount(self.acquisition_regions, minlength=self.k)
        for r, size in enumerate(self.sizes):
            rho0 = float(self.vectors[self.labels == r, 0].mean()) if size else float("nan")
            lines.append(f"{r:>6} {int(size):>8} {rho0:>8.4f} {int(n_acq[r]):>7}")
        lines.append("")
        lines.append(f"{'point':>5} {'region':>6} {'vertex':>7}  position")
        for i, (v, r, x) in enumerate(zip(self.acquisition_vertices, self.acquisition_regions,
                                          self.acquisition_points)):
            snap = f"  (snapped {self.snap_distances[i]:.3g})" if self.snap_distances[i] > 0 else ""
            lines.append(f"{i:>5} {int(r):>6} {int(v):>7}  ({x[0]:.4g}, {x[1]:.4g}, {x[2]:.4g}){snap}")
        if self.skipped_regions:
            lines.append(f"regions without an allowed vertex (no point): {list(self.skipped_regions)}")
        return "\n".join(lines)


# ---------------------------------------------------------------------------------------


def segment_sites(
    points,
    volumes,
    surface_points,
    surface_normals,
    descriptors_cfg,
    sites_cfg,
    density=None,
    *,
    allowed=None,
) -> Segmentation:
    """Segment a surface into regions of similar site descriptors; pick acquisition points.

    Parameters
    ----------
    points : array_like of shape (M, 3)
        Material quadrature points X_m of the coarse mesh (docs/METHOD.md §2; e.g. from
        ``mesh_quadrature(nodes, tets, rule=descriptors_cfg.quadrature)``), length.
    volumes : array_like of shape (M,)
        Their volumes V_m (length^3).
    surface_points : array_like of shape (S, 3)
        Surface vertices p_s at which the site descriptor is evaluated.
    surface_normals : array_like of shape (S, 3)
        Outward unit vertex normals (b_z of each stamping frame).
    descriptors_cfg : DescriptorConfig
        ``window`` (h), ``site_order`` (N), ``normalization``, ``cutoff``,
        ``frame_threshold``.
    sites_cfg : SitesConfig
        ``regions`` (k or "auto"), ``max_regions``, ``criterion``, ``restrict.box``,
        ``restrict.group``, ``points``, ``seed``.
    density : array_like of shape (M,), optional
        rho_m at the quadrature points (default 1).
    allowed : array_like of bool, shape (S,), optional
        Vertices acquisition points may be chosen from (e.g. those of the surface group
        ``sites.restrict.group``); required when that key is set. Combined (and) with
        ``sites.restrict.box``.

    Returns
    -------
    Segmentation

    Raises
    ------
    ValueError
        Bad shapes, k larger than the number of distinct descriptors, a group
        restriction without ``allowed``, or a restriction that leaves no vertex.
    """
    X = _array(points, "points", (None, 3))
    V = _array(volumes, "volumes", (X.shape[0],))
    P = _array(surface_points, "surface_points", (None, 3))
    N = _array(surface_normals, "surface_normals", (P.shape[0], 3))
    S = P.shape[0]
    if S < 1:
        raise ValueError("surface_points: expected at least one surface vertex, got 0")
    rho = None if density is None else _array(density, "density", (X.shape[0],))

    site = site_descriptor(X, V, P, descriptors_cfg.window, descriptors_cfg.site_order, density=rho,
                           normalization=descriptors_cfg.normalization, cutoff=descriptors_cfg.cutoff)
    frames, rules = stamping_frame(N, site, None, threshold=descriptors_cfg.frame_threshold, return_rule=True)
    frames = np.array(frames, dtype=np.float64).reshape(S, 3, 3)
    rules = tuple(str(r) for r in np.atleast_1d(np.asarray(rules, dtype=object)))
    reoriented = np.array([r == "reference" for r in rules], dtype=bool)
    if reoriented.any() and site.order >= 2:
        local = site[np.flatnonzero(reoriented)].in_frame(frames[reoriented])
        frames[reoriented] = frames[reoriented] @ _rotation_z(moment_polynomial_angle(local.moments))
    else:
        reoriented[:] = False
    vectors = np.asarray(site.in_frame(frames).vector, dtype=np.float64).reshape(S, -1)

    mask = _allowed(P, sites_cfg, allowed)

    n_distinct = len(np.unique(np.round(vectors, 12), axis=0))
    criterion = None
    if sites_cfg.regions == "auto":
        k, scores, inertias, fits = choose_k(vectors, sites_cfg.max_regions, sites_cfg.criterion,
                                             sites_cfg.seed)
        labels, centroids, inertia = fits[k]
        criterion = sites_cfg.criterion
    else:
        k = int(sites_cfg.regions)
        if k > n_distinct:
            raise ValueError(f"sites.regions: expected k <= {n_distinct} (the number of distinct site "
                             f"descriptors on {S} surface vertices), got {k}")
        labels, centroids, inertia = _kmeans(vectors, k, sites_cfg.seed)
        inertias = {k: inertia}
        scores = {k: _silhouette(vectors, labels, sites_cfg.seed)} if 2 <= k < S else {}
    labels, centroids = _relabel(labels, centroids)

    if sites_cfg.points:
        ids, dist = snap_to_vertices(P, np.asarray(sites_cfg.points, dtype=np.float64))
        given = merge_duplicate_points(ids, sites_cfg.points, P)
        ids, dist = ids[given], dist[given]
        skipped = ()
    else:
        given = None
        ids, skipped = _nearest_to_centroids(vectors, labels, centroids, mask, sites_cfg.per_region,
                                             sites_cfg.seed)
        dist = np.zeros(len(ids))
        if len(ids) == 0:
            raise ValueError("sites.restrict: no surface vertex satisfies the restriction "
                             f"(box={sites_cfg.restrict.box}, group={sites_cfg.restrict.group!r})")

    return Segmentation(
        labels=labels, vectors=vectors, frames=frames, rules=rules, k=k, centroids=centroids,
        inertia=float(inertia), criterion=criterion, scores=scores, inertias=inertias,
        acquisition_vertices=ids, acquisition_points=P[ids].copy(), acquisition_regions=labels[ids].copy(),
        snap_distances=dist, point_indices=given, allowed=mask, skipped_regions=tuple(skipped),
        reoriented=reoriented,
    )


def moment_polynomial_angle(moments, samples: int = 720) -> np.ndarray:
    """In-plane angle maximising the moment polynomial of site descriptors.

    For moments ``rho_n`` written in a frame [a_1 a_2 b_z], the tangent direction
    ``e(theta) = cos(theta) a_1 + sin(theta) a_2`` with the largest

        P(theta) = sum_{n=1..N} rho_n(e, ..., e)     (rho_n contracted n times with e)

    (how far the material reaches in direction e, in the Hermite basis). With rho_1 alone
    the maximiser is the paper's b_x (the tangential rho_1); where rho_1's tangential part
    vanishes (an isotropic first moment: a cube's corner seen along its diagonal, a face
    centre) the higher moments fix it. The maximiser turns with the material, so the
    moments written in the frame turned by it no longer depend on the reference axis the
    stamping frame fell back to. Found on ``samples`` equally spaced angles, refined by a
    parabola through the best sample and its neighbours.

    Parameters
    ----------
    moments : tuple of ndarray
        ``rho_0..rho_N`` with a leading batch axis K: ``rho_n`` of shape (K,) + (3,)*n.

    Returns
    -------
    ndarray of shape (K,)
        theta in radians.
    """
    K = np.asarray(moments[0]).shape[0]
    theta = np.arange(samples) * (2.0 * np.pi / samples)
    E = np.stack([np.cos(theta), np.sin(theta), np.zeros(samples)], axis=1)  # (J, 3)
    P = np.zeros((K, samples))
    for n in range(1, len(moments)):
        T = np.asarray(moments[n], dtype=np.float64).reshape((K,) + (3,) * n)
        acc = np.einsum("k...a,ja->kj...", T, E)  # contract the last index: (K, J) + (3,)*(n-1)
        for _ in range(n - 1):
            acc = np.einsum("kj...a,ja->kj...", acc, E)
        P += acc
    j = np.argmax(P, axis=1)
    rows = np.arange(K)
    f0, fm, fp = P[rows, j], P[rows, (j - 1) % samples], P[rows, (j + 1) % samples]
    curv = fm - 2.0 * f0 + fp
    shift = np.zeros(K)
    ok = curv < 0
    shift[ok] = 0.5 * (fm[ok] - fp[ok]) / curv[ok]
    return theta[j] + np.clip(shift, -0.5, 0.5) * (2.0 * np.pi / samples)


def _rotation_z(theta: np.ndarray) -> np.ndarray:
    """Rotations about the third axis by theta: (K,) -> (K, 3, 3)."""
    c, s = np.cos(theta), np.sin(theta)
    R = np.zeros(theta.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R


def choose_k(vectors, max_regions: int, criterion: str = "silhouette", seed: int = 0):
    """Choose the number of regions by the silhouette or the elbow criterion.

    Parameters
    ----------
    vectors : array_like of shape (S, D)
        Flat in-frame site descriptors (Euclidean distance = d_rho).
    max_regions : int
        Largest k tried (capped at the number of distinct vectors, and at S - 1 for the
        silhouette).
    criterion : {"silhouette", "elbow"}
        Silhouette: k in 2..max with the largest mean silhouette. Elbow: k in 1..max
        with the largest ``d_k = (1 - (k - 1)/(k_max - 1)) - (I_k - I_min)/(I_1 - I_min)``,
        the normalised inertia curve's distance below the chord (kneedle).
    seed : int
        k-means and subsampling seed.

    Returns
    -------
    k : int
    scores : dict of int to float
        The criterion's value per k tried.
    inertias : dict of int to float
    fits : dict of int to (labels (S,), centroids (k, D), inertia)
    """
    Y = _array(vectors, "vectors", (None, None))
    S = Y.shape[0]
    n_distinct = len(np.unique(np.round(Y, 12), axis=0))
    if criterion not in ("silhouette", "elbow"):
        raise ValueError(f"criterion: expected 'silhouette' or 'elbow', got {criterion!r}")
    kmax = min(int(max_regions), n_distinct)
    if criterion == "silhouette":
        kmax = min(kmax, S - 1)
        ks = list(range(2, kmax + 1))
        if not ks:
            raise ValueError(f"vectors: the silhouette needs at least 3 vertices with 2 distinct site "
                             f"descriptors, got {S} vertices, {n_distinct} distinct")
    else:
        ks = list(range(1, kmax + 1))
    fits = {k: _kmeans(Y, k, seed) for k in ks}
    inertias = {k: float(fits[k][2]) for k in ks}
    if criterion == "silhouette":
        scores = {k: _silhouette(Y, fits[k][0], seed) for k in ks}
    else:
        scores = _elbow_scores(inertias)
    return _best_k(ks, scores), scores, inertias, fits


def _best_k(ks, scores) -> int:
    """The k of the highest score; ties (scores within TIE_RTOL max(1, |best|), rounding of
    the inertias): the smallest k (docs/METHOD.md §5.7)."""
    top = max(scores[k] for k in ks)
    return min(k for k in ks if scores[k] >= top - TIE_RTOL * max(1.0, abs(top)))


def snap_to_vertices(surface_points, targets):
    """Nearest surface vertex to each target point.

    Parameters
    ----------
    surface_points : ndarray of shape (S, 3)
    targets : ndarray of shape (A, 3)

    Returns
    -------
    ids : ndarray of int, shape (A,)
    distances : ndarray of shape (A,)
    """
    P = _array(surface_points, "surface_points", (None, 3))
    T = _array(targets, "sites.points", (None, 3))
    ids = np.empty(T.shape[0], dtype=np.int64)
    scale = max(float(np.abs(P).max(initial=0.0)), float(np.abs(T).max(initial=0.0)))
    for a, t in enumerate(T):  # ties (a point between vertices): the lowest index (docs/METHOD.md §5.7)
        ids[a] = first_nearest(((P - t) ** 2).sum(1), scale)
    return ids, np.linalg.norm(P[ids] - T, axis=1)


def merge_duplicate_points(ids, points, surface_points) -> np.ndarray:
    """The explicit points to keep: the first of those that snapped to the same surface vertex.

    Parameters
    ----------
    ids : ndarray of int, shape (A,)
        The vertex each ``sites.points`` entry snapped to (:func:`snap_to_vertices`).
    points : sequence of (3,)
        The ``sites.points`` entries, as given (named in the warning).
    surface_points : ndarray of shape (S, 3)

    Returns
    -------
    ndarray of int, shape (A',)
        Indices into ``points`` of the kept entries, increasing (one per distinct vertex).

    Warns
    -----
    DuplicateSiteWarning
        Naming each dropped entry (its index and value), the entry it duplicates and the vertex.
    """
    ids = np.asarray(ids, dtype=np.int64)
    first: dict[int, int] = {}
    keep, notes = [], []
    for a, v in enumerate(ids.tolist()):
        if v in first:
            b = first[v]
            x = surface_points[v]
            notes.append(f"sites.points[{a}] = {list(points[a])} snaps to the same surface vertex {v} "
                         f"({x[0]:.4g}, {x[1]:.4g}, {x[2]:.4g}) as sites.points[{b}] = {list(points[b])}")
        else:
            first[v] = a
            keep.append(a)
    if notes:
        warnings.warn("; ".join(notes) + f"; each vertex is acquired once ({len(keep)} acquisition points "
                      f"from {len(ids)} given)", DuplicateSiteWarning, stacklevel=3)
    return np.asarray(keep, dtype=np.int64)


# -- internals --------------------------------------------------------------------------


def _kmeans(Y: np.ndarray, k: int, seed: int):
    from sklearn.cluster import KMeans
    from threadpoolctl import threadpool_limits

    # One thread: these problems are small, and OpenMP threads competing with other work
    # on the machine made the same fit ~70x slower (measured by the segmentation experiment).
    with threadpool_limits(limits=1):
        km = KMeans(n_clusters=k, n_init=N_INIT, random_state=seed).fit(Y)
    return km.labels_.astype(np.int64), km.cluster_centers_.astype(np.float64), float(km.inertia_)


def _silhouette(Y: np.ndarray, labels: np.ndarray, seed: int) -> float:
    from sklearn.metrics import silhouette_score

    if len(np.unique(labels)) < 2:
        return float("nan")
    sample = SILHOUETTE_SAMPLE if Y.shape[0] > SILHOUETTE_SAMPLE else None
    return float(silhouette_score(Y, labels, sample_size=sample, random_state=seed))


def _elbow_scores(inertias: dict) -> dict:
    ks = sorted(inertias)
    if len(ks) < 3:
        return {k: 0.0 for k in ks}
    I = np.array([inertias[k] for k in ks])
    top, bottom = I[0], I.min()
    if top - bottom <= 0:
        return {k: 0.0 for k in ks}
    x = (np.array(ks) - ks[0]) / (ks[-1] - ks[0])
    y = (I - bottom) / (top - bottom)
    d = (1.0 - x) - y
    return {k: float(v) for k, v in zip(ks, d)}


def _relabel(labels: np.ndarray, centroids: np.ndarray):
    """Regions renumbered: largest first; equal sizes by the centroids' components from the
    last, larger first, components within TIE_RTOL of the centroids' largest magnitude
    counting as equal (mirror-symmetric regions; docs/METHOD.md §5.7); the k-means' own
    order last."""
    k = centroids.shape[0]
    sizes = np.bincount(labels, minlength=k)
    tol = TIE_RTOL * float(np.abs(centroids).max(initial=0.0))

    def before(r: int, t: int) -> int:
        if sizes[r] != sizes[t]:
            return -1 if sizes[r] > sizes[t] else 1
        for a, b in zip(centroids[r][::-1], centroids[t][::-1]):
            if abs(a - b) > tol:
                return -1 if a > b else 1
        return -1 if r < t else (1 if r > t else 0)

    order = sorted(range(k), key=functools.cmp_to_key(before))
    new = np.empty(k, dtype=np.int64)
    new[order] = np.arange(k)
    return new[labels], centroids[order]


def _nearest_to_centroids(Y, labels, centroids, mask, per_region: int = 1, seed: int = 0):
    """Acquisition vertices: per region the allowed vertex nearest its centroid (in d_rho), or
    with ``per_region = n > 1`` the allowed vertices nearest the centroids of a k-means with n
    clusters of the region's allowed vertices (seeded; largest sub-cluster first), so that the
    points cover the region's spread of site descriptors (distances to edges, thicknesses)."""
    ids, skipped = [], []
    scale = float(np.abs(Y).max(initial=0.0))
    for r in range(centroids.shape[0]):
        cand = np.flatnonzero((labels == r) & mask)
        if cand.size == 0:
            skipped.append(r)
            continue
        n = min(per_region, len(np.unique(np.round(Y[cand], 12), axis=0)))
        if n <= 1:  # ties: the lowest vertex index (first_nearest)
            d2 = ((Y[cand] - centroids[r]) ** 2).sum(1)
            ids.append(int(cand[first_nearest(d2, scale)]))
            continue
        sub, sub_centroids, _ = _kmeans(Y[cand], n, seed)
        for c in np.argsort(-np.bincount(sub, minlength=n), kind="stable"):
            mine = cand[sub == c]
            d2 = ((Y[mine] - sub_centroids[c]) ** 2).sum(1)
            ids.append(int(mine[first_nearest(d2, scale)]))
    return np.asarray(ids, dtype=np.int64), skipped


def _allowed(P: np.ndarray, sites_cfg, allowed) -> np.ndarray:
    S = P.shape[0]
    restrict = sites_cfg.restrict
    if allowed is None:
        if restrict.group is not None:
            raise ValueError(f"sites.restrict.group = {restrict.group!r} needs the group's vertices: pass "
                             "allowed (a bool mask of shape (S,)) to segment_sites")
        mask = np.ones(S, dtype=bool)
    else:
        mask = np.asarray(allowed)
        if mask.dtype != np.bool_ or mask.shape != (S,):
            raise ValueError(f"allowed: expected a bool array of shape ({S},), got dtype {mask.dtype}, shape "
                             f"{mask.shape}")
        mask = mask.copy()
    if restrict.box is not None:
        lo, hi = np.asarray(restrict.box, dtype=np.float64)
        mask &= np.all((P >= lo) & (P <= hi), axis=1)
    return mask


def region_site_spread(record) -> float | None:
    """Median site distance from each region's vertices to its acquisition point.

    d_rho(v_s, v_a(s)) over the surface vertices s of regions that have an acquisition
    point a(s) (in-frame site vectors of an ObjectRecord): how far, in descriptor space, a
    contact in a region is from the example site it reuses. None when the record has no
    segmentation.
    """
    V, labels, acq = record.site_vectors, record.labels, record.acquisition_vertices
    if V is None or labels is None or acq is None or len(acq) == 0:
        return None
    dists = []
    for a in np.asarray(acq, dtype=np.int64):
        members = labels == labels[a]
        dists.append(np.linalg.norm(V[members] - V[a], axis=1))
    d = np.concatenate(dists)
    return float(np.median(d)) if d.size else None


def apply_transfer_floor(fit: dict, record) -> tuple[dict, float | None]:
    """KernelWidths keywords with sigma_rho's grid floored at :func:`region_site_spread`.

    ``fit`` holds the [fit] keys; ``transfer_floor`` (default True) is removed from it.
    Returns the keywords and the floor applied (None when none was).
    """
    fit = dict(fit)
    if not fit.pop("transfer_floor", True) or record is None:
        return fit, None
    spread = region_site_spread(record)
    lo, hi = fit.get("sigma_rho", (1e-3, 1e1))
    if spread is None or spread <= lo:
        return fit, None
    fit["sigma_rho"] = (spread, max(hi, 10.0 * spread))
    return fit, spread
