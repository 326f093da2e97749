"""Materials: hyperelastic strain energies as UFL forms (a registry).

A material is named by ``model`` in a scene's ``material`` table; its parameters are the
Young's modulus E (Pa) and Poisson ratio nu, converted to Lamé parameters
mu = E / (2 (1 + nu)), lambda = E nu / ((1 + nu)(1 - 2 nu)).

Each registered model is a strain-energy density psi(F) (Pa = J/m^3) of the deformation
gradient F = I + grad u. Every model splits as

    psi(F) = psi_shear(F) + U(theta(F)),   U(theta) = lambda/2 theta^2,

with a volumetric measure theta (ln J for neo-Hookean, tr eps for linear elasticity). The
near-incompressible *mixed* form (``solver.formulation = "mixed"``, Taylor-Hood P2-P1)
replaces U by a perturbed Lagrangian in an independent pressure-like field p,

    psi_mixed(F, p) = psi_shear(F) + p theta(F) - p^2 / (2 lambda),

whose stationarity in p gives back p = lambda theta and psi, so it solves the same
continuous problem, but stays well posed as lambda -> infinity (nu -> 1/2): the constraint
theta = p / lambda -> 0 is then enforced by the inf-sup stable P1 pressure instead of by a
huge penalty on the displacement, which locks low-order elements.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ._schema import Registry, in_range, option, positive

__all__ = [
    "MATERIALS",
    "MIXED_MATERIALS",
    "MaterialConfig",
    "lame",
    "linear_elastic_energy",
    "linear_elastic_mixed_energy",
    "material_regions",
    "neo_hookean_energy",
    "neo_hookean_mixed_energy",
    "neo_hookean_piola",
]

MATERIALS = Registry("material model")
#: the same models in the mixed u-p form psi(F, p); builders take (F, p, E, nu)
MIXED_MATERIALS = Registry("mixed material model")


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


# -- neo-Hookean ---------------------------------------------------------------------


def _neo_hookean_shear(F, mu):
    import ufl

    J = ufl.det(F)
    I_C = ufl.tr(F.T * F)
    return (mu / 2) * (I_C - 3) - mu * ufl.ln(J)


@MATERIALS.register("neo-hookean", MaterialConfig)
def neo_hookean_energy(F, E: float, nu: float):
    """Compressible neo-Hookean energy density (Pa).

    psi = mu/2 (I_C - 3) - mu ln J + lambda/2 (ln J)^2,  I_C = tr(F^T F), J = det F.

    Its first Piola-Kirchhoff stress is :func:`neo_hookean_piola`.
    """
    import ufl

    mu, lmbda = lame(E, nu)
    J = ufl.det(F)
    return _neo_hookean_shear(F, mu) + (lmbda / 2) * ufl.ln(J) ** 2


@MIXED_MATERIALS.register("neo-hookean", MaterialConfig)
def neo_hookean_mixed_energy(F, p, E: float, nu: float):
    """Mixed (perturbed-Lagrangian) neo-Hookean energy density (Pa).

    psi = mu/2 (I_C - 3) - mu ln J + p ln J - p^2 / (2 lambda);  p (Pa) is the pressure-like
    field, at stationarity p = lambda ln J.
    """
    import ufl

    mu, lmbda = lame(E, nu)
    J = ufl.det(F)
    return _neo_hookean_shear(F, mu) + p * ufl.ln(J) - p**2 / (2 * lmbda)


def neo_hookean_piola(F: np.ndarray, E: float, nu: float) -> np.ndarray:
    """Closed-form first Piola-Kirchhoff stress of :func:`neo_hookean_energy` (Pa).

    P = d psi / d F = mu (F - F^{-T}) + lambda ln(J) F^{-T}.

    Parameters
    ----------
    F : ndarray of shape (3, 3)
        Deformation gradient, det F > 0.
    """
    F = np.asarray(F, dtype=float)
    mu, lmbda = lame(E, nu)
    J = np.linalg.det(F)
    if not J > 0:
        raise ValueError(f"F: expected det F > 0, got {J}")
    FinvT = np.linalg.inv(F).T
    return mu * (F - FinvT) + lmbda * np.log(J) * FinvT


# -- linear elasticity ---------------------------------------------------------------


def _strain(F):
    import ufl

    return ufl.sym(F - ufl.Identity(F.ufl_shape[0]))


@MATERIALS.register("linear-elastic", MaterialConfig)
def linear_elastic_energy(F, E: float, nu: float):
    """Small-strain energy density (Pa): psi = mu eps:eps + lambda/2 (tr eps)^2, eps = sym(F - I)."""
    import ufl

    mu, lmbda = lame(E, nu)
    eps = _strain(F)
    return mu * ufl.inner(eps, eps) + (lmbda / 2) * ufl.tr(eps) ** 2


@MIXED_MATERIALS.register("linear-elastic", MaterialConfig)
def linear_elastic_mixed_energy(F, p, E: float, nu: float):
    """Mixed small-strain energy density (Pa): psi = mu eps:eps + p tr eps - p^2 / (2 lambda)."""
    import ufl

    mu, lmbda = lame(E, nu)
    eps = _strain(F)
    return mu * ufl.inner(eps, eps) + p * ufl.tr(eps) - p**2 / (2 * lmbda)


# -- materials on a mesh -------------------------------------------------------------


def material_regions(object_cfg, physical_groups: dict | None, *, model: str | None = None):
    """The materials of an object and the cell tags they occupy.

    A layered object (``object.layers``) has one physical volume group per layer, named
    like the layer, and one named ``"core"`` for the rest, which has ``object.material``.
    Without layers, the whole mesh has ``object.material`` (tag None: every cell).

    Parameters
    ----------
    object_cfg : ObjectConfig
        The scene's ``[object]`` section.
    physical_groups : dict of name -> (dim, tag) or None
        The mesh's physical groups (``MeshData.physical_groups``).
    model : str, optional
        Replace every layer's model by this one (the coarse counterpart's model), keeping
        E and nu.

    Returns
    -------
    list of (MaterialConfig, int or None)
        Pairs (material, cell tag); tag None means all cells.

    Raises
    ------
    ValueError
        If a layer has no physical volume group in the mesh.
    """
    def pick(m):
        return dataclasses.replace(m, model=model) if model is not None else m

    if not object_cfg.layers:
        return [(pick(object_cfg.material), None)]
    groups = {name: tuple(g) for name, g in (physical_groups or {}).items()}
    volumes = {name: tag for name, (dim, tag) in groups.items() if dim == 3}
    regions = []
    for layer in object_cfg.layers:
        if layer.name not in volumes:
            raise ValueError(
                f"object.layers: expected a physical volume group named {layer.name!r} in the mesh, "
                f"got volume groups {sorted(volumes)}"
            )
        regions.append((pick(layer.material), volumes[layer.name]))
    if "core" not in volumes:
        raise ValueError("object.material: expected a physical volume group 'core' in the layered mesh, got "
                         f"{sorted(volumes)}")
    regions.append((pick(object_cfg.material), volumes["core"]))
    return regions
