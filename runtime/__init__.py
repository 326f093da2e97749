"""ddenrich.runtime: the lightweight enrichment module a simulator imports (numpy + h5py).

Public API (docs/INTERFACES.md, docs/ARCHITECTURE.md §6):

- :class:`Enricher` -- ``Enricher.load(path)``, ``.weights(site, deformation)``,
  ``.bind(points, volumes, surface_points, surface_normals, surface_triangles=None)``
- :class:`BoundEnricher` -- ``.enrich(contact_point, displacement, surface_displacement=None,
  tool=None)`` -> :class:`EnrichResult`
- :class:`Coupling` -- the coarse coupling the examples were made with (``Enricher.coupling``):
  ``.constraints(contact_point, tool_motion, CoarseSurface(...))`` -> :class:`CoarseConstraints`,
  the linear constraints a simulator imposes on its coarse model
- :class:`KernelWidths` -- ``KernelWidths(...).fit(database)``: kernel widths by
  leave-one-out (Rippa's closed form for the RBF blend) and the folded model;
  ``.save(database)`` stores it
- :class:`ExampleSet`, :class:`BlendModel` -- the arrays behind them
- :func:`stamp_coordinates`, :func:`sample_stamp` -- the stamp grid convention
- :func:`loo_errors`, :func:`loo_residuals` -- the cross-validation itself
- :func:`use_compiled` -- the optional compiled single-query weights (numba, the
  ``compiled`` extra; numpy stays the default and the reference)
- shared with the acquisition toolkit: :func:`sphere_sweep`, :func:`split_motion` (the
  couplings' tool geometry), :class:`ExampleKeys`, :func:`log_weights`,
  :func:`width_coefficient` (the kernel), :func:`border_taper` (the stamp's taper),
  :func:`closest_on_triangles`, :func:`match_rows` (surface queries)

Imports only numpy, h5py, :mod:`ddenrich.descriptors` and :mod:`ddenrich.database` (numba
only after ``use_compiled(True)`` or ``DDENRICH_COMPILED=1``).
"""

from ._bound import ROTATIONS, BoundEnricher, EnrichResult
from ._compiled import compiled_enabled, use_compiled
from ._coupling import (
    COUPLINGS,
    CoarseConstraints,
    CoarseSurface,
    Coupling,
    sphere_sweep,
    split_motion,
    tool_motion,
)
from ._enricher import Enricher
from ._errors import (
    ContactError,
    EmptyExampleSetError,
    LegacyModelWarning,
    NotFittedError,
    SingularKernelError,
    StaleModelError,
)
from ._examples import ExampleSet
from ._fit import KernelWidths
from ._kernel import KERNELS, METRICS, ExampleKeys, log_weights, width_coefficient
from ._loo import loo_errors, loo_residuals
from ._model import BLENDS, BlendModel
from ._stamps import border_taper, sample_stamp, stamp_coordinates
from ._surface import closest_on_triangles, match_rows

__all__ = [
    "Enricher",
    "BoundEnricher",
    "EnrichResult",
    "Coupling",
    "CoarseSurface",
    "CoarseConstraints",
    "COUPLINGS",
    "tool_motion",
    "KernelWidths",
    "ExampleSet",
    "BlendModel",
    "stamp_coordinates",
    "sample_stamp",
    "loo_errors",
    "loo_residuals",
    "use_compiled",
    "compiled_enabled",
    "METRICS",
    "KERNELS",
    "BLENDS",
    "ROTATIONS",
    "NotFittedError",
    "EmptyExampleSetError",
    "SingularKernelError",
    "StaleModelError",
    "ContactError",
    "LegacyModelWarning",
    "split_motion",
    "sphere_sweep",
    "ExampleKeys",
    "log_weights",
    "width_coefficient",
    "border_taper",
    "closest_on_triangles",
    "match_rows",
]
