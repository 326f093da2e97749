"""The optional compiled path of the single-query weights (numba; ``pip install ddenrich[compiled]``).

numpy stays the reference and the default: :func:`use_compiled` switches the fused chordal
kernel (:class:`ddenrich.runtime._kernel.FusedChordalKernel`) to one compiled loop that does
what its numpy form does in ~10 array calls, each of which costs ~1 us of interpreter and
dispatch overhead whatever N is:

    |rho|^2, |mu|^2           (finite, below MAX_ABS, not at rest; else: declined)
    q = [rho, mu/|mu|, 1, |rho|^2]  summed onto the keys' index orbits where they have them
    log w_j = (K q)_j          (declined next to a key: max log w > -near)
    log w_j -= a_u (ln(|mu_j| + eps) - ln(|mu| + eps))^2      ("ncc+magnitude")
    w = exp(log w - max) / sum   (shepard)   or   exp(max(log w, LOG_FLOOR))   (rbf)

A declined query returns None, exactly where the numpy form does, and the caller takes the
term-by-term path. Above ``MAX_N`` examples the numpy form runs (its BLAS product is faster). ``tests/runtime/test_compiled.py`` checks both forms agree to 1e-12 on the
hot-path tests' queries (widths from 1e-30 to 1e4, keys at rest, duplicates, N >= 256 on the
orbits). benchmarks/bench_runtime.py times it beside the numpy path and scipy.
"""

from __future__ import annotations

import math
import os

import numpy as np

__all__ = ["available", "use_compiled", "compiled_enabled"]

#: Environment variable that switches the compiled path on at import ("1").
ENV = "DDENRICH_COMPILED"
#: Largest N the compiled loop takes: above it OpenBLAS's gemv reads the keys faster
#: (benchmarks/bench_runtime.py: 0.40 ms compiled against 0.29 ms numpy at N = 10000,
#: 34 against 48 us at N = 1000; docs/METHOD.md §8.5).
MAX_N = 4096

_state = {"enabled": False, "kernel": None}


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
        _state["kernel"] = _build_kernel()
        _warm_up(_state["kernel"])
    _state["enabled"] = bool(enabled)
    return previous


def kernel():
    """The compiled loop when the compiled path is on, else None: ``fused_weights(s, d, matrix,
    members, log_norm, params)`` -> the weights, or an empty array where the query is declined."""
    return _state["kernel"] if _state["enabled"] else None


def orbit_members(orbit_sums, width: int) -> np.ndarray:
    """For every entry f of the query q, the column of the fused matrix it is summed onto:
    the row of the 0/1 matrix ``orbit_sums`` (C, with ``C q`` the orbit sums) holding f's 1,
    or f itself without orbits."""
    if orbit_sums is None:
        return np.arange(width, dtype=np.int64)
    return np.ascontiguousarray(np.argmax(orbit_sums, axis=0).astype(np.int64))


def _build_kernel():
    try:
        import numba
    except ImportError as err:
        raise ImportError("use_compiled: numba is not installed; install the extra with "
                          "`pip install ddenrich[compiled]` (or call use_compiled(False))") from err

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


def _warm_up(fused_weights) -> None:
    """Compile for the argument types the fused kernel passes (one call on a 1 x 4 matrix)."""
    fused_weights(np.ones(1), np.ones(1), np.asfortranarray(np.full((1, 4), -1.0)), np.arange(4, dtype=np.int64),
                  np.empty(0), kernel_parameters(1e-24, 0.0, 0.0, 1.0, 1e-12, -1e300, True))


def kernel_parameters(eps_sq, near, near_per_site_sq, sqrt_au, eps, log_floor, shepard) -> np.ndarray:
    """The compiled loop's scalars in one array (one argument to unbox instead of seven)."""
    return np.array([eps_sq, near, near_per_site_sq, sqrt_au, eps, log_floor, 1.0 if shepard else 0.0])


if os.environ.get(ENV, "") == "1":
    use_compiled(True)
