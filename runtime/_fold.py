"""The fold: a blending model's coefficient stamps for fixed kernel widths (docs/METHOD.md §7.1).

**rbf**: ``Phi[i, j] = w_j(rho_i, mu_i)`` over the examples' keys, ``C = (Phi + lambda I)^-1
Psi`` through the spectrum of Phi, with lambda raised by the stability guard when
``max_amplification`` is given (:mod:`ddenrich.runtime._spectrum`, docs/METHOD.md §7.3);
for fine stamps also the fold of the masks (``extra["unity"]``). **shepard**: the stamps
themselves. Used by :meth:`ddenrich.runtime.BlendModel.fit`, which checks the arguments
and builds the model.
"""

from __future__ import annotations

import numpy as np

from ._errors import SingularKernelError
from ._examples import ExampleSet
from ._kernel import ExampleKeys, log_weights, width_coefficient
from ._spectrum import KernelSpectrum, compress_rows, stable_regularization, stamp_scale

__all__ = ["fold"]


def fold(keys: ExampleKeys, examples: ExampleSet, blend: str, sigma_rho: float, sigma_u: float, lam: float,
         bound: float | None, info: dict) -> tuple[np.ndarray, dict, float]:
    """The coefficient stamps of ``examples`` (arguments checked by the caller).

    Parameters
    ----------
    keys : ExampleKeys
        The examples' site and deformation vectors, metric and kernel.
    examples : ExampleSet
    blend : {"rbf", "shepard"}
    sigma_rho, sigma_u : float
        Kernel widths (> 0).
    lam : float
        The requested lambda >= 0.
    bound : float or None
        The amplification bound of the stability guard (None: lambda as given).
    info : dict
        Receives the diagnostics (rbf: ``amplification_requested`` with a bound,
        ``condition``, ``min_eigenvalue``, ``amplification``, ``coefficient_ratio``).

    Returns
    -------
    coefficients : ndarray of shape (N, G, G, 3)
    extra : dict of str to ndarray
        ``"unity"`` (N, G, G) for fine stamps, else empty.
    lam : float
        The lambda folded with.

    Raises
    ------
    SingularKernelError
        rbf with ``Phi + lambda I`` singular (the message lists duplicate examples).
    """
    n = examples.n
    extra: dict = {}
    if blend == "rbf":
        drho2, du2 = keys.pairwise_sq_distances()
        phi = np.exp(log_weights(drho2, du2, width_coefficient(sigma_rho), width_coefficient(sigma_u)))
        spectrum = KernelSpectrum(phi)
        Y = examples.stamps.reshape(n, -1)
        scale = stamp_scale(examples.stamps)
        if bound is not None:
            lam, _, requested = stable_regularization(spectrum, spectrum.V.T @ compress_rows(Y), scale, lam,
                                                      bound)
            info["amplification_requested"] = requested
        if spectrum.singular(lam):
            mag = np.abs(spectrum.shifted(lam))
            dup = _duplicates(drho2, du2, examples.keys)
            raise SingularKernelError(
                f"regularization: Phi + lambda I with lambda = {lam:g} is singular"
                + (f"; duplicate examples (identical descriptors): {dup}" if dup else "")
                + f" (Phi + lambda I: singular (smallest |eigenvalue| {mag.min():.3g}, largest "
                  f"{mag.max():.3g}));"
                + " expected regularization > 0 (e.g. 1e-8) or distinct examples")
        C = spectrum.solve(lam, Y)
        coefficients = C.reshape(examples.stamps.shape)
        if examples.descriptor.get("stamp_kind") == "fine":  # the interpolated share of the masks
            extra["unity"] = spectrum.solve(lam, examples.masks.reshape(n, -1).astype(np.float64)).reshape(
                examples.masks.shape)
        info["condition"] = spectrum.condition(lam)
        info["min_eigenvalue"] = float(spectrum.L.min())
        flat = C.reshape(n, -1)
        info["amplification"] = ((float(np.sqrt(np.einsum("ij,ij->i", flat, flat).max())) / scale)
                                 if scale > 0 else 0.0)
        top = float(np.abs(examples.stamps).max())
        info["coefficient_ratio"] = float(np.abs(C).max()) / top if top > 0 else 0.0
    else:
        coefficients = examples.stamps.copy()
        if examples.descriptor.get("stamp_kind") == "fine":
            extra["unity"] = examples.masks.astype(np.float64)
    return coefficients, extra, lam


def _duplicates(drho2, du2, keys, limit: int = 5) -> list:
    i, j = np.nonzero(np.triu((drho2 == 0.0) & (du2 == 0.0), 1))
    return [(keys[a], keys[b]) for a, b in zip(i[:limit], j[:limit])]
