"""A fitted model bound to one object, and the per-frame path: :class:`BoundEnricher`,
:class:`EnrichResult` (built by :meth:`ddenrich.runtime.Enricher.bind`).

Per contact point p (docs/METHOD.md §5-§8):

1. p is projected onto the closest surface triangle (barycentric coordinates lambda); the
   site descriptor and the normal there are the barycentric blends of the ones
   precomputed at the triangle's vertices at bind time (continuous in p). Without
   triangles the nearest vertex's are used (piecewise constant in p).
2. The deformation descriptor at p is computed from the window points (precomputed per
   grid cell of the surface vertices: every material point that can be within
   ``cutoff h`` of a contact near a vertex of the cell) with
   ``ddenrich.descriptors.prepare_window(...).descriptor(u)``.
3. ``B = stamping_frame(normal, site, deformation)``; both descriptors are written in B and
   weighed against the examples (:meth:`Enricher.weights`).
4. Every surface vertex x near p on the contacted side (``n(x) . b_z > 1e-6``,
   ``|b_z . (x - p)| <= R``; the same rules as the acquisition's stamps) with stamp
   coordinates ``(phi, varphi) = (b_x . (x - p), b_y . (x - p))`` in ``[-R, R]^2`` gets

       e(x) = s w(z) R_p B Psi(phi, varphi)     (docs/METHOD.md §8.3, with the rotation R_p)

   with s the load scale (docs/METHOD.md §7.7) and w(z) the depth taper of z = b_z . (x - p)
   (``border_taper`` with the stamp's taper band: 1 down to (1 - taper) R below the tangent
   plane, 0 at R), so that a vertex of a curved surface entering the stamp's depth range
   as the contact slides does not switch its offset on at once.

   where Psi is the blended stamp (bilinear lookup) and ``R_p`` the proper rotation of the
   moving-least-squares fit at p (``rotation="mls"``, the default) or I (``"none"``, the
   paper's e = B Psi). With "mls" the offsets turn with the object: a rigidly rotated
   coarse state gives rotated offsets, because the descriptors, hence Psi, are invariant.
   The stamps store ``B_i^T R_i^T d_i`` (R_i: the MLS rotation of the example's own coarse
   state at p_i; docs/INTERFACES.md "Stamps"), so at an example's own state e = d_i.
5. Several contacts: their offsets are summed.

With a ``tool`` the enriched surface is then projected out of the sphere
(:func:`_push_out_of_sphere`); a model of frame mode "blend" keeps each contact's previous
b_x where no rule is confident (``coherent``, :meth:`BoundEnricher.reset`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

import ddenrich.descriptors as descriptors
from ddenrich.descriptors import (
    FRAME_RULES,
    TIE_RTOL,
    WindowSet,
    as_positive_float,
    as_real_array,
    blended_frame,
    first_nearest,
    site_descriptor,
)

from . import _compiled
from ._bound_checks import (
    check_contacts,
    check_displacement,
    check_surface_on_material,
    check_tool,
    check_triangles,
    check_volumes,
    extreme_vertices,
)
from ._errors import ContactError, NotFittedError
from ._model import _check_choice
from ._stamps import bilinear_corners, border_taper
from ._surface import (
    CellLists,
    Csr,
    TriangleGeometry,
    coordinate_scale,
    match_rows,
    two_ring_triangles,
    vertex_triangles,
)

if TYPE_CHECKING:
    from ._enricher import Enricher

__all__ = ["BoundEnricher", "EnrichResult", "ROTATIONS"]


#: A vertex is on the contacted side when n(x) . b_z exceeds this (not 0: walls exactly
#: perpendicular to the contact plane must not flip in and out with rounding).
SAME_SIDE = 1e-6
#: How offsets follow the coarse rotation at the contact (module docstring, step 4).
ROTATIONS = ("mls", "none")


@dataclass(frozen=True, eq=False)
class EnrichResult:
    """The outcome of one :meth:`BoundEnricher.enrich` call.

    Attributes
    ----------
    offsets : ndarray of shape (S, 3)
        The enrichment e at every bound surface vertex (world components, length), summed
        over the contacts; 0 away from them. The enriched surface is ``s + offsets``.
    weights : ndarray of shape (N,) or (C, N)
        The blend weights of each contact (what :meth:`Enricher.weights` returns).
    frame : ndarray of shape (3, 3) or (C, 3, 3)
        The stamping frame B of each contact (rest configuration, columns b_x b_y b_z).
    rotation : ndarray of shape (3, 3) or (C, 3, 3)
        The rotation applied to the offsets (R_p, or I for rotation="none").
    rule : str or tuple of str
        Which rule chose b_x ("site", "deformation", "reference").
    contact_point : ndarray of shape (3,) or (C, 3)
        The contact projected onto the surface (rest configuration).
    contact_vertex : int or ndarray of int of shape (C,)
        The surface vertex nearest to it.
    vertices : ndarray of int
        Indices of the surface vertices that received an offset (any contact).
    inverted : bool or ndarray of bool of shape (C,)
        The coarse deformation gradient at the contact has det F <= 0.
    site, deformation : ndarray of shape (D,) or (C, D)
        The query descriptors, written in ``frame``.
    penetration_before, penetration_after : float or None
        With a ``tool``: the largest depth of an enriched surface vertex inside the tool
        before and after the enriched surface was projected out of it (length).
    load_scale : float or ndarray of shape (C,)
        The factor the blended stamp was multiplied by (:meth:`BlendModel.load_scale`; 1 for
        a model without load scaling, 0 at rest).
    """

    offsets: np.ndarray
    weights: np.ndarray
    frame: np.ndarray
    rotation: np.ndarray
    rule: object
    contact_point: np.ndarray
    contact_vertex: object
    vertices: np.ndarray
    inverted: object
    site: np.ndarray
    deformation: np.ndarray
    penetration_before: float | None = None
    penetration_after: float | None = None
    load_scale: object = 1.0


class BoundEnricher:
    """An :class:`Enricher` bound to one object (built by :meth:`Enricher.bind`).

    Attributes
    ----------
    enricher : Enricher
    n_points, n_surface : int
        M and S.
    reach : float
        Largest distance from a contact to its nearest vertex that is accepted (the
        longest surface edge, or the largest nearest-neighbour spacing without triangles).
    window : CellLists
        ``window.row(v)``: the material points within ``cutoff h + reach`` of the cell (edge
        h/2) of surface vertex v.
    stamp_neighbours : CellLists
        ``stamp_neighbours.row(v)``: the surface vertices within ``sqrt(3) R + reach`` of
        the cell (edge R/4) of vertex v.
    site_world : ndarray of shape (S, D_rho)
        Site descriptors at the surface vertices, world frame.
    """

    def __init__(self, enricher: Enricher, points, volumes, surface_points, surface_normals,
                 surface_triangles=None, *, density=None, rotation: str = "mls", fast: bool = True,
                 coherent: bool = True):
        model = enricher.model
        if model.h is None:
            raise NotFittedError("enricher: the model does not know the descriptors' window h "
                                 "(built from arrays without h=...); bind needs it")
        self.enricher = enricher
        self.model = model
        self.rotation_mode = _check_choice(rotation, ROTATIONS, "rotation")
        self.fast = bool(fast)
        X = as_real_array(points, "points", (None, 3))
        M = X.shape[0]
        if M == 0:
            raise ValueError("points: expected at least one material point, got shape (0, 3)")
        V = as_real_array(volumes, "volumes", (M,))
        if (V < 0).any():
            raise ValueError(f"volumes: expected non-negative volumes, got min {V.min():g}")
        check_volumes(V)
        P = as_real_array(surface_points, "surface_points", (None, 3))
        S = P.shape[0]
        if S == 0:
            raise ValueError("surface_points: expected at least one surface vertex, got shape (0, 3)")
        Nrm = as_real_array(surface_normals, "surface_normals", (S, 3))
        length = np.linalg.norm(Nrm, axis=1)
        if (length <= 0).any():
            raise ValueError(f"surface_normals: expected non-zero normals, got a zero normal at vertex "
                             f"{int(np.flatnonzero(length <= 0)[0])}")
        Nrm = Nrm / length[:, None]
        self.points, self.volumes, self.surface_points, self.surface_normals = X, V, P, Nrm
        self._scale = coordinate_scale(P)  # of the nearest-vertex ties
        self.n_points, self.n_surface = M, S
        desc = model.descriptor
        self.h = float(model.h)
        self.cutoff = float(desc.get("cutoff", 5.0))
        # the compiled window's scalars (runtime/_compiled.py), whether or not it is on
        self._window_params = _compiled.window_parameters(self.h, self.cutoff, model.deformation_order)
        self.frame_threshold = float(desc.get("frame_threshold", 1e-3))
        self.frame_mode = str(desc.get("frame_mode", "switch"))
        coupling = desc.get("coupling") or {}
        self.tool_radius = None if coupling.get("tool_radius") is None else float(coupling["tool_radius"])
        self.coherent = bool(coherent) and self.frame_mode == "blend"
        self._history: dict = {}
        self.normalization = str(desc.get("normalization", "quadrature"))

        if surface_triangles is not None:
            tri = np.asarray(surface_triangles)
            if tri.dtype.kind not in "iu":
                raise TypeError(f"surface_triangles: expected an integer array, got dtype {tri.dtype}")
            if tri.ndim != 2 or tri.shape[1] != 3:
                raise ValueError("surface_triangles: expected an array of shape (T, 3), got shape "
                                 f"{tri.shape}")
            check_triangles(tri)
            if tri.size and (tri.min() < 0 or tri.max() >= S):
                raise ValueError(f"surface_triangles: expected indices in 0..{S - 1}, got range "
                                 f"{tri.min()}..{tri.max()}")
            self.triangles = np.ascontiguousarray(tri, dtype=np.int64)
            edges = P[self.triangles[:, [1, 2, 0]]] - P[self.triangles]
            self.reach = float(np.sqrt((edges**2).sum(-1)).max()) if tri.size else 0.0
            self.candidates = two_ring_triangles(self.triangles, S)
            self.incident = vertex_triangles(self.triangles, S)
            self._tri_geo = TriangleGeometry(P, self.triangles)
            self._incident_at = _positions_in(self.incident, self.candidates, max(1, self.triangles.shape[0]))
        else:
            self.triangles = None
            self.candidates = None
            self.incident = None
            self.reach = _largest_spacing(P)
        self.reach = max(self.reach, 1e-12 * max(1.0, _bbox_diag(P)))

        # Site descriptors at every surface vertex (world frame), computed once.
        site = site_descriptor(X, V, P, self.h, order=model.site_order, density=density,
                               normalization=self.normalization, cutoff=self.cutoff)
        self.site_world = np.ascontiguousarray(site.vector)
        check_surface_on_material(self.site_world[:, 0], P, X, V, self.cutoff * self.h)
        # the object's size L (the limit of a displacement) and the surface's extreme vertices (the tool
        # check)
        self.size = _bbox_diag(np.vstack((X, P)))
        self._extremes = extreme_vertices(P)
        # Neighbour lists.
        # Neighbour lists per grid cell of the surface vertices (memory independent of S):
        # the window of any contact within `reach` of a vertex is in that vertex's cell list.
        R = model.stamp_radius
        self.window = CellLists(P, X, self.cutoff * self.h + self.reach, 0.5 * self.h)
        self.stamp_neighbours = CellLists(P, P, np.sqrt(3.0) * R + self.reach, 0.25 * R)
        self._G = model.resolution
        self.fine_stamps = str(desc.get("stamp_kind", "detail")) == "fine"
        self._taper = float(desc.get("taper", 0.2))
        # the surface vertices' rows among the bound points, when they are bound points
        self._surface_rows = match_rows(X, P)
        self._site_ranks = list(range(model.site_order + 1))
        self._mu_ranks = [n + 1 for n in range(1, model.deformation_order + 1)]
        self._ranks = self._site_ranks + self._mu_ranks
        self._site_dim = model.site_dim

        self._descriptors = descriptors

    def __repr__(self) -> str:
        return (f"BoundEnricher(points={self.n_points}, surface={self.n_surface}, "
                f"window candidates ~{float(np.mean(self.window.sizes)):.0f}, "
                f"stamp candidates ~{float(np.mean(self.stamp_neighbours.sizes)):.0f} per cell, "
                f"rotation={self.rotation_mode!r})")

    # ------------------------------------------------------------------ per frame

    def reset(self) -> None:
        """Forget the previous frames (``coherent``): the next call starts afresh."""
        self._history = {}

    def enrich(self, contact_point, displacement, *, surface_displacement=None, tool=None,
               motion=None) -> EnrichResult:
        """Enrich one frame: blended detail offsets at the surface vertices.

        Parameters
        ----------
        contact_point : array_like of shape (3,) or (C, 3)
            Rest positions of the contact(s) on the surface (projected onto it).
        displacement : array_like of shape (M, 3)
            The coarse displacement at the bound ``points``.
        surface_displacement : array_like of shape (S, 3), optional
            The coarse displacement at the bound surface vertices (what the simulator
            renders: ``s = surface_points + surface_displacement``). Needed by a model of
            "fine" stamps (the enrichment replaces it under the stamp) and by ``tool``;
            when the surface vertices are bound points (the same coordinates), it is
            taken from ``displacement``.
        tool : (centre, radius) or dict with "centre" and "radius", optional
            The rigid sphere in contact (deformed configuration, length). The enriched
            surface is then projected out of it: no vertex ends inside the tool
            (``EnrichResult.penetration_before`` / ``_after`` report the largest depth).
            A radius above ``MAX_TOOL_TO_STAMP`` = 10 x the model's stamp radius, or a
            sphere that contains every deformed surface vertex, is refused as a unit error
            (a 2 cm tool given in mm against a model in m).
        motion : array_like of shape (3,) or (C, 3), optional
            The tool's displacement since first contact (what the simulator gave the
            coupling: ``tool_motion(normal, depth, drag)``). A model of frame mode "blend"
            aligns b_x with its tangential part (a drag) as the acquisition did. Without it,
            and with a ``tool`` and a model that records the tool radius R, it is
            ``centre - (q + R n)`` (q the projected contact, n its normal); otherwise the
            frame has no drag rule.

        Returns
        -------
        EnrichResult
            ``offsets`` (S, 3) summed over the contacts; per-contact fields with a leading
            C axis when ``contact_point`` is (C, 3).

        Raises
        ------
        ContactError
            A contact farther than ``reach`` from every surface vertex.
        ValueError, TypeError
            Wrong shapes, NaN, non-real dtypes, no contact, a displacement component above
            ``MAX_DISPLACEMENT_FACTOR`` = 1e6 x the object's size ``self.size``, the tool
            rules above (the argument is named; :mod:`ddenrich.runtime._bound_checks`).
        """
        cp = as_real_array(contact_point, "contact_point", (..., 3))
        if cp.ndim > 2:
            raise ValueError(f"contact_point: expected shape (3,) or (C, 3), got shape {cp.shape}")
        single = cp.ndim == 1
        cps = cp.reshape(-1, 3)
        check_contacts(cps)
        U = np.asarray(displacement)
        if U.dtype.kind not in "fiu":
            raise TypeError(f"displacement: expected a real numeric array, got dtype {U.dtype}")
        if U.shape != (self.n_points, 3):
            raise ValueError(f"displacement: expected an array of shape ({self.n_points}, 3) (one vector per "
                             f"bound point), got shape {U.shape}")
        check_displacement(U, "displacement", self.size)
        Us = None
        if surface_displacement is not None:
            Us = as_real_array(surface_displacement, "surface_displacement", (self.n_surface, 3))
            check_displacement(Us, "surface_displacement", self.size)
        elif self._surface_rows is not None and (self.fine_stamps or tool is not None):
            Us = U[self._surface_rows].astype(np.float64)
        if Us is None and self.fine_stamps:
            raise ValueError("surface_displacement: a model of 'fine' stamps needs the coarse displacement "
                             f"at the {self.n_surface} bound surface vertices (they are not bound points); "
                             "pass surface_displacement=(S, 3)")
        sphere = None
        if tool is not None:
            sphere = _as_sphere(tool)
            if Us is None:
                raise ValueError("surface_displacement: tool= needs the coarse displacement at the bound "
                                 "surface vertices to place the enriched surface; pass "
                                 "surface_displacement=(S, 3)")
            check_tool(*sphere, self.model.stamp_radius, self.surface_points, Us, self._extremes)
        motions = [None] * len(cps)
        if motion is not None:
            m = as_real_array(motion, "motion", (..., 3))
            if m.reshape(-1, 3).shape[0] != len(cps):
                raise ValueError(f"motion: expected one (3,) vector per contact ({len(cps)}), got shape "
                                 f"{m.shape}")
            motions = list(m.reshape(-1, 3))
        offsets = np.zeros((self.n_surface, 3))
        per = [self._one(p, U, offsets, Us, i, motions[i], sphere) for i, p in enumerate(cps)]
        if self.coherent:
            self._history = {i: (r[4], r[1][:, 0].copy()) for i, r in enumerate(per)}
        touched = per[0][-1] if len(per) == 1 else np.unique(np.concatenate([r[-1] for r in per]))
        pen = (None, None)
        changed = touched
        if sphere is not None:
            near = np.unique(np.concatenate([self.stamp_neighbours.row(r[5]) for r in per]))
            pen = _push_out_of_sphere(self.surface_points[near] + Us[near], offsets, near, *sphere)
            changed = near
        # never NaN out: inputs that passed the checks cannot do this
        if not np.isfinite(offsets[changed]).all():
            raise FloatingPointError("offsets: not finite at "
                                     f"{int((~np.isfinite(offsets[changed])).any(axis=1).sum())} vertices "
                                     "although every input passed its checks; this is a bug in ddenrich")
        fields = list(zip(*[r[:-1] for r in per]))
        weights, frame, rot, rule, point, vertex, inverted, site, deformation, scale = fields
        if single:
            return EnrichResult(offsets, weights[0], frame[0], rot[0], rule[0], point[0], vertex[0], touched,
                                inverted[0], site[0], deformation[0], *pen, scale[0])
        return EnrichResult(offsets, np.stack(weights), np.stack(frame), np.stack(rot), tuple(rule),
                            np.stack(point), np.array(vertex), touched, np.array(inverted), np.stack(site),
                            np.stack(deformation), *pen, np.array(scale))

    def _locate(self, p: np.ndarray):
        """Nearest vertex, projected point, interpolated world site vector and unit normal."""
        kernels = _compiled.window_kernels()
        if kernels is not None:  # the same tie rule (first_nearest), compiled
            v, d2v = kernels[1](self.surface_points, p, self._scale, TIE_RTOL)
            v = int(v)
        else:
            diff = self.surface_points - p
            d2 = np.einsum("ij,ij->i", diff, diff)
            v = first_nearest(d2, self._scale)  # ties: the lowest index (docs/METHOD.md §5.7)
            d2v = d2[v]
        if self.triangles is None:
            if d2v > self.reach * self.reach * (1 + 1e-9):
                raise ContactError(self._far(p, np.sqrt(d2v)))
            return v, p, self.site_world[v], self.surface_normals[v]
        P = self.surface_points
        tris = self.candidates.row(v)
        if tris.size == 0:  # no triangle at v (nor incident to it)
            if d2v > self.reach * self.reach * (1 + 1e-9):
                raise ContactError(self._far(p, np.sqrt(d2v)))
            return v, p, self.site_world[v], self.surface_normals[v]
        # the plane projection onto a triangle incident to v when p is on the surface, else
        # the closest point of the two-ring (closest_on_triangles)
        k, lam, dist2, projected = self._tri_geo.nearest(p, tris, self._incident_at.row(v),
                                                         (1e-6 * self.reach) ** 2)
        if not projected and dist2 > self.reach * self.reach * (1 + 1e-9):
            raise ContactError(self._far(p, np.sqrt(dist2)))
        c = self.triangles[tris[k]]
        q = lam @ P[c]
        site = lam @ self.site_world[c]
        n = lam @ self.surface_normals[c]
        norm = np.sqrt(n @ n)
        n = n / norm if norm > 0 else self.surface_normals[v]
        return v, q, site, n

    def _far(self, p, dist) -> str:
        return (f"contact_point: expected a point on the bound surface (within {self.reach:.4g} of it), got "
                f"{np.array2string(p, precision=5)} at distance {dist:.4g}")

    def _fallback(self, i: int, q: np.ndarray):
        """The previous frame's b_x of contact i when it moved less than h (coherent mode)."""
        if not self.coherent or i not in self._history:
            return None
        q_prev, b_prev = self._history[i]
        d = q - q_prev
        return b_prev if float(d @ d) <= self.h * self.h else None

    def _compiled_window(self, win: np.ndarray, q: np.ndarray, U: np.ndarray):
        """``(mu_vec, R_p)`` of the contact's window from the compiled one-pass sums
        (ddenrich.runtime._compiled), or None where the numpy form must run: the compiled path
        off, an order above 2, a cutoff above MAX_WINDOW_CUTOFF, a displacement that is not
        C-ordered float64 or not finite on the window (the numpy form names the bad row), an
        empty, degenerate or inverted window (the numpy form warns)."""
        kernels = _compiled.window_kernels()
        order = self.model.deformation_order
        if (kernels is None or order > 2 or self.cutoff > _compiled.MAX_WINDOW_CUTOFF or U.dtype != np.float64
                or not U.flags.c_contiguous):
            return None
        full, hermite, total, sums, ref, count, finite = kernels[0](self.points, self.volumes, win, q, U,
                                                                    self._window_params)
        if not finite or count == 0:
            return None
        windows = WindowSet.from_sums(full, hermite, total, order)
        vectors, _, R, _, det = windows.evaluate_sums(sums[None], ref[None])
        if windows.rank[0] < 3 or not det[0] > 0:
            return None
        return vectors[0], R[0]

    def _one(self, p: np.ndarray, U: np.ndarray, offsets: np.ndarray, Us: np.ndarray | None, i: int = 0,
             motion=None, sphere=None):
        d = self._descriptors
        model = self.model
        v, q, site_vec, normal = self._locate(p)
        if motion is None and sphere is not None and self.tool_radius is not None:
            # the tool's centre at first contact was q + R n
            motion = sphere[0] - (q + self.tool_radius * normal)
        win = self.window.row(v)
        compiled = self._compiled_window(win, q, U) if self.fast else None
        if compiled is None:
            u_win = U[win]
            if u_win.dtype != np.float64:
                u_win = u_win.astype(np.float64)
            if not math.isfinite(u_win.sum()) and not np.isfinite(u_win).all():  # the sum: one pass
                bad = win[np.flatnonzero(~np.isfinite(u_win).all(axis=1))[0]]
                raise ValueError(f"displacement: expected finite values, got {U[bad]} at displacement[{bad}]")
        if self.fast:
            # The prepared single-point window (ddenrich.descriptors.prepare_window) over the
            # cell's candidate points (or its compiled sums), the frame rules and eq. (18) on
            # flat vectors: the same arithmetic as the batch functions below, without their
            # per-call overheads.
            inverted = False
            if compiled is not None:
                mu_vec, Rp = compiled
            else:
                window = d.prepare_window(self.points[win], self.volumes[win], q, self.h,
                                          model.deformation_order, cutoff=self.cutoff, check=False)
                mu_vec, Rp, det, degenerate, _ = window.evaluate(u_win)
                if degenerate or not det > 0:  # rare: the descriptor, for its warnings
                    mu = window.descriptor(u_win)
                    mu_vec, Rp, inverted = mu.vector, mu.R, bool(mu.inverted)
            if self.frame_mode == "blend":
                rho1 = site_vec[1:4] if len(site_vec) >= 4 else None  # site order 0: no rho_1
                B, code = blended_frame(normal, float(site_vec[0]), rho1, mu_vec, self._mu_ranks,
                                        motion, self.frame_threshold, self._fallback(i, q))
                rule = FRAME_RULES[code]
            else:
                B, rule = d.stamping_frame_from_vectors(normal, site_vec, mu_vec,
                                                        threshold=self.frame_threshold, return_rule=True,
                                                        check=False)
            both = d.rotate_flat(np.concatenate((site_vec, mu_vec)), self._ranks, B.T)  # eq. (18), T = B^T
            s_q, d_q = both[:self._site_dim], both[self._site_dim:]
        else:
            mu = d.deformation_descriptor(self.points[win], self.volumes[win], u_win, q, self.h,
                                          order=model.deformation_order, cutoff=self.cutoff)
            site = d.SiteDescriptor.from_vector(site_vec, model.site_order, self.h,
                                                normalization=self.normalization)
            B, rule = d.stamping_frame(normal, site, mu, threshold=self.frame_threshold, return_rule=True,
                                       mode=self.frame_mode, fallback=self._fallback(i, q), motion=motion)
            s_q = site.in_frame(B).vector
            d_q = mu.in_frame(B).vector
            Rp = mu.R
            inverted = bool(mu.inverted)
        beta, scale = model.scaled_weights(s_q, d_q)
        if self.rotation_mode != "mls" or Rp is None:
            Rp = np.eye(3)
        # Surface vertices on the stamp.
        cand = self.stamp_neighbours.row(v)
        stamp_offsets = None if self.fine_stamps else _compiled.stamp_kernel()
        if stamp_offsets is not None:  # the lines below in one compiled pass
            selected = model.select(beta)
            selected = np.arange(beta.shape[0]) if selected is None else selected
            idx = stamp_offsets(cand, self.surface_points, self.surface_normals, q, B,
                                float(model.stamp_radius), int(self._G), SAME_SIDE,
                                selected.astype(np.int64, copy=False), beta[selected] * scale, model._nodes,
                                model._maskf, bool(model._partial), np.ascontiguousarray((Rp @ B).T),
                                self._taper, offsets)
            return (beta, B, Rp, str(rule), q, v, inverted, s_q, d_q, scale, idx)
        local = (self.surface_points[cand] - q) @ B  # (K, 3): phi, varphi, z
        R = model.stamp_radius
        keep = (np.abs(local) <= R).all(axis=1) & (self.surface_normals[cand] @ B[:, 2] > SAME_SIDE)
        idx = cand[keep]
        if idx.size:
            coords = local[keep, :2]
            index, weight = bilinear_corners(R, self._G, coords)
            # the depth taper: vertices far below the tangent plane fade out instead of being cut
            depth = border_taper(local[keep, 2], R, self._taper)[:, None]
            if self.fine_stamps:
                # e = R_p B Psi - W P u_coarse: the blended fine field replaces the coarse one
                # under the taper W and the interpolated mask share P (docs/METHOD.md §8)
                psi, share = model.sample(beta, index, weight, coverage=True)
                taper = border_taper(coords[:, 0], R, self._taper) * border_taper(coords[:, 1], R,
                                                                                  self._taper)
                offsets[idx] += depth * (scale * (psi @ (Rp @ B).T) - (taper * share)[:, None] * Us[idx])
            else:
                psi = model.sample(beta, index, weight)  # (K, 3) local components
                offsets[idx] += (depth * scale) * (psi @ (Rp @ B).T)
        return (beta, B, Rp, str(rule), q, v, inverted, s_q, d_q, scale, idx)


def _positions_in(sub: Csr, full: Csr, width: int) -> Csr:
    """Per row, the positions of ``sub.row(i)`` within ``full.row(i)`` (both sorted, sub a
    subset; entries below ``width``)."""
    rows = np.repeat(np.arange(sub.indptr.size - 1), sub.sizes)
    full_keys = np.repeat(np.arange(full.indptr.size - 1), full.sizes) * width + full.indices
    at = np.searchsorted(full_keys, rows * width + sub.indices) - full.indptr[rows]
    return Csr(sub.indptr, at.astype(np.int64))


def _largest_spacing(P: np.ndarray, chunk: int = 1 << 22) -> float:
    """max over vertices of the distance to the nearest other vertex (0 for one vertex)."""
    S = P.shape[0]
    if S < 2:
        return 0.0
    sq = np.einsum("ij,ij->i", P, P)
    step = max(1, chunk // S)
    best = 0.0
    for s0 in range(0, S, step):
        q = P[s0:s0 + step]
        d2 = sq[s0:s0 + step, None] + sq[None, :] - 2.0 * (q @ P.T)
        d2[np.arange(q.shape[0]), np.arange(s0, s0 + q.shape[0])] = np.inf
        best = max(best, float(np.sqrt(max(d2.min(axis=1).max(), 0.0))))
    return best


def _bbox_diag(P: np.ndarray) -> float:
    return float(np.linalg.norm(P.max(axis=0) - P.min(axis=0))) if P.size else 0.0


def _as_sphere(tool) -> tuple[np.ndarray, float]:
    """``(centre (3,), radius)`` from ``(centre, radius)`` or ``{"centre": ..., "radius": ...}``."""
    if isinstance(tool, dict):
        if set(tool) != {"centre", "radius"}:
            raise ValueError("tool: expected a dict with the keys 'centre' and 'radius', got keys "
                             f"{sorted(tool)}")
        centre, radius = tool["centre"], tool["radius"]
    else:
        try:
            centre, radius = tool
        except (TypeError, ValueError):
            raise TypeError("tool: expected (centre, radius) or {'centre': ..., 'radius': ...}, got "
                            f"{tool!r}") from None
    return as_real_array(centre, "tool centre", (3,)), as_positive_float(radius, "tool radius")


def _push_out_of_sphere(positions: np.ndarray, offsets: np.ndarray, rows: np.ndarray, centre: np.ndarray,
                        radius: float) -> tuple[float, float]:
    """Project the enriched positions ``positions + offsets[rows]`` that lie inside the sphere onto it.

    Changes ``offsets[rows]`` in place; returns the largest depth inside the sphere before
    and after (after: 0 up to rounding). A vertex exactly at the centre goes out along the
    mean outward direction of the others (or +z).
    """
    y = positions + offsets[rows]
    r = y - centre
    dist = np.sqrt(np.einsum("ij,ij->i", r, r))
    inside = dist < radius
    before = float(max(0.0, (radius - dist).max())) if len(dist) else 0.0
    if inside.any():
        d = dist[inside]
        direction = np.zeros((int(inside.sum()), 3))
        ok = d > 1e-12 * radius
        direction[ok] = r[inside][ok] / d[ok, None]
        if not ok.all():
            fallback = r[~inside].sum(axis=0) if (~inside).any() else np.array([0.0, 0.0, 1.0])
            nrm = np.linalg.norm(fallback)
            direction[~ok] = fallback / nrm if nrm > 0 else np.array([0.0, 0.0, 1.0])
        target = centre + radius * direction
        offsets[rows[inside]] += target - y[inside]
        y[inside] = target
    r = y - centre
    after = float(max(0.0, (radius - np.sqrt(np.einsum("ij,ij->i", r, r))).max())) if len(y) else 0.0
    return before, after
