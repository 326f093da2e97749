"""ddenrich.descriptors: Hermite-moment site and deformation descriptors (numpy only).

Functional core (docs/METHOD.md §1-§6):

* ``hermite_tensors``          multivariate Hermite tensors H_0..H_N (eq. 3)
* ``site_descriptor``          rho_0..rho_N of the density around p (eqs. 7-8)
* ``deformation_descriptor``   mu_1..mu_N of the rigid-motion-free displacement (eqs. 10-11)
* ``prepare_window``           the same at one contact point, prepared once for many
                               displacements (``DeformationWindow.descriptor``, microseconds)
* ``stamping_frame``           the frame B (4.4) with the recorded rule
                               (``stamping_frame_from_vectors``: from flat world vectors)
* ``rotate``                   change of basis of any tensor (eq. 18)
                               (``rotate_flat``: of every moment of a flat descriptor vector)
* ``site_distance``            d_rho (eq. 9)
* ``deformation_distance``     d_u (eq. 14) and the amplitude-aware variant
* ``deformation_features``     feature map of the runtime's positive definite kernel
                               (``deformation_kernel_distance``: sqrt(2 d_u), ...)
* ``mesh_quadrature``, ``boundary_surface``   points / volumes / surface of a tet mesh

Shared names the database and the runtime import: ``FRAME_RULES`` (the stamping frame's
rules), ``DEFORMATION_METRICS``, ``site_length(order)`` and ``deformation_length(order)``
(the flat vectors' lengths D_rho and D_u); the project's input checks (``as_real_array``,
``as_positive_float``, ``as_index_array``, ``as_bool_array``, ``as_integer``, ``as_choice``);
the tie rules (``TIE_RTOL``, ``first_nearest``); and what the runtime's bound enricher builds
on (``blended_frame``, ``WindowSet``, ``GAUSS_NORM``).

``ddenrich.descriptors.synthetic`` holds test objects and the Table-1 deformation modes.
"""

from ._deformation import (
    DeformationDescriptor,
    DeformationWindow,
    deformation_descriptor,
    deformation_length,
    prepare_window,
)
from ._distance import (
    DEFORMATION_METRICS,
    deformation_distance,
    deformation_features,
    deformation_kernel_distance,
    site_distance,
)
from ._frame import FRAME_RULES, stamping_frame, stamping_frame_from_vectors
from ._frame_blend import blended_frame
from ._hermite import hermite_tensors
from ._kernel import GAUSS_NORM
from ._mesh import Surface, boundary_surface, mesh_quadrature
from ._mls import WindowSet
from ._site import SiteDescriptor, site_descriptor, site_length
from ._tensor import rotate, rotate_flat
from ._ties import TIE_RTOL, first_nearest
from ._validation import (
    DegenerateWindowWarning,
    DescriptorWarning,
    InvertedDeformationWarning,
    UnderResolvedWindowWarning,
    as_bool_array,
    as_choice,
    as_index_array,
    as_integer,
    as_positive_float,
    as_real_array,
)

__all__ = [
    "hermite_tensors",
    "site_descriptor",
    "SiteDescriptor",
    "deformation_descriptor",
    "DeformationDescriptor",
    "prepare_window",
    "DeformationWindow",
    "stamping_frame",
    "stamping_frame_from_vectors",
    "FRAME_RULES",
    "site_length",
    "deformation_length",
    "rotate",
    "rotate_flat",
    "site_distance",
    "deformation_distance",
    "deformation_features",
    "deformation_kernel_distance",
    "DEFORMATION_METRICS",
    "mesh_quadrature",
    "boundary_surface",
    "Surface",
    "DescriptorWarning",
    "UnderResolvedWindowWarning",
    "DegenerateWindowWarning",
    "InvertedDeformationWarning",
    "as_real_array",
    "as_positive_float",
    "as_index_array",
    "as_bool_array",
    "as_integer",
    "as_choice",
    "blended_frame",
    "WindowSet",
    "GAUSS_NORM",
    "TIE_RTOL",
    "first_nearest",
]
