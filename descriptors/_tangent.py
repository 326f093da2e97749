"""Tangent-plane pieces both stamping-frame modes are built of (docs/METHOD.md §5).

The reference tangent of rule 3 (:func:`_reference_tangent`), the frame ``[b_x, n x b_x, n]``
from an axis (:func:`_frame_from_axis`), the 3-vector cross product, the index that unfolds
the deformation moments along their index slots for the in-plane structure tensor
(:func:`_unfolding`), and the rest-state bound :data:`REST_NORM`; used by the rules of mode
"switch" (:mod:`ddenrich.descriptors._frame`) and of mode "blend"
(:mod:`ddenrich.descriptors._frame_blend`).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ._ties import exceeds

#: ||mu|| at or below this (mu is dimensionless) counts as the rest state (the same
#: default as ``deformation_distance``'s eps).
REST_NORM = 1e-12


@functools.cache
def _unfolding(ranks):
    """Index (3, W) into a flat vector (moments of ``ranks``) whose columns are every
    moment's unfolding along every index slot: column block (moment, slot) row a holds the
    components with index a in that slot (the other indices in order)."""
    blocks, start = [], 0
    for rank in ranks:
        flat = np.arange(3**rank).reshape((3,) * rank) + start
        for slot in range(rank):
            blocks.append(np.moveaxis(flat, slot, 0).reshape(3, -1))
        start += 3**rank
    index = np.concatenate(blocks, axis=1) if blocks else np.zeros((3, 0), dtype=np.intp)
    index.setflags(write=False)
    return index


def _reference_tangent(n):
    """Tangential part of e_x (or e_y where |n_x| > 1/sqrt(2)), normalised; n (3,) unit.

    With that axis a and c = a . n (|c| <= 1/sqrt(2) by the choice), |a - c n| = sqrt(1 - c^2).
    Tie rule (docs/METHOD.md §5.7): |n_x| within a relative 1e-9 of 1/sqrt(2) (a normal at
    45 degrees, e.g. (1, 1, 0) / sqrt 2, whose last bit is rounding) takes e_x (:func:`exceeds`).
    """
    use_y = exceeds(abs(float(n[0])), _SQRT_HALF)
    c = float(n[1]) if use_y else float(n[0])
    t = n * -c
    t[1 if use_y else 0] += 1.0
    t *= 1.0 / math.sqrt(1.0 - c * c)
    return t


def _frame_from_axis(b_x, n):
    """[b_x, n x b_x, n] with b_x re-orthogonalised against n and normalised; (3, 3)."""
    b_x = b_x - float(b_x @ n) * n
    b_x *= 1.0 / math.sqrt(float(b_x @ b_x))
    B = np.empty((3, 3))
    B[:, 0] = b_x
    B[:, 1] = _cross(n, b_x)
    B[:, 2] = n
    return B


_SQRT_HALF = math.sqrt(0.5)


def _cross(a, b):
    """a x b for two 3-vectors (numpy.cross costs ~10 numpy calls)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
