"""ddenrich.acquisition: the offline, heavy part of the toolkit.

Gmsh meshing, FEniCSx (DOLFINx) hyperelastic contact solves, site clustering
(scikit-learn), stamps, the batch CLI and the experiment runners. Importing this package
is cheap: each module imports its heavy library itself, and DOLFINx is always imported
through :mod:`ddenrich.acquisition._fenics` (mpi4py first).
"""

from .scene._schema import ConfigError

__all__ = ["ConfigError"]
