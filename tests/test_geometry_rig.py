"""Robot-rig camera trajectories against a hand-written forward-kinematics oracle."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from dyn3d.geometry import (
    embodied_joint_trajectory,
    embodied_trajectory,
    heading_rotation,
    rig_joint_limits,
    rig_joint_names,
    rig_trajectory,
    rig_urdf_path,
    se3_fps,
    trajectory_stats,
    validate_poses,
)


def T(R=None, p=(0, 0, 0)):
    M = np.eye(4)
    M[:3, :3] = np.eye(3) if R is None else R
    M[:3, 3] = p
    return M


def hand_fk(q):
    """The shipped URDF written out by hand: x, y, yaw, mast, pan, tilt, mount, optical flip."""
    x, y, yaw, pan, tilt = q
    rz = lambda a: Rotation.from_euler("z", a).as_matrix()  # noqa: E731
    ry = lambda a: Rotation.from_euler("y", a).as_matrix()  # noqa: E731
    optical = Rotation.from_euler("xyz", [-math.pi / 2, 0, -math.pi / 2]).as_matrix()  # URDF rpy
    return (
        T(p=(x, 0, 0)) @ T(p=(0, y, 0)) @ T(rz(yaw)) @ T(p=(0.10, 0, 1.25)) @ T(p=(0, 0, 0.05)) @ T(rz(pan))
        @ T(p=(0, 0, 0.05)) @ T(ry(tilt)) @ T(p=(0.04, 0, 0)) @ T(optical)
    )  # fmt: skip


def test_shipped_urdf_is_package_data_and_has_five_joints():
    assert rig_urdf_path().is_file()
    assert rig_joint_names() == ["base_x", "base_y", "base_yaw", "pan", "tilt"]
    lo, hi = rig_joint_limits()
    assert lo.shape == hi.shape == (5,) and torch.all(lo < hi)


def test_fk_matches_hand_calculation():
    rng = np.random.default_rng(0)
    q = np.stack([rng.uniform(-3, 3, 50), rng.uniform(-3, 3, 50), rng.uniform(-4, 4, 50),
                  rng.uniform(-2.5, 2.5, 50), rng.uniform(-0.7, 1.0, 50)], -1)  # fmt: skip
    c2w = rig_trajectory(torch.tensor(q))
    validate_poses(c2w, atol=1e-12)
    ref = np.stack([hand_fk(qi) for qi in q])
    np.testing.assert_allclose(c2w.numpy(), ref, atol=1e-6)  # pytorch-kinematics parses rpy in float32


def test_zero_pose_is_opencv_looking_forward():
    c2w = rig_trajectory(torch.zeros(1, 5, dtype=torch.float64))[0]
    np.testing.assert_allclose(c2w[:3, :3].numpy(), heading_rotation(0.0).numpy(), atol=1e-12)
    np.testing.assert_allclose(c2w[:3, 3].numpy(), [0.14, 0.0, 1.35], atol=1e-6)
    # positive tilt looks down: the optical axis gains a negative world z component
    down = rig_trajectory(torch.tensor([[0.0, 0, 0, 0, 0.3]], dtype=torch.float64))[0]
    assert down[2, 2].item() == pytest.approx(-math.sin(0.3), abs=1e-6)


def test_batched_dict_and_base_pose():
    q = torch.zeros(2, 3, 5, dtype=torch.float64)
    q[..., 2] = torch.linspace(0, 1, 3, dtype=torch.float64)
    out = rig_trajectory(q)
    assert out.shape == (2, 3, 4, 4)
    d = {n: q[0, :, i] for i, n in enumerate(rig_joint_names())}
    torch.testing.assert_close(rig_trajectory(d), out[0])
    base = torch.eye(4, dtype=torch.float64)
    base[2, 3] = 0.5
    lifted = rig_trajectory(q[0], base_pose=base)
    torch.testing.assert_close(lifted[:, 2, 3], out[0, :, 2, 3] + 0.5)


def test_bad_inputs():
    with pytest.raises(ValueError, match="shape"):
        rig_trajectory(torch.zeros(4, 3))
    q = torch.zeros(4, 5, dtype=torch.float64)
    q[2, 4] = 2.0  # tilt beyond +60°
    with pytest.raises(ValueError, match=r"\[2\]: tilt = 2 outside"):
        rig_trajectory(q)
    q[2, 4] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        rig_trajectory(q)
    with pytest.raises(ValueError, match="missing joints"):
        rig_trajectory({"base_x": [0.0]})
    with pytest.raises(ValueError, match="camera_link"):
        rig_trajectory(torch.zeros(1, 5), camera_link="nope")
    with pytest.raises(ValueError, match="no such file"):
        rig_trajectory(torch.zeros(1, 5), urdf="/nonexistent/robot.urdf")


def test_embodied_trajectory_is_deterministic_bounded_and_non_smooth():
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([6.0, 4.0, 2.8])
    c2w, q = embodied_trajectory(lo, hi, num_frames=450, seed=3)
    c2w2, q2 = embodied_trajectory(lo, hi, num_frames=450, seed=3)
    assert torch.equal(c2w, c2w2) and torch.equal(q, q2)
    assert not torch.equal(embodied_joint_trajectory(lo, hi, num_frames=450, seed=4), q)
    validate_poses(c2w, atol=1e-12)
    # the base stays on the floor rectangle shrunk by the margin; the camera rides 1.35 m up
    assert torch.all((q[:, 0] >= 0.5 - 1e-9) & (q[:, 0] <= 5.5 + 1e-9))
    assert torch.all((q[:, 1] >= 0.5 - 1e-9) & (q[:, 1] <= 3.5 + 1e-9))
    z = c2w[:, 2, 3]
    assert torch.all((z > 1.2) & (z < 1.5))
    # non-smooth: per-frame camera speed jumps (stop-and-go), unlike a spline path
    v = torch.linalg.vector_norm(c2w[1:, :3, 3] - c2w[:-1, :3, 3], dim=-1) * 30
    dv = (v[1:] - v[:-1]).abs()
    assert dv.max().item() > 0.2  # an abrupt start or stop within one frame (m/s)
    base_speed = torch.linalg.vector_norm(q[1:, :2] - q[:-1, :2], dim=-1) * 30
    assert (base_speed < 1e-9).any() and (base_speed > 0.5).any()  # stops and drives at full speed
    st = trajectory_stats(c2w)
    assert st.path_length.item() > 0.5 and st.rotation_angle.item() > 15
    keys = se3_fps(c2w)
    assert keys.tolist()[0] == 0 and keys.tolist()[-1] == 449


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_rig_on_cuda():
    q = torch.zeros(3, 5, dtype=torch.float64, device="cuda")
    out = rig_trajectory(q)
    assert out.device.type == "cuda"
    torch.testing.assert_close(out.cpu(), rig_trajectory(q.cpu()))
