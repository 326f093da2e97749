"""Sites: the segmentation and its outputs, stamps and the render surface.

The names of the module that was ``ddenrich.acquisition.sites`` before the stages (now
:mod:`ddenrich.acquisition.sites.segmentation` and its neighbours) are importable from here with a
:class:`DeprecationWarning` that names their module.
"""

from .._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "DuplicateSiteWarning", "SILHOUETTE_SAMPLE", "N_INIT", "Segmentation", "segment_sites",
        "moment_polynomial_angle", "choose_k", "snap_to_vertices", "merge_duplicate_points",
        "region_site_spread", "apply_transfer_floor",
    ], "ddenrich.acquisition.sites.segmentation"),
    **dict.fromkeys([
        "plot_segmentation", "write_segmentation_vtu",
    ], "ddenrich.acquisition.sites.segmentation_output"),
})
