"""Stamps (docs/METHOD.md §8.2): closed-form detail fields on real triangulated surfaces.

References: linear fields are reproduced exactly (barycentric interpolation is exact for
them); smooth fields converge at O(h_surface^2) (linear interpolation), checked by the
observed rate under refinement; the stamp's bilinear reconstruction converges to the
continuous field as G grows (O(h_grid^2)).
"""

from __future__ import annotations

import numpy as np
import pytest

from ddenrich.acquisition.sites.stamps import make_stamp, stamp_nodes, taper_weights

# -- surfaces ---------------------------------------------------------------------------


def grid_patch(x0, x1, y0, y1, n, jitter=0.0, rng=None):
    """A triangulated plane patch z = 0: (n+1)^2 vertices, 2 n^2 triangles (CCW from +z)."""
    x = np.linspace(x0, x1, n + 1)
    y = np.linspace(y0, y1, n + 1)
    X, Y = np.meshgrid(x, y, indexing="ij")
    if jitter:
        hx, hy = (x1 - x0) / n, (y1 - y0) / n
        inner = np.zeros_like(X, dtype=bool)
        inner[1:-1, 1:-1] = True
        X = X + inner * rng.uniform(-jitter, jitter, X.shape) * hx
        Y = Y + inner * rng.uniform(-jitter, jitter, Y.shape) * hy
    pts = np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)]
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    tri = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    return pts, tri


def vertex_normals(pts, tri):
    """Area-weighted unit vertex normals of an oriented triangulation."""
    fn = np.cross(pts[tri[:, 1]] - pts[tri[:, 0]], pts[tri[:, 2]] - pts[tri[:, 0]])
    n = np.zeros_like(pts)
    for k in range(3):
        np.add.at(n, tri[:, k], fn)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def box_surface(lo, hi, n):
    """Closed triangulated surface of the box [lo, hi] with shared vertices, outward
    oriented, n subdivisions per edge; returns points, triangles, area-weighted normals."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    pts, tris, off = [], [], 0
    for axis in range(3):
        u, v = [k for k in range(3) if k != axis]
        for side in (lo[axis], hi[axis]):
            P, T = grid_patch(lo[u], hi[u], lo[v], hi[v], n)
            Q = np.empty_like(P)
            Q[:, u], Q[:, v], Q[:, axis] = P[:, 0], P[:, 1], side
            pts.append(Q)
            tris.append(T + off)
            off += len(Q)
    pts, tri = np.vstack(pts), np.vstack(tris)
    key = np.round(pts / (hi - lo).max() * 1e9).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    pts, tri = pts[first], inv.ravel()[tri]
    # orient outward (convex): face normal away from the centre
    c = 0.5 * (lo + hi)
    fn = np.cross(pts[tri[:, 1]] - pts[tri[:, 0]], pts[tri[:, 2]] - pts[tri[:, 0]])
    flip = np.einsum("ij,ij->i", fn, pts[tri].mean(1) - c) < 0
    tri[flip] = tri[flip][:, ::-1]
    return pts, tri, vertex_normals(pts, tri)


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def bilinear(stamp, radius, coords):
    """Independent bilinear lookup of a (G, G, C) stamp at coords (K, 2) in [-R, R]^2."""
    G = stamp.shape[0]
    s = (coords + radius) / (2 * radius) * (G - 1)
    i = np.clip(np.floor(s).astype(int), 0, G - 2)
    f = s - i
    fx, fy = f[:, :1], f[:, 1:]
    return ((1 - fx) * (1 - fy) * stamp[i[:, 0], i[:, 1]] + fx * (1 - fy) * stamp[i[:, 0] + 1, i[:, 1]]
            + (1 - fx) * fy * stamp[i[:, 0], i[:, 1] + 1] + fx * fy * stamp[i[:, 0] + 1, i[:, 1] + 1])


def nodes2(radius, G):
    phi = stamp_nodes(radius, G)
    P, Q = np.meshgrid(phi, phi, indexing="ij")
    return P, Q


def bump(x, y, s=0.35):
    """A smooth Gaussian bump detail field, world components (3,) per point."""
    g = np.exp(-(x**2 + y**2) / (2 * s**2))
    return np.stack([0.3 * x * g, -0.2 * y * g, g], axis=-1)


# -- grid convention and taper ----------------------------------------------------------


def test_stamp_nodes_convention():
    phi = stamp_nodes(0.5, 5)
    np.testing.assert_allclose(phi, [-0.5, -0.25, 0.0, 0.25, 0.5], rtol=0, atol=1e-15)


def test_index_ij_is_bx_by_coordinates():
    # d = (x, 0, 0) and (0, y, 0): stamp[i, j, 0] = phi_i, stamp[i, j, 1] = phi_j.
    pts, tri = grid_patch(-1.5, 1.5, -1.5, 1.5, 7)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    d = np.c_[pts[:, 0], pts[:, 1], np.zeros(len(pts))]
    stamp, mask = make_stamp(pts, tri, nrm, d, np.zeros(3), np.eye(3), 1.0, 9, 0.0)
    P, Q = nodes2(1.0, 9)
    assert mask.all()
    np.testing.assert_allclose(stamp[..., 0], P, atol=1e-13)
    np.testing.assert_allclose(stamp[..., 1], Q, atol=1e-13)


def test_taper_closed_form_zero_border_and_interior_untouched(rng):
    R, G, tau = 0.8, 33, 0.25
    pts, tri = grid_patch(-1.0, 1.0, -1.0, 1.0, 40, jitter=0.2, rng=rng)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    d = np.c_[1 + pts[:, 0], 2 - pts[:, 1], 0.5 + 0 * pts[:, 0]]
    raw, m0 = make_stamp(pts, tri, nrm, d, np.zeros(3), np.eye(3), R, G, 0.0)
    tap, m1 = make_stamp(pts, tri, nrm, d, np.zeros(3), np.eye(3), R, G, tau)
    np.testing.assert_array_equal(m0, m1)
    # closed form: w(s) = (1 - cos(pi (R - |s|) / (tau R))) / 2 within tau R of the border
    phi = stamp_nodes(R, G)
    u = (R - np.abs(phi)) / (tau * R)
    w = np.where(u >= 1, 1.0, 0.5 - 0.5 * np.cos(np.pi * np.minimum(u, 1)))
    np.testing.assert_allclose(taper_weights(R, G, tau), np.outer(w, w), atol=1e-15)
    np.testing.assert_allclose(tap, raw * np.outer(w, w)[:, :, None], atol=1e-14)
    for edge in (tap[0], tap[-1], tap[:, 0], tap[:, -1]):
        assert np.all(edge == 0.0)
    inner = np.abs(phi) <= (1 - tau) * R
    np.testing.assert_array_equal(tap[np.ix_(inner, inner)], raw[np.ix_(inner, inner)])
    # monotone from the border inward along a centre line
    half = w[: G // 2 + 1]
    assert np.all(np.diff(half) >= 0) and half[0] == 0 and half[-1] == 1


# -- accuracy: linear fields exact, smooth fields O(h^2) --------------------------------


def test_linear_field_exact_on_tilted_jittered_plane(rng):
    R, G = 0.7, 24
    Q = random_rotation(rng)
    p = np.array([0.3, -1.2, 2.0])
    local, tri = grid_patch(-1.0, 1.1, -0.9, 1.0, 23, jitter=0.3, rng=rng)
    pts = p + local @ Q.T
    nrm = np.tile(Q[:, 2], (len(pts), 1))
    A, c = rng.normal(size=(3, 3)), rng.normal(size=3)
    d = pts @ A.T + c
    stamp, mask = make_stamp(pts, tri, nrm, d, p, Q, R, G, 0.0)
    assert mask.all()
    P, Qn = nodes2(R, G)
    x = p + np.stack([P, Qn, 0 * P], -1) @ Q.T
    expect = (x @ A.T + c) @ Q  # B^T d
    np.testing.assert_allclose(stamp, expect, rtol=0, atol=1e-12)


def _plane_bump_error(n, rng, R=1.0, G=41):
    pts, tri = grid_patch(-1.3, 1.3, -1.3, 1.3, n, jitter=0.25, rng=rng)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    stamp, mask = make_stamp(pts, tri, nrm, bump(pts[:, 0], pts[:, 1]), np.zeros(3), np.eye(3), R, G, 0.0)
    assert mask.all()
    P, Qn = nodes2(R, G)
    return np.sqrt(np.mean((stamp - bump(P, Qn)) ** 2))


def test_smooth_field_converges_second_order_in_surface_size(rng):
    errs = np.array([_plane_bump_error(n, rng) for n in (20, 40, 80)])
    rates = np.log2(errs[:-1] / errs[1:])
    assert np.all((rates > 1.8) & (rates < 2.3)), (errs, rates)
    assert errs[-1] < 2e-3


def sphere_cap(rho, L, n, rng=None, jitter=0.0):
    """Height field z = sqrt(rho^2 - x^2 - y^2) over [-L, L]^2, exact sphere normals."""
    pts, tri = grid_patch(-L, L, -L, L, n, jitter=jitter, rng=rng)
    pts[:, 2] = np.sqrt(rho**2 - pts[:, 0] ** 2 - pts[:, 1] ** 2)
    return pts, tri, pts / rho


def test_sphere_cap_linear_in_plane_exact_and_smooth_second_order(rng):
    rho, R, G = 2.0, 1.0, 31
    top = np.array([0.0, 0.0, rho])
    P, Qn = nodes2(R, G)
    Zs = np.sqrt(rho**2 - P**2 - Qn**2) - rho  # local height of the true sphere

    def field(x, y, z):
        return np.stack([np.sin(x) + z, np.cos(y) * z, np.exp(-(x**2 + y**2)) * (1 + z)], -1)

    errs = []
    for n in (16, 32, 64):
        pts, tri, nrm = sphere_cap(rho, 1.25, n, rng, jitter=0.2)
        lin = np.c_[1 + 2 * pts[:, 0] - pts[:, 1], 3 * pts[:, 1], 0.5 - pts[:, 0]]
        s_lin, mask = make_stamp(pts, tri, nrm, lin, top, np.eye(3), R, G, 0.0)
        assert mask.all()
        np.testing.assert_allclose(
            s_lin, np.stack([1 + 2 * P - Qn, 3 * Qn, 0.5 - P], -1), rtol=0, atol=1e-12)
        s, _ = make_stamp(pts, tri, nrm, field(*pts.T), top, np.eye(3), R, G, 0.0)
        errs.append(np.sqrt(np.mean((s - field(P, Qn, Zs + rho)) ** 2)))
    errs = np.array(errs)
    rates = np.log2(errs[:-1] / errs[1:])
    assert np.all((rates > 1.7) & (rates < 2.4)), (errs, rates)


def test_stamp_converges_as_resolution_grows():
    # Fine surface (h_s = 2.6/360): the bilinear reconstruction of the G x G stamp at
    # off-grid points approaches the continuous field at O(h_grid^2).
    R = 1.0
    pts, tri = grid_patch(-1.3, 1.3, -1.3, 1.3, 360)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    d = bump(pts[:, 0], pts[:, 1])
    probe = np.random.default_rng(7).uniform(-R, R, (4000, 2))
    exact = bump(probe[:, 0], probe[:, 1])
    errs = []
    for G in (9, 17, 33, 65):
        stamp, mask = make_stamp(pts, tri, nrm, d, np.zeros(3), np.eye(3), R, G, 0.0)
        assert mask.all()
        errs.append(np.sqrt(np.mean((bilinear(stamp, R, probe) - exact) ** 2)))
    errs = np.array(errs)
    rates = np.log2(errs[:-1] / errs[1:])
    assert np.all(np.diff(errs) < 0), errs
    assert np.all(rates > 1.7), (errs, rates)


# -- coverage, same side, depth, folds --------------------------------------------------


def test_mask_false_outside_the_projection(rng):
    R, G = 1.0, 29
    x0, x1, y0, y1 = -0.47, 0.61, -0.33, 0.52
    pts, tri = grid_patch(x0, x1, y0, y1, 12, jitter=0.2, rng=rng)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    d = np.ones((len(pts), 3))
    stamp, mask = make_stamp(pts, tri, nrm, d, np.zeros(3), np.eye(3), R, G, 0.3)
    P, Qn = nodes2(R, G)
    inside = (P >= x0) & (P <= x1) & (Qn >= y0) & (Qn <= y1)
    np.testing.assert_array_equal(mask, inside)
    assert np.all(stamp[~mask] == 0.0)
    assert np.all(stamp[mask] > 0.0)


def test_thin_plate_far_side_never_leaks():
    # A closed plate of thickness 0.04 (much less than R): the underside overlaps the top
    # in projection and lies within the depth window; only the normal filter removes it.
    L, t, R, G = 1.2, 0.04, 1.0, 37
    pts, tri, nrm = box_surface([-L, -L, -t / 2], [L, L, t / 2], 30)
    top = pts[:, 2] > 0
    d = np.where(top[:, None], np.c_[pts[:, 0], 2 * pts[:, 1], 1 + 0 * pts[:, 0]], 1e3)
    P, Qn = nodes2(R, G)
    s, mask = make_stamp(pts, tri, nrm, d, [0, 0, t / 2], np.eye(3), R, G, 0.0)
    assert mask.all()
    np.testing.assert_allclose(s, np.stack([P, 2 * Qn, 1 + 0 * P], -1), atol=1e-12)
    # Contact from below: b_z = -e_z (right-handed: b_x = e_x, b_y = -e_y).
    Bb = np.diag([1.0, -1.0, -1.0])
    sb, mb = make_stamp(pts, tri, nrm, d, [0, 0, -t / 2], Bb, R, G, 0.0)
    assert mb.all()
    np.testing.assert_allclose(sb, np.broadcast_to([1e3, -1e3, -1e3], sb.shape), rtol=1e-12)
    # A stamp wider than the plate: covered exactly over the plate, nothing beyond.
    s2, m2 = make_stamp(pts, tri, nrm, d, [0, 0, t / 2], np.eye(3), 2.0, G, 0.0)
    P2, Q2 = nodes2(2.0, G)
    np.testing.assert_array_equal(m2, (np.abs(P2) <= L) & (np.abs(Q2) <= L))
    assert np.abs(s2).max() <= 2 * L + 1e-12


def test_folds_take_the_sheet_nearest_the_contact_plane():
    # Two same-facing sheets overlap in projection (an overhang): z = 0 and z = -0.3.
    a, ta = grid_patch(-1.2, 1.2, -1.2, 1.2, 9)
    b, tb = grid_patch(-1.1, 1.1, -1.1, 1.1, 13)
    b[:, 2] = -0.3
    pts, tri = np.r_[a, b], np.r_[ta, tb + len(a)]
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    d = np.r_[np.tile([1.0, 0, 0], (len(a), 1)), np.tile([0, 1.0, 0], (len(b), 1))]
    s, m = make_stamp(pts, tri, nrm, d, [0, 0, 0], np.eye(3), 1.0, 11, 0.0)
    assert m.all()
    np.testing.assert_allclose(s, np.broadcast_to([1.0, 0, 0], s.shape), atol=1e-14)
    s, m = make_stamp(pts, tri, nrm, d, [0, 0, -0.29], np.eye(3), 1.0, 11, 0.0)
    assert m.all()
    np.testing.assert_allclose(s, np.broadcast_to([0, 1.0, 0], s.shape), atol=1e-14)
    # a sheet deeper than R is not part of the neighbourhood
    s, m = make_stamp(b, tb, nrm[: len(b)], d[len(a):], [0, 0, 1.5], np.eye(3), 1.0, 11, 0.0)
    assert not m.any() and np.all(s == 0)


def test_nodes_on_shared_edges_are_covered():
    # Two triangles whose diagonal runs through grid nodes: every node covered, exact.
    pts = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    tri = np.array([[0, 1, 2], [0, 2, 3]])
    nrm = np.tile([0.0, 0.0, 1.0], (4, 1))
    d = np.c_[pts[:, 0] + 2 * pts[:, 1], pts[:, 1], 0 * pts[:, 0]]
    s, m = make_stamp(pts, tri, nrm, d, np.zeros(3), np.eye(3), 1.0, 7, 0.0)
    P, Qn = nodes2(1.0, 7)
    assert m.all()
    np.testing.assert_allclose(s, np.stack([P + 2 * Qn, Qn, 0 * P], -1), atol=1e-14)


# -- frames -----------------------------------------------------------------------------


def test_rigid_rotation_of_everything_gives_the_same_stamp(rng):
    pts, tri, nrm = sphere_cap(2.0, 1.2, 24, rng, jitter=0.2)
    d = bump(pts[:, 0], pts[:, 1]) + 0.1 * pts
    p, B = np.array([0.0, 0.0, 2.0]), rotation([0, 0, 1], 0.4)
    s0, m0 = make_stamp(pts, tri, nrm, d, p, B, 0.9, 20, 0.2)
    Q = random_rotation(rng)
    t = np.array([1.0, -2.0, 0.5])
    s1, m1 = make_stamp(pts @ Q.T + t, tri, nrm @ Q.T, d @ Q.T, Q @ p + t, Q @ B, 0.9, 20, 0.2)
    np.testing.assert_array_equal(m0, m1)
    np.testing.assert_allclose(s1, s0, atol=1e-12)


def test_frame_rotated_about_the_normal_rotates_the_stamp(rng):
    pts, tri = grid_patch(-1.5, 1.5, -1.5, 1.5, 30, jitter=0.2, rng=rng)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    d = bump(pts[:, 0] - 0.2, 0.5 * pts[:, 1] + 0.1)  # anisotropic, off-centre
    G, R = 21, 1.0
    s, m = make_stamp(pts, tri, nrm, d, np.zeros(3), np.eye(3), R, G, 0.0)
    # b_x' = b_y, b_y' = -b_x: node (phi'_i, phi'_j) is old (-phi'_j, phi'_i) = old [G-1-j, i];
    # components B'^T d = (d_y, -d_x, d_z).
    B90 = rotation([0, 0, 1], np.pi / 2)
    s90, m90 = make_stamp(pts, tri, nrm, d, np.zeros(3), B90, R, G, 0.0)
    old = s[::-1, :].transpose(1, 0, 2)  # old[G-1-j, i] at [i, j]
    np.testing.assert_array_equal(m90, m[::-1, :].T)
    np.testing.assert_allclose(s90, np.stack([old[..., 1], -old[..., 0], old[..., 2]], -1), atol=1e-12)
    # arbitrary angle: a linear field against its closed form in the rotated frame
    A, c = rng.normal(size=(3, 3)), rng.normal(size=3)
    Bt = rotation([0, 0, 1], 0.7)
    st, mt = make_stamp(pts, tri, nrm, pts @ A.T + c, np.zeros(3), Bt, R, G, 0.0)
    P, Qn = nodes2(R, G)
    x = np.stack([P, Qn, 0 * P], -1) @ Bt.T
    assert mt.all()
    np.testing.assert_allclose(st, (x @ A.T + c) @ Bt, atol=1e-12)


# -- inputs -----------------------------------------------------------------------------


def _simple():
    pts = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    return dict(surface_points=pts, triangles=np.array([[0, 1, 2], [0, 2, 3]]),
                normals=np.tile([0.0, 0, 1], (4, 1)), detail=np.zeros((4, 3)), p=np.zeros(3),
                B=np.eye(3), radius=1.0, resolution=8, taper=0.1)


@pytest.mark.parametrize("key, value, match", [
    ("B", np.diag([1.0, 1.0, 2.0]), "B: expected orthonormal"),
    ("B", np.diag([1.0, 1.0, -1.0]), "B: expected a right-handed"),
    ("detail", np.zeros((3, 3)), r"detail: expected an array of shape \(4, 3\)"),
    ("normals", np.zeros((4, 2)), "normals"),
    ("triangles", np.array([[0, 1, 4]]), "triangles: expected indices in"),
    ("triangles", np.array([[0.0, 1.0, 2.0]]), "triangles: expected integer"),
    ("resolution", 1, "resolution"),
    ("radius", -1.0, "radius"),
    ("taper", 1.5, "taper"),
    ("p", np.array([0.0, np.nan, 0.0]), "p: expected finite"),
])
def test_bad_inputs_name_the_argument(key, value, match):
    kw = _simple()
    kw[key] = value
    with pytest.raises((ValueError, TypeError), match=match):
        make_stamp(**kw)


def test_no_triangle_near_the_contact_gives_an_empty_stamp():
    kw = _simple()
    kw["p"] = np.array([10.0, 0.0, 0.0])
    stamp, mask = make_stamp(**kw)
    assert stamp.shape == (8, 8, 3) and mask.shape == (8, 8) and mask.dtype == bool
    assert not mask.any() and np.all(stamp == 0)


def test_runtime_lookup_reads_the_stamp_with_the_same_convention(rng):
    # A field linear in the local coordinates is bilinear on the grid, so the runtime's
    # bilinear lookup at any point of the square returns it exactly.
    import ddenrich.runtime as runtime
    R, G = 0.8, 17
    np.testing.assert_allclose(runtime.stamp_coordinates(R, G), stamp_nodes(R, G), rtol=0, atol=1e-15)
    Q = rotation([0.3, -0.2, 1.0], 0.9)
    p = np.array([0.5, 0.1, -0.3])
    local, tri = grid_patch(-1.0, 1.0, -1.0, 1.0, 10, jitter=0.2, rng=rng)
    pts = p + local @ Q.T
    A = rng.normal(size=(3, 3))
    d = (pts - p) @ A.T
    stamp, mask = make_stamp(pts, tri, np.tile(Q[:, 2], (len(pts), 1)), d, p, Q, R, G, 0.0)
    coords = rng.uniform(-R, R, (500, 2))
    x = np.c_[coords, np.zeros(500)] @ Q.T  # x - p
    np.testing.assert_allclose(runtime.sample_stamp(stamp, R, coords), (x @ A.T) @ Q, atol=1e-12)
