"""The tiny scenes of the tests, written as scene TOML files (one copy of each).

``tiny_cube(folder)`` is a cube of edge 2 (coarse mesh 0.5, fine 0.25, P1) pressed twice
(depths 0.05, 0.1) by a sphere of radius 0.3 at two explicit points of its top face;
``tiny_pillow(folder)`` a 3 x 2 x 0.8 box (coarse 0.4, fine 0.1) pressed three times at two
points of its top face. Both write ``<folder>/<name>.toml`` with their output folder
``<folder>/out`` and no ParaView files or figures, and return the path.

Keyword overrides change the scene before it is written. A dotted key sets one value,
``None`` removes it::

    tiny_cube(tmp_path, **{"mesh.fine_size": 0.1, "sites.regions": None})

A plain key sets (or, with ``None``, removes) a whole table, and ``patterns`` is the list of
``[[patterns]]`` tables::

    tiny_cube(tmp_path, solver=None, patterns=[press(0.1)])

A dotted key under a table the scene lacks creates the table (``"fit.grid": 3``). Every
override writes valid TOML; a bad *value* (``"object.material.E": -1.0``, ``float("nan")``, a
misspelt key) is written as given, for the tests of the config checks.
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

__all__ = ["TINY_CUBE", "TINY_PILLOW", "tiny_cube", "tiny_pillow", "press", "scene_data", "write_scene",
           "toml_text"]

_NEO_HOOKEAN = {"model": "neo-hookean", "E": 1.0e5, "nu": 0.3}

#: The tiny cube (``scene.output`` is set by :func:`tiny_cube`).
TINY_CUBE = {
    "scene": {"name": "tiny"},
    "object": {"shape": "cube", "edge": 2.0, "support": "bottom", "material": _NEO_HOOKEAN},
    "mesh": {"coarse_size": 0.5, "fine_size": 0.25, "degree": 1},
    "descriptors": {"window": 0.7},
    "sites": {"regions": 2, "points": [[0.0, 0.0, 2.0], [0.5, 0.25, 2.0]]},
    "tool": {"radius": 0.3},
    "patterns": [{"kind": "press", "depths": [0.05, 0.1]}],
    # A stiff penalty: the default's penetration fails the pass-through guard on this coarse P1 mesh.
    "solver": {"penalty": 200},
    "stamp": {"radius": 0.6, "resolution": 12},
    "output": {"paraview": False, "figures": False},
}

#: The tiny pillow (``scene.output`` is set by :func:`tiny_pillow`).
TINY_PILLOW = {
    "scene": {"name": "pillow"},
    "object": {"shape": "pillow", "size": [3.0, 2.0, 0.8], "support": "bottom", "material": _NEO_HOOKEAN},
    "mesh": {"coarse_size": 0.4, "fine_size": 0.1, "degree": 1},
    "descriptors": {"window": 0.4},
    "sites": {"points": [[0.0, 0.0, 0.8], [-0.9, 0.5, 0.8]]},
    "tool": {"radius": 0.3},
    "patterns": [{"kind": "press", "depths": [0.05, 0.1, 0.15]}],
    "stamp": {"radius": 0.6, "resolution": 12},
    "output": {"paraview": False, "figures": False},
}


def press(*depths: float) -> dict:
    """A ``[[patterns]]`` table: a press to each depth (increasing)."""
    return {"kind": "press", "depths": list(depths)}


def tiny_cube(folder, *, name: str = "tiny", file: str | None = None, **overrides) -> Path:
    """Write the tiny cube as ``<folder>/<file or name.toml>``; output ``<folder>/out``."""
    return write_scene(Path(folder) / (file or f"{name}.toml"), scene_data(TINY_CUBE, folder, name,
                                                                           overrides))


def tiny_pillow(folder, *, name: str = "pillow", file: str | None = None, **overrides) -> Path:
    """Write the tiny pillow as ``<folder>/<file or name.toml>``; output ``<folder>/out``."""
    return write_scene(Path(folder) / (file or f"{name}.toml"), scene_data(TINY_PILLOW, folder, name,
                                                                           overrides))


def scene_data(base: dict, folder, name: str, overrides: dict) -> dict:
    """A deep copy of ``base`` named ``name``, output ``<folder>/out``, with the overrides applied."""
    data = copy.deepcopy(base)
    data["scene"] = {"name": name, "output": str(Path(folder) / "out"),
                     **{k: v for k, v in data["scene"].items()
                                                                          if k not in ("name", "output")}}
    for key, value in overrides.items():
        _set(data, key, copy.deepcopy(value))
    return data


def _set(data: dict, key: str, value) -> None:
    *tables, leaf = key.split(".")
    node = data
    for i, part in enumerate(tables):
        if part not in node:
            if value is None:
                return
            node[part] = {}
        node = node[part]
        if not isinstance(node, dict):
            raise KeyError(f"override {key!r}: {'.'.join(tables[:i + 1])} is not a table")
    if value is None:
        node.pop(leaf, None)
    else:
        node[leaf] = value


def write_scene(path: Path, data: dict) -> Path:
    """Write ``data`` (tables of a scene) as TOML to ``path``; returns ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(toml_text(data))
    return path


def toml_text(data: dict) -> str:
    """TOML of a dict of tables: a dict is a ``[table]`` (nested dicts inline), a list of
    dicts an array of ``[[tables]]``."""
    blocks = []
    for name, table in data.items():
        if isinstance(table, list):
            blocks += [f"[[{name}]]\n" + _pairs(t) for t in table]
        elif isinstance(table, dict):
            blocks.append(f"[{name}]\n" + _pairs(table))
        else:
            raise TypeError(f"top-level {name!r}: expected a table or a list of tables, got {table!r}")
    return "\n".join(blocks)


def _pairs(table: dict) -> str:
    return "".join(f"{k} = {_value(v)}\n" for k, v in table.items())


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, (str, Path)):
        return json.dumps(str(v), ensure_ascii=False)  # a JSON string is a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"no TOML form for {v!r} ({type(v).__name__})")
