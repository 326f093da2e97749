"""The prepared single-point API (prepare_window, stamping_frame_from_vectors, rotate_flat)
against the batch API and against the independent references of conftest.py."""

import warnings

import numpy as np
import pytest

from ddenrich.descriptors import (
    DeformationDescriptor,
    DegenerateWindowWarning,
    InvertedDeformationWarning,
    SiteDescriptor,
    UnderResolvedWindowWarning,
    deformation_descriptor,
    mesh_quadrature,
    prepare_window,
    rotate,
    rotate_flat,
    site_descriptor,
    stamping_frame,
    stamping_frame_from_vectors,
)
from ddenrich.descriptors._frame import _odd_mask, odd_signature
from ddenrich.descriptors.synthetic import box_tet_mesh

H = 0.12


@pytest.fixture(scope="module")
def slab():
    """[0, 1] x [0, 1] x [-0.4, 0], 14 x 14 x 5 cells (jittered), vertex rule."""
    nodes, tets = box_tet_mesh([0, 0, -0.4], [1, 1, 0], (14, 14, 5), jitter=0.15,
                               rng=np.random.default_rng(7))
    points, volumes, _ = mesh_quadrature(nodes, tets)
    return points, volumes


def _field(rng, X, amplitude=0.03):
    """A smooth non-affine displacement plus a large rigid motion."""
    A = rng.normal(size=(3, 3)) * amplitude
    k = rng.normal(size=(3, 3))
    u = X @ A.T + amplitude * np.sin(X @ k.T * 3.0)
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    Q = Q if np.linalg.det(Q) > 0 else -Q
    return (X @ Q.T - X) + u @ Q.T + rng.normal(size=3)


def _same(a: DeformationDescriptor, b: DeformationDescriptor, tol=1e-12):
    scale = max(np.abs(b.vector).max(), 1e-300)
    np.testing.assert_allclose(a.vector, b.vector, rtol=0, atol=tol * scale)
    for name in ("F", "R", "t"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-13)
    assert a.det_F == pytest.approx(b.det_F, rel=1e-12, abs=1e-14)
    assert (a.inverted, a.degenerate) == (b.inverted, b.degenerate)


@pytest.mark.parametrize("order", [1, 2, 3])
@pytest.mark.parametrize("cutoff", [2.0, 5.0])
def test_prepared_window_equals_the_batch_descriptor(slab, rng, order, cutoff):
    X, V = slab
    P = np.array([[rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.8), 0.0] for _ in range(4)])
    U = _field(rng, X)
    batch = deformation_descriptor(X, V, U, P, H, order=order, cutoff=cutoff)
    for k, p in enumerate(P):
        window = prepare_window(X, V, p, H, order, cutoff=cutoff)
        assert window.size == int((np.linalg.norm(X - p,
                                                  axis=1) <= cutoff * H).sum()) and not window.degenerate
        _same(window.descriptor(U), batch[k])
        # the window's points gathered, or all points kept with zero weights outside
        assert window._windows.all_points == (2 * window.size >= len(X))
        # a candidate superset of the window (a neighbour list: most points inside, kept
        # with zero weights outside) gives the same descriptor
        cand = np.flatnonzero(np.linalg.norm(X - p, axis=1) <= cutoff * H + 0.02)
        near = prepare_window(X[cand], V[cand], p, H, order, cutoff=cutoff)
        assert near._windows.all_points and near.size < cand.size
        _same(near.descriptor(U[cand]), batch[k])


def test_prepared_window_equals_the_brute_force_reference(slab, ref, rng):
    """Weighted numpy.linalg.lstsq, scipy.linalg.polar and scipy's Hermite polynomials."""
    X, V = slab
    x, y, z = X.T
    U = 0.02 * np.stack([np.sin(2 * x) * z, x * y - z * z, np.cos(3 * y) + x * z], axis=1)
    for p, cutoff in (((0.5, 0.5, 0.0), 5.0), ((0.3, 0.6, 0.0), 3.0), ((0.55, 0.45, -0.2), np.inf)):
        p = np.asarray(p)
        d = prepare_window(X, V, p, 0.15, 3, cutoff=cutoff).descriptor(U)
        vec, F, R, t = ref.brute_deformation(X, V, U, p, 0.15, 3, cutoff)
        np.testing.assert_allclose(d.F, F, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(d.R, R, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(d.t, t, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(d.vector, vec, rtol=1e-9, atol=1e-13)


def test_weighted_hermite_tensors_equal_hermite_tensors(rng):
    """The moments' w H_n rows (one per distinct component, i.e. exponent triple (a, b, c);
    explicit for order <= 2, from the 1-D tables above) against the public hermite_tensors
    (times sqrt(n!), the factor applied to the sums)."""
    import math

    from ddenrich.descriptors import hermite_tensors
    from ddenrich.descriptors._mls import weighted_hermite

    r = rng.normal(size=(3, 40)) * 2.0
    w = rng.random(40)
    for order in (1, 2, 3, 4):
        H = hermite_tensors(r.T, order)
        rows = []
        for n in range(1, order + 1):
            for a in range(n, -1, -1):
                for b in range(n - a, -1, -1):
                    index = (0,) * a + (1,) * b + (2,) * (n - a - b)
                    rows.append(H[n][(slice(None),) + index] * math.sqrt(math.factorial(n)) * w)
        for clip in (False, True):
            np.testing.assert_allclose(weighted_hermite(r, w, order, clip), np.array(rows), rtol=1e-12,
                                       atol=1e-12)


def test_one_window_many_displacements(slab, rng):
    X, V = slab
    p = np.array([0.4, 0.55, 0.0])
    window = prepare_window(X, V, p, H)
    for _ in range(4):
        U = _field(rng, X, amplitude=rng.uniform(0.001, 0.05))
        _same(window.descriptor(U), deformation_descriptor(X, V, U, p, H))
    rest = window.descriptor(np.zeros_like(X))
    assert np.all(rest.vector == 0.0) and np.all(rest.R == np.eye(3)) and rest.det_F == 1.0


def test_degenerate_inverted_and_empty_windows_match_the_batch_api(rng):
    sheet = np.c_[rng.uniform(-1, 1, size=(80, 2)), np.zeros(80)]  # coplanar: rank 2
    cases = [
        (sheet, rng.normal(size=(80, 3)) * 0.01, np.zeros(3), DegenerateWindowWarning),
        (rng.uniform(size=(60, 3)), None, None, InvertedDeformationWarning),  # det F < 0
        (rng.uniform(size=(3, 3)) * 0.01, rng.normal(size=(3, 3)) * 1e-5, np.zeros(3),
         DegenerateWindowWarning),
        (rng.uniform(size=(10, 3)) + 50.0, np.zeros((10, 3)), np.zeros(3), DegenerateWindowWarning),  # empty
    ]
    for X, U, p, warning in cases:
        if U is None:  # F = diag(-2, 1.5, 0.5): distinct singular values, so R is unique
            U, p = X @ (np.diag([-2.0, 1.5, 0.5]) - np.eye(3)).T, X.mean(0)
        V = np.full(len(X), 1e-3)
        with pytest.warns(warning):
            a = prepare_window(X, V, p, 0.3).descriptor(U)
        with pytest.warns(warning):
            b = deformation_descriptor(X, V, U, p, 0.3)
        _same(a, b)
        assert np.isfinite(a.vector).all()
    empty = prepare_window(rng.uniform(size=(10, 3)) + 50.0, np.ones(10), np.zeros(3), 0.3)
    assert empty.size == 0 and empty.degenerate


def test_prepared_window_warns_when_under_resolved_and_checks_its_input(slab):
    X, V = slab
    with pytest.warns(UnderResolvedWindowWarning):
        prepare_window(X, V, [0.5, 0.5, 0.0], 0.01)
    window = prepare_window(X, V, [0.5, 0.5, 0.0], H)
    with pytest.raises(ValueError, match=r"displacement must have shape \(\d+, 3\)"):
        window.descriptor(np.zeros((5, 3)))
    U = np.zeros_like(X)
    U[window.index[3]] = np.nan
    with pytest.raises(ValueError, match="displacement must be finite"):
        window.descriptor(U)
    outside = np.setdiff1d(np.arange(len(X)), window.index)[0]
    U = np.zeros_like(X)
    U[outside] = np.nan  # only the window's rows are read
    assert np.all(window.descriptor(U).vector == 0.0)
    cand = np.flatnonzero(np.linalg.norm(X - [0.5, 0.5, 0.0], axis=1) <= 5 * H + 0.02)
    near = prepare_window(X[cand], V[cand], [0.5, 0.5, 0.0], H)  # zero-weight layout
    Uc = np.zeros((cand.size, 3))
    Uc[np.setdiff1d(np.arange(cand.size), near.index)[0]] = np.inf
    assert np.all(near.descriptor(Uc).vector == 0.0)
    Uc[near.index[0]] = np.nan
    with pytest.raises(ValueError, match="displacement must be finite"):
        near.descriptor(Uc)
    with pytest.raises(ValueError, match=r"p must have shape \(3,\)"):
        prepare_window(X, V, np.zeros((2, 3)), H)
    with pytest.raises(ValueError, match="h: expected"):
        prepare_window(X, V, np.zeros(3), -1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        window.descriptor(X * 0.01)  # a well-posed window warns nothing


def _world_site(site_order):
    return lambda v: SiteDescriptor.from_vector(v, site_order, H)


def test_frame_from_vectors_equals_stamping_frame_for_every_rule(slab, rng):
    X, V = slab
    n = np.array([0.0, 0.0, 1.0])
    rules = set()
    normals, sites, mus = [], [], []
    for p, drag in (((0.08, 0.5, 0.0), 0.02), ((0.5, 0.5, 0.0), 0.02), ((0.5, 0.5, 0.0), 0.0),
                    ((0.5, 0.5, 0.0), -0.03), ((0.45, 0.52, 0.0), 0.01)):
        p = np.asarray(p)
        site = site_descriptor(X, V, p, H)
        r = X - p
        g = np.exp(-(r[:, 0] ** 2 + 2 * r[:, 1] ** 2) / (2 * 0.08**2))
        U = np.zeros_like(X)
        U[:, 0] = drag * g
        U[:, 2] = -0.02 * g if drag else 0.0
        mu = deformation_descriptor(X, V, U, p, H)
        B_ref, rule_ref = stamping_frame(n, site, mu, return_rule=True)
        B, rule = stamping_frame_from_vectors(n, site.vector, mu.vector, return_rule=True)
        assert rule == rule_ref
        np.testing.assert_allclose(B, B_ref, rtol=0, atol=1e-14)
        rules.add(rule)
        normals.append(n)
        sites.append(site.vector)
        mus.append(mu.vector)
    assert rules == {"site", "deformation", "reference"}
    # batches, and descriptors written in another frame than the world's
    B, rule = stamping_frame_from_vectors(np.array(normals), np.array(sites), np.array(mus), return_rule=True)
    Q = np.stack([np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in range(len(sites))])
    Q *= np.sign(np.linalg.det(Q))[:, None, None]
    site_q = SiteDescriptor.from_vector(np.array(sites), 3, H).in_frame(Q)
    mu_q = DeformationDescriptor.from_vector(np.array(mus), 2, H).in_frame(Q)
    B_ref, rule_ref = stamping_frame(np.array(normals), site_q, mu_q, return_rule=True)
    np.testing.assert_array_equal(rule, rule_ref)
    np.testing.assert_allclose(B, B_ref, rtol=0, atol=1e-12)


def test_frame_from_vectors_on_random_moments_and_normals(rng):
    normals, sites, mus = [], [], []
    for _ in range(40):
        n = rng.normal(size=3)
        normals.append(n / np.linalg.norm(n))
        sites.append(np.concatenate([[0.5], rng.normal(size=3) * 10.0 ** rng.uniform(-6, -1),
                                     rng.normal(size=36)]))
        mus.append(rng.normal(size=36) * 10.0 ** rng.uniform(-3, 0))
    B, rule = stamping_frame_from_vectors(np.array(normals), np.array(sites), np.array(mus), return_rule=True)
    for k in range(40):
        site = SiteDescriptor.from_vector(sites[k], 3, 1.0)
        mu = DeformationDescriptor.from_vector(mus[k], 2, 1.0)
        B_ref, rule_ref = stamping_frame(normals[k], site, mu, return_rule=True)
        assert rule[k] == rule_ref
        np.testing.assert_allclose(B[k], B_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(B[k].T @ B[k], np.eye(3), atol=1e-14)
        assert np.linalg.det(B[k]) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="site must have a site-vector length"):
        stamping_frame_from_vectors([0, 0, 1], np.ones(5))
    with pytest.raises(ValueError, match="deformation must have a deformation-vector length"):
        stamping_frame_from_vectors([0, 0, 1], np.ones(4), np.ones(10))


def test_odd_signature_is_the_sum_of_the_odd_components(ref, rng):
    """The closed form (s^(x)k - d^(x)k) / 2 against rotating mu into [e, n x e, n] by loops
    and summing the components with an odd number of tangential indices."""
    for _ in range(5):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        e = np.cross(n, rng.normal(size=3))
        e /= np.linalg.norm(e)
        B = np.stack([e, np.cross(n, e), n], axis=1)
        mu = [rng.normal(size=(3,) * k) for k in (2, 3)]
        expect = sum(float(ref.rotate_brute(m, B.T).ravel() @ _odd_mask((m.ndim,))) for m in mu)
        flat = np.concatenate([m.ravel() for m in mu])
        assert odd_signature(flat, [2, 3], e, n) == pytest.approx(expect, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("ranks", [[0, 1, 2, 3], [2, 3], [2, 3, 4]])
def test_rotate_flat_equals_eq18_per_moment(ref, rng, ranks):
    T = ref.random_rotation(rng)
    parts = [rng.normal(size=(3,) * k) for k in ranks]
    vec = np.concatenate([p.ravel() for p in parts])
    expect = np.concatenate([ref.rotate_brute(p, T).ravel() if k else p.ravel() for p,
                             k in zip(parts, ranks)])
    np.testing.assert_allclose(rotate_flat(vec, ranks, T), expect, rtol=0, atol=1e-13)
    batch = np.stack([vec, 2 * vec])
    Ts = np.stack([T, T.T])
    got = rotate_flat(batch, ranks, Ts)
    np.testing.assert_allclose(got[1], 2 * rotate_flat(vec, ranks, T.T), rtol=0, atol=1e-13)
    site = (SiteDescriptor.from_vector(np.concatenate([p.ravel() for p in parts]), 3, H)
            if ranks == [0, 1, 2, 3] else None)
    if site is not None:
        B = ref.random_rotation(rng)
        np.testing.assert_allclose(rotate_flat(site.vector, ranks, B.T), site.in_frame(B).vector, atol=1e-14)
        np.testing.assert_allclose(rotate(parts[2], T), rotate_flat(vec, ranks, T)[4:13].reshape(3, 3),
                                   atol=1e-14)
    with pytest.raises(ValueError, match="vector must have shape"):
        rotate_flat(vec[:-1], ranks, T)
