"""Deprecated old path of :mod:`ddenrich.acquisition.scene.materials`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "MATERIALS", "MIXED_MATERIALS", "lame", "MaterialConfig", "neo_hookean_energy",
        "neo_hookean_mixed_energy", "neo_hookean_piola", "linear_elastic_energy",
        "linear_elastic_mixed_energy", "material_regions",
    ], "ddenrich.acquisition.scene.materials"),
})
