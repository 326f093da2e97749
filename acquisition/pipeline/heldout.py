"""The held-out yardstick: enrichment at contacts no example saw, against direct fine solves.

The product is the predicted detail. This module measures it the way a user would:

1. :func:`draw_contacts` draws contact points at random positions on the up-facing face
   and inside the scene's acquisition regions (uniform in area over the coarse surface
   triangles that may be acquired, with most of their corners in the region; not snapped
   to vertices), each with one
   pattern of the scene and a load drawn from that pattern's range (a press depth uniform
   in [min, max] of its depths; a shear's drag uniform in its drags' range, its direction
   uniform in angle). Seeded: the same seed gives the same contacts.
2. :func:`heldout_task` turns a contact into an acquisition :class:`~.task.Task`, so its
   fine solve (the truth) is the pipeline's own (:func:`~.task.solve_task_fine`, cached).
3. :class:`Yardstick` predicts each contact the way a simulator would -- the run-time coarse
   state from the stand-in simulator under the model's coupling, ``bind`` on a render
   surface, ``enrich`` with the tool and its motion -- and compares the enriched surface with the fine
   surface at the same material points (:func:`fine_at_points`) over the stamp area:

       ratio = rms |s + e - s_fine| / rms |s - s_fine|

   (s the coarse surface, e the offsets; 0 is perfect, 1 is no better than the coarse
   surface, above 1 worse), the absolute error (length), the *oracle* (the best ratio any
   single stored stamp reaches in the query's frame), the largest penetration of the
   enriched surface into the tool before and after ``enrich`` projects it out; the
   experiment adds the *in-database* ratio (the contact turned into an example by the
   acquisition's own path, its stamp predicted in stamp space).
4. :func:`phase_sensitivity` measures how much a coupling's coarse state and detail change
   when the same press moves by a fraction of the coarse spacing.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ddenrich.runtime import (
    CoarseSurface,
    Enricher,
    border_taper,
    closest_on_triangles,
    log_weights,
    sample_stamp,
    width_coefficient,
)

from .._rows import index_of_rows
from ..coarse.native_contact import NATIVE_RULES, native_state
from ..scene.config import PatternConfig, SceneConfig
from ..scene.patterns import tangent_frame
from .task import Task, coarse_counterparts, vertex_to_quadrature

__all__ = ["Contact", "draw_contacts", "heldout_task", "fine_at_points", "surface_values_at",
           "phase_sensitivity", "Yardstick", "stamp_area"]


@dataclass(frozen=True)
class Contact:
    """A held-out contact: where, which pattern, which load.

    ``point``/``normal`` on the coarse surface (the normal interpolated over its triangle),
    ``region`` its acquisition region, ``pattern`` the scene pattern with the drawn load
    (a press with one depth, or a shear with one drag and ``directions = 1``), ``axis`` the
    drag direction's reference (the shear is along ``axis`` projected on the tangent plane),
    ``load`` the drawn values, ``index`` its number in the draw, ``top`` whether it was drawn
    on the up-facing face.
    """

    index: int
    region: int
    point: tuple
    normal: tuple
    axis: tuple
    pattern: PatternConfig
    pattern_index: int
    load: dict
    top: bool = False

    @property
    def kind(self) -> str:
        return self.pattern.kind


def _allowed_triangles(record, cfg: SceneConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Coarse surface triangles whose corners may all be acquired, their region (-1: mixed)
    and their corners' majority region."""
    tri = record.surface_triangles
    P = record.surface_points
    ok = np.ones(len(P), dtype=bool)
    on_support = record.attrs.get("on_support")
    if on_support is not None:
        ok &= ~np.asarray(on_support, dtype=bool)
    box = cfg.sites.restrict.box
    if box is not None:
        lo, hi = np.asarray(box[0]), np.asarray(box[1])
        ok &= ((P >= lo) & (P <= hi)).all(axis=1)
    labels = np.asarray(record.labels)
    lab = labels[tri]
    same = (lab == lab[:, :1]).all(axis=1)
    majority = np.where(lab[:, 1] == lab[:, 2], lab[:, 1], lab[:, 0])
    allowed = ok[tri].all(axis=1)
    return np.flatnonzero(allowed), np.where(same, lab[:, 0], -1)[allowed], majority[allowed]


#: How held-out loads are drawn (:func:`draw_contacts`): "range" from the patterns' acquired
#: ranges (yardstick v1); "zero" from first touch (v2: shallow, in-range and beyond).
LOAD_DRAWS = ("range", "zero")
#: v2 loads: a press records a shallow depth in SHALLOW x its smallest acquired depth and one
#: in [SHALLOW[1] x smallest, BEYOND x largest]; a shear presses to DEPTH_SPREAD x its depth
#: and drags DRAG_SPREAD x its largest drag, in a uniform direction.
SHALLOW = (0.1, 0.5)
BEYOND = 1.2
DEPTH_SPREAD = (0.5, 1.5)
DRAG_SPREAD = (0.1, BEYOND)


def _drawn_pattern(pattern: PatternConfig, rng, loads: str = "range") -> tuple[PatternConfig, dict, float]:
    """The pattern with its load(s) drawn (``loads``: :data:`LOAD_DRAWS`); returns (pattern, load, angle).

    "range": a press depth uniform in [min, max] of its depths; a drag uniform in its drags'
    range at the pattern's depth. "zero": a press records two depths, one shallow (uniform in
    :data:`SHALLOW` x the smallest acquired depth) and one uniform in [SHALLOW[1] x smallest,
    BEYOND x largest]; a shear presses to a depth uniform in :data:`DEPTH_SPREAD` x its depth,
    then drags a length uniform in :data:`DRAG_SPREAD` x its largest drag. Directions are
    uniform in angle.
    """
    if loads not in LOAD_DRAWS:
        raise ValueError(f"loads: expected one of {list(LOAD_DRAWS)}, got {loads!r}")
    p = pattern.params
    if pattern.kind == "shear":
        if loads == "zero":
            depth = float(p.depth * rng.uniform(*DEPTH_SPREAD))
            drag = float(max(p.drags) * rng.uniform(*DRAG_SPREAD))
        else:
            depth, drag = float(p.depth), float(rng.uniform(min(p.drags), max(p.drags)))
        angle = float(rng.uniform(0.0, 2.0 * np.pi))
        params = dataclasses.replace(p, depth=depth, drags=(drag,), directions=1)
        return dataclasses.replace(pattern, params=params), {"depth": depth, "drag": drag,
                                                             "angle": angle}, angle
    lo, hi = min(p.depths), max(p.depths)
    if loads == "zero":
        depths = tuple(sorted((float(lo * rng.uniform(*SHALLOW)), float(rng.uniform(SHALLOW[1] * lo,
                                                                                    BEYOND * hi)))))
        load = {"depths": list(depths)}
    else:
        depths = (float(rng.uniform(lo, hi)),)
        load = {"depth": depths[0]}
    return dataclasses.replace(pattern, params=dataclasses.replace(p, depths=depths)), load, 0.0


#: A coarse surface triangle is on the up-facing face when its corners' normals have n_z above this.
UP_FACING = 0.99


def draw_contacts(record, cfg: SceneConfig, counts, *, top: int = 0, seed: int = 0, patterns=None,
                  loads: str = "range", exclude=None, exclude_radius: float = 0.0) -> list[Contact]:
    """Held-out contacts inside the acquisition regions (module docstring, step 1).

    Parameters
    ----------
    record : ObjectRecord
        The scene's object (coarse surface, region labels, ``on_support``).
    cfg : SceneConfig
    counts : int or dict of int to int
        Contacts per region (a dict: region -> count; regions not in it get none), drawn on
        the triangles with at least two corners in the region.
    top : int
        Contacts on the up-facing flat face (triangles whose corner normals all have
        ``n_z > UP_FACING``), whatever their region (``region`` is the corners' majority),
        drawn first.
    seed : int
        Seed of ``numpy.random.default_rng``.
    patterns : sequence of int, optional
        Indices of ``cfg.patterns`` to use (cycled over the contacts); default all.
    loads : {"range", "zero"}
        How the loads are drawn (:func:`_drawn_pattern`).
    exclude : array_like of shape (K, 3), optional
        Points no contact may come within ``exclude_radius`` of (the acquisition points:
        a held-out contact is then never a near-copy of an example); a draw that lands
        closer is drawn again (up to 1000 times, then a ValueError).
    exclude_radius : float

    Returns
    -------
    list of Contact
        In draw order; ``index`` numbers them.
    """
    rng = np.random.default_rng(seed)
    if record.labels is None:
        raise ValueError("record: the object has no segmentation (run `ddenrich segment` first)")
    tris, _, majority = _allowed_triangles(record, cfg)
    P, N, T = record.surface_points, record.surface_normals, record.surface_triangles
    surface = CoarseSurface(P, N, T)
    k = int(np.max(record.labels)) + 1
    want = ({r: int(counts) for r in range(k)} if not isinstance(counts, dict)
            else {int(r): int(c) for r, c in counts.items()})
    order = list(range(len(cfg.patterns))) if patterns is None else [int(i) for i in patterns]
    if not order:
        raise ValueError("patterns: expected at least one pattern index, got none")
    up = (N[T[tris]][:, :, 2] > UP_FACING).all(axis=1)
    far = (None if exclude is None or exclude_radius <= 0 else np.asarray(exclude,
                                                                          dtype=np.float64).reshape(-1, 3))
    groups = [("the up-facing face", tris[up], majority[up], int(top))] if top else []
    groups += [(f"region {r}", tris[majority == r], np.full(int((majority == r).sum()), r), want[r])
               for r in sorted(want)]
    out = []
    for what, mine, labels_of, count in groups:
        if count <= 0:
            continue
        if mine.size == 0:
            raise ValueError(f"{what}: no coarse surface triangle lies inside it and may be acquired "
                             f"(sites.restrict, the support); draw no contacts there")
        a, b, c = (P[T[mine, j]] for j in range(3))
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        for j in range(count):
            for attempt in range(1000):
                pick = int(rng.choice(len(mine), p=area / area.sum()))
                t, region = mine[pick], int(labels_of[pick])
                r1, r2 = np.sqrt(rng.random()), rng.random()
                lam = np.array([1.0 - r1, r1 * (1.0 - r2), r1 * r2])
                q, n, _, _ = surface.locate(lam @ P[T[t]])
                if far is None or np.min(np.sum((far - q) ** 2, axis=1)) >= exclude_radius ** 2:
                    break
            else:
                raise ValueError(f"exclude_radius: no point of {what} lies {exclude_radius:g} or farther "
                                 "from every excluded point in 1000 draws; use a smaller radius")
            pi = order[len(out) % len(order)]
            pattern, load, angle = _drawn_pattern(cfg.patterns[pi], rng, loads)
            bx, by, _ = tangent_frame(n)
            axis = np.cos(angle) * bx + np.sin(angle) * by
            out.append(Contact(index=len(out), region=region, point=tuple(map(float, q)),
                               normal=tuple(map(float, n)), axis=tuple(map(float, axis)), pattern=pattern,
                               pattern_index=pi, load=load, top=what == "the up-facing face"))
    return out


def heldout_task(contact: Contact, object_name: str) -> Task:
    """The acquisition task that solves a held-out contact directly (its keys name it ``heldout``;
    a press that records several depths has one key per depth, ``.../d<j>``)."""
    key = f"{object_name}/heldout/c{contact.index:03d}/p{contact.pattern_index}-{contact.kind}"
    if contact.kind == "shear":
        keys = (key,)
        loads = ({"direction_index": 0, "drag": contact.load["drag"], "depth": contact.load["depth"]},)
    else:
        depths = contact.pattern.params.depths
        keys = (key,) if len(depths) == 1 else tuple(f"{key}/d{j}" for j in range(len(depths)))
        loads = tuple({"depth": float(d)} for d in depths)
    return Task(index=contact.index, site=-1, vertex=-1, point=contact.point, normal=contact.normal,
                axis=contact.axis, pattern_index=contact.pattern_index, kind=contact.kind, keys=keys,
                loads=loads, pattern=contact.pattern)


def surface_values_at(surface_points, surface_triangles, values, points, *,
                      radius: float | None = None) -> np.ndarray:
    """A field (S, k) on a triangulated surface at query points: the barycentric combination on
    each point's closest triangle (exact for fields linear on the surface). ``radius``: only
    triangles whose centre lies within ``radius`` of the points' bounding box are searched."""
    X, T = np.asarray(surface_points), np.asarray(surface_triangles)
    v = np.asarray(values)
    tris = np.arange(len(T))
    points = np.asarray(points, dtype=np.float64)
    if radius is not None and len(points):
        lo, hi = points.min(axis=0) - radius, points.max(axis=0) + radius
        centres = X[T].mean(axis=1)
        tris = np.flatnonzero(((centres >= lo) & (centres <= hi)).all(axis=1))
    a, b, c = (X[T[tris, j]] for j in range(3))
    out = np.empty((len(points),) + v.shape[1:])
    for i, p in enumerate(points):
        d2, bary = closest_on_triangles(p, a, b, c)
        k = int(np.argmin(d2))
        out[i] = bary[k] @ v[T[tris[k]]]
    return out


def fine_at_points(fine, points: np.ndarray, *, near=None, radius: float | None = None) -> np.ndarray:
    """The fine displacement of one recorded step at material points (closest point on the fine surface).

    Each point is projected onto the closest triangle of the fine surface (rest
    configuration) and the fine displacement there is the barycentric combination of the
    triangle's vertex values (exact for fields linear on the surface).

    Parameters
    ----------
    fine : FineResult
    points : ndarray of shape (K, 3)
    near : int
        The recorded step (index into ``fine.steps``).
    radius : float, optional
        Only fine triangles within ``radius`` of the points' bounding box are searched.

    Returns
    -------
    ndarray of shape (K, 3)
    """
    u = np.asarray(fine.steps[0 if near is None else near]["displacement"])
    return surface_values_at(fine.surface_points, fine.surface_triangles, u, points, radius=radius)


def phase_sensitivity(cfg, contacts, fines, variants, model_of, *, radius: float) -> list[list]:
    """How much the coarse state and the detail change when the same press moves by a fraction
    of the coarse spacing (the coupling's phase sensitivity).

    Parameters
    ----------
    cfg : SceneConfig
        The scene (its first recorded loads are compared).
    contacts : list of ndarray (3,)
        The press points, the first the reference (e.g. shifted by 0, 1/4, 1/2 spacing).
    fines : list of FineResult
        Their fine solves (the same pattern and loads).
    variants : list of (name, SceneConfig)
        The couplings to compare.
    model_of : callable
        ``model_of(cfg)`` -> the CoarseModel of that variant.
    radius : float
        The comparison grid: 21 x 21 points on the tangent plane within ``radius`` of each
        contact, so that the fields are compared relative to the contact.

    Returns
    -------
    list of rows [variant, load, shift index, relative change of u_coarse, of the detail]:
    ``rms(f_shift - f_0) / rms(f_0)`` over the grid.
    """
    g = np.linspace(-radius, radius, 21)
    rows = []
    for name, vcfg in variants:
        model = model_of(vcfg)
        fields = []
        for p, fine in zip(contacts, fines):
            grid = np.asarray(p)[None, :] + np.array([[a, b, 0.0] for a in g for b in g])
            states = coarse_counterparts(fine, vcfg, model)
            per_load = []
            for st, cs in zip(fine.steps, states):
                uc = surface_values_at(fine.surface_points, fine.surface_triangles, cs.surface_displacement,
                                       grid, radius=0.25 * radius)
                uf = surface_values_at(fine.surface_points, fine.surface_triangles, st["displacement"], grid,
                                       radius=0.25 * radius)
                per_load.append((uc, uf - uc, st["params"]))
            fields.append(per_load)
        for j, (uc0, d0, params) in enumerate(fields[0]):
            for k in range(1, len(fields)):
                uc, d, _ = fields[k][j]
                rows.append([name, ", ".join(f"{a} {b:.3g}" for a, b in params.items()
                                             if isinstance(b, float)), k,
                             _rms(uc - uc0) / _rms(uc0), _rms(d - d0) / _rms(d0)])
    return rows


def stamp_area(surface_points, surface_normals, contact, frame, radius: float) -> np.ndarray:
    """The render vertices a stamp covers: ``|b_x.(x-p)|, |b_y.(x-p)|, |b_z.(x-p)| <= R``, same side."""
    local = (np.asarray(surface_points) - np.asarray(contact)) @ np.asarray(frame)
    return ((np.abs(local) <= radius).all(axis=1)
            & (np.asarray(surface_normals) @ np.asarray(frame)[:, 2] > 1e-6))


def _rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.einsum("ij,ij->i", v, v)))) if len(v) else 0.0


class Yardstick:
    """Predict held-out contacts through the simulator's path and score them (module docstring).

    Parameters
    ----------
    enricher : Enricher
        The fitted model under test (its ``coupling`` drives the stand-in simulator).
    record : ObjectRecord
        The object the model is bound to (quadrature, coarse surface).
    tets : ndarray of shape (C, 4)
        The coarse mesh's cells (the quadrature rule's vertex-to-point map).
    simulator : CoarseSimulator
        The stand-in simulator on the scene's coarse mesh, with ``enricher.coupling``.
    render : RenderSurface
        The surface that gets the offsets (``render.subdivide_surface`` of the coarse surface).
    rule : str
        ``descriptors.quadrature``.
    baselines : sequence of str
        The simulator's own contacts to score the coarse surface of besides the coupling's
        (:data:`~ddenrich.acquisition.coarse.native_contact.NATIVE_RULES`; none by default).
    """

    def __init__(self, enricher: Enricher, record, tets, simulator, render, rule: str = "vertex",
                 baselines=()):
        for b in baselines:
            if b not in NATIVE_RULES:
                raise ValueError(f"baselines: expected rules of {list(NATIVE_RULES)}, got {b!r}")
        self.baselines = tuple(baselines)
        self.enricher = enricher
        self.record = record
        self.tets = tets
        self.sim = simulator
        self.render = render
        self.rule = rule
        self.bound = enricher.bind(record.points, record.volumes, render.points, render.normals,
                                   render.triangles)
        self.surface_nodes = index_of_rows(simulator.vertex_points, record.surface_points,
                                           "coarse surface vertices")
        self.radius = enricher.stamp_radius
        self._stamps = None

    def _example_stamps(self):
        """The stored example stamps and masks (for the oracle), read once."""
        if self._stamps is None:
            m = self.enricher.model
            if m.blend == "shepard":
                self._stamps = (m.coefficients, m.masks)
            else:  # the folded coefficients are not stamps: rebuild them, Psi = (Phi + lambda I) C
                drho2, du2 = m.keys.pairwise_sq_distances()
                phi = np.exp(log_weights(drho2, du2, width_coefficient(m.sigma_rho),
                                         width_coefficient(m.sigma_u)))
                A = phi + m.regularization * np.eye(m.n)
                self._stamps = ((A @ m.coefficients.reshape(m.n, -1)).reshape(m.coefficients.shape), m.masks)
        return self._stamps

    def coarse_state(self, point, motion):
        """(u at the quadrature points (M, 3), u at the render points (R, 3)) of the stand-in simulator."""
        u_nodes = self.sim.apply(point, motion)
        u_q = vertex_to_quadrature(u_nodes, self.tets, self.rule)
        return u_q, self.render.interpolate(u_nodes[self.surface_nodes])

    def native_surface(self, rule: str, point, normal, motion) -> np.ndarray:
        """The render surface's displacement (R, 3) under the simulator's own contact ``rule``."""
        u_nodes = native_state(self.sim.model, rule, point, normal, motion, self.sim.radius)
        return self.render.interpolate(u_nodes[self.surface_nodes])

    def score(self, fine, step: int = 0, *, oracle: bool = True, fresh: bool = True) -> dict:
        """Scores of one recorded step of a held-out fine solve (see the module docstring).

        ``fresh``: forget the previous frames first (``BoundEnricher.reset``: each contact
        on its own); False continues them (a release after the press).

        Returns a dict: ``ratio``, ``error`` (rms |s + e - s_fine|), ``coarse_error``
        (rms |s - s_fine|), ``improved`` (ratio < 1), ``oracle`` (best single-stamp
        ratio), ``penetration_before`` / ``_after``, ``vertices`` (in the stamp area),
        ``largest_weight``, ``frame_rule``, ``load_scale``; per baseline rule b
        ``native_error_<b>`` (rms |s_b - s_fine| of the simulator's own contact on the
        same area); and for figures the arrays ``offsets``, ``coarse``, ``truth``, ``area``,
        the ``frame`` and the ``contact_point`` (3,) on the coarse surface.
        """
        if fresh:
            self.bound.reset()
        st = fine.steps[step]
        motion = fine.motion(step)
        p = np.asarray(fine.point)
        u_q, u_s = self.coarse_state(p, motion)
        res = self.bound.enrich(p, u_q, surface_displacement=u_s, tool=(np.asarray(st["centre"]),
                                                                        fine.radius),
                                motion=motion)
        area = stamp_area(self.render.points, self.render.normals, res.contact_point, res.frame, self.radius)
        idx = np.flatnonzero(area)
        truth = fine_at_points(fine, self.render.points[idx], near=step, radius=0.25 * self.radius)
        coarse_err = u_s[idx] - truth
        enriched_err = coarse_err + res.offsets[idx]
        c_rms, e_rms = _rms(coarse_err), _rms(enriched_err)
        out = {"ratio": e_rms / c_rms if c_rms > 0 else float("nan"), "error": e_rms, "coarse_error": c_rms,
               "vertices": int(len(idx)), "penetration_before": res.penetration_before,
               "penetration_after": res.penetration_after, "frame_rule": res.rule,
               "largest_weight": float(np.max(res.weights)) if np.size(res.weights) else float("nan"),
               "load_scale": float(res.load_scale)}
        for rule in self.baselines:
            native = self.native_surface(rule, p, fine.normal, motion)
            out[f"native_error_{rule}"] = _rms(native[idx] - truth)
        out["improved"] = bool(out["ratio"] < 1.0)
        if oracle:
            out["oracle"] = self._oracle(res, idx, coarse_err, u_s)
        full_truth = np.full_like(u_s, np.nan)
        full_truth[idx] = truth
        out.update(offsets=res.offsets, coarse=u_s, truth=full_truth, area=area, frame=res.frame,
                   contact_point=res.contact_point, rotation=res.rotation, weights=res.weights, site=res.site,
                   deformation=res.deformation)
        return out

    def stamp_error(self, sc: dict, stamp: np.ndarray, mask=None, *, angle: float = 0.0, frame=None) -> float:
        """rms |s + e - s_fine| over a scored contact's stamp area when the offsets are one
        detail stamp (local components, G x G x 3) looked up the runtime's way: in the
        contact's frame (or ``frame``), turned by ``angle`` (rad) about b_z, co-rotated by the
        contact's R_p, with the depth taper; no projection out of the tool.

        ``sc``: what :meth:`score` returned for the contact. A stamp turned by theta is
        ``Rz(theta) Psi(Rz(-theta) xi)`` (xi the stamp coordinates).
        """
        B = np.asarray(sc["frame"] if frame is None else frame)
        area = np.flatnonzero(sc["area"])
        local = (self.render.points[area] - sc["contact_point"]) @ B
        c, s = np.cos(angle), np.sin(angle)
        turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        xi = local[:, :2] @ turn[:2, :2]  # Rz(-theta) xi, as rows
        psi = sample_stamp(stamp, self.radius, xi, mask=mask) @ turn.T
        taper = self.enricher.model.descriptor.get("taper", 0.2)
        e = border_taper(local[:, 2], self.radius,
                         taper)[:, None] * (psi @ (np.asarray(sc["rotation"]) @ B).T)
        return _rms(sc["coarse"][area] - sc["truth"][area] + e)

    def _oracle(self, res, idx, coarse_err, u_s) -> float:
        """The best ratio a single stored stamp reaches at this contact, in the query's frame."""
        stamps, masks = self._example_stamps()
        local = (self.render.points[idx] - res.contact_point) @ res.frame
        RB = res.rotation @ res.frame
        c_rms = _rms(coarse_err)
        fine_kind = self.enricher.stamp_kind == "fine"

        taper = self.enricher.model.descriptor.get("taper", 0.2)
        W = border_taper(local[:, 0], self.radius, taper) * border_taper(local[:, 1], self.radius, taper)
        depth = border_taper(local[:, 2], self.radius, taper)[:, None]  # the runtime's depth taper
        best = np.inf
        for j in range(len(stamps)):
            psi = sample_stamp(stamps[j], self.radius, local[:, :2], mask=masks[j] if not fine_kind else None)
            e = psi @ RB.T
            if fine_kind:
                share = np.repeat(masks[j][..., None], 3, axis=2).astype(np.float64)
                m = sample_stamp(share, self.radius, local[:, :2])[:, 0]
                e = e - (W * m)[:, None] * u_s[idx]
            e = depth * e
            best = min(best, _rms(coarse_err + e) / c_rms if c_rms > 0 else np.inf)
        return float(best)
