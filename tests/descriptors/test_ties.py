"""The tie rules of descriptors/_ties.py (docs/METHOD.md §5.7) at exact ties and at ties
perturbed by +-1e-15 relative (both sides of the rounding), on every entry point.

Each expected outcome is derived by hand in the test from the documented rule (a threshold
tie is the degenerate side, the lowest index wins, the proper rotation nearest the
identity, b_x = +a2 at a perpendicular sign tie, the counter-clockwise turn); just beyond
each tolerance the other outcome is checked too, so a rule that ignored the tie would fail.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from ddenrich.descriptors import (
    DeformationDescriptor,
    InvertedDeformationWarning,
    SiteDescriptor,
    deformation_descriptor,
    mesh_quadrature,
    prepare_window,
    stamping_frame,
    stamping_frame_from_vectors,
)
from ddenrich.descriptors._frame_blend import blended_frame
from ddenrich.descriptors._mls import proper_polar_rotation
from ddenrich.descriptors._ties import exceeds, first_largest, first_nearest
from ddenrich.descriptors.synthetic import box_tet_mesh

#: An exact tie, and the tie moved by 1e-15 relative either way.
SIDES = [0.0, 1e-15, -1e-15]
SIDE_IDS = ["exact", "plus", "minus"]


def _rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("side", SIDES, ids=SIDE_IDS)
def test_a_value_at_a_threshold_is_not_above_it(side):
    for bound in (1e-3, 0.03, 1.0, math.sqrt(0.5), 3e7):
        assert not exceeds(bound * (1 + side), bound)
        assert exceeds(bound * (1 + 1e-8), bound)  # beyond the relative 1e-9
        assert not exceeds(bound * (1 - 1e-8), bound)


@pytest.mark.parametrize("side", SIDES, ids=SIDE_IDS)
def test_equal_distances_and_values_go_to_the_lowest_index(side):
    assert first_nearest(np.array([4.0, 1.0 * (1 + side), 1.0, 9.0])) == 1
    assert first_nearest(np.array([4.0, 1.0, 1.0 * (1 + side), 9.0])) == 1
    assert first_nearest(np.array([4.0, 1.0 + 1e-9, 1.0, 9.0])) == 2  # 5e-10 apart: no tie
    # points at rounding distance from the query tie at the coordinates' scale, not without it
    assert first_nearest(np.array([1e-34 * (1 + side), 0.0]), scale=1.0) == 0
    assert first_nearest(np.array([1e-34, 0.0])) == 1
    rows = np.array([[2.0, 2.0 * (1 + side), 3.0], [np.inf, 5.0 * (1 - side), 5.0], [np.inf] * 3])
    np.testing.assert_array_equal(first_nearest(rows), [0, 1, 0])
    assert first_largest([0.5 * (1 + side), 0.5, 0.2]) == 0
    assert first_largest([0.2, 0.5, 0.5 * (1 - side)]) == 1
    assert first_largest([0.5, 0.5 * (1 + 1e-9)]) == 1


# -- the proper polar rotation of an inverted F ------------------------------------------

#: F, and the proper rotation the tie rule gives (derived in the test's comments).
INVERTED = [
    # three equal singular values; sym(Q) = F has the unique smallest eigenvalue -1 at e_z:
    # w = e_z, R = F (I - 2 e_z e_z^T) = I
    ("diag(1,1,-1)", np.diag([1.0, 1.0, -1.0]), np.eye(3)),
    ("diag(-1,1,1)", np.diag([-1.0, 1.0, 1.0]), np.eye(3)),
    # F = Rz(0.3) diag(1, 1, -1): sym(Q) has eigenvalues cos 0.3 (twice) and -1 at e_z: R = Rz(0.3)
    ("Rz diag(1,1,-1)", _rot_z(0.3) @ np.diag([1.0, 1.0, -1.0]), _rot_z(0.3)),
    # F = -I: every w ties; the lowest world axis with the largest projection, e_x: R = 2 e_x e_x^T - I
    ("-I", -np.eye(3), np.diag([1.0, -1.0, -1.0])),
    # s = (2, 1, 1): the tied space is span(e_y, e_z), where sym(Q) = I (a tie again): e_y wins,
    # R = diag(-1, 1, 1) (I - 2 e_y e_y^T) = diag(-1, -1, 1)
    ("diag(-2,1,1)", np.diag([-2.0, 1.0, 1.0]), np.diag([-1.0, -1.0, 1.0])),
    # distinct singular values: no tie, the smallest one's direction (e_z) is reflected
    ("diag(-2,1.5,0.5)", np.diag([-2.0, 1.5, 0.5]), np.diag([-1.0, 1.0, -1.0])),
]


def _perturbed(F, side):
    """F with every entry moved by `side` relative (signs alternating) and the zeros by `side`."""
    pattern = np.array([[1.0, -1.0, 1.0], [-1.0, 1.0, -1.0], [1.0, 1.0, -1.0]])
    return F * (1.0 + side * pattern) + side * (F == 0) * pattern


@pytest.mark.parametrize("side", SIDES, ids=SIDE_IDS)
@pytest.mark.parametrize("name,F,expected", INVERTED, ids=[c[0] for c in INVERTED])
def test_inverted_F_with_tied_singular_values_has_the_documented_rotation(name, F, expected, side):
    Fp = _perturbed(F, side)
    R, det = proper_polar_rotation(Fp[None], return_det=True)
    np.testing.assert_allclose(R[0], expected, rtol=0, atol=1e-12)
    assert det[0] < 0
    # it is a nearest proper rotation: |F - R|_F^2 = sum s^2 + 3 - 2 (s_1 + s_2 - s_3)
    s = np.linalg.svd(Fp, compute_uv=False)
    assert np.sum((Fp - R[0]) ** 2) == pytest.approx(np.sum(s**2) + 3 - 2 * (s[0] + s[1] - s[2]), abs=1e-12)


@pytest.fixture(scope="module")
def slab():
    """Jittered box [0, 1] x [0, 1] x [0, 0.6], spacing 0.1."""
    nodes, tets = box_tet_mesh([0, 0, 0], [1, 1, 0.6], (10, 10, 6), jitter=0.2, rng=np.random.default_rng(3))
    points, volumes, _ = mesh_quadrature(nodes, tets)
    return points, volumes


def _every_entry_point(points, volumes, u, p, h=0.2):
    """(R, inverted, det_F) from the batch descriptor (one point, and two), the prepared
    window's descriptor and its evaluate (the runtime's call)."""
    p = np.asarray(p, dtype=float)
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InvertedDeformationWarning)
        one = deformation_descriptor(points, volumes, u, p, h)
        two = deformation_descriptor(points, volumes, u, np.stack([p, p + 0.05]), h)
        window = prepare_window(points, volumes, p, h, 2)
        prepared = window.descriptor(u)
        _, R, det, _, _ = window.evaluate(u)
    out += [(one.R, one.inverted, one.det_F), (two.R[0], two.inverted[0], two.det_F[0]),
            (prepared.R, prepared.inverted, prepared.det_F), (R, det <= 0, det)]
    return out


@pytest.mark.parametrize("side", SIDES, ids=SIDE_IDS)
@pytest.mark.parametrize("name,F,expected", INVERTED[:2] + INVERTED[3:5],
                         ids=[c[0] for c in INVERTED[:2] + INVERTED[3:5]])
def test_inverted_window_has_the_documented_rotation_on_every_entry_point(slab, name, F, expected, side):
    """u = (F (1 + side) - I) x: the window's fitted F carries the fit's own rounding too."""
    points, volumes = slab
    p = np.array([0.5, 0.5, 0.3])
    u = (points - p) @ (F * (1 + side) - np.eye(3)).T
    for R, inverted, det in _every_entry_point(points, volumes, u, p):
        np.testing.assert_allclose(R, expected, rtol=0, atol=1e-10)
        assert inverted and det < 0


@pytest.mark.parametrize("side", SIDES, ids=SIDE_IDS)
def test_singular_F_is_inverted_with_det_zero_on_every_entry_point(slab, side):
    """F = diag(1, 1, side): det F is rounding-sized on either side of 0 and counts as 0
    (inverted); F = diag(1, 1, 1e-6) is beyond the tolerance and is not."""
    points, volumes = slab
    p = np.array([0.5, 0.5, 0.3])
    for f_zz, singular in ((side, True), (1e-6, False)):
        u = np.zeros_like(points)
        u[:, 2] = (f_zz - 1.0) * (points[:, 2] - p[2])
        for R, inverted, det in _every_entry_point(points, volumes, u, p):
            assert bool(inverted) is singular
            if singular:
                assert det == 0.0
            else:
                assert det == pytest.approx(1e-6, rel=1e-6)
            np.testing.assert_allclose(R, np.eye(3), atol=1e-10)


# -- the frame rules (mode "switch") -----------------------------------------------------


def _frames(normal, site_vec, mu_vec, threshold):
    """(B, rule) from every entry point: flat vectors checked and unchecked (the runtime's),
    the dataclasses one point at a time and as a batch of two."""
    normal = np.asarray(normal, dtype=float)
    out = [stamping_frame_from_vectors(normal, site_vec, mu_vec, threshold=threshold, return_rule=True),
           stamping_frame_from_vectors(normal, site_vec, mu_vec, threshold=threshold, return_rule=True,
                                       check=False)]
    site = SiteDescriptor.from_vector(site_vec, 1, 0.1)
    mu = None if mu_vec is None else DeformationDescriptor.from_vector(mu_vec, 1, 0.1)
    out.append(stamping_frame(normal, site, mu, threshold=threshold, return_rule=True))
    sites = SiteDescriptor.from_vector(np.stack([site_vec, site_vec]), 1, 0.1)
    mus = None if mu_vec is None else DeformationDescriptor.from_vector(np.stack([mu_vec, mu_vec]), 1, 0.1)
    B, rules = stamping_frame(np.stack([normal, normal]), sites, mus, threshold=threshold, return_rule=True)
    out += [(B[0], str(rules[0])), (B[1], str(rules[1]))]
    return out


def _check_frames(frames, b_x, rule, n, atol=1e-12):
    for B, got in frames:
        assert got == rule
        np.testing.assert_allclose(B[:, 0], b_x, rtol=0, atol=atol)
        np.testing.assert_allclose(B[:, 2], n / np.linalg.norm(n), rtol=0, atol=1e-12)


def _mu_diag(alpha, beta, offdiag=0.0, angle=0.0):
    """Flat order-1 deformation vector mu_1 = Rz(angle) [[alpha, offdiag, 0], [0, beta, 0],
    [0, 0, 0]] Rz(angle)^T; at angle 0 and n = e_z its in-plane structure tensor (rule 2) is
    p = 2 alpha^2 + offdiag^2, r = 2 beta^2 + offdiag^2, q = offdiag (alpha + beta)."""
    m = np.array([[alpha, offdiag, 0.0], [0.0, beta, 0.0], [0.0, 0.0, 0.0]])
    R = _rot_z(angle)
    return (R @ m @ R.T).ravel()


@pytest.mark.parametrize("side", SIDES, ids=SIDE_IDS)
def test_site_rule_at_its_threshold_is_not_used(side):
    """tau = threshold (1 + side): a tie, the site rule is not used (b_x = e_x, "reference");
    tau = threshold (1 + 1e-8): the site rule (b_x along P rho_1 = e_y)."""
    n, t = np.array([0.0, 0.0, 1.0]), 0.03
    for tau, rule, b_x in ((t * (1 + side), "reference", [1.0, 0.0, 0.0]),
                           (t * (1 + 1e-8), "site", [0.0, 1.0, 0.0])):
        site = np.array([2.0, 0.0, 2.0 * tau, 0.3])  # rho_0 = 2, P rho_1 = (0, 2 tau, 0)
        _check_frames(_frames(n, site, None, t), b_x, rule, n)


@pytest.mark.parametrize("side", SIDES, ids=SIDE_IDS)
def test_deformation_rule_at_its_threshold_is_not_used(side):
    """Relative eigen-gap (alpha^2 - 1) / (alpha^2 + 1) = threshold (1 + side): a tie, the
    reference (b_x = e_x); at threshold (1 + 1e-8) the deformation rule, whose axis (the larger
    eigenvalue, along e_x) with the sign tie-break e . a1 >= 0 is e_x too -- so the rule
    names the difference."""
    n, t = np.array([0.0, 0.0, 1.0]), 0.03
    site = np.array([2.0, 0.0, 0.0, 0.0])  # isotropic site
    for gap, rule in ((t * (1 + side), "reference"), (t * (1 + 1e-8), "deformation")):
        alpha = math.sqrt((1 + gap) / (1 - gap))
        _check_frames(_frames(n, site, _mu_diag(alpha, 1.0), t), [1.0, 0.0, 0.0], rule, n)


@pytest.mark.parametrize("side", SIDES, ids=SIDE_IDS)
def test_sign_of_a_symmetric_deformation_perpendicular_to_a1_is_plus_a2(side):
    """mu_1 = diag(0.5, 1, 0) (+ side off the diagonal): the axis is +-a2 = +-e_y as the
    rounding of q says, the deformation is symmetric under the half-turn (no odd component)
    and e . a1 is rounding: the tie gives b_x = +a2. Rotated by -+1e-6 rad (beyond
    ANGLE_TOL) the sign is e . a1 >= 0 again: b_x = -+(sin 1e-6, ...) side of e_y."""
    n, t = np.array([0.0, 0.0, 1.0]), 0.03
    site = np.array([2.0, 0.0, 0.0, 0.0])
    _check_frames(_frames(n, site, _mu_diag(0.5, 1.0, offdiag=side), t), [0.0, 1.0, 0.0], "deformation", n)
    for angle in (1e-6, -1e-6):  # the axis at pi/2 + angle: e . a1 = -sin(angle)
        e = np.array([-math.sin(angle), math.cos(angle), 0.0])
        b_x = e if -math.sin(angle) >= 0 else -e
        _check_frames(_frames(n, site, _mu_diag(0.5, 1.0, angle=angle), t), b_x, "deformation", n)


@pytest.mark.parametrize("side", SIDES, ids=SIDE_IDS)
def test_reference_axis_at_45_degrees_is_x(side):
    """|n_x| = 1/sqrt 2 (1 + side): a tie, rule 3 takes e_x (b_x = (1, -1, 0)/sqrt 2);
    beyond it, e_y (b_x = (-1, 1, 0)/sqrt 2)."""
    site = np.array([2.0, 0.0, 0.0, 0.0])
    for nx, b_x in ((math.sqrt(0.5) * (1 + side), [1.0, -1.0, 0.0]),
                    (math.sqrt(0.5) * (1 + 1e-8), [-1.0, 1.0, 0.0])):
        n = np.array([nx, math.sqrt(1.0 - nx * nx), 0.0])
        _check_frames(_frames(n, site, None, 0.03), np.array(b_x) / math.sqrt(2.0), "reference", n, atol=1e-7)


# -- mode "blend" -----------------------------------------------------------------------


def _blend_frames(n, mu_vec, motion, threshold=0.03):
    """(B, rule) of mode "blend" from blended_frame (the runtime's call) and stamping_frame."""
    from ddenrich.descriptors import FRAME_RULES

    B, code = blended_frame(n, 2.0, np.zeros(3), mu_vec, [2] if mu_vec is not None else [], motion, threshold)
    out = [(B, FRAME_RULES[code])]
    site = SiteDescriptor.from_vector(np.array([2.0, 0.0, 0.0, 0.0]), 1, 0.1)
    mu = None if mu_vec is None else DeformationDescriptor.from_vector(mu_vec, 1, 0.1)
    out.append(stamping_frame(n, site, mu, threshold=threshold, return_rule=True, mode="blend",
                              motion=motion))
    return out


@pytest.mark.parametrize("side", SIDES, ids=SIDE_IDS)
def test_blend_turn_of_pi_is_counter_clockwise(side):
    """The drag points opposite the reference (e_x) and |P delta| / |delta| = 0.1 gives it
    weight 1/2: the turn of pi (its sense is rounding) is counter-clockwise, b_x = e_y; the
    drag's and the reference's shares tie and the drag is named. A drag 1e-6 rad off the tie
    turns the shorter way: b_x near +-e_y as that side says."""
    n = np.array([0.0, 0.0, 1.0])
    normal_part = -math.sqrt(1.0 - 0.01)
    _check_frames(_blend_frames(n, None, np.array([-0.1, 0.1 * side, normal_part])), [0.0, 1.0, 0.0], "drag",
                  n)
    for off in (1e-6, -1e-6):  # the drag at angle pi - off: the turn is +-(pi - off)
        target = math.pi - off if off > 0 else -(math.pi + off)
        half = 0.5 * target
        motion = np.array([0.1 * math.cos(math.pi - off), 0.1 * math.sin(math.pi - off), normal_part])
        _check_frames(_blend_frames(n, None, motion), [math.cos(half), math.sin(half), 0.0], "drag", n)


@pytest.mark.parametrize("side", SIDES, ids=SIDE_IDS)
def test_blend_axis_perpendicular_to_the_blend_takes_the_counter_clockwise_direction(side):
    """An axis along e_y (eigen-gap 0.15: weight 1/2) perpendicular to the reference e_x:
    its two directions tie; +e_y (a quarter turn counter-clockwise) wins and b_x turns half
    way, to (1, 1, 0)/sqrt 2; the axis' and the reference's shares tie and "deformation" is
    named. The axis 1e-6 rad either side of the tie: the nearer direction."""
    n = np.array([0.0, 0.0, 1.0])
    gap = 0.15
    beta_over_alpha = math.sqrt((1 + gap) / (1 - gap))  # r > p: the axis along e_y
    b_x = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    _check_frames(_blend_frames(n, _mu_diag(1.0, beta_over_alpha, offdiag=side), None), b_x, "deformation", n)
    # the axis at pi/2 + angle: the nearer direction is at angle - pi/2 for angle > 0
    for angle in (1e-6, -1e-6):
        axis = 0.5 * math.pi + angle if angle < 0 else angle - 0.5 * math.pi
        expected = [math.cos(0.5 * axis), math.sin(0.5 * axis), 0.0]
        _check_frames(_blend_frames(n, _mu_diag(1.0, beta_over_alpha, angle=angle), None), expected,
                      "deformation", n)
