"""Interaction patterns: how the rigid tool loads the object (a registry).

A pattern's parameters sit in one ``[[patterns]]`` table of the scene config, next to its
``kind``. Every converged load step can become an example.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ._schema import Registry, both, in_range, increasing, non_empty, option, positive

PATTERNS = Registry("interaction pattern")
TOOLS = Registry("tool shape")


@dataclass(frozen=True, kw_only=True)
class PressParams:
    depths: tuple[float, ...] = option(doc="indentation depths along the inward normal; one example at each", unit="length", check=both(non_empty, positive, increasing))


@dataclass(frozen=True, kw_only=True)
class ShearParams:
    depth: float = option(doc="indentation depth before the drag", unit="length", check=positive)
    drags: tuple[float, ...] = option(doc="tangential drag distances; one example at each", unit="length", check=both(non_empty, positive, increasing))
    directions: int = option(4, doc="number of drag directions, evenly spaced in the tangent plane from the frame's b_x", check=in_range(1, 64))
    friction: Literal["tied", "coulomb"] = option("tied", doc="tied: the contact patch sticks to the tool; coulomb: regularised Coulomb slip")
    mu: float = option(0.5, doc="Coulomb friction coefficient (friction = 'coulomb')", check=in_range(0.0, 10.0))


@dataclass(frozen=True, kw_only=True)
class ProbeParams:
    tip_radius: float = option(doc="radius of the probe's spherical tip (replaces tool.radius)", unit="length", check=positive)
    depths: tuple[float, ...] = option(doc="indentation depths; one example at each", unit="length", check=both(non_empty, positive, increasing))


@dataclass(frozen=True, kw_only=True)
class SphereParams:
    radius: float = option(doc="radius of the rigid sphere", unit="length", check=positive)


# Load paths: filled in by the acquisition-physics work (issue 3).


@PATTERNS.register("press", PressParams)
def press_path(params: PressParams, **kw):
    """Normal indentation to each depth."""
    raise NotImplementedError("press: issue 3")


@PATTERNS.register("shear", ShearParams)
def shear_path(params: ShearParams, **kw):
    """Press to a depth, then drag tangentially."""
    raise NotImplementedError("shear: issue 3")


@PATTERNS.register("probe", ProbeParams)
def probe_path(params: ProbeParams, **kw):
    """A small tip pressed deep."""
    raise NotImplementedError("probe: issue 3")


@TOOLS.register("sphere", SphereParams)
def sphere_tool(params: SphereParams, **kw):
    """A rigid sphere."""
    raise NotImplementedError("sphere: issue 3")
