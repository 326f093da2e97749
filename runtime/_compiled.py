"""The optional compiled path of the per-frame hot spots (numba; ``pip install ddenrich[compiled]``).

numpy stays the reference and the default. :func:`use_compiled` switches three hot spots of
``BoundEnricher.enrich`` to compiled loops:

1. the single-query weights (below);
2. the deformation descriptor's window at the contact (:func:`_build_window_kernels`): the
   rest and displacement sums of ddenrich.descriptors._mls.WindowSet in one pass over the
   window's points instead of ~20 array passes (the 3 x 3 algebra after them is numpy's own,
   ``WindowSet.from_sums`` / ``evaluate_sums``; empty, degenerate or inverted windows and
   non-finite displacements go to the numpy form, which warns or names the bad row);
3. the contact's nearest surface vertex (the tie rule of numpy's path: the lowest index
   within 1e-12 relative, docs/METHOD.md §5.7);
4. the stamp lookup at the surface vertices around the contact ("detail" stamps;
   :func:`_build_stamp_kernel`): the stamp coordinates, the bilinear corners, the top-k
   blend with its mask renormalisation and the rotation into the world, in one pass.

The weights: the fused chordal kernel (:class:`ddenrich.runtime._kernel.FusedChordalKernel`)
becomes one compiled loop that does what its numpy form does in ~10 array calls, each of
which costs ~1 us of interpreter and dispatch overhead whatever N is:

    |rho|^2, |mu|^2           (finite, below MAX_ABS, not at rest; else: declined)
    q = [rho, mu/|mu|, 1, |rho|^2]  summed onto the keys' index orbits where they have them
    log w_j = (K q)_j          (declined next to a key: max log w > -near)
    log w_j -= a_u (ln(|mu_j| + eps) - ln(|mu| + eps))^2      ("ncc+magnitude")
    w = exp(log w - max) / sum   (shepard)   or   exp(max(log w, LOG_FLOOR))   (rbf)

A declined query returns None, exactly where the numpy form does, and the caller takes the
term-by-term path. Above ``MAX_N`` examples the numpy form runs (its BLAS product is faster).
``tests/runtime/test_compiled.py`` checks both forms agree to 1e-12 on the hot-path tests' queries (widths
from 1e-30 to 1e4, keys at rest, duplicates, N >= 256 on the orbits); tests/runtime/test_hot_path.py checks
whole frames on both paths against the batch functions. benchmarks/bench_runtime.py times it beside the numpy
path and scipy.
"""

from __future__ import annotations

import math
import os

import numpy as np

from ddenrich.descriptors import GAUSS_NORM

__all__ = ["available", "use_compiled", "compiled_enabled"]

#: The compiled window takes cutoffs up to this (the numpy form clips the Hermite factors above).
MAX_WINDOW_CUTOFF = 40.0

#: Environment variable that switches the compiled path on at import ("1").
ENV = "DDENRICH_COMPILED"
#: Largest N the compiled loop takes: above it OpenBLAS's gemv reads the keys faster
#: (benchmarks/bench_runtime.py: 0.40 ms compiled against 0.29 ms numpy at N = 10000,
#: 34 against 48 us at N = 1000; docs/METHOD.md §8.5).
MAX_N = 4096

_state = {"enabled": False, "kernel": None, "window": None, "nearest": None, "stamp": None}


def available() -> bool:
    """Whether numba can be imported (the ``compiled`` extra is installed)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def compiled_enabled() -> bool:
    """Whether the single-query weights run compiled."""
    return _state["enabled"]


def use_compiled(enabled: bool = True) -> bool:
    """Switch the compiled single-query weights on or off; returns the previous setting.

    Switching on compiles the loop (about a second the first time; numba caches it on disk
    next to this module where it may write), so no frame pays for it.

    Raises
    ------
    ImportError
        ``enabled`` and numba is not installed (``pip install ddenrich[compiled]``).
    """
    previous = _state["enabled"]
    if enabled and _state["kernel"] is None:
        numba = _numba()
        _state["kernel"] = _build_kernel(numba)
        _state["window"], _state["nearest"] = _build_window_kernels(numba)
        _state["stamp"] = _build_stamp_kernel(numba)
        _warm_up(_state["kernel"], _state["window"], _state["nearest"], _state["stamp"])
    _state["enabled"] = bool(enabled)
    return previous


def kernel():
    """The compiled loop when the compiled path is on, else None: ``fused_weights(s, d, matrix,
    members, log_norm, params)`` -> the weights, or an empty array where the query is declined."""
    return _state["kernel"] if _state["enabled"] else None


def window_kernels():
    """``(window_sums, nearest_row)`` when the compiled path is on, else None (module
    :func:`_build_window_kernels`)."""
    return (_state["window"], _state["nearest"]) if _state["enabled"] else None


def stamp_kernel():
    """``stamp_offsets`` (:func:`_build_stamp_kernel`) when the compiled path is on, else None."""
    return _state["stamp"] if _state["enabled"] else None


def window_parameters(h: float, cutoff: float, order: int) -> np.ndarray:
    """The compiled window's scalars: [1/h, cutoff^2, (2 pi)^(-3/2) h^-3, order]."""
    return np.array([1.0 / h, cutoff * cutoff, GAUSS_NORM * h**-3, float(order)])


def orbit_members(orbit_sums, width: int) -> np.ndarray:
    """For every entry f of the query q, the column of the fused matrix it is summed onto:
    the row of the 0/1 matrix ``orbit_sums`` (C, with ``C q`` the orbit sums) holding f's 1,
    or f itself without orbits."""
    if orbit_sums is None:
        return np.arange(width, dtype=np.int64)
    return np.ascontiguousarray(np.argmax(orbit_sums, axis=0).astype(np.int64))


def _numba():
    try:
        import numba
    except ImportError as err:
        raise ImportError("use_compiled: numba is not installed; install the extra with "
                          "`pip install ddenrich[compiled]` (or call use_compiled(False))") from err
    return numba


def _build_window_kernels(numba):
    """The deformation descriptor's single window in one pass (orders 1 and 2, cutoff <= 40).

    ``window_sums(points, volumes, rows, q, U, params)`` visits the candidate ``rows`` of
    the bound points once and returns, over those with |x - q| <= cutoff h (r = (x - q)/h,
    w = (2 pi)^(-3/2) exp(-|r|^2/2) V / h^3, L = [w, w H_J(r)] the rows of
    ddenrich.descriptors._mls.weighted_rows, H_1 = r, H_2 = r_i r_j - delta_ij):

        full = sum r L^T (3, 1 + D_H)    hermite = sum w H_J (D_H,)    total = sum w
        sums = sum (u - u_ref) L^T (3, 1 + D_H), u = U / h, u_ref the first window point's

    with u_ref, the window's size and whether U is finite on every candidate row: what
    ``WindowSet.from_sums`` and ``evaluate_sums`` turn into the descriptor. The numpy form
    makes the same sums in ~20 array passes over the window.

    ``nearest_row(P, p, scale, rtol)`` -> (i, |P_i - p|^2): the lowest i whose distance
    ties with the smallest d (within ``rtol (d + scale)``: the tie rule of
    ddenrich.descriptors._ties.first_nearest, numpy's path), in two passes.
    """

    @numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
    def window_sums(points, volumes, rows, q, U, params):
        inv_h, c2, scale, order = params[0], params[1], params[2], int(params[3])
        width = 4 if order == 1 else 10
        full = np.zeros((3, width))
        sums = np.zeros((3, width))
        hermite = np.zeros(width - 1)
        ref = np.zeros(3)
        row = np.empty(width)
        total, check, count = 0.0, 0.0, 0
        q0, q1, q2 = q[0], q[1], q[2]
        for k in range(rows.shape[0]):
            m = rows[k]
            u0, u1, u2 = U[m, 0] * inv_h, U[m, 1] * inv_h, U[m, 2] * inv_h
            check += u0 + u1 + u2
            r0, r1, r2 = (points[m, 0] - q0) * inv_h, (points[m, 1] - q1) * inv_h, (points[m, 2] - q2) * inv_h
            d2 = r0 * r0 + r1 * r1 + r2 * r2
            if d2 > c2:
                continue
            if count == 0:
                ref[0], ref[1], ref[2] = u0, u1, u2
            count += 1
            w = math.exp(-0.5 * d2) * volumes[m] * scale
            row[0], row[1], row[2], row[3] = w, w * r0, w * r1, w * r2
            if order == 2:  # (2,0,0) (1,1,0) (1,0,1) (0,2,0) (0,1,1) (0,0,2), He_2(x) = x^2 - 1
                row[4], row[5], row[6] = row[1] * r0 - w, row[1] * r1, row[1] * r2
                row[7], row[8], row[9] = row[2] * r1 - w, row[2] * r2, row[3] * r2 - w
            v0, v1, v2 = u0 - ref[0], u1 - ref[1], u2 - ref[2]
            total += w
            for j in range(width):
                x = row[j]
                full[0, j] += r0 * x
                full[1, j] += r1 * x
                full[2, j] += r2 * x
                sums[0, j] += v0 * x
                sums[1, j] += v1 * x
                sums[2, j] += v2 * x
            for j in range(1, width):
                hermite[j - 1] += row[j]
        return full, hermite, total, sums, ref, count, math.isfinite(check)

    @numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
    def nearest_row(P, p, scale, rtol):
        best = np.inf
        p0, p1, p2 = p[0], p[1], p[2]
        for i in range(P.shape[0]):
            a, b, c = P[i, 0] - p0, P[i, 1] - p1, P[i, 2] - p2
            best = min(best, a * a + b * b + c * c)
        d = math.sqrt(best)
        limit = d + rtol * (d + scale)
        limit *= limit
        for i in range(P.shape[0]):
            a, b, c = P[i, 0] - p0, P[i, 1] - p1, P[i, 2] - p2
            d2 = a * a + b * b + c * c
            if d2 <= limit:
                return i, d2
        return 0, best

    return window_sums, nearest_row


def _build_stamp_kernel(numba):
    """The stamp's offsets at the surface vertices around the contact in one pass.

    ``stamp_offsets(cand, P, normals, q, B, R, G, same_side, selected, b, nodes, masks,
    partial, M, taper, offsets)`` does what BoundEnricher._one does with ~10 numpy calls for
    "detail" stamps: per candidate vertex c, local = (P_c - q) B; kept where
    |local| <= R componentwise and normals_c . b_z > same_side; the bilinear corners of
    (local_x, local_y) in the G x G grid (ddenrich.runtime._stamps.bilinear_corners: 0 outside
    [0, G-1]^2 after scaling); psi = sum_q w_q sum_j b_j nodes[selected_j, q] over the
    corners q, divided by max(sum_q w_q sum_j |b_j| masks[selected_j, q] / sum_j |b_j|, 1/2)
    where some mask is partial (BlendModel.sample); offsets_c += w(local_z) psi M with the
    depth taper w (ddenrich.runtime._stamps.border_taper of local_z, band ``taper``). Returns
    the kept vertices, in candidate order.
    """

    @numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
    def stamp_offsets(cand, P, normals, q, B, R, G, same_side, selected, b, nodes, masks, partial, M, taper,
                      offsets):
        kept = np.empty(cand.shape[0], dtype=np.int64)
        n_kept = 0
        scale = (G - 1) / (2.0 * R)
        top = G - 1.0
        k = selected.shape[0]
        absb = 0.0
        for j in range(k):
            absb += abs(b[j])
        corner = np.empty(4, dtype=np.int64)
        weight = np.empty(4)
        for c in range(cand.shape[0]):
            v = cand[c]
            d0, d1, d2 = P[v, 0] - q[0], P[v, 1] - q[1], P[v, 2] - q[2]
            x = d0 * B[0, 0] + d1 * B[1, 0] + d2 * B[2, 0]
            y = d0 * B[0, 1] + d1 * B[1, 1] + d2 * B[2, 1]
            z = d0 * B[0, 2] + d1 * B[1, 2] + d2 * B[2, 2]
            if abs(x) > R or abs(y) > R or abs(z) > R:
                continue
            if normals[v, 0] * B[0, 2] + normals[v, 1] * B[1, 2] + normals[v, 2] * B[2, 2] <= same_side:
                continue
            kept[n_kept] = v
            n_kept += 1
            ux, uy = (x + R) * scale, (y + R) * scale
            cx, cy = min(max(ux, 0.0), top), min(max(uy, 0.0), top)
            inside = cx == ux and cy == uy
            ix, iy = min(math.floor(cx), G - 2), min(math.floor(cy), G - 2)
            fx, fy = cx - ix, cy - iy
            base = int(ix) * G + int(iy)
            corner[0], corner[1], corner[2], corner[3] = base, base + 1, base + G, base + G + 1
            if inside:
                weight[0], weight[1] = (1.0 - fx) * (1.0 - fy), (1.0 - fx) * fy
                weight[2], weight[3] = fx * (1.0 - fy), fx * fy
            else:
                weight[0] = weight[1] = weight[2] = weight[3] = 0.0
            p0 = p1 = p2 = 0.0
            cover = 0.0
            for t in range(4):
                w = weight[t]
                n = corner[t]
                a0 = a1 = a2 = 0.0
                f = 0.0
                for j in range(k):
                    e = selected[j]
                    bj = b[j]
                    a0 += bj * nodes[e, n, 0]
                    a1 += bj * nodes[e, n, 1]
                    a2 += bj * nodes[e, n, 2]
                    if partial:
                        f += abs(bj) * masks[e, n]
                p0 += w * a0
                p1 += w * a1
                p2 += w * a2
                cover += w * f
            if partial and absb > 0.0:
                den = max(cover / absb, 0.5)
                p0, p1, p2 = p0 / den, p1 / den, p2 / den
            if taper > 0.0:  # the depth taper: a raised cosine over |z| in [(1 - taper) R, R]
                u = min(max((R - abs(z)) / (taper * R), 0.0), 1.0)
                wz = 0.5 * (1.0 - math.cos(math.pi * u))
                p0, p1, p2 = p0 * wz, p1 * wz, p2 * wz
            for i in range(3):
                offsets[v, i] += p0 * M[0, i] + p1 * M[1, i] + p2 * M[2, i]
        return kept[:n_kept]

    return stamp_offsets


def _build_kernel(numba):
    @numba.njit(cache=True, nogil=True, boundscheck=False, error_model="numpy")
    def fused_weights(s, d, matrix, members, log_norm, params):
        eps_sq, near, near_per_site_sq, sqrt_au, eps, log_floor, shepard = (
            params[0], params[1], params[2], params[3], params[4], params[5], params[6] != 0.0)
        ds, du = s.shape[0], d.shape[0]
        n, m = matrix.shape
        ss = 0.0
        for f in range(ds):
            ss += s[f] * s[f]
        dd = 0.0
        for f in range(du):
            dd += d[f] * d[f]
        if not (ss + dd < 1e200 and dd >= eps_sq):
            return np.empty(0)
        out = np.empty(n)
        norm = math.sqrt(dd)
        inv = 1.0 / norm
        q = np.zeros(m)
        for f in range(ds):
            q[members[f]] += s[f]
        for f in range(du):
            q[members[ds + f]] += d[f] * inv
        q[members[ds + du]] += 1.0
        q[members[ds + du + 1]] += ss
        for j in range(n):
            out[j] = matrix[j, 0] * q[0]
        for k in range(1, m):  # column-major matrix: the inner loop runs down a column
            qk = q[k]
            for j in range(n):
                out[j] += matrix[j, k] * qk
        top = out[0]
        for j in range(1, n):
            top = max(top, out[j])
        if not top <= -(near + near_per_site_sq * ss):
            return np.empty(0)
        if log_norm.shape[0]:
            ln = sqrt_au * math.log(norm + eps)
            top = -np.inf
            for j in range(n):
                dm = log_norm[j] - ln
                out[j] -= dm * dm
                top = max(top, out[j])
        if not shepard:
            for j in range(n):
                out[j] = math.exp(max(out[j], log_floor))
            return out
        total = 0.0
        for j in range(n):
            e = math.exp(out[j] - top)
            out[j] = e
            total += e
        scale = 1.0 / total
        for j in range(n):
            out[j] *= scale
        return out

    return fused_weights


def _warm_up(fused_weights, window_sums, nearest_row, stamp_offsets) -> None:
    """Compile for the argument types the runtime passes (one call each on tiny arrays)."""
    fused_weights(np.ones(1), np.ones(1), np.asfortranarray(np.full((1, 4), -1.0)),
                  np.arange(4, dtype=np.int64), np.empty(0), kernel_parameters(1e-24, 0.0, 0.0, 1.0, 1e-12,
                                                                               -1e300, True))
    X = np.eye(3)
    window_sums(X, np.ones(3), np.arange(3, dtype=np.int64), np.zeros(3), X, window_parameters(1.0, 5.0, 2))
    nearest_row(X, np.zeros(3), 1.0, 1e-12)
    for partial in (False, True):
        stamp_offsets(np.arange(3, dtype=np.int64), X, X, np.zeros(3), X, 1.0, 2, 1e-6,
                      np.zeros(1, dtype=np.int64), np.ones(1), np.zeros((1, 4, 3)), np.ones((1, 4)), partial,
                      X, 0.2, np.zeros((3, 3)))


def kernel_parameters(eps_sq, near, near_per_site_sq, sqrt_au, eps, log_floor, shepard) -> np.ndarray:
    """The compiled loop's scalars in one array (one argument to unbox instead of seven)."""
    return np.array([eps_sq, near, near_per_site_sq, sqrt_au, eps, log_floor, 1.0 if shepard else 0.0])


if os.environ.get(ENV, "") == "1":
    use_compiled(True)
