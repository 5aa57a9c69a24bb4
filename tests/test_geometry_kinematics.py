"""dyn3d.geometry.kinematics on analytic trajectories."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from dyn3d.geometry import (
    TrajectoryStats,
    make_pose,
    motion_type,
    trajectory_shape,
    trajectory_stats,
)

F64 = torch.float64


def heading_rotation(psi):
    """OpenCV c2w rotation with a horizontal optical axis at heading psi (spec §5.4)."""
    psi = np.asarray(psi, dtype=np.float64)
    x = np.stack([np.sin(psi), -np.cos(psi), np.zeros_like(psi)], -1)
    y = np.broadcast_to(np.array([0.0, 0.0, -1.0]), x.shape)
    z = np.stack([np.cos(psi), np.sin(psi), np.zeros_like(psi)], -1)
    return torch.tensor(np.stack([x, y, z], -1))


def circle(r=1.5, n=3601):
    a = np.linspace(0, 2 * math.pi, n)
    t = np.stack([r * np.cos(a), r * np.sin(a), np.full(n, 1.2)], -1)
    # camera looks along the direction of travel (tangent): heading a + 90°
    return make_pose(heading_rotation(a + math.pi / 2), torch.tensor(t))


def test_circle_path_length_and_full_turn():
    r = 1.5
    st = trajectory_stats(circle(r), fps=30)
    # inscribed polygon of 3600 chords: L = 2πr · sinc-type factor, within 1e-6 relative
    chords = 3600 * 2 * r * math.sin(math.pi / 3600)
    assert st.path_length.item() == pytest.approx(chords, rel=1e-12)
    assert st.path_length.item() == pytest.approx(2 * math.pi * r, rel=1e-6)
    assert st.rotation_angle.item() == pytest.approx(360.0, abs=1e-9)
    assert st.displacement.item() == pytest.approx(0.0, abs=1e-12)
    assert st.duration.item() == pytest.approx(3601 / 30)
    assert st.average_speed.item() == pytest.approx(chords / (3601 / 30))
    assert trajectory_shape(st) == "circular"
    assert motion_type(st) == "mixed"


def test_straight_line_rotation_zero_and_displacement_equals_path():
    n = 120
    s = np.linspace(0, 1, n)[:, None]
    t = np.array([0.2, -0.4, 1.0]) + s * np.array([1.2, 0.9, 0.0])
    R = heading_rotation(np.full(n, 0.3))
    st = trajectory_stats(make_pose(R, torch.tensor(t)), fps=30)
    assert st.rotation_angle.item() == 0.0
    assert st.path_length.item() == pytest.approx(1.5, rel=1e-12)
    assert st.displacement.item() == pytest.approx(st.path_length.item(), rel=1e-12)
    assert st.duration.item() == 4.0
    assert st.average_speed.item() == pytest.approx(1.5 / 4)
    assert motion_type(st) == "translation"
    assert trajectory_shape(st) == "straight"


def test_displacement_vector_is_in_first_camera_frame_d8():
    # camera faces world +x (heading 0): its OpenCV axes are x_cam = -y_w, y_cam = -z_w, z_cam = +x_w
    n = 10
    t = np.zeros((n, 3))
    t[:, 0] = np.linspace(0, 2, n)  # forward 2 m
    t[:, 1] = np.linspace(0, 1, n)  # 1 m to the camera's left (+y world)
    R = heading_rotation(np.zeros(n))
    st = trajectory_stats(make_pose(R, torch.tensor(t)))
    np.testing.assert_allclose(st.displacement_vector.numpy(), [-1.0, 0.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(st.displacement_vector_world.numpy(), [2.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(st.start_position.numpy(), [0, 0, 0])
    np.testing.assert_allclose(st.end_position.numpy(), [2, 1, 0])


def test_rotation_in_place_sums_small_steps_accurately():
    # 900 frames of a 30° pan: steps of ~0.033°, where float32 arccos would be off by ~50 %
    n = 900
    psi = np.linspace(0, math.radians(30), n)
    st = trajectory_stats(make_pose(heading_rotation(psi), torch.zeros(3, dtype=F64)))
    assert st.rotation_angle.item() == pytest.approx(30.0, abs=1e-9)
    assert st.path_length.item() == 0.0
    assert motion_type(st) == "rotation"
    assert trajectory_shape(st) == "in_place"
    # float32 input is promoted: same answer
    st32 = trajectory_stats(make_pose(heading_rotation(psi), torch.zeros(3, dtype=F64)).float())
    assert st32.rotation_angle.item() == pytest.approx(30.0, abs=0.05)


def test_accumulated_rotation_matches_scipy():
    R = Rotation.from_rotvec(np.cumsum(np.random.default_rng(0).normal(size=(50, 3)) * 0.1, 0))
    st = trajectory_stats(make_pose(torch.tensor(R.as_matrix()), torch.zeros(3, dtype=F64)))
    ref = np.degrees(sum((R[i].inv() * R[i + 1]).magnitude() for i in range(49)))
    assert st.rotation_angle.item() == pytest.approx(ref, abs=1e-9)


def test_batched_stats_and_indexing():
    a = circle(1.0, 361)
    b = circle(2.0, 361)
    st = trajectory_stats(torch.stack([a, b]))
    assert st.path_length.shape == (2,)
    assert st.displacement_vector.shape == (2, 3)
    assert st[1].path_length.item() == pytest.approx(2 * st[0].path_length.item())
    with pytest.raises(ValueError, match="batch"):
        st.as_motion_truth()
    assert isinstance(st[0], TrajectoryStats)


def test_motion_truth_has_exactly_five_rounded_fields():
    n = 7
    t = torch.zeros(n, 3, dtype=F64)
    t[:, 2] = torch.linspace(0, 1.0 / 3.0, n, dtype=F64)
    st = trajectory_stats(make_pose(torch.eye(3, dtype=F64), t), fps=30)
    mt = st.as_motion_truth()
    assert list(mt) == ["total_distance", "displacement_distance", "displacement_vector",
                        "rotation_angle", "average_speed"]
    assert mt["total_distance"] == 0.333333
    assert mt["displacement_vector"] == [0.0, 0.0, 0.333333]
    assert mt["average_speed"] == round((1 / 3) / (7 / 30), 6)
    assert all(isinstance(v, float) for v in mt["displacement_vector"])
    # no negative zeros in stored values
    st2 = trajectory_stats(make_pose(torch.eye(3, dtype=F64), -1e-9 * t))
    assert all(math.copysign(1, v) == 1 for v in st2.as_motion_truth()["displacement_vector"])
    cm = st.as_camera_motion()
    assert cm["num_frames"] == 7 and cm["end_position"] == [0.0, 0.0, 0.333333]


def test_single_frame_and_thresholds():
    st = trajectory_stats(torch.eye(4, dtype=F64)[None])
    assert st.path_length.item() == 0 and st.rotation_angle.item() == 0
    assert st.duration.item() == pytest.approx(1 / 30)
    assert motion_type(st) == "static"
    assert trajectory_shape(st) == "in_place"
    # a curved arc that is neither straight nor a loop
    a = np.linspace(0, math.pi, 200)
    t = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], -1) * 2
    assert trajectory_shape(make_pose(torch.eye(3, dtype=F64), torch.tensor(t))) == "curved"


@pytest.mark.parametrize(
    "bad,match",
    [
        (torch.zeros(4, 4), "shape"),
        (torch.zeros(3, 3, 3), "shape"),
        (torch.eye(4)[None, :0].reshape(0, 4, 4), "N = 0"),
    ],
)
def test_bad_shapes(bad, match):
    with pytest.raises(ValueError, match=match):
        trajectory_stats(bad)


def test_bad_values():
    c2w = torch.eye(4, dtype=F64).repeat(5, 1, 1)
    c2w[2, 0, 3] = float("nan")
    with pytest.raises(ValueError, match=r"c2w\[2\]"):
        trajectory_stats(c2w)
    c2w = torch.eye(4, dtype=F64).repeat(5, 1, 1)
    c2w[4, :3, :3] *= 2
    with pytest.raises(ValueError, match="orthonormal"):
        trajectory_stats(c2w)
    with pytest.raises(ValueError, match="fps"):
        trajectory_stats(torch.eye(4, dtype=F64).repeat(5, 1, 1), fps=0)
