"""dyn3d.geometry.camera: projection, boxes, visibility, egocentric directions, distances."""

import itertools
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from dyn3d.geometry import (
    DIRECTIONS_4,
    DIRECTIONS_8,
    box_corners,
    box_visible,
    centroid_distance,
    direction_from_azimuth,
    egocentric_direction,
    horizontal_distance,
    intrinsics_matrix,
    inverse,
    make_pose,
    obb_rotation,
    pairwise_distances,
    point_box_distance,
    project_points,
    sector_margin_deg,
)

F64 = torch.float64


def test_intrinsics_batched():
    K = intrinsics_matrix(torch.tensor([100.0, 200.0]), 150.0, 50.0, torch.tensor([40.0, 41.0]))
    assert K.shape == (2, 3, 3)
    assert K[1, 0, 0] == 200 and K[1, 1, 1] == 150 and K[1, 1, 2] == 41 and K[0, 2, 2] == 1


def test_project_points_against_hand_formula_and_opencv():
    import cv2

    rng = np.random.default_rng(0)
    c2w = make_pose(torch.tensor(Rotation.random(random_state=1).as_matrix()), torch.tensor([0.5, -1.0, 2.0], dtype=F64))
    w2c = inverse(c2w)
    pts = torch.tensor(rng.normal(size=(50, 3)) * 3, dtype=F64)
    K = intrinsics_matrix(800.0, 780.0, 320.5, 240.25).to(F64)
    uv, z = project_points(pts, K, w2c)
    rvec, _ = cv2.Rodrigues(w2c[:3, :3].numpy())
    ref, _ = cv2.projectPoints(pts.numpy(), rvec, w2c[:3, 3].numpy(), K.numpy(), None)
    np.testing.assert_allclose(uv.numpy(), ref[:, 0, :], rtol=1e-9, atol=1e-6)
    pc = (w2c[:3, :3] @ pts.T).T + w2c[:3, 3]
    np.testing.assert_allclose(z.numpy(), pc[:, 2].numpy(), atol=1e-12)


def test_project_points_broadcasts_objects_by_frames():
    pts = torch.zeros(5, 4, 3)  # 5 objects x 4 points
    w2c = torch.eye(4).repeat(7, 1, 1)
    w2c[:, 2, 3] = torch.arange(1, 8).float()
    uv, z = project_points(pts[None], intrinsics_matrix(1.0, 1.0, 0.0, 0.0), w2c[:, None])
    assert uv.shape == (7, 5, 4, 2) and z.shape == (7, 5, 4)
    assert z[3, 0, 0] == 4.0


def test_obb_rotation_reproduces_min_max_as_scannetpp():
    # the row-wise reading reproduces the stored AABB, the column reading does not (benchmark.md §2)
    R = Rotation.from_euler("zyx", [30, 10, -20], degrees=True).as_matrix()
    normalized_axes = torch.tensor(R.T.reshape(-1))  # axes as rows, flattened
    centroid = torch.tensor([1.0, 2.0, 0.5], dtype=F64)
    lengths = torch.tensor([2.0, 1.0, 0.4], dtype=F64)
    rot = obb_rotation(normalized_axes)
    np.testing.assert_allclose(rot.numpy(), R, atol=1e-15)
    corners = box_corners(centroid, lengths, rot)
    ref = np.array([centroid.numpy() + sum(s[i] * lengths[i].item() / 2 * R[:, i] for i in range(3))
                    for s in itertools.product([-1, 1], repeat=3)])
    np.testing.assert_allclose(corners.numpy(), ref, atol=1e-12)
    wrong = box_corners(centroid, lengths, rot.T)
    assert not np.allclose(wrong.min(0).values.numpy(), corners.min(0).values.numpy())


def test_box_corners_batched_shape():
    c = box_corners(torch.zeros(2, 3, 3), torch.ones(2, 3, 3), torch.eye(3).expand(2, 3, 3, 3))
    assert c.shape == (2, 3, 8, 3)


def _vis_ref(corners, K, w2c, W, H, min_depth=0.05):
    # per-corner loop, straight from benchmark.md §4.1
    R, t = w2c[:3, :3].numpy(), w2c[:3, 3].numpy()
    fx, fy, cx, cy = K[0, 0].item(), K[1, 1].item(), K[0, 2].item(), K[1, 2].item()
    for X in corners.numpy():
        x, y, z = R @ X + t
        if z > min_depth:
            u, v = fx * x / z + cx, fy * y / z + cy
            if 0 <= u < W and 0 <= v < H:
                return True
    return False


def test_box_visible_matches_per_corner_reference_on_random_boxes():
    rng = np.random.default_rng(3)
    K = intrinsics_matrix(300.0, 300.0, 160.0, 120.0).to(F64)
    W, H = 320, 240
    centroids = torch.tensor(rng.uniform(-4, 4, size=(200, 3)), dtype=F64)
    lengths = torch.tensor(rng.uniform(0.1, 2.0, size=(200, 3)), dtype=F64)
    rots = torch.tensor(Rotation.random(200, random_state=4).as_matrix())
    corners = box_corners(centroids, lengths, rots)
    w2cs = inverse(make_pose(torch.tensor(Rotation.random(5, random_state=5).as_matrix()),
                             torch.tensor(rng.normal(size=(5, 3)), dtype=F64)))
    vis = box_visible(corners[:, None], K, w2cs[None], W, H)
    assert vis.shape == (200, 5)
    ref = np.array([[_vis_ref(corners[o], K, w2cs[f], W, H) for f in range(5)] for o in range(200)])
    np.testing.assert_array_equal(vis.numpy(), ref)
    assert 0 < ref.sum() < ref.size  # both outcomes occur


def test_box_visible_edge_rules():
    K = intrinsics_matrix(100.0, 100.0, 50.0, 50.0)
    eye = torch.eye(4)
    tiny = torch.full((3,), 1e-4)
    at = lambda p: box_corners(torch.tensor(p), tiny, torch.eye(3))  # noqa: E731
    assert box_visible(at([0.0, 0.0, 1.0]), K, eye, 100, 100)
    assert not box_visible(at([0.0, 0.0, -1.0]), K, eye, 100, 100)  # behind: no kornia-style mirror
    assert not box_visible(at([0.0, 0.0, 0.04]), K, eye, 100, 100)  # closer than 0.05 m
    # right border: u = 100 is outside (0 ≤ u < W); u ≈ 99.9 is inside
    assert not box_visible(at([0.5 + 1e-3, 0.0, 1.0]), K, eye, 100, 100)
    assert box_visible(at([0.499 - 1e-3, 0.0, 1.0]), K, eye, 100, 100)
    # a huge box around the camera whose corners are all outside the view: invisible (paper's rule)
    big = box_corners(torch.zeros(3), torch.full((3,), 10.0), torch.eye(3))
    assert not box_visible(big, K, eye, 100, 100)
    with pytest.raises(ValueError):
        box_visible(torch.zeros(7, 3), K, eye, 100, 100)


@pytest.mark.parametrize(
    "phi,d8,d4",
    [
        (0.0, "Front", "Front-Right"),
        (22.4999, "Front", "Front-Right"),
        (22.5, "Front-Right", "Front-Right"),
        (45.0, "Front-Right", "Front-Right"),
        (67.5, "Right", "Front-Right"),
        (89.999, "Right", "Front-Right"),
        (90.0, "Right", "Rear-Right"),
        (112.5, "Rear-Right", "Rear-Right"),
        (157.5, "Rear", "Rear-Right"),
        (180.0, "Rear", "Rear-Right"),
        (-179.999, "Rear", "Rear-Left"),
        (-157.5, "Rear-Left", "Rear-Left"),
        (-90.0001, "Left", "Rear-Left"),
        (-90.0, "Left", "Front-Left"),
        (-67.5, "Front-Left", "Front-Left"),
        (-22.5, "Front", "Front-Left"),
        (-22.5001, "Front-Left", "Front-Left"),
        (-0.001, "Front", "Front-Left"),
    ],
)
def test_egocentric_sectors_d7(phi, d8, d4):
    i8, i4 = direction_from_azimuth(torch.tensor(phi, dtype=F64))
    assert DIRECTIONS_8[i8] == d8
    assert DIRECTIONS_4[i4] == d4
    # and through points (away from exact boundaries, where sin/cos round-off could move φ)
    r = math.radians(phi)
    d = egocentric_direction(torch.tensor([math.sin(r), 0.7, math.cos(r)], dtype=F64))
    assert abs(d.azimuth_deg.item() - phi) < 1e-9
    if sector_margin_deg(torch.tensor(phi), 8) > 1e-6:
        assert d.label8 == d8
    if sector_margin_deg(torch.tensor(phi), 4) > 1e-6:
        assert d.label4 == d4


def test_egocentric_exact_axes_and_range():
    pts = torch.tensor([[0.0, 0, 1], [1.0, 0, 0], [0.0, 0, -1], [-0.0, 0, -1], [-1.0, 0, 0], [1.0, 0, 1]])
    d = egocentric_direction(pts)
    assert d.azimuth_deg.tolist() == [0.0, 90.0, 180.0, 180.0, -90.0, 45.0]
    assert d.label8 == ["Front", "Right", "Rear", "Rear", "Left", "Front-Right"]
    assert d.label4 == ["Front-Right", "Rear-Right", "Rear-Right", "Rear-Right", "Front-Left", "Front-Right"]
    # y (down) is ignored
    assert egocentric_direction(torch.tensor([1.0, 100.0, 1.0])).label8 == "Front-Right"
    assert len(DIRECTIONS_8) == 8 and len(DIRECTIONS_4) == 4


def test_egocentric_matches_numpy_reference_on_random_points():
    rng = np.random.default_rng(6)
    p = rng.normal(size=(1000, 3))
    d = egocentric_direction(torch.tensor(p))
    phi = np.degrees(np.arctan2(p[:, 0], p[:, 2]))
    ref8 = (np.floor((phi + 22.5) / 45).astype(int)) % 8
    np.testing.assert_array_equal(d.dir8.numpy(), ref8)
    ref4 = np.where(phi >= 0, np.where(phi < 90, 0, 1), np.where(phi >= -90, 3, 2))
    np.testing.assert_array_equal(d.dir4.numpy(), ref4)


def test_sector_margin_and_horizontal_distance():
    m = sector_margin_deg(torch.tensor([0.0, 22.5, 40.0, -170.0]))
    torch.testing.assert_close(m, torch.tensor([22.5, 0.0, 17.5, 12.5]))
    assert horizontal_distance(torch.tensor([0.3, 5.0, 0.4])).item() == pytest.approx(0.5)


def test_point_box_distance_against_dense_surface_sampling():
    rng = np.random.default_rng(7)
    R = Rotation.random(random_state=8).as_matrix()
    c = np.array([0.5, -0.2, 1.0])
    L = np.array([1.0, 0.6, 0.3])
    # dense samples of the box volume (boundary included): brute-force closest point
    g = [np.linspace(-l / 2, l / 2, 41) for l in L]
    local = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)
    world = local @ R.T + c
    pts = rng.normal(size=(30, 3)) * 1.5 + c
    ours = point_box_distance(torch.tensor(pts), torch.tensor(c), torch.tensor(L), torch.tensor(R)).numpy()
    brute = np.array([np.min(np.linalg.norm(world - p, axis=1)) for p in pts])
    step = np.linalg.norm(L / 40) / 2
    assert np.all(ours <= brute + 1e-12)
    assert np.all(brute - ours <= step + 1e-12)


def test_point_box_distance_zero_inside_and_exact_outside():
    eye = torch.eye(3)
    L = torch.tensor([2.0, 2.0, 2.0])
    assert point_box_distance(torch.tensor([0.5, -0.9, 0.2]), torch.zeros(3), L, eye).item() == 0.0
    assert point_box_distance(torch.tensor([4.0, 5.0, 0.0]), torch.zeros(3), L, eye).item() == pytest.approx(5.0)


def test_centroid_and_pairwise_distances():
    a = torch.tensor([[0.0, 0, 0], [3.0, 4, 0], [0.0, 0, 1]], dtype=F64)
    D = pairwise_distances(a)
    from scipy.spatial.distance import cdist

    np.testing.assert_allclose(D.numpy(), cdist(a.numpy(), a.numpy()), atol=1e-15)
    assert torch.all(D.diagonal() == 0)
    assert centroid_distance(a[1], a[0]).item() == 5.0


def test_float64_preserved_and_gradients():
    p = torch.tensor([[0.3, 0.1, 2.0]], dtype=F64, requires_grad=True)
    uv, z = project_points(p, intrinsics_matrix(100.0, 100.0, 0.0, 0.0).to(F64), torch.eye(4, dtype=F64))
    assert uv.dtype == F64
    uv.sum().backward()
    torch.testing.assert_close(p.grad, torch.tensor([[50.0, 50.0, -10.0]], dtype=F64))
