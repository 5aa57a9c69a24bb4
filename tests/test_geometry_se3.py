"""dyn3d.geometry.se3 against scipy.spatial.transform and hand-computed cases."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dyn3d.geometry import (
    compose,
    geodesic_angle,
    inverse,
    make_pose,
    matrix_to_quaternion,
    opencv_to_opengl,
    opengl_to_opencv,
    quaternion_to_matrix,
    relative_pose,
    se3_exp,
    se3_log,
    so3_exp,
    so3_log,
    transform_points,
    validate_poses,
)

F64 = torch.float64


def random_poses(n, seed=0, scale=3.0):
    rng = np.random.default_rng(seed)
    R = Rotation.random(n, random_state=seed).as_matrix()
    t = rng.normal(size=(n, 3)) * scale
    M = np.tile(np.eye(4), (n, 1, 1))
    M[:, :3, :3] = R
    M[:, :3, 3] = t
    return torch.tensor(M, dtype=F64)


finite = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
twist = st.tuples(*[finite] * 6).map(lambda v: torch.tensor(v, dtype=F64))


def so3_exp_scipy(omega):
    return torch.tensor(Rotation.from_rotvec(np.asarray(omega)).as_matrix(), dtype=F64)


# ------------------------------------------------------------------ log / exp vs scipy


def test_so3_exp_matches_scipy_rotvec():
    rv = np.random.default_rng(1).normal(size=(200, 3)) * 1.5
    ours = so3_exp(torch.tensor(rv, dtype=F64))
    ref = Rotation.from_rotvec(rv).as_matrix()
    np.testing.assert_allclose(ours.numpy(), ref, atol=1e-12)


def test_so3_log_matches_scipy_including_near_zero_and_pi():
    rng = np.random.default_rng(2)
    axes = rng.normal(size=(20, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, math.pi, 20)])
    rv = axes * angles[:, None]
    rv_small = axes * 1e-9
    rv_near_pi = axes * (math.pi - 1e-6)
    for rvs in (rv, rv_small, rv_near_pi):
        R = Rotation.from_rotvec(rvs).as_matrix()
        ours = so3_log(torch.tensor(R, dtype=F64)).numpy()
        ref = Rotation.from_matrix(R).as_rotvec()
        np.testing.assert_allclose(ours, ref, atol=1e-9)


def test_so3_log_at_half_turn_gives_a_valid_logarithm():
    rng = np.random.default_rng(3)
    axes = rng.normal(size=(10, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    R = Rotation.from_rotvec(axes * math.pi).as_matrix()
    w = so3_log(torch.tensor(R, dtype=F64))
    np.testing.assert_allclose(torch.linalg.vector_norm(w, dim=-1).numpy(), math.pi, atol=1e-9)
    # ±axis are both valid at π; exp of the result must reproduce the rotation
    np.testing.assert_allclose(Rotation.from_rotvec(w.numpy()).as_matrix(), R, atol=1e-9)


def test_se3_exp_translation_part_matches_closed_form():
    # exp([v, ω]) has translation V(ω)·v with V = I + (1−cos θ)/θ² W + (θ − sin θ)/θ³ W²
    rng = np.random.default_rng(4)
    for _ in range(20):
        v, w = rng.normal(size=3), rng.normal(size=3)
        th = np.linalg.norm(w)
        W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        V = np.eye(3) + (1 - np.cos(th)) / th**2 * W + (th - np.sin(th)) / th**3 * W @ W
        T = se3_exp(torch.tensor(np.concatenate([v, w]), dtype=F64)).numpy()
        np.testing.assert_allclose(T[:3, :3], Rotation.from_rotvec(w).as_matrix(), atol=1e-12)
        np.testing.assert_allclose(T[:3, 3], V @ v, atol=1e-12)
        np.testing.assert_allclose(T[3], [0, 0, 0, 1])


def test_log_exp_batched_over_several_leading_dims():
    T = random_poses(24).reshape(2, 3, 4, 4, 4)
    xi = se3_log(T)
    assert xi.shape == (2, 3, 4, 6)
    torch.testing.assert_close(se3_exp(xi), T, atol=1e-12, rtol=0)
    assert se3_log(T[:0]).shape == (0, 3, 4, 6)


@pytest.mark.parametrize("dtype,atol", [(torch.float32, 1e-5), (torch.float64, 1e-12)])
def test_dtypes_preserved(dtype, atol):
    T = random_poses(5).to(dtype)
    xi = se3_log(T)
    assert xi.dtype == dtype
    torch.testing.assert_close(se3_exp(xi), T, atol=atol * 10, rtol=0)
    assert inverse(T).dtype == dtype
    assert geodesic_angle(T[:, :3, :3], T[:, :3, :3]).dtype == dtype


def test_quaternion_roundtrip_against_scipy_with_order_conversion():
    rot = Rotation.random(200, random_state=13)
    R = torch.tensor(rot.as_matrix())
    q = matrix_to_quaternion(R)
    ref = rot.as_quat()  # scipy: x, y, z, w
    ref = np.concatenate([ref[:, 3:], ref[:, :3]], 1)  # -> w, x, y, z
    ref *= np.sign(ref[:, :1])
    np.testing.assert_allclose(q.numpy(), ref, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix(q).numpy(), rot.as_matrix(), atol=1e-12)
    # unnormalised input is normalised; a zero quaternion is rejected
    torch.testing.assert_close(quaternion_to_matrix(3.0 * q), R, atol=1e-12, rtol=0)
    with pytest.raises(ValueError):
        quaternion_to_matrix(torch.zeros(4))


# ------------------------------------------------------------------ group identities (hypothesis)


@settings(max_examples=60, deadline=None)
@given(twist)
def test_exp_inverse_is_identity(xi):
    T = se3_exp(xi)
    I = torch.eye(4, dtype=F64)
    torch.testing.assert_close(compose(T, inverse(T)), I, atol=1e-12, rtol=0)
    torch.testing.assert_close(compose(inverse(T), T), I, atol=1e-12, rtol=0)


@settings(max_examples=60, deadline=None)
@given(twist)
def test_log_exp_roundtrip_in_principal_range(xi):
    w = xi[3:]
    th = float(torch.linalg.vector_norm(w))
    if th >= math.pi - 1e-6:
        # outside the principal branch: log returns the equivalent principal twist
        T = se3_exp(xi)
        torch.testing.assert_close(se3_exp(se3_log(T)), T, atol=1e-9, rtol=0)
        return
    torch.testing.assert_close(se3_log(se3_exp(xi)), xi, atol=1e-9, rtol=0)


@settings(max_examples=40, deadline=None)
@given(twist, twist, twist)
def test_composition_is_associative(a, b, c):
    A, B, C = se3_exp(a), se3_exp(b), se3_exp(c)
    torch.testing.assert_close(compose(compose(A, B), C), compose(A, compose(B, C)), atol=1e-11, rtol=0)


@settings(max_examples=40, deadline=None)
@given(twist, twist)
def test_relative_pose_recovers_b(a, b):
    A, B = se3_exp(a), se3_exp(b)
    torch.testing.assert_close(compose(A, relative_pose(A, B)), B, atol=1e-11, rtol=0)


def test_compose_matches_scipy_rotation_product_and_broadcasts():
    A = random_poses(1, seed=5)[0]
    B = random_poses(7, seed=6)
    AB = compose(A, B)
    ref = (Rotation.from_matrix(A[:3, :3].numpy()) * Rotation.from_matrix(B[:, :3, :3].numpy())).as_matrix()
    np.testing.assert_allclose(AB[:, :3, :3].numpy(), ref, atol=1e-12)
    np.testing.assert_allclose(AB[:, :3, 3].numpy(), (A[:3, :3] @ B[:, :3, 3].T).T.numpy() + A[:3, 3].numpy())


def test_transform_points_matches_scipy_apply():
    T = random_poses(1, seed=7)[0]
    p = torch.tensor(np.random.default_rng(7).normal(size=(11, 3)), dtype=F64)
    ref = Rotation.from_matrix(T[:3, :3].numpy()).apply(p.numpy()) + T[:3, 3].numpy()
    np.testing.assert_allclose(transform_points(T, p).numpy(), ref, atol=1e-12)


def test_inverse_is_view_matrix_with_camera_centre():
    c2w = random_poses(4, seed=8)
    w2c = inverse(c2w)
    # camera centre of a view matrix: −Rᵀt
    centre = -(w2c[:, :3, :3].transpose(1, 2) @ w2c[:, :3, 3:])[..., 0]
    torch.testing.assert_close(centre, c2w[:, :3, 3], atol=1e-12, rtol=0)
    torch.testing.assert_close(w2c, torch.linalg.inv(c2w), atol=1e-12, rtol=0)


# ------------------------------------------------------------------ geodesic angle


def test_geodesic_angle_matches_scipy_magnitude():
    R1 = Rotation.random(300, random_state=9)
    R2 = Rotation.random(300, random_state=10)
    ours = geodesic_angle(torch.tensor(R1.as_matrix()), torch.tensor(R2.as_matrix())).numpy()
    ref = (R1.inv() * R2).magnitude()
    np.testing.assert_allclose(ours, ref, atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-10, 1e-7, 1e-4, 0.5, math.pi - 1e-7, math.pi - 1e-10, math.pi])
def test_geodesic_angle_accurate_near_zero_and_pi(angle):
    axis = np.array([0.3, -0.5, 0.8])
    axis /= np.linalg.norm(axis)
    R = torch.tensor(Rotation.from_rotvec(axis * angle).as_matrix())
    got = geodesic_angle(torch.eye(3, dtype=F64), R).item()
    assert abs(got - angle) < 1e-12 + 1e-9 * angle
    # the arccos form loses ~1e-8 rad near 0; ours must not
    if 0 < angle < 1e-6:
        assert abs(got - angle) / angle < 1e-6


def test_geodesic_angle_clips_non_orthonormal_input():
    # a slightly scaled identity pushes (tr − 1)/2 above 1; the angle must stay finite and ≈ 0
    R = torch.eye(3, dtype=F64) * (1 + 1e-9)
    assert geodesic_angle(torch.eye(3, dtype=F64), R).item() == pytest.approx(0.0, abs=1e-12)
    R = torch.diag(torch.tensor([-1.0, -1.0, 1.0], dtype=F64)) * (1 + 1e-9)
    assert geodesic_angle(torch.eye(3, dtype=F64), R).item() == pytest.approx(math.pi, abs=1e-12)


def test_geodesic_angle_gradient_finite_at_zero_and_correct_elsewhere():
    w = torch.tensor([0.0, 0.0, 0.0], dtype=F64, requires_grad=True)
    geodesic_angle(torch.eye(3, dtype=F64), so3_exp(w)).backward()
    assert torch.isfinite(w.grad).all()
    w = torch.tensor([0.1, -0.2, 0.3], dtype=F64, requires_grad=True)
    geodesic_angle(torch.eye(3, dtype=F64), so3_exp(w)).backward()
    torch.testing.assert_close(w.grad, w.detach() / w.detach().norm(), atol=1e-9, rtol=0)


def test_se3_log_is_differentiable():
    xi = torch.tensor([0.1, 0.2, 0.3, 0.4, -0.2, 0.1], dtype=F64, requires_grad=True)
    se3_log(se3_exp(xi)).sum().backward()
    torch.testing.assert_close(xi.grad, torch.ones(6, dtype=F64), atol=1e-8, rtol=0)


def test_screw_midpoint_bends_the_path():
    # Why trajectories interpolate R³ × SO(3): the SE(3) geodesic midpoint of "yaw 90° + move 1 m
    # along x" sits at y = −0.207 m, off the straight segment (spec geometry.md §4).
    T1 = make_pose(torch.tensor(Rotation.from_euler("z", 90, degrees=True).as_matrix()),
                   torch.tensor([1.0, 0.0, 0.0], dtype=F64))
    mid = se3_exp(0.5 * se3_log(T1))
    assert mid[1, 3].item() == pytest.approx(-0.2071, abs=1e-4)
    assert mid[0, 3].item() == pytest.approx(0.5, abs=1e-12)


# ------------------------------------------------------------------ OpenCV <-> OpenGL


def test_opencv_opengl_roundtrip_and_flip_placement():
    c2w = random_poses(6, seed=11)
    gl = opencv_to_opengl(c2w)
    F = torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=F64))
    torch.testing.assert_close(gl, c2w @ F, atol=0, rtol=0)  # c2w: flip on the right
    torch.testing.assert_close(opengl_to_opencv(gl), c2w, atol=0, rtol=0)
    # camera centre unchanged, OpenGL looks along −z: its −z column is OpenCV's +z column
    torch.testing.assert_close(gl[:, :3, 3], c2w[:, :3, 3])
    torch.testing.assert_close(-gl[:, :3, 2], c2w[:, :3, 2])
    # world-to-camera: the flip multiplies from the left
    torch.testing.assert_close(inverse(gl), F @ inverse(c2w), atol=1e-12, rtol=0)


def test_kornia_vision_to_graphics_agrees():
    from kornia.geometry.conversions import camtoworld_vision_to_graphics_4x4

    c2w = random_poses(3, seed=12)
    torch.testing.assert_close(opencv_to_opengl(c2w), camtoworld_vision_to_graphics_4x4(c2w), atol=1e-12, rtol=0)


# ------------------------------------------------------------------ validation


def test_validate_accepts_good_poses_and_returns_them():
    c2w = random_poses(5)
    assert validate_poses(c2w) is c2w
    assert validate_poses(c2w.float()) is not None
    validate_poses(c2w[:0])


def test_validate_rejects_nan_naming_index():
    c2w = random_poses(5)
    c2w[3, 1, 2] = float("nan")
    with pytest.raises(ValueError, match=r"poses\[3\].*NaN"):
        validate_poses(c2w)


def test_validate_rejects_inf_with_multi_dim_index_and_custom_name():
    c2w = random_poses(6).reshape(2, 3, 4, 4)
    c2w[1, 2, 0, 3] = float("inf")
    with pytest.raises(ValueError, match=r"video\.json:frames\[1, 2\].*Inf"):
        validate_poses(c2w, name="video.json:frames")


def test_validate_rejects_non_orthonormal_rotation():
    c2w = random_poses(4)
    c2w[2, :3, :3] *= 1.01
    with pytest.raises(ValueError, match=r"poses\[2\].*not orthonormal"):
        validate_poses(c2w)
    # within tolerance passes
    c2w = random_poses(4)
    c2w[2, :3, :3] *= 1 + 1e-6
    validate_poses(c2w)


def test_validate_rejects_reflection_and_bad_bottom_row():
    c2w = random_poses(3)
    c2w[1, :3, 0] *= -1
    with pytest.raises(ValueError, match=r"poses\[1\].*det"):
        validate_poses(c2w)
    c2w = random_poses(3)
    c2w[0, 3, 0] = 0.5
    with pytest.raises(ValueError, match=r"poses\[0\].*bottom row"):
        validate_poses(c2w)


@pytest.mark.parametrize("shape", [(4,), (3, 4), (5, 4, 3), (5, 3, 3)])
def test_validate_rejects_wrong_shapes(shape):
    with pytest.raises(ValueError, match="shape"):
        validate_poses(torch.zeros(shape))


def test_wrong_shapes_elsewhere_raise_value_error():
    with pytest.raises(ValueError):
        inverse(torch.eye(3))
    with pytest.raises(ValueError):
        se3_exp(torch.zeros(5))
    with pytest.raises(ValueError):
        geodesic_angle(torch.eye(4), torch.eye(4))
    with pytest.raises(ValueError):
        validate_poses(np.eye(4))
    with pytest.raises(ValueError):
        validate_poses(torch.eye(4, dtype=torch.int64))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_roundtrip():
    T = random_poses(8).cuda()
    torch.testing.assert_close(se3_exp(se3_log(T)), T, atol=1e-10, rtol=0)
    assert inverse(T).device.type == "cuda"
