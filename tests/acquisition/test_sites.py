"""Site segmentation (docs/METHOD.md §3.5, §12.1, paper §6.1 / Fig. 6) on small real tet meshes.

References: the geometric classification of a cube's surface vertices (corner: three
coordinates on the boundary, edge: two, face: one); invariance under a rigid rotation of
the object (labels equal up to a permutation); brute-force nearest-to-centroid search.
"""

from __future__ import annotations

import numpy as np
import pytest

import ddenrich.descriptors as descriptors
from ddenrich.acquisition.scene.config import DescriptorConfig, RestrictConfig, SitesConfig
from ddenrich.acquisition.sites.segmentation import (
    Segmentation,
    choose_k,
    moment_polynomial_angle,
    segment_sites,
)
from ddenrich.acquisition.sites.segmentation_output import plot_segmentation, write_segmentation_vtu

# -- meshes -----------------------------------------------------------------------------


def tet_box(lo, hi, n):
    """Structured tet mesh of the box [lo, hi]: n cells per axis, each hexahedron split
    into the 6 Kuhn tetrahedra around its main diagonal, positively oriented."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    n = np.broadcast_to(np.asarray(n), (3,))
    ax = [np.linspace(lo[d], hi[d], n[d] + 1) for d in range(3)]
    X = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)
    idx = np.arange(X.shape[0]).reshape(n[0] + 1, n[1] + 1, n[2] + 1)
    corner = {(i, j, k): idx[i:i + n[0], j:j + n[1], k:k + n[2]].ravel()
              for i in (0, 1) for j in (0, 1) for k in (0, 1)}
    tets = []
    for perm in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
        cur, path = [0, 0, 0], [corner[(0, 0, 0)]]
        for a in perm:
            cur[a] = 1
            path.append(corner[tuple(cur)])
        tets.append(np.stack(path, 1))
    tets = np.vstack(tets)
    e = X[tets]
    vol = np.einsum("ij,ij->i", np.cross(e[:, 1] - e[:, 0], e[:, 2] - e[:, 0]), e[:, 3] - e[:, 0])
    tets[vol < 0] = tets[vol < 0][:, [0, 2, 1, 3]]
    return X, tets


def cube_classes(P, half=1.0):
    """0 = corner, 1 = edge, 2 = face for surface vertices of the cube [-half, half]^3."""
    return 3 - np.isclose(np.abs(P), half, atol=1e-9).sum(axis=1)


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def segment_mesh(nodes, tets, sites, window=0.25, allowed=None, order=3, cutoff=5.0, frame_threshold=None):
    pts, vol, rho = descriptors.mesh_quadrature(nodes, tets, "vertex")
    surf = descriptors.boundary_surface(nodes, tets)
    extra = {} if frame_threshold is None else {"frame_threshold": frame_threshold}
    cfg = DescriptorConfig(window=window, site_order=order, cutoff=cutoff, **extra)
    seg = segment_sites(pts, vol, surf.points, surf.normals, cfg, sites, rho, allowed=allowed)
    return surf, seg


def contingency(a, b):
    ka, kb = a.max() + 1, b.max() + 1
    table = np.zeros((ka, kb), dtype=int)
    np.add.at(table, (a, b), 1)
    return table


def gmsh_cube(size):
    """An unstructured gmsh tet mesh of the cube [-1, 1]^3 with element size ``size``."""
    import gmsh
    own = not gmsh.isInitialized()
    if own:
        gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", 1)
        gmsh.model.add("cube")
        gmsh.model.occ.addBox(-1, -1, -1, 2, 2, 2)
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMin", size)
        gmsh.option.setNumber("Mesh.MeshSizeMax", size)
        gmsh.model.mesh.generate(3)
        tags, x, _ = gmsh.model.mesh.getNodes()
        _, conn = gmsh.model.mesh.getElementsByType(4)
    finally:
        gmsh.model.remove()
        if own:
            gmsh.finalize()
    x = x.reshape(-1, 3)
    index = np.empty(int(tags.max()) + 1, dtype=np.int64)
    index[tags.astype(np.int64)] = np.arange(len(tags))
    tets = index[conn.astype(np.int64).reshape(-1, 4)]
    used = np.unique(tets)
    remap = np.full(len(x), -1)
    remap[used] = np.arange(len(used))
    return x[used], remap[tets]


def unambiguous_classes(P, h, half=1.0):
    """Cube vertices whose window sees one kind of feature: 0 = the corners, 1 = edge
    vertices at least 2h from every corner, 2 = face vertices at least 2h from every
    edge; -1 = the transition zones in between (not scored)."""
    a = np.abs(P)
    on = np.isclose(a, half, atol=1e-9)
    cls = 3 - on.sum(axis=1)
    free = np.sort(np.where(on, 0.0, a), axis=1)[:, 2]  # largest free coordinate
    out = np.full(len(P), -1)
    out[cls == 0] = 0
    out[(cls == 1) & (half - free >= 2 * h)] = 1
    out[(cls == 2) & (half - free >= 2 * h)] = 2
    return out


def separation(classes, labels):
    """Contingency of the scored classes against the regions, and per region the share of
    its scored vertices in its majority class."""
    keep = classes >= 0
    table = np.zeros((3, labels.max() + 1), dtype=int)
    np.add.at(table, (classes[keep], labels[keep]), 1)
    used = table.sum(axis=0) > 0
    purity = table[:, used].max(axis=0) / table[:, used].sum(axis=0)
    return table, purity, set(table[:, used].argmax(axis=0).tolist())


H = 0.25  # the window of the structured cube: one cell (8 cells per edge of 2)


@pytest.fixture(scope="module")
def cube():
    """The cube [-1, 1]^3, 8 Kuhn-split cells per edge (386 surface vertices), h = 0.25, k = 6."""
    nodes, tets = tet_box([-1, -1, -1], [1, 1, 1], 8)
    surf, seg = segment_mesh(nodes, tets, SitesConfig(regions=6), window=H)
    return nodes, tets, surf, seg


#: The gmsh cube as a parameter: it needs gmsh (fenics).
GMSH_CUBE = pytest.param("gcube", marks=pytest.mark.fenics, id="gcube")


@pytest.fixture(scope="module")
def gcube():
    """An unstructured gmsh cube (element size 0.2), h = 0.3, k = 8."""
    nodes, tets = gmsh_cube(0.2)
    surf, seg = segment_mesh(nodes, tets, SitesConfig(regions=8), window=0.3)
    return nodes, tets, surf, seg


# -- the cube ---------------------------------------------------------------------------


def test_cube_classes_reference():
    nodes, tets = tet_box([-1, -1, -1], [1, 1, 1], 8)
    surf = descriptors.boundary_surface(nodes, tets)
    assert np.bincount(cube_classes(surf.points)).tolist() == [8, 12 * 7, 6 * 49]
    assert np.bincount(unambiguous_classes(surf.points, H) + 1).tolist() == [386 - 8 - 60 - 150, 8, 12 * 5,
                                                                             6 * 25]


@pytest.mark.parametrize("which", ["cube", GMSH_CUBE])
def test_cube_separates_corners_edges_and_faces(which, request):
    # Every region is >= 90 % one class (corner, edge, face) among the vertices whose
    # window sees a single kind of feature, and each class dominates a region of its own.
    _, _, surf, seg = request.getfixturevalue(which)
    h = H if which == "cube" else 0.3
    table, purity, dominant = separation(unambiguous_classes(surf.points, h), seg.labels)
    assert np.all(purity >= 0.9), table
    assert dominant == {0, 1, 2}, table
    # the classes' rho_0 (share of the window inside): ~1/8 < ~1/4 < ~1/2 (docs/METHOD.md §3.1)
    classes = unambiguous_classes(surf.points, h)
    rho0 = [seg.vectors[classes == c, 0].mean() for c in range(3)]
    np.testing.assert_allclose(rho0, [1 / 8, 1 / 4, 1 / 2], rtol=0.25)


def test_cube_faces_never_mix_with_edges_or_corners():
    # With few regions k-means splits the large face class (bands at growing distance from
    # the edges, the paper's Fig. 6c) before it separates the 8 corners from the edges, but
    # no region ever holds face centres together with edges or corners.
    nodes, tets = tet_box([-1, -1, -1], [1, 1, 1], 8)
    pts, vol, rho = descriptors.mesh_quadrature(nodes, tets, "vertex")
    surf = descriptors.boundary_surface(nodes, tets)
    classes = unambiguous_classes(surf.points, H)
    cfg = DescriptorConfig(window=H)
    for k in (3, 4):
        seg = segment_sites(pts, vol, surf.points, surf.normals, cfg, SitesConfig(regions=k), rho)
        table, _, _ = separation(classes, seg.labels)
        face_regions = table[2] > 0
        assert face_regions.sum() >= 1 and np.all(table[:2, face_regions] == 0), table


def test_faces_of_different_orientation_compare_equal(cube):
    # In-frame vectors of the six face centres agree far better than face vs edge.
    _, _, surf, seg = cube
    P = surf.points
    centres = [int(np.argmin(((P - c) ** 2).sum(1))) for c in np.vstack([np.eye(3), -np.eye(3)])]
    V = seg.vectors[centres]
    spread = np.linalg.norm(V - V.mean(0), axis=1).max()
    edge_mid = int(np.argmin(((P - [1, 1, 0]) ** 2).sum(1)))
    gap = np.linalg.norm(seg.vectors[edge_mid] - V.mean(0))
    assert spread < 0.05 * gap, (spread, gap)


@pytest.mark.parametrize("which", ["cube", GMSH_CUBE])
def test_rotating_the_object_gives_the_same_segmentation(which, request, rng):
    nodes, tets, surf, seg = request.getfixturevalue(which)
    h = H if which == "cube" else 0.3
    Q = random_rotation(rng)
    surf_r, seg_r = segment_mesh(nodes @ Q.T, tets, SitesConfig(regions=seg.k), window=h)
    np.testing.assert_array_equal(surf_r.vertices, surf.vertices)
    table = contingency(seg.labels, seg_r.labels)
    # a permutation: each row and column has a single non-zero entry
    assert np.all((table > 0).sum(axis=0) == 1) and np.all((table > 0).sum(axis=1) == 1), table
    # acquisition points: one per region in both, nearest-to-centroid distances agree
    # (the vertex itself may differ where symmetric vertices tie)
    perm = table.argmax(axis=1)  # region r of the original is region perm[r] after rotation
    np.testing.assert_array_equal(seg.acquisition_regions, np.arange(seg.k))
    np.testing.assert_array_equal(seg_r.acquisition_regions, np.arange(seg.k))
    d0 = np.linalg.norm(seg.vectors[seg.acquisition_vertices] - seg.centroids[seg.acquisition_regions],
                        axis=1)
    d1 = np.linalg.norm(seg_r.vectors[seg_r.acquisition_vertices]
                        - seg_r.centroids[seg_r.acquisition_regions], axis=1)
    np.testing.assert_allclose(d1[perm], d0, atol=1e-3)


def test_in_frame_vectors_are_rotation_invariant(rng):
    # With a cutoff beyond the object (no point near the window's edge can flip in or
    # out by round-off) the vectors are invariant to round-off where the site fixes b_x,
    # and to the angle search's accuracy where the reference frame was reoriented.
    nodes, tets = tet_box([-1, -1, -1], [1, 1, 1], 6)
    Q = random_rotation(rng)
    sites = SitesConfig(regions=3)
    # threshold 1e-3: only the truly isotropic vertices (face centres, corners along the
    # diagonal) are reoriented; test_mirror_ties_at_the_default_threshold covers 0.03
    _, seg = segment_mesh(nodes, tets, sites, window=0.34, cutoff=20.0, frame_threshold=1e-3)
    _, seg_r = segment_mesh(nodes @ Q.T, tets, sites, window=0.34, cutoff=20.0, frame_threshold=1e-3)
    assert seg.rules == seg_r.rules
    site = np.array([r == "site" for r in seg.rules])
    assert seg.reoriented.sum() >= 8 and np.array_equal(seg.reoriented, ~site)  # corners at least
    np.testing.assert_allclose(seg_r.vectors[site], seg.vectors[site], atol=1e-12)
    np.testing.assert_allclose(seg_r.frames[site], Q @ seg.frames[site], atol=1e-12)
    np.testing.assert_allclose(seg_r.vectors[~site], seg.vectors[~site], atol=1e-6)
    # (their b_x may differ by a symmetry of the site, e.g. 120 degrees at a corner)
    np.testing.assert_allclose(seg_r.frames[~site][:, :, 2], (Q @ seg.frames[~site])[:, :, 2], atol=1e-12)


def test_mirror_ties_at_the_default_threshold(rng):
    """At the default frame threshold (0.03) vertices a little farther from an edge are
    reoriented too; on a mirror-symmetric site the moment polynomial then has two equal
    maxima mirrored about the symmetry plane, and a rotation of the object may pick the
    other one: the in-frame vector changes by the mirror, which is small. Bound it."""
    nodes, tets = tet_box([-1, -1, -1], [1, 1, 1], 6)
    Q = random_rotation(rng)
    sites = SitesConfig(regions=3)
    _, seg = segment_mesh(nodes, tets, sites, window=0.34, cutoff=20.0)
    _, seg_r = segment_mesh(nodes @ Q.T, tets, sites, window=0.34, cutoff=20.0)
    diff = np.linalg.norm(seg_r.vectors - seg.vectors, axis=1)
    scale = np.linalg.norm(seg.vectors, axis=1)
    assert np.all(diff <= 0.02 * scale)
    # and the segmentation itself is the same up to a permutation of the labels
    table = contingency(seg.labels, seg_r.labels)
    assert (table > 0).sum(axis=1).max() == 1


@pytest.mark.fenics
def test_auto_picks_a_sensible_k_on_a_cube(gcube):
    nodes, tets, surf, _ = gcube
    _, seg = segment_mesh(nodes, tets, SitesConfig(regions="auto", max_regions=8, criterion="silhouette"),
                          window=0.3)
    assert seg.criterion == "silhouette"
    assert sorted(seg.scores) == list(range(2, 9)) == sorted(seg.inertias)
    assert all(-1 <= v <= 1 for v in seg.scores.values())
    assert seg.k == max(seg.scores, key=seg.scores.get)
    # at least faces / edges, and faces never share a region with edges or corners
    assert seg.k >= 3, seg.scores
    table, _, _ = separation(unambiguous_classes(surf.points, 0.3), seg.labels)
    face_regions = table[2] > 0
    assert np.all(table[:2, face_regions] == 0), table


def test_elbow_criterion_on_a_cube(cube):
    nodes, tets, surf, _ = cube
    _, seg = segment_mesh(nodes, tets, SitesConfig(regions="auto", max_regions=8, criterion="elbow"),
                          window=H)
    assert seg.criterion == "elbow"
    assert sorted(seg.scores) == list(range(1, 9))
    inert = np.array([seg.inertias[k] for k in range(1, 9)])
    assert np.all(np.diff(inert) <= 1e-9 * inert[0])  # k-means inertia falls with k
    assert seg.k == max(seg.scores, key=seg.scores.get)
    assert 2 <= seg.k <= 4, seg.scores


def test_choose_k_elbow_closed_form():
    # Inertia curve 1, 0.2, 0.1, 0.05, 0: normalised chord distance largest at k = 2.
    pts = np.r_[np.zeros((20, 2)), np.ones((20, 2)) * [10, 0], np.ones((20, 2)) * [0, 1]]
    k, scores, inertias, _ = choose_k(pts + np.random.default_rng(0).normal(0, 1e-3, pts.shape), 5, "elbow")
    ks = sorted(inertias)
    I = np.array([inertias[j] for j in ks])
    expect = (1 - (np.array(ks) - 1) / 4) - (I - I.min()) / (I[0] - I.min())
    np.testing.assert_allclose([scores[j] for j in ks], expect, atol=1e-12)
    assert k == ks[int(np.argmax(expect))]


def test_moment_polynomial_angle_closed_forms():
    # rho_1 alone: the direction of its tangential part (the paper's b_x).
    a = np.array([0.3, 2.0, -2.9])
    rho1 = np.stack([np.cos(a), np.sin(a), np.full(3, 0.7)], axis=1) * 0.2
    zero2, zero3 = np.zeros((3, 3, 3)), np.zeros((3, 3, 3, 3))
    theta = moment_polynomial_angle((np.ones(3), rho1, zero2, zero3))
    np.testing.assert_allclose(np.angle(np.exp(1j * (theta - a))), 0, atol=1e-6)
    # rho_1 = 0, rho_2 = u u^T (u at angle b), rho_3 = eps u u u: the axis u, its sign from rho_3
    b = 0.8
    u = np.array([np.cos(b), np.sin(b), 0.0])
    rho2 = np.einsum("i,j->ij", u, u) - 0.3 * np.eye(3)
    for eps, expect in ((0.05, b), (-0.05, b + np.pi)):
        rho3 = eps * np.einsum("i,j,k->ijk", u, u, u)
        theta = moment_polynomial_angle((np.ones(1), np.zeros((1, 3)), rho2[None], rho3[None]))
        assert np.angle(np.exp(1j * (theta[0] - expect))) == pytest.approx(0, abs=1e-6)
    # covariance: turning the moments by g about the axis turns the maximiser by g
    g = 1.1
    R = np.array([[np.cos(g), -np.sin(g), 0], [np.sin(g), np.cos(g), 0], [0, 0, 1]])
    rho3 = 0.05 * np.einsum("i,j,k->ijk", u, u, u) + 0.02 * np.einsum("i,j,k->ijk", [0, 1, 0], [1, 0, 0],
                                                                      [0, 1, 0])
    base = moment_polynomial_angle((np.ones(1), np.zeros((1, 3)), rho2[None], rho3[None]))[0]
    turned = moment_polynomial_angle((np.ones(1), np.zeros((1, 3)), (R @ rho2 @ R.T)[None],
                                      np.einsum("ia,jb,kc,abc->ijk", R, R, R, rho3)[None]))[0]
    assert np.angle(np.exp(1j * (turned - base - g))) == pytest.approx(0, abs=1e-6)


# -- acquisition points -----------------------------------------------------------------


def test_acquisition_points_are_nearest_the_centroids_in_their_regions(cube):
    _, _, surf, seg = cube
    assert len(seg.acquisition_vertices) == seg.k
    np.testing.assert_array_equal(seg.acquisition_regions, np.arange(seg.k))
    for v, r in zip(seg.acquisition_vertices, seg.acquisition_regions):
        assert seg.labels[v] == r
        members = np.flatnonzero(seg.labels == r)
        d = np.linalg.norm(seg.vectors[members] - seg.centroids[r], axis=1)
        assert np.linalg.norm(seg.vectors[v] - seg.centroids[r]) == pytest.approx(d.min(), abs=1e-15)
    np.testing.assert_array_equal(seg.acquisition_points, surf.points[seg.acquisition_vertices])
    # centroids are the region means (k-means fixed point)
    for r in range(seg.k):
        np.testing.assert_allclose(seg.centroids[r], seg.vectors[seg.labels == r].mean(0), atol=1e-9)
    # regions are numbered by decreasing size
    assert np.all(np.diff(seg.sizes) <= 0)


def test_restriction_box_keeps_points_inside(cube):
    nodes, tets, surf, _ = cube
    box = ((-1.1, -1.1, 0.55), (1.1, 1.1, 1.1))  # the top face and the upper parts of the sides
    _, seg = segment_mesh(nodes, tets, SitesConfig(regions=6, restrict=RestrictConfig(box=box)), window=H)
    lo, hi = np.array(box)
    assert len(seg.acquisition_vertices) + len(seg.skipped_regions) == 6
    for v, r, x in zip(seg.acquisition_vertices, seg.acquisition_regions, seg.acquisition_points):
        assert np.all((x >= lo) & (x <= hi))
        assert seg.labels[v] == r and seg.allowed[v]
    np.testing.assert_array_equal(seg.allowed, np.all((surf.points >= lo) & (surf.points <= hi), axis=1))


def test_restriction_to_a_group_needs_its_mask(cube):
    nodes, tets, surf, _ = cube
    sites = SitesConfig(regions=6, restrict=RestrictConfig(group="free"))
    with pytest.raises(ValueError, match="sites.restrict.group"):
        segment_mesh(nodes, tets, sites, window=H)
    top = np.isclose(surf.points[:, 2], 1.0)
    _, seg = segment_mesh(nodes, tets, sites, allowed=top, window=H)
    assert np.all(np.isclose(seg.acquisition_points[:, 2], 1.0))
    # the top face (with its edges and corners) meets every region: one point each
    np.testing.assert_array_equal(seg.acquisition_regions, np.arange(6))
    for v, r in zip(seg.acquisition_vertices, seg.acquisition_regions):
        members = np.flatnonzero((seg.labels == r) & top)
        d = np.linalg.norm(seg.vectors[members] - seg.centroids[r], axis=1)
        assert np.linalg.norm(seg.vectors[v] - seg.centroids[r]) == pytest.approx(d.min(), abs=1e-15)
    # regions without an allowed vertex (corners, edges) are reported and skipped
    only_faces = top & (cube_classes(surf.points) == 2)
    _, seg = segment_mesh(nodes, tets, sites, allowed=only_faces, window=H)
    assert seg.skipped_regions and len(seg.acquisition_vertices) == 6 - len(seg.skipped_regions)
    assert np.all(only_faces[seg.acquisition_vertices])
    with pytest.raises(ValueError, match="allowed"):
        segment_mesh(nodes, tets, sites, allowed=top[:-1], window=H)
    with pytest.raises(ValueError, match="no surface vertex"):
        segment_mesh(nodes, tets, sites, allowed=np.zeros_like(top), window=H)


def test_explicit_points_snap_to_the_nearest_vertex(cube):
    nodes, tets, surf, _ = cube
    targets = ((0.02, 0.01, 1.03), (1.0, 1.0, 1.0), (-0.49, 1.01, 0.26))
    _, seg = segment_mesh(nodes, tets, SitesConfig(regions=6, points=targets), window=H)
    expect = [int(np.argmin(((surf.points - t) ** 2).sum(1))) for t in targets]
    np.testing.assert_array_equal(seg.acquisition_vertices, expect)
    np.testing.assert_allclose(seg.snap_distances, np.linalg.norm(surf.points[expect] - targets, axis=1))
    np.testing.assert_array_equal(seg.acquisition_regions, seg.labels[expect])


def test_too_many_regions_is_an_error():
    nodes, tets = tet_box([0, 0, 0], [1, 1, 1], 1)  # 8 corners, all alike up to rotation
    with pytest.raises(ValueError, match="sites.regions"):
        segment_mesh(nodes, tets, SitesConfig(regions=9), window=0.7)


# -- a thin and a thick part ------------------------------------------------------------


def test_thin_plate_separates_from_thick_block():
    # An L-shaped step: a block 2 x 2 x 1.5 with a plate 2 x 2 x 0.25 attached at its base.
    # The top of the plate (thin) and the top of the block (thick) are both flat faces,
    # but the plate's window reaches through the material: rho_0 < 1/2 and rho_2 differ.
    nodes, tets = tet_box([0, 0, 0], [4, 2, 1.5], (16, 8, 6))
    keep = ~((nodes[tets].mean(1)[:, 0] > 2) & (nodes[tets].mean(1)[:, 2] > 0.25))
    tets = tets[keep]
    used = np.unique(tets)
    remap = np.full(len(nodes), -1)
    remap[used] = np.arange(len(used))
    nodes, tets = nodes[used], remap[tets]
    surf, seg = segment_mesh(nodes, tets, SitesConfig(regions=6), window=0.25)
    P = surf.points
    plate_top = np.isclose(P[:, 2], 0.25) & (P[:, 0] > 2.6) & (P[:, 0] < 3.4) & (np.abs(P[:, 1] - 1) < 0.4)
    block_top = np.isclose(P[:, 2], 1.5) & (np.abs(P[:, 0] - 1) < 0.4) & (np.abs(P[:, 1] - 1) < 0.4)
    assert plate_top.sum() > 5 and block_top.sum() > 5
    lp, lb = np.unique(seg.labels[plate_top]), np.unique(seg.labels[block_top])
    assert len(lp) == 1 and len(lb) == 1 and lp[0] != lb[0]
    assert seg.vectors[plate_top, 0].mean() < 0.45 < seg.vectors[block_top, 0].mean()


# -- outputs ----------------------------------------------------------------------------


def test_vtu_round_trip_and_png(cube, tmp_path):
    import matplotlib.image
    import meshio

    _, _, surf, seg = cube
    vtu = write_segmentation_vtu(tmp_path / "out" / "seg.vtu", surf.points, surf.triangles, seg)
    m = meshio.read(vtu)
    np.testing.assert_allclose(m.points, surf.points)
    np.testing.assert_array_equal(m.cells_dict["triangle"], surf.triangles)
    np.testing.assert_array_equal(m.point_data["region"], seg.labels)
    acq = m.point_data["acquisition"]
    np.testing.assert_array_equal(np.flatnonzero(acq >= 0), np.sort(seg.acquisition_vertices))
    np.testing.assert_allclose(m.point_data["normal"], seg.frames[:, :, 2])

    png = plot_segmentation(tmp_path / "seg.png", surf.points, surf.triangles, seg, title="cube")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = matplotlib.image.imread(png)
    colours = np.unique(np.round(img[..., :3].reshape(-1, 3), 2), axis=0)
    assert img.shape[0] > 300 and img.shape[1] > 900 and len(colours) > 20


def test_summary_lists_regions_and_points(cube):
    _, _, _, seg = cube
    text = seg.summary()
    assert isinstance(seg, Segmentation)
    for r, size in enumerate(seg.sizes):
        assert f"{r:>6} {size:>8}" in text
    assert text.count("vertex") == 1 and len(text.splitlines()) == 1 + seg.k + 2 + seg.k


# -- the command ------------------------------------------------------------------------


@pytest.mark.fenics
def test_segment_command_writes_files_database_and_summary(tmp_path, capsys):
    from pathlib import Path

    from ddenrich.acquisition.cli import main
    from ddenrich.database import ExampleDatabase

    text = (Path(__file__).parents[2] / "configs" / "cube.toml").read_text()
    text = text.replace('output = "runs/cube"', f'output = "{(tmp_path / "out").as_posix()}"')
    text = text.replace("regions = 4", "regions = 3")
    scene = tmp_path / "cube.toml"
    scene.write_text(text)
    assert main(["segment", str(scene)]) == 0
    out = capsys.readouterr().out
    assert "k = 3 (sites.regions)" in out and "region vertices" in out
    seg_dir = tmp_path / "out" / "segmentation"
    assert (seg_dir / "regions.vtu").is_file() and (seg_dir / "regions.png").is_file()
    with ExampleDatabase.open(tmp_path / "out" / "cube.h5", "r") as db:
        rec = db.object("cube")
    assert rec.labels.shape == (rec.surface_points.shape[0],) and set(rec.labels.tolist()) == {0, 1, 2}
    assert len(rec.acquisition_vertices) == 3
    # off the support
    assert np.all(rec.surface_points[rec.acquisition_vertices][:, 2] > rec.surface_points[:, 2].min())
    # a rerun reuses the stored segmentation
    assert main(["segment", str(scene)]) == 0
    assert "stored segmentation" in capsys.readouterr().out


# -- tie rules (docs/METHOD.md §5.7): exact ties and ties moved by 1e-15 either way ----------

TIE_SIDES = [0.0, 1e-15, -1e-15]


@pytest.mark.parametrize("side", TIE_SIDES)
def test_region_order_ties_are_decided_by_the_tolerance(side):
    """Equal sizes and last centroid components equal to 1e-15: the tie goes on to the next
    component (larger first), region 1 before region 0; 1e-9 apart, the larger last
    component first (region 0)."""
    from ddenrich.acquisition.sites.segmentation import _relabel

    labels = np.array([0, 0, 1, 1, 2])
    centroids = np.array([[0.2, 1.0], [0.5, 1.0 * (1 + side)], [0.9, 3.0]])
    new, ordered = _relabel(labels, centroids)
    np.testing.assert_array_equal(ordered, centroids[[1, 0, 2]])
    np.testing.assert_array_equal(new, [1, 1, 0, 0, 2])
    centroids[1, 1] = 1.0 - 1e-9
    np.testing.assert_array_equal(_relabel(labels, centroids)[1], centroids[[0, 1, 2]])


@pytest.mark.parametrize("side", TIE_SIDES)
def test_best_k_snapped_points_and_nearest_to_centroid_ties_go_to_the_lowest(side):
    from ddenrich.acquisition.sites.segmentation import _best_k, _nearest_to_centroids, snap_to_vertices

    assert _best_k([2, 3, 4], {2: 0.5, 3: 0.5 * (1 + side), 4: 0.1}) == 2
    assert _best_k([2, 3, 4], {2: 0.5 * (1 + side), 3: 0.5, 4: 0.1}) == 2
    assert _best_k([2, 3, 4], {2: 0.5, 3: 0.5 + 1e-9, 4: 0.1}) == 3
    P = np.array([[0.3, 0.1, 0.7], [1.3, 0.1, 0.7], [0.8, 2.0, 0.7]])
    mid = np.array([0.8 * (1 + side), 0.1, 0.7])  # halfway between vertices 0 and 1
    assert snap_to_vertices(P, mid[None])[0][0] == 0
    assert snap_to_vertices(P[[1, 0, 2]], mid[None])[0][0] == 0  # the index, not the vertex
    assert snap_to_vertices(P, (mid + [1e-9, 0.0, 0.0])[None])[0][0] == 1
    Y = np.array([[0.0, 5.0], [1.0 + side, 0.3], [-1.0, 0.3], [0.2, 0.3 + 1e-6]])
    ids, _ = _nearest_to_centroids(Y, np.array([1, 0, 0, 1]), np.array([[0.0, 0.3], [0.1, 2.0]]),
                                   np.ones(4, dtype=bool))
    np.testing.assert_array_equal(ids, [1, 3])
