"""The stamping frame of mode "blend" (docs/METHOD.md §5.5): :func:`blended_frame`.

The rules' tangent directions (the drag, the site, the deformation axis, the reference),
each with a smooth confidence, blended on angles in the tangent plane, so that b_x is
continuous in the inputs; the confidence bands, the smooth reference axis and the
hysteresis margin of a tracked contact. :func:`ddenrich.descriptors.stamping_frame` calls it
for ``mode="blend"``; the runtime calls it directly on flat vectors.
"""

from __future__ import annotations

import math

import numpy as np

from ._tangent import REST_NORM, _cross, _frame_from_axis, _reference_tangent, _unfolding
from ._ties import ANGLE_TOL, angle_tie, first_largest

__all__ = ["blended_frame", "SITE_BAND", "DRAG_BAND", "AXIS_BAND", "MARGIN"]

#: Confidence bands of mode "blend" (smoothstep from the first value to the second):
#: tau (site rule) in threshold * SITE_BAND; |P delta| / |delta| (the tangential share of the
#: tool's motion delta: a drag) in DRAG_BAND; the relative eigen-gap of the in-plane structure
#: tensor in AXIS_BAND. A press slid over the face of a gmsh pillow mesh shows tau 0.013-0.016
#: and eigen-gaps 0.025-0.075 (mesh noise); drags of 5-20 mm at 15 mm depth have
#: |P delta| / |delta| = 0.32-0.8 and gaps 0.07-0.51 (tests/acquisition/test_continuity.py,
#: docs/METHOD.md §5).
SITE_BAND = (1.0, 4.0)
DRAG_BAND = (0.05, 0.15)
AXIS_BAND = (0.1, 0.2)
#: Mode "blend": within this angle (rad) of a tie (an axis perpendicular to the blend, a turn
#: of pi), a tracked contact keeps the choice nearer its previous frame.
MARGIN = math.radians(30.0)
#: Mode "blend"'s reference turns from the x axis to the y axis as |n_x| goes over this band.
_REFERENCE_BAND = (0.9, 0.99)


def _smoothstep(x: float, lo: float, hi: float) -> float:
    """0 for x <= lo, 1 for x >= hi, 3 s^2 - 2 s^3 between (C^1)."""
    if x <= lo:
        return 0.0
    if x >= hi:
        return 1.0
    s = (x - lo) / (hi - lo)
    return s * s * (3.0 - 2.0 * s)


def _wrap(angle: float) -> float:
    """The angle in (-pi, pi]."""
    return angle - 2.0 * math.pi * math.ceil((angle - math.pi) / (2.0 * math.pi))


def blended_frame(n, rho0, rho1, mu, ranks, motion, threshold, fallback=None):
    """The stamping frame of mode "blend": rule directions blended by smooth confidences.

    Four tangent directions, each with a confidence w in [0, 1] (smoothstep over the bands
    :data:`SITE_BAND`, :data:`DRAG_BAND`, :data:`AXIS_BAND`):

    1. drag: ``d_t = P delta / |P delta|`` with delta the tool's motion since first contact
       (P = I - n n^T), ``w_t`` of ``|P delta| / |delta|``: a press has none, a drag is
       exact and continuous in the contact, the same at acquisition and at run time;
    2. site: ``d_s = P rho_1 / |P rho_1|``, ``w_s`` of tau = ``|P rho_1| / rho_0`` over
       ``threshold * SITE_BAND`` (the paper's rule);
    3. deformation axis: the principal axis of the in-plane structure tensor of mu (rule 2
       of :func:`frame_rule`), ``w_a`` of its relative eigen-gap; of its two directions the
       one nearer the blend so far (an axis has no sign of its own that survives mesh
       noise: the odd signature of a press is noise, that of a drag only 0.05-0.18 of |mu|);
    4. the reference: the tangential part of the world x axis, turning smoothly to the y
       axis as the normal approaches +-x (:func:`_smooth_reference`; rule 3 of
       :func:`frame_rule` switches at once at |n_x| = 1/sqrt 2).

    The blend works on angles in the tangent plane, from the lowest priority up: starting
    at the reference's angle, it turns by ``w_a`` of the way to the axis, then by ``w_s`` of
    the way to the site's direction, then by ``w_t`` of the way to the drag (a drag has the
    last word: its detail follows the drag direction, so examples dragged one way serve
    every direction at a site of the same kind; the site descriptor, written in that frame,
    tells where the edges lie relative to the drag). A confidence of 1 gives that rule's
    direction exactly; between, b_x turns continuously -- also between opposite directions,
    where a sum of vectors would cancel.

    Each turn takes the shorter way and the axis the direction nearer the blend so far, so
    b_x is continuous in the inputs except where an angle to turn through crosses pi, or the
    axis is perpendicular to the blend, while that weight is strictly between 0 and 1. No
    continuous rule can avoid such a set (blending a direction that turns once around with
    a fixed one must pass through a cancellation). ``fallback`` (a sliding contact's
    previous b_x) settles those choices within :data:`MARGIN` of a tie -- the axis'
    direction and the sense of each turn nearer the previous frame (hysteresis) -- so that
    b_x follows the contact continuously through them; away from ties the result is the
    same as without it, the frame the examples were made with.

    Returns
    -------
    B : ndarray of shape (3, 3)
    code : int
        Index into FRAME_RULES of the term with the largest share ("drag", "site",
        "deformation", "reference").
    """
    a1 = _reference_tangent(n)
    a2 = _cross(n, a1)
    ref = _smooth_reference(n)
    theta = math.atan2(float(ref @ a2), float(ref @ a1))
    # the reference that settles every ambiguity (an axis' direction, the sense of a turn
    # between opposite directions): the previous frame when tracking, else the blend so far
    previous = None
    if fallback is not None:
        f = np.asarray(fallback, dtype=np.float64)
        f = f - float(f @ n) * n
        if math.sqrt(float(f @ f)) > 1e-9:
            previous = math.atan2(float(f @ a2), float(f @ a1))

    def turn_towards(theta, target, w):
        # the shorter way (counter-clockwise about n at a turn of pi: _shorter_turn), unless
        # the two ways are within MARGIN of a tie and the other one keeps b_x nearer the
        # previous frame (hysteresis: a static contact keeps the stateless frame, a sliding
        # one does not flip at the tie)
        turn = _shorter_turn(target - theta)
        if previous is not None and math.pi - abs(turn) < MARGIN:
            other = turn - math.copysign(2.0 * math.pi, turn)
            if _nearer(theta + w * other - previous, theta + w * turn - previous):
                turn = other
        return theta + w * turn

    w_s = w_t = w_a = 0.0
    if mu is not None and len(ranks) and mu.size:
        largest = float(np.abs(mu).max())
        if largest > 0:
            m = mu * (1.0 / largest)
            if largest * math.sqrt(float(m @ m)) > REST_NORM:
                unfolded = m[_unfolding(tuple(ranks))]
                t1, t2 = a1 @ unfolded, a2 @ unfolded
                p, q, r = float(t1 @ t1), float(t1 @ t2), float(t2 @ t2)
                if p + r > 0:
                    w_a = _smoothstep(math.hypot(p - r, 2.0 * q) / (p + r), *AXIS_BAND)
                    if w_a > 0:  # of the axis' two directions, the one nearer the blend so far
                        axis = _nearer_direction(0.5 * math.atan2(2.0 * q, p - r), theta)
                        gap = abs(_wrap(axis - theta))
                        if previous is not None and 0.5 * math.pi - gap < MARGIN:  # near the tie: the one
                            other = axis + math.pi  # that keeps b_x nearer the previous frame
                            if _nearer(theta + w_a * _wrap(other - theta) - previous,
                                       theta + w_a * _wrap(axis - theta) - previous):
                                axis = other
                        theta = turn_towards(theta, axis, w_a)
    if rho1 is not None and rho0 is not None and rho0 > 0:
        tangential = rho1 - float(rho1 @ n) * n
        length = math.sqrt(float(tangential @ tangential))
        w_s = _smoothstep(length / rho0, threshold * SITE_BAND[0], threshold * SITE_BAND[1])
        if w_s > 0:
            theta = turn_towards(theta, math.atan2(float(tangential @ a2), float(tangential @ a1)), w_s)
    if motion is not None:
        t = np.asarray(motion, dtype=np.float64)
        size = math.sqrt(float(t @ t))
        if size > 0:
            tt = t - float(t @ n) * n
            w_t = _smoothstep(math.sqrt(float(tt @ tt)) / size, *DRAG_BAND)
            if w_t > 0:
                theta = turn_towards(theta, math.atan2(float(tt @ a2), float(tt @ a1)), w_t)
    rest = (1 - w_t) * (1 - w_s)
    shares = (w_t, (1 - w_t) * w_s, rest * w_a, rest * (1 - w_a))
    code = (3, 0, 1, 2)[first_largest(shares)]  # ties: the first of drag, site, deformation, reference
    return _frame_from_axis(math.cos(theta) * a1 + math.sin(theta) * a2, n), code


def _shorter_turn(angle: float) -> float:
    """The turn through ``angle`` the shorter way, in [-pi, pi]; a turn within ANGLE_TOL of
    pi either way (opposite directions: rounding picks the sense) is +pi, counter-clockwise
    about n (docs/METHOD.md §5.7)."""
    turn = _wrap(angle)
    return math.pi if angle_tie(abs(turn), math.pi) else turn


def _nearer_direction(axis: float, theta: float) -> float:
    """Of the undirected axis' two directions ``axis`` and ``axis + pi``, the one nearer
    ``theta``; at a tie (the axis within ANGLE_TOL of perpendicular to theta) the one a
    quarter turn counter-clockwise from theta (docs/METHOD.md §5.7)."""
    gap = _wrap(axis - theta)
    if angle_tie(abs(gap), 0.5 * math.pi):
        return axis if gap > 0 else axis + math.pi
    return axis + math.pi if abs(gap) > 0.5 * math.pi else axis


def _nearer(a: float, b: float) -> bool:
    """Whether the angle ``a`` is nearer 0 than ``b`` beyond ANGLE_TOL (a tie keeps b)."""
    return abs(_wrap(a)) < abs(_wrap(b)) - ANGLE_TOL


def _smooth_reference(n):
    """The reference direction of mode "blend": ``P e_x + s P e_y`` normalised, s the smoothstep
    of |n_x| over :data:`_REFERENCE_BAND` (P = I - n n^T): the tangential x axis, turning
    continuously to the y axis near the poles n = +-e_x where P e_x vanishes (rule 3 of
    :func:`frame_rule` switches at |n_x| = 1/sqrt 2 at once)."""
    nx = float(n[0])
    t = -nx * n
    t[0] += 1.0
    s = _smoothstep(abs(nx), *_REFERENCE_BAND)
    if s > 0:
        ty = -float(n[1]) * n
        ty[1] += 1.0
        t = t + s * ty
    return t * (1.0 / math.sqrt(float(t @ t)))
