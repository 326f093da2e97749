"""Materials: hyperelastic strain energies as UFL forms (a registry).

A material is named by ``model`` in a scene's ``material`` table; its parameters are the
Young's modulus E (Pa) and Poisson ratio nu, converted to Lamé parameters
mu = E / (2 (1 + nu)), lambda = E nu / ((1 + nu)(1 - 2 nu)).
"""

from __future__ import annotations

from dataclasses import dataclass

from ._schema import Registry, in_range, option, positive

MATERIALS = Registry("material model")


def lame(E: float, nu: float) -> tuple[float, float]:
    """Lamé parameters (mu, lambda) from Young's modulus E and Poisson ratio nu (Pa)."""
    return E / (2.0 * (1.0 + nu)), E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))


@dataclass(frozen=True, kw_only=True)
class MaterialConfig:
    model: str = option("neo-hookean", doc="strain energy: neo-hookean | linear-elastic")
    E: float = option(doc="Young's modulus", unit="Pa", check=positive)
    nu: float = option(doc="Poisson ratio", check=in_range(-1.0, 0.5, lo_open=True, hi_open=True))
    density: float = option(1.0, doc="relative density rho_m used by the site descriptor", check=positive)

    def _validate(self):
        if self.model not in MATERIALS:
            yield "model", f"expected one of {', '.join(map(repr, MATERIALS.names()))}, got {self.model!r}"


@MATERIALS.register("neo-hookean", MaterialConfig)
def neo_hookean_energy(F, E: float, nu: float):
    """Compressible neo-Hookean energy density (Pa):
    psi = mu/2 (I_C - 3) - mu ln J + lambda/2 (ln J)^2, C = F^T F, J = det F."""
    import ufl

    mu, lmbda = lame(E, nu)
    J = ufl.det(F)
    Ic = ufl.tr(F.T * F)
    return (mu / 2) * (Ic - 3) - mu * ufl.ln(J) + (lmbda / 2) * ufl.ln(J) ** 2


@MATERIALS.register("linear-elastic", MaterialConfig)
def linear_elastic_energy(F, E: float, nu: float):
    """Small-strain energy density (Pa): psi = mu eps:eps + lambda/2 (tr eps)^2, eps = sym(F - I)."""
    import ufl

    mu, lmbda = lame(E, nu)
    eps = ufl.sym(F - ufl.Identity(F.ufl_shape[0]))
    return mu * ufl.inner(eps, eps) + (lmbda / 2) * ufl.tr(eps) ** 2
