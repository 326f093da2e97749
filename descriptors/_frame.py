"""The stamping frame B (paper §4.4, docs/METHOD.md §5), with a recorded rule.

:func:`stamping_frame` (descriptors in any frame) and :func:`stamping_frame_from_vectors`
(flat world-frame vectors, the runtime's path), their argument checks, and the rules of mode
"switch": :func:`frame_rule` (one contact point, the one implementation) with the odd
signature that fixes the deformation rule's sign. Mode "blend" is
:mod:`ddenrich.descriptors._frame_blend`; the tangent-plane pieces both modes use are
:mod:`ddenrich.descriptors._tangent`.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from . import _base
from ._deformation import DeformationDescriptor
from ._frame_blend import blended_frame
from ._site import SiteDescriptor
from ._tangent import REST_NORM, _cross, _frame_from_axis, _reference_tangent, _unfolding
from ._tensor import rotate_flat
from ._ties import ANGLE_TOL, THRESHOLD_RTOL, exceeds
from ._validation import as_positive_float

__all__ = ["stamping_frame", "stamping_frame_from_vectors", "frame_rules", "frame_rule", "FRAME_RULES",
           "FRAME_MODES"]

#: The rules ``stamping_frame`` records: the three of mode "switch" in the order they are
#: tried, then the one that only mode "blend" uses (the drag).
FRAME_RULES = ("site", "deformation", "reference", "drag")
#: "switch": the first well-defined rule decides (a discontinuity at each threshold);
#: "blend": the rules' directions blended with smooth confidence weights (:func:`blended_frame`).
FRAME_MODES = ("switch", "blend")


def stamping_frame(normal, site, deformation=None, *, threshold=1e-3, return_rule=False, mode="switch",
                   fallback=None, motion=None):
    """Stamping frame B = [b_x b_y b_z] at contact point(s) (paper §4.4, docs/METHOD.md §5).

    b_z is the unit outward normal and b_y = b_z x b_x; b_x is chosen by the first rule
    that is well defined:

    1. ``"site"``: the tangential part of the first site moment,
       ``b_x = P rho_1 / |P rho_1|`` with P = I - b_z b_z^T, used when the *relative
       tangential first moment* ``tau = |P rho_1| / rho_0`` exceeds ``threshold``. tau is
       dimensionless and independent of the density scale and of the normalisation
       (both moments carry the same factor); it is 0 at the centre of a flat face and
       grows towards edges and corners: a flat face with a perpendicular face at distance
       d h has tau = phi(d) / Phi(d) (standard normal pdf and cdf), 0.80 at d = 0 and
       above 1e-3 for d < 3.4.
    2. ``"deformation"``: the in-plane structure tensor of the deformation moments.
       With (a1, a2) any tangent basis, S_ab = sum_n sum_(index slots s) sum_(other
       indices) mu_n[..a..] mu_n[..b..] (a, b in the slot s), and b_x is the eigenvector
       of its larger eigenvalue lambda_1, used when the relative eigen-gap
       ``(lambda_1 - lambda_2) / (lambda_1 + lambda_2)`` exceeds ``threshold`` (and
       ||mu|| > 1e-12). Its sign makes the *odd signature* positive: the sum of all
       components of mu written in the candidate frame [e, b_z x e, b_z] that carry an
       odd number of tangential indices. Those are exactly the components that change
       sign under the 180 degree turn about b_z, so the sign is covariant whenever it
       matters; when the signature is within ``threshold * ||mu||`` of zero (a sum can
       cancel) the first odd component above that tolerance decides (covariant too), and
       only when there is none, i.e. the deformation is (nearly) symmetric under the turn
       and both signs give (nearly) the same descriptor, is the tie broken by
       ``e . a1 >= 0`` with a1 of rule 3.
    3. ``"reference"``: the tangential part of the world x axis, or of the world y axis
       when |n_x| > 1/sqrt(2); deterministic, but not covariant under rotations of the
       object (used only for isotropic sites with an isotropic or rest deformation).

    Parameters
    ----------
    normal : array_like of shape (3,) or (K, 3)
        Outward surface normal(s) at the contact point(s); normalised here.
    site : SiteDescriptor
        Site descriptor(s) at the contact point(s), in any frame; batch (K,) with
        normal (K, 3).
    deformation : DeformationDescriptor, optional
        Deformation descriptor(s) at the same point(s), in any frame; without it rule 2
        is skipped.
    threshold : float, default 1e-3
        Relative threshold of rules 1 and 2 (see above).
    return_rule : bool, default False
        Also return the rule(s) used.
    mode : {"switch", "blend"}, default "switch"
        "switch": the rules above. "blend": :func:`blended_frame`, the rules' directions
        (and the drag: the tangential part of the tool's ``motion``) blended with smooth
        confidence weights, so that b_x is continuous in the inputs.
    fallback : array_like of shape (3,) or (K, 3), optional
        Mode "blend": the direction used where no rule is confident instead of the
        reference axis (a simulator's previous frame: temporal coherence).
    motion : array_like of shape (3,) or (K, 3), optional
        Mode "blend": the tool's displacement since first contact (a press -d n, a drag
        adds its tangential part); without it there is no drag rule.

    Returns
    -------
    B : ndarray of shape (3, 3) or (K, 3, 3)
        Columns [b_x, b_y, b_z], orthonormal and right-handed (det B = +1), world
        components.
    rule : str or ndarray of str of shape (K,)
        One of ``FRAME_RULES``; only with ``return_rule=True``.

    Notes
    -----
    In mode "switch", switching rules at the threshold is a discontinuity by construction
    (a tie between rules); away from thresholds and ties each rule is continuous in its
    inputs. At the ties themselves the rules of docs/METHOD.md §5.7 decide: "exceeds" means
    beyond a relative 1e-9 (:func:`ddenrich.descriptors._ties.exceeds`), the reference takes
    the x axis at |n_x| = 1/sqrt(2), and the last sign tie-break is ``e . a2 > 0`` where
    ``|e . a1| <= 1e-9``.
    """
    threshold = as_positive_float(threshold, "threshold")
    if not isinstance(site, SiteDescriptor):
        raise TypeError(f"site must be a SiteDescriptor; got {type(site).__name__}")
    if deformation is not None and not isinstance(deformation, DeformationDescriptor):
        raise TypeError(
            f"deformation must be a DeformationDescriptor or None; got {type(deformation).__name__}"
        )
    n, single = _unit_normals(normal)
    K = n.shape[0]
    _check_batch("site", site.batch_shape, single, K)
    if deformation is not None:
        _check_batch("deformation", deformation.batch_shape, single, K)
    rho0 = rho1 = mu = None
    if site.order >= 1:
        rho0 = np.asarray(site.moments[0]).reshape(K)
        rho1 = _world(np.asarray(site.moments[1]).reshape(K, 3), site.frame, [1], single)
    ranks = []
    if deformation is not None and deformation.order >= 1:
        ranks = [k + 2 for k in range(deformation.order)]
        vector = deformation.vector
        mu = _world(vector.reshape(K, vector.shape[-1]), deformation.frame, ranks, single)
    if mode == "blend":
        t = None if motion is None else np.asarray(motion, dtype=np.float64).reshape(K, 3)
        f = None if fallback is None else np.asarray(fallback, dtype=np.float64).reshape(K, 3)
        B = np.empty((K, 3, 3))
        code = np.empty(K, dtype=np.int8)
        for k in range(K):
            B[k], code[k] = blended_frame(n[k], None if rho1 is None else float(rho0[k]),
                                          None if rho1 is None else rho1[k], None if mu is None else mu[k],
                                          ranks, None if t is None else t[k], threshold,
                                          None if f is None else f[k])
        if single:
            return (B[0], FRAME_RULES[code[0]]) if return_rule else B[0]
        return (B, np.asarray(FRAME_RULES, dtype="<U11")[code]) if return_rule else B
    if mode != "switch":
        raise ValueError(f"mode: expected one of {FRAME_MODES}, got {mode!r}")
    return _rules(n, single, rho0, rho1, mu, ranks, threshold, return_rule)


def stamping_frame_from_vectors(normal, site, deformation=None, *, threshold=1e-3, return_rule=False,
                                check=True):
    """:func:`stamping_frame` from flat world-frame descriptor vectors (the runtime's path).

    The same rules and the same arithmetic (:func:`frame_rules`); the descriptors are given
    as their flat ``vector`` in WORLD components (``SiteDescriptor.vector`` of a descriptor
    with frame = identity, and likewise for the deformation), so no dataclass is built.

    Parameters
    ----------
    normal : array_like of shape (3,) or (K, 3)
    site : array_like of shape (D_rho,) or (K, D_rho)
        World-frame site vector (rho_0 first, then rho_1, ...); D_rho = sum_{n=0..N} 3^n.
        Only rho_0 and rho_1 are used.
    deformation : array_like of shape (D_u,) or (K, D_u), optional
        World-frame deformation vector; D_u = sum_{n=1..N} 3^(n+1).
    threshold, return_rule
        As in :func:`stamping_frame`.
    check : bool, default True
        Validate and normalise. False: the caller guarantees a unit float64 normal (3,) and
        finite float64 vectors (D_rho,), (D_u,) of valid lengths (the runtime's per-frame call).

    Returns
    -------
    B : ndarray of shape (3, 3) or (K, 3, 3)
    rule : str or ndarray of str (only with ``return_rule``)
    """
    if not check:
        ranks = [] if deformation is None else _ranks_of(deformation.shape[-1])
        B, code = frame_rule(normal, float(site[0]) if site.shape[0] >= 4 else None,
                             site[1:4] if site.shape[0] >= 4 else None, deformation, ranks, threshold)
        return (B, FRAME_RULES[code]) if return_rule else B
    threshold = as_positive_float(threshold, "threshold")
    n, single = _unit_normals(normal)
    K = n.shape[0]
    site = _flat("site", site, single, K)
    if _order_of(site.shape[1], 0) is None:
        raise ValueError(f"site must have a site-vector length (1, 4, 13, 40, ...); got {site.shape[1]}")
    rho0 = rho1 = mu = None
    if site.shape[1] >= 4:
        rho0, rho1 = site[:, 0], site[:, 1:4]
    ranks = []
    if deformation is not None:
        mu = _flat("deformation", deformation, single, K)
        order = _order_of(mu.shape[1], 1)
        if order is None:
            raise ValueError("deformation must have a deformation-vector length (9, 36, 117, ...); got "
                             f"{mu.shape[1]}")
        ranks = [k + 2 for k in range(order)]
    return _rules(n, single, rho0, rho1, mu, ranks, threshold, return_rule)


def frame_rules(n, rho0, rho1, mu, ranks, threshold):
    """The three rules of :func:`stamping_frame` for K contact points (:func:`frame_rule`
    at each; the one implementation).

    Parameters
    ----------
    n : ndarray of shape (K, 3)
        Unit normals.
    rho0 : ndarray of shape (K,) or None
    rho1 : ndarray of shape (K, 3) or None
        World components (None: no site rule).
    mu : ndarray of shape (K, D_u) or None
        World-frame flat deformation vectors (None: no deformation rule).
    ranks : list of int
        Ranks of mu's moments.
    threshold : float

    Returns
    -------
    B : ndarray of shape (K, 3, 3)
    code : ndarray of int, shape (K,)
        Index into FRAME_RULES.
    """
    K = n.shape[0]
    B = np.empty((K, 3, 3))
    code = np.empty(K, dtype=np.int8)
    for k in range(K):
        B[k], code[k] = frame_rule(n[k], None if rho1 is None else float(rho0[k]),
                                   None if rho1 is None else rho1[k], None if mu is None else mu[k], ranks,
                                   threshold)
    return B, code


def frame_rule(n, rho0, rho1, mu, ranks, threshold):
    """The stamping frame of one contact point (docs/METHOD.md §5, :func:`stamping_frame`).

    Parameters
    ----------
    n : ndarray of shape (3,)
        Unit normal.
    rho0 : float or None
    rho1 : ndarray of shape (3,) or None
        World components (None: no site rule).
    mu : ndarray of shape (D_u,) or None
        World-frame flat deformation vector (None: no deformation rule).
    ranks : sequence of int
        Ranks of mu's moments (2, 3, ..., N + 1).
    threshold : float

    Returns
    -------
    B : ndarray of shape (3, 3)
    code : int
        Index into FRAME_RULES.

    Notes
    -----
    Rule 2 in the tangent basis (a1, a2 = n x a1) of rule 3: the in-plane structure tensor is
    [[p, q], [q, r]] with p = sum_w (a1 . M_w)^2 etc. over the columns M_w of every moment's
    unfolding along every index slot; the gap of its eigenvalues is hypot(p - r, 2 q), the
    larger one's eigenvector is at the angle atan2(2 q, p - r) / 2 from a1. The rule is
    homogeneous in mu, which is scaled by max |mu| first so that no square overflows.
    """
    if rho1 is not None:
        tangential = rho1 - float(rho1 @ n) * n
        length = math.sqrt(float(tangential @ tangential))
        if rho0 > 0 and exceeds(length, threshold * rho0):
            return _frame_from_axis(tangential * (1.0 / length), n), 0
    a1 = _reference_tangent(n)
    if mu is not None and len(ranks) and mu.size:
        largest = float(np.abs(mu).max())
        if largest > 0:
            mu = mu * (1.0 / largest)
            norm = math.sqrt(float(mu @ mu))
            if largest * norm > REST_NORM:
                a2 = _cross(n, a1)
                unfolded = mu[_unfolding(tuple(ranks))]  # (3, W)
                t1, t2 = a1 @ unfolded, a2 @ unfolded
                p, q, r = float(t1 @ t1), float(t1 @ t2), float(t2 @ t2)
                total = p + r
                if total > 0 and exceeds(math.hypot(p - r, 2.0 * q), threshold * total):
                    angle = 0.5 * math.atan2(2.0 * q, p - r)
                    c, s = math.cos(angle), math.sin(angle)
                    e = c * a1 + s * a2
                    signature = odd_signature(mu, ranks, e, n)
                    if exceeds(abs(signature), threshold * norm):
                        flip = signature < 0
                    else:  # the sum cancels: the first significant odd component decides
                        leading = leading_odd_component(mu, ranks, e, n, threshold * norm)
                        flip = _turn_sign(c, s) if leading == 0.0 else (leading < 0)
                    return _frame_from_axis(-e if flip else e, n), 1
    return _frame_from_axis(a1, n), 2


def _turn_sign(c, s):
    """Whether the symmetric deformation's axis e = c a1 + s a2 is flipped: the tie-break
    ``e . a1 >= 0``, and where e is perpendicular to a1 (``|c| <= ANGLE_TOL``: the sign of c
    is then rounding) ``e . a2 > 0`` (docs/METHOD.md §5.7)."""
    return (s < 0) if abs(c) <= ANGLE_TOL else (c < 0)


def odd_signature(mu, ranks, e, n):
    """Sum of the components of mu (flat, world) written in the frame [e, n x e, n] that have
    an odd number of tangential indices (0 or 1); e unit and normal to n.

    Expanding each index over the frame, a component with index tuple j carries
    ``prod_t c_{j_t}`` (c_0 = e, c_1 = n x e, c_2 = n); summing those with an odd number of
    tangential indices gives ``(s^(x)k - d^(x)k) / 2`` with ``s = n + e + n x e`` and
    ``d = n - e - n x e`` (each index picks the tangential sum with sign +-1, or n), so
    ``signature = sum_k mu_k . (s^(x)k - d^(x)k) / 2``. These are exactly the components
    that change sign under the 180 degree turn about n.
    """
    t = e + _cross(n, e)
    s, d = n + t, n - t
    total, start, rank = 0.0, 0, 1
    ps, pd = s, d
    for k in ranks:
        while rank < k:
            ps = np.multiply.outer(ps, s).ravel()
            pd = np.multiply.outer(pd, d).ravel()
            rank += 1
        total += float(mu[start:start + 3**k] @ (ps - pd))
        start += 3**k
    return 0.5 * total


def leading_odd_component(mu, ranks, e, n, tolerance):
    """The first component (moments in rank order, C order within each) of mu written in the
    frame [e, n x e, n] that has an odd number of tangential indices and magnitude above
    ``tolerance``; 0.0 when there is none (mu symmetric under the half-turn about n).

    The sign rule's tie-break when :func:`odd_signature` cancels: every odd component changes
    sign under the half-turn and the order is fixed in the candidate frame, so "the leading
    odd component is positive" is covariant, unlike a world axis.
    """
    B = np.empty((3, 3))
    B[:, 0], B[:, 1], B[:, 2] = e, _cross(n, e), n
    odd = rotate_flat(mu, ranks, B.T)[_odd_mask(tuple(ranks)) > 0]
    significant = np.flatnonzero(np.abs(odd) > tolerance * (1.0 + THRESHOLD_RTOL))  # exceeds()
    return float(odd[significant[0]]) if significant.size else 0.0


@functools.cache
def _odd_mask(ranks):
    """1.0 where a flat C-order index tuple (moments of ``ranks`` concatenated) has an odd
    count of tangential indices (0s and 1s)."""
    out = []
    for rank in ranks:
        counts = np.zeros((3,) * rank, dtype=int)
        for axis in range(rank):
            shape = [1] * rank
            shape[axis] = 3
            counts = counts + (np.arange(3) < 2).astype(int).reshape(shape)
        out.append((counts.ravel() % 2 == 1).astype(float))
    mask = np.concatenate(out) if out else np.zeros(0)
    mask.setflags(write=False)
    return mask


def _rules(n, single, rho0, rho1, mu, ranks, threshold, return_rule):
    if single:
        B, code = frame_rule(n[0], None if rho1 is None else float(rho0[0]),
                             None if rho1 is None else rho1[0], None if mu is None else mu[0], ranks,
                             threshold)
        return (B, FRAME_RULES[code]) if return_rule else B
    B, code = frame_rules(n, rho0, rho1, mu, ranks, threshold)
    return (B, np.asarray(FRAME_RULES, dtype="<U11")[code]) if return_rule else B


def _flat(name, value, single, K):
    arr = np.asarray(value, dtype=np.float64)
    if single:
        if arr.ndim != 1:
            raise ValueError(f"{name} must be a flat vector (D,) to match normal (3,); got shape {arr.shape}")
        arr = arr[None]
    elif arr.ndim != 2 or arr.shape[0] != K:
        raise ValueError(f"{name} must have shape ({K}, D) to match normal; got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite")
    return arr


@functools.cache
def _ranks_of(length):
    """The moment ranks 2..N+1 of a deformation vector of this length."""
    return tuple(k + 2 for k in range(_order_of(length, 1)))


def _order_of(length, first):
    """The moment order N with sum_{n=first..N} 3^(n + first) == length, or None."""
    total, order = 0, first - 1
    while total < length:
        order += 1
        total += 3 ** (order + first)
    return order if total == length and order >= first else None


def _unit_normals(normal):
    arr = np.asarray(normal, dtype=np.float64)
    single = arr.shape == (3,)
    if not single and (arr.ndim != 2 or arr.shape[1] != 3):
        raise ValueError(f"normal must have shape (3,) or (K, 3); got shape {arr.shape}")
    arr = arr.reshape(-1, 3)
    if not np.all(np.isfinite(arr)):
        raise ValueError("normal must be finite")
    length = np.linalg.norm(arr, axis=1)
    if np.any(length < 1e-12):
        first = int(np.flatnonzero(length < 1e-12)[0])
        raise ValueError(f"normal must be non-zero; normal[{first}] has length {length[first]:.3g}")
    return arr / length[:, None], single


def _check_batch(name, batch, single, K):
    expected = () if single else (K,)
    if tuple(batch) != expected:
        raise ValueError(
            f"{name} must have batch shape {expected} to match normal; got batch shape {tuple(batch)}"
        )


def _world(flat, frame, ranks, single):
    """World components (K, D) of flat vectors written in ``frame`` ((3, 3) or (K, 3, 3))."""
    frame = np.asarray(frame)
    if frame is _base.IDENTITY or (frame.ndim == 2 and (frame == _base.IDENTITY).all()):
        return flat
    F = frame if frame.ndim == 2 else (frame[None] if single else frame)
    if F.ndim == 3 and F.shape[0] != flat.shape[0]:
        F = np.broadcast_to(F, (flat.shape[0], 3, 3))
    return rotate_flat(flat, ranks, F)
