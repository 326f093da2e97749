"""Scene variants of the experiments: a scene config copied with changes, its files and folders.

Every experiment starts from a scene file (``configs/*.toml``) and changes a few keys:
coarsened meshes, explicit contact points, other patterns, another material. The one way
to do so is :func:`scene_variant`::

    cfg = scene_variant(base, {"mesh.coarse_size": 0.03, "sites.points": points},
                        overrides=("patterns=[{kind = 'press', depths = [0.01]}]",),
                        where="experiment.overrides")

``changes`` maps dotted keys to values (None: keep the base's value); ``overrides`` are
``"section.key=value"`` strings with a TOML value, as experiment configs write them
(:func:`parse_override`); ``share_from``/``share`` first copy sections or dotted keys of
another scene. The result is validated like a file (a ConfigError at ``where`` names the
experiment key) and writes no ParaView files or figures (the experiments draw their own).

Where a variant is acquired:

* :func:`scene_folder` -- ``<root>/_scenes/<name>-<hash of SETTINGS>``: a scene shared by
  experiments (transfer and cut acquire the same pillow there once);
* :func:`write_scene` -- a scene file written into the experiment's own folder (a record of
  what was solved that ``ddenrich`` can rerun), read back and validated;
  :func:`point_scene` a variant with explicit contact points and patterns written so;
  :func:`settings_digest` identifies its settings (to detect a changed scene).

:func:`override_scene` is the variant of the descriptor experiments (regions, window,
coarse size, site order); :func:`coarse_scene` builds (or reuses) a variant's coarse mesh
with its quadrature and boundary surface on this process.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import time
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ddenrich.descriptors import boundary_surface, mesh_quadrature

from .._fenics import MPI
from ..mesh.meshing import build_coarse_mesh
from ..mesh.views import mesh_arrays
from ..pipeline.object_stage import (
    _layer_density,  # the object stage's per-cell layer densities (it has no public name)
)
from ..scene._schema import ConfigError
from ..scene.config import load_scene, parse_scene, scene_hash

__all__ = [
    "SETTINGS",
    "parse_override",
    "set_keys",
    "scene_variant",
    "override_scene",
    "scene_folder",
    "scene_toml",
    "write_scene",
    "point_scene",
    "settings_digest",
    "CoarseScene",
    "coarse_scene",
]

#: Scene sections that decide what an acquisition computes (the key of a settings folder).
SETTINGS = ("object", "mesh", "descriptors", "tool", "patterns", "stamp", "sites", "solver", "coarse", "fit")


def parse_override(item: str) -> tuple[str, object]:
    """``"section.key=value"`` -> (``"section.key"``, value parsed as a TOML value).

    Raises ValueError naming the item when it has no ``=`` or the value is not TOML.
    """
    if not isinstance(item, str) or "=" not in item:
        raise ValueError(f"expected 'section.key=value', got {item!r}")
    key, text = item.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ValueError(f"expected a dotted key before '=', got {item!r}")
    try:
        value = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"the value of {item!r} is not a TOML value ({err})") from None
    return key, value


def _get(d: dict, key: str):
    cur = d
    for part in key.split("."):
        if not isinstance(cur, dict) or part not in cur:
            raise KeyError(key)
        cur = cur[part]
    return cur


def _set(d: dict, key: str, value) -> None:
    parts = key.split(".")
    cur = d
    for part in parts[:-1]:
        nxt = cur.get(part)
        if not isinstance(nxt, dict):
            nxt = cur[part] = {}
        cur = nxt
    cur[parts[-1]] = value


def _delete(d: dict, key: str) -> None:
    parts = key.split(".")
    cur = d
    for part in parts[:-1]:
        cur = cur.get(part)
        if not isinstance(cur, dict):
            return
    cur.pop(parts[-1], None)


def _plain(v):
    """numpy scalars and arrays as Python numbers and lists (TOML- and JSON-able)."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


def set_keys(scene: dict, changes: Mapping[str, object]) -> dict:
    """A copy of a scene dict with ``"section.key"`` values replaced (None: left as it is)."""
    out = json.loads(json.dumps(scene))
    for dotted, value in changes.items():
        if value is not None:
            _set(out, dotted, _plain(value))
    return out


def scene_variant(base, changes: Mapping[str, object] | None = None, *, overrides: Sequence[str] = (),
                  share_from=None, share: Sequence[str] = (), where: str = "experiment"):
    """A scene config with shared keys copied from another scene and changes applied.

    Parameters
    ----------
    base : SceneConfig
    changes : mapping of str to value, optional
        ``{"section.key": value}``; None values keep the base's.
    overrides : sequence of str
        ``"section.key=value"`` items (:func:`parse_override`), applied in order after
        ``changes``.
    share_from : SceneConfig, optional
        Copy the sections / dotted keys ``share`` of this scene into ``base`` first (a key
        the other scene does not set is removed, so the default applies).
    where : str
        The experiment key path reported in a ConfigError.

    Returns
    -------
    SceneConfig
        Validated again like a file (same ``source``), with ``output.paraview`` and
        ``output.figures`` off.

    Raises
    ------
    ConfigError
        At ``where`` when the combination is not a valid scene.
    """
    d = base.to_dict()
    if share_from is not None:
        other = share_from.to_dict()
        for key in share:
            try:
                _set(d, key, _get(other, key))
            except KeyError:
                _delete(d, key)
    d = set_keys(d, changes or {})
    for item in overrides:
        key, value = parse_override(item)
        _set(d, key, value)
    d["output"] = {"paraview": False, "figures": False}
    try:
        return parse_scene(d, base.source)
    except ConfigError as err:
        raise ConfigError(where,
                          f"the scene {base.scene.name!r} with these settings is not valid: {err}") from None


def override_scene(cfg, *, regions=None, window=None, coarse_size=None, site_order=None, where="experiment"):
    """The descriptor experiments' variant: ``sites.regions``, ``descriptors.window``,
    ``mesh.coarse_size`` (which also caps ``mesh.fine_size``) and ``descriptors.site_order``;
    None keeps the scene's value. Raises ConfigError at ``where`` for an invalid combination."""
    changes = {"sites.regions": regions, "descriptors.window": window, "descriptors.site_order": site_order,
               "mesh.coarse_size": coarse_size,
               "mesh.fine_size": None if coarse_size is None else min(cfg.mesh.fine_size, coarse_size)}
    return scene_variant(cfg, changes, where=where)


def scene_folder(cfg, root: Path):
    """``root/_scenes/<name>-<hash of the SETTINGS>``, and the config writing there."""
    folder = Path(root) / "_scenes" / f"{cfg.scene.name}-{scene_hash(cfg, *SETTINGS)}"
    return folder, dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, output=str(folder)))


# -- scene files ------------------------------------------------------------------------


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k,
                                x in v.items() if x is not None) + " }"
    raise TypeError(f"scene_toml: cannot write {type(v).__name__} {v!r}")


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def _is_table_array(v) -> bool:
    return isinstance(v, (list, tuple)) and len(v) > 0 and all(isinstance(x, dict) for x in v)


def _toml_pairs(table: dict) -> list[str]:
    return [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items() if v is not None]


def _toml_table(name: str, table: dict, lines: list) -> None:
    lines.append(f"[{name}]")
    lines += _toml_pairs({k: v for k, v in table.items() if not _is_table_array(v)})
    lines.append("")
    for k, items in ((k, v) for k, v in table.items() if _is_table_array(v)):
        for item in items:
            lines += [f"[[{name}.{_toml_key(k)}]]", *_toml_pairs(item), ""]


def scene_toml(scene: dict, header: str = "") -> str:
    """A scene dict (``SceneConfig.to_dict()``) as TOML text that ``load_scene`` reads back.

    Top-level keys are tables; lists of tables (``patterns``, ``object.layers``) become
    ``[[...]]`` arrays; other dicts are inline tables; None values are left out.
    """
    lines = [f"# {line}" for line in header.splitlines()] + ([""] if header else [])
    for section, table in scene.items():
        if _is_table_array(table):
            for item in table:
                lines += [f"[[{section}]]", *_toml_pairs(item), ""]
        elif isinstance(table, dict):
            _toml_table(section, table, lines)
        else:
            raise TypeError(f"scene_toml: top-level key {section!r} is not a table")
    return "\n".join(lines)


def write_scene(cfg, path: Path, *, header: str = ""):
    """Write a scene config as a TOML file and read it back (validated like any file).

    The scene's own ``demo`` section is left out (an experiment's scene runs no demo).

    Returns
    -------
    SceneConfig
        As ``load_scene(path)`` reads it.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    d = cfg.to_dict()
    d.pop("demo", None)
    path.write_text(scene_toml(d, header))
    return load_scene(path)


def point_scene(base, out_dir: Path, points, patterns, *, changes=None, header: str = "",
                where: str = "experiment"):
    """A variant with explicit contact points and patterns, written as ``<out_dir>/scene.toml``.

    Parameters
    ----------
    base : SceneConfig
    out_dir : Path
        Receives ``scene.toml``; the scene's output folder is ``<out_dir>/scene``.
    points : array_like of shape (P, 3)
        ``sites.points`` (the pipeline snaps them to coarse surface vertices).
    patterns : list of dict
        The ``patterns`` tables (e.g. ``[{"kind": "press", "depths": [0.01]}]``).
    changes : mapping, optional
        Further ``{"section.key": value}`` (None values ignored).
    header : str
        Comment lines at the top of the file.
    where : str
        The experiment key a ConfigError names.

    Returns
    -------
    SceneConfig
        As read back from the file.
    """
    out_dir = Path(out_dir)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    cfg = scene_variant(base, {**dict(changes or {}), "scene.output": str(out_dir / "scene"),
                               "sites.points": pts, "patterns": list(patterns)}, where=where)
    return write_scene(cfg, out_dir / "scene.toml", header=header)


def settings_digest(cfg) -> str:
    """SHA-256 (hex) of a scene's settings: everything but its description."""
    d = cfg.to_dict()
    d["scene"].pop("description", None)
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()


# -- the coarse mesh ----------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class CoarseScene:
    """A scene's coarse mesh with its material quadrature and boundary surface.

    Attributes
    ----------
    cfg : SceneConfig
    nodes : ndarray of shape (P, 3)
    tets : ndarray of int, shape (C, 4)
    points, volumes, density : ndarrays of shape (M, 3), (M,), (M,)
        ``mesh_quadrature(nodes, tets, rule=cfg.descriptors.quadrature)``.
    surface : ddenrich.descriptors.Surface
    mesh_path : Path
    seconds : float
        Wall time of meshing and quadrature.
    """

    cfg: object
    nodes: np.ndarray
    tets: np.ndarray
    points: np.ndarray
    volumes: np.ndarray
    density: np.ndarray
    surface: object
    mesh_path: Path
    seconds: float


def coarse_scene(cfg, out_dir, *, log=None) -> CoarseScene:
    """Build (or reuse) a scene's coarse mesh on this process, and its quadrature.

    Parameters
    ----------
    cfg : SceneConfig
    out_dir : path
        Folder of ``coarse.msh`` (reused when its inputs are unchanged).
    log : callable, optional
    """
    t0 = time.perf_counter()
    sm = build_coarse_mesh(cfg, out_dir=out_dir, comm=MPI.COMM_SELF)
    nodes, tets = mesh_arrays(sm.mesh)
    density_cells = _layer_density(cfg, sm, len(tets))
    points, volumes, density = mesh_quadrature(nodes, tets, rule=cfg.descriptors.quadrature,
                                               cell_density=density_cells)
    surface = boundary_surface(nodes, tets)
    seconds = time.perf_counter() - t0
    if log is not None:
        log(f"  {cfg.scene.name}: coarse mesh {len(nodes)} nodes, {len(tets)} tets, {len(surface.points)} "
            f"surface vertices ({'reused' if sm.reused else 'generated'}, {seconds:.1f} s)")
    return CoarseScene(cfg, nodes, tets, points, volumes, density, surface, Path(sm.path), seconds)
