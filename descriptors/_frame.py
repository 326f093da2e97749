"""The stamping frame B (paper 4.4, METHOD.md 5), with a recorded rule."""

from __future__ import annotations

import numpy as np

from ._deformation import DeformationDescriptor
from ._site import SiteDescriptor
from ._tensor import rotate_indices
from ._validation import as_positive_scalar

__all__ = ["stamping_frame", "FRAME_RULES"]

#: The rules ``stamping_frame`` records, in the order they are tried.
FRAME_RULES = ("site", "deformation", "reference")
#: ||mu|| at or below this (mu is dimensionless) counts as the rest state (the same
#: default as ``deformation_distance``'s eps).
REST_NORM = 1e-12


def stamping_frame(normal, site, deformation=None, *, threshold=1e-3, return_rule=False):
    """Stamping frame B = [b_x b_y b_z] at contact point(s) (paper 4.4, METHOD.md 5).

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
       matters; when the signature is within ``threshold * ||mu||`` of zero the
       deformation is (nearly) symmetric under that turn, both signs give (nearly) the
       same descriptor and the tie is broken by ``e . a1 >= 0`` with a1 of rule 3.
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

    Returns
    -------
    B : ndarray of shape (3, 3) or (K, 3, 3)
        Columns [b_x, b_y, b_z], orthonormal and right-handed (det B = +1), world
        components.
    rule : str or ndarray of str of shape (K,)
        One of ``FRAME_RULES``; only with ``return_rule=True``.

    Notes
    -----
    Switching rules at the threshold is a discontinuity by construction (a tie between
    rules); away from thresholds and ties each rule is continuous in its inputs.
    """
    threshold = as_positive_scalar("threshold", threshold)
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

    if K == 0:
        B, rule = np.zeros((0, 3, 3)), np.zeros(0, dtype="<U11")
        return (B, rule) if return_rule else B

    reference = reference_tangent(n)
    b_x = reference.copy()
    rule = np.full(K, "reference", dtype="<U11")

    if deformation is not None and deformation.order >= 1:
        world_mu = _world_moments(deformation.moments, deformation.frame, [k + 2 for k in range(deformation.order)], single)
        axis, ok = deformation_tangent(world_mu, n, reference, threshold)
        b_x[ok], rule[ok] = axis[ok], "deformation"

    if site.order >= 1:
        rho0 = np.asarray(site.moments[0]).reshape(K)
        rho1 = _world_moments(site.moments[1:2], site.frame, [1], single)[0]
        axis, ok = site_tangent(rho0, rho1, n, threshold)
        b_x[ok], rule[ok] = axis[ok], "site"

    B = frame_from_axes(b_x, n)
    if single:
        B, rule = B[0], str(rule[0])
    return (B, rule) if return_rule else B


def site_tangent(rho0, rho1, n, threshold):
    """b_x = P rho_1 / |P rho_1| where |P rho_1| / rho_0 > threshold. Shapes (K,), (K, 3), (K, 3)."""
    tangential = rho1 - np.sum(rho1 * n, axis=1, keepdims=True) * n
    length = np.linalg.norm(tangential, axis=1)
    ok = (rho0 > 0) & (length > threshold * np.where(rho0 > 0, rho0, 1.0))
    axis = np.divide(tangential, length[:, None], out=np.zeros_like(tangential), where=ok[:, None])
    return axis, ok


def deformation_tangent(world_mu, n, reference, threshold):
    """Principal in-plane direction of the deformation moments with a covariant sign.

    Parameters
    ----------
    world_mu : list of ndarray of shape (K,) + (3,) * (n + 1)
    n, reference : ndarray of shape (K, 3)
        Unit normals and the reference tangents (rule 3), used as the tangent basis a1.
    threshold : float

    Returns
    -------
    axis : ndarray of shape (K, 3)
    ok : ndarray of bool of shape (K,)
    """
    K = n.shape[0]
    a1 = reference
    a2 = np.cross(n, a1)
    tangent_basis = np.stack([a1, a2], axis=2)  # (K, 3, 2)
    # The rule is homogeneous in mu: work with mu / max|mu| so that no square overflows.
    largest = np.zeros(K)
    for mu in world_mu:
        largest = np.maximum(largest, np.max(np.abs(mu.reshape(K, -1)), axis=1))
    safe = np.where(largest > 0, largest, 1.0)
    world_mu = [mu / safe.reshape((K,) + (1,) * (mu.ndim - 1)) for mu in world_mu]
    S = np.zeros((K, 3, 3))
    squared_norm = np.zeros(K)
    for mu in world_mu:
        rank = mu.ndim - 1
        flat = mu.reshape(K, 3**rank)
        squared_norm += np.sum(flat * flat, axis=1)
        for slot in range(rank):
            unfolded = np.moveaxis(mu, slot + 1, 1).reshape(K, 3, -1)
            S += unfolded @ np.swapaxes(unfolded, 1, 2)
    S_t = np.swapaxes(tangent_basis, 1, 2) @ S @ tangent_basis  # (K, 2, 2)
    eigval, eigvec = np.linalg.eigh(S_t)
    lam2, lam1 = eigval[:, 0], eigval[:, 1]
    total = lam1 + lam2
    ok = (largest * np.sqrt(squared_norm) > REST_NORM) & (total > 0)
    ok &= (lam1 - lam2) > threshold * np.where(total > 0, total, 1.0)
    e = np.einsum("kij,kj->ki", tangent_basis, eigvec[:, :, 1])
    e /= np.linalg.norm(e, axis=1, keepdims=True)

    signature = odd_signature(world_mu, e, n)
    scale = threshold * np.sqrt(squared_norm)
    tie = np.abs(signature) <= scale
    flip = np.where(tie, np.sum(e * a1, axis=1) < 0, signature < 0)
    e[flip] *= -1.0
    return e, ok


def odd_signature(world_mu, e, n):
    """Sum of the components of mu in the frame [e, n x e, n] with an odd number of
    tangential indices (indices 0 or 1). Shape (K,)."""
    B = frame_from_axes(e, n)
    T = np.swapaxes(B, 1, 2)
    total = np.zeros(e.shape[0])
    for mu in world_mu:
        rank = mu.ndim - 1
        local = rotate_indices(mu, T, rank).reshape(e.shape[0], -1)
        total += local @ _odd_mask(rank)
    return total


def _odd_mask(rank):
    """1.0 where a flat C-order index tuple of the given rank has an odd count of 0s and 1s."""
    counts = np.zeros((3,) * rank, dtype=int)
    for axis in range(rank):
        shape = [1] * rank
        shape[axis] = 3
        counts = counts + (np.arange(3) < 2).astype(int).reshape(shape)
    return (counts.ravel() % 2 == 1).astype(float)


def reference_tangent(n):
    """Tangential part of e_x (or e_y where |n_x| > 1/sqrt(2)), normalised. (K, 3)."""
    axis = np.zeros_like(n)
    use_y = np.abs(n[:, 0]) > np.sqrt(0.5)
    axis[~use_y, 0] = 1.0
    axis[use_y, 1] = 1.0
    tangential = axis - np.sum(axis * n, axis=1, keepdims=True) * n
    return tangential / np.linalg.norm(tangential, axis=1, keepdims=True)


def frame_from_axes(b_x, n):
    """[b_x, n x b_x, n] with b_x re-orthogonalised against n; (K, 3) -> (K, 3, 3)."""
    b_x = b_x - np.sum(b_x * n, axis=1, keepdims=True) * n
    b_x = b_x / np.linalg.norm(b_x, axis=1, keepdims=True)
    b_y = np.cross(n, b_x)
    return np.stack([b_x, b_y, n], axis=2)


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


def _world_moments(moments, frame, ranks, single):
    """World components of moments written in ``frame``, with a leading K axis."""
    frame = np.asarray(frame)
    out = []
    for m, rank in zip(moments, ranks):
        m = np.asarray(m)
        if single:
            m = m[None]
        F = frame if frame.ndim == 2 else (frame[None] if single else frame)
        out.append(rotate_indices(m, F, rank))
    return out
