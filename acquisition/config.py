"""Deprecated old path of :mod:`ddenrich.acquisition.scene.config`.

acquisition/ is grouped by pipeline stage: its names are importable from here with a
:class:`DeprecationWarning` that names the new module; import them from there.
"""

import runpy

from ._moved import moved

__getattr__ = moved(__name__, {
    **dict.fromkeys([
        "Point", "SceneSection", "LayerConfig", "GENERATED_SUPPORTS", "ObjectConfig", "MeshConfig",
        "SolverConfig", "CoarseConfig", "DescriptorConfig", "RestrictConfig", "SitesConfig",
        "ToolConfig", "PatternConfig", "StampConfig", "FitConfig", "FIT_KEYS", "OutputConfig",
        "DemoConfig", "SceneConfig", "parse_scene", "load_scene", "PLAN_ONLY_KEYS",
        "scene_hash", "CROSS_CHECKS",
    ], "ddenrich.acquisition.scene.config"),
    **dict.fromkeys([
        "MAX_TOOL_FRACTION", "tool_size_errors", "generated_bounds", "estimated_cells", "object_size_errors",
    ], "ddenrich.acquisition.scene.size_checks"),
})


if __name__ == "__main__":  # python -m ddenrich.acquisition.config: the generator's old path
    runpy.run_module("ddenrich.acquisition.scene.config", run_name="__main__", alter_sys=True)
