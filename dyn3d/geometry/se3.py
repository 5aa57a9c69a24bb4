"""Rigid poses: composition, inverse, log/exp, geodesic angles, axis conventions, validation.

(A little over 500 lines: the pose maps and the one home of pose validation and coercion
(:func:`validate_poses`, :func:`as_poses`) stay in one module.)

Poses are ``[..., 4, 4]`` homogeneous matrices ``[[R, t], [0, 0, 0, 1]]``. Unless a function says
otherwise they are **camera-to-world** in **OpenCV** camera axes (x right, y down, z forward): the
columns of ``R`` are the camera axes in world coordinates and ``t`` is the camera centre.

The Lie-group maps (:func:`se3_log`, :func:`se3_exp`) are a thin layer over
:class:`kornia.geometry.liegroup.Se3`; the layer normalises arbitrary leading dimensions to one
explicit batch (kornia does not broadcast an unbatched group against a batched one) and keeps plain
tensors in and out. Composition and inversion work on the matrices directly: that is exact, broadcasts
over leading dimensions and avoids a quaternion round trip.

The se(3) tangent is **translation first**: ``xi = [v_x, v_y, v_z, w_x, w_y, w_z]`` (kornia, Sophus).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "OPENCV_TO_OPENGL",
    "compose",
    "inverse",
    "relative_pose",
    "transform_points",
    "se3_log",
    "se3_exp",
    "so3_log",
    "so3_exp",
    "geodesic_angle",
    "matrix_to_quaternion",
    "quaternion_to_matrix",
    "opencv_to_opengl",
    "opengl_to_opencv",
    "make_pose",
    "validate_poses",
    "as_poses",
    "as_array",
    "pose_array",
]

#: The axis flip F = diag(1, -1, -1, 1) between OpenCV (y down, z forward) and OpenGL / nerfstudio
#: (y up, looking along -z) camera axes. F is its own inverse.
OPENCV_TO_OPENGL = (1.0, -1.0, -1.0, 1.0)


def _check_pose_shape(T: Tensor, name: str) -> None:
    if not isinstance(T, Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor of shape [..., 4, 4], got {type(T).__name__}")
    if T.ndim < 2 or T.shape[-2:] != (4, 4):
        raise ValueError(f"{name}: expected shape [..., 4, 4], got {tuple(T.shape)}")


def _check_rot_shape(R: Tensor, name: str) -> None:
    if not isinstance(R, Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor of shape [..., 3, 3], got {type(R).__name__}")
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        raise ValueError(f"{name}: expected shape [..., 3, 3], got {tuple(R.shape)}")


def make_pose(R: Tensor, t: Tensor) -> Tensor:
    """Assemble ``[[R, t], [0, 0, 0, 1]]``.

    Args:
        R: rotations ``[..., 3, 3]``.
        t: translations ``[..., 3]`` (broadcast against ``R``'s leading dims).

    Returns:
        poses ``[..., 4, 4]``.

    Example:
        >>> make_pose(torch.eye(3), torch.tensor([1.0, 2.0, 3.0]))[:3, 3]
        tensor([1., 2., 3.])
    """
    _check_rot_shape(R, "R")
    if t.shape[-1:] != (3,):
        raise ValueError(f"t: expected shape [..., 3], got {tuple(t.shape)}")
    batch = torch.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    top = torch.cat([R.expand(*batch, 3, 3), t.expand(*batch, 3)[..., None]], dim=-1)
    bottom = torch.zeros(*batch, 1, 4, dtype=top.dtype, device=top.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def compose(a: Tensor, b: Tensor) -> Tensor:
    """Composition ``a · b`` (``b`` acts first), broadcast over leading dims.

    Args:
        a: poses ``[..., 4, 4]``.
        b: poses ``[..., 4, 4]``.

    Returns:
        ``a @ b``, ``[..., 4, 4]``.

    Example:
        >>> T = make_pose(torch.eye(3), torch.tensor([1.0, 0.0, 0.0]))
        >>> compose(T, T)[0, 3].item()
        2.0
    """
    _check_pose_shape(a, "a")
    _check_pose_shape(b, "b")
    return a @ b


def inverse(T: Tensor) -> Tensor:
    """Rigid inverse ``[[Rᵀ, -Rᵀt], [0, 1]]`` (exact for rigid poses, no general matrix inverse).

    A camera-to-world pose becomes a world-to-camera (view) matrix and vice versa.

    Args:
        T: rigid poses ``[..., 4, 4]``.

    Returns:
        inverses ``[..., 4, 4]``.

    Example:
        >>> T = make_pose(torch.eye(3), torch.tensor([1.0, 2.0, 3.0]))
        >>> inverse(T)[:3, 3]
        tensor([-1., -2., -3.])
    """
    _check_pose_shape(T, "T")
    Rt = T[..., :3, :3].transpose(-1, -2)
    t = -(Rt @ T[..., :3, 3:4])[..., 0]
    return make_pose(Rt, t)


def relative_pose(T_a: Tensor, T_b: Tensor) -> Tensor:
    """Pose of frame ``b`` expressed in frame ``a``: ``T_a⁻¹ · T_b``.

    Args:
        T_a: camera-to-world poses ``[..., 4, 4]``.
        T_b: camera-to-world poses ``[..., 4, 4]``.

    Returns:
        ``[..., 4, 4]``; its translation is b's centre in a's camera axes.

    Example:
        >>> a = make_pose(torch.eye(3), torch.tensor([1.0, 0.0, 0.0]))
        >>> b = make_pose(torch.eye(3), torch.tensor([1.0, 0.0, 2.0]))
        >>> relative_pose(a, b)[:3, 3]
        tensor([0., 0., 2.])
    """
    return compose(inverse(T_a), T_b)


def transform_points(T: Tensor, points: Tensor) -> Tensor:
    """Apply rigid transforms to point sets: ``R p + t``.

    Args:
        T: transforms ``[..., 4, 4]``.
        points: points ``[..., P, 3]``; leading dims broadcast against ``T``'s.

    Returns:
        transformed points ``[..., P, 3]``.

    Example:
        >>> T = make_pose(torch.eye(3), torch.tensor([0.0, 0.0, 1.0]))
        >>> transform_points(T, torch.zeros(2, 3))
        tensor([[0., 0., 1.],
                [0., 0., 1.]])
    """
    _check_pose_shape(T, "T")
    if points.ndim < 2 or points.shape[-1] != 3:
        raise ValueError(f"points: expected shape [..., P, 3], got {tuple(points.shape)}")
    R = T[..., :3, :3]
    t = T[..., None, :3, 3]
    return points @ R.transpose(-1, -2) + t


def _flatten_batch(x: Tensor, event_ndim: int) -> tuple[Tensor, torch.Size]:
    batch = x.shape[: x.ndim - event_ndim]
    return x.reshape(-1, *x.shape[x.ndim - event_ndim :]), batch


def se3_log(T: Tensor) -> Tensor:
    """Logarithm of rigid poses, translation first (kornia ``Se3.log``).

    Principal branch: the rotation part has norm in ``[0, π]``.

    Args:
        T: rigid poses ``[..., 4, 4]`` (the bottom row is ignored).

    Returns:
        twists ``xi [..., 6] = [v, ω]``.

    Example:
        >>> xi = torch.tensor([0.1, 0.2, 0.3, 0.0, 0.0, 0.5], dtype=torch.float64)
        >>> torch.allclose(se3_log(se3_exp(xi)), xi)
        True
    """
    from kornia.geometry.liegroup import Se3

    _check_pose_shape(T, "T")
    flat, batch = _flatten_batch(T, 2)
    if flat.shape[0] == 0:
        return flat.new_zeros(*batch, 6)
    # A plain translation tensor would become an nn.Parameter inside kornia (spec geometry.md §3);
    # going through a tensor that carries autograd history, or through no_grad, keeps it a buffer.
    if flat.requires_grad:
        xi = Se3.from_matrix(flat).log()
    else:
        with torch.no_grad():
            xi = Se3.from_matrix(flat).log()
    return xi.reshape(*batch, 6)


def se3_exp(xi: Tensor) -> Tensor:
    """Exponential of twists ``xi [..., 6] = [v, ω]`` (translation first; kornia ``Se3.exp``).

    Args:
        xi: twists ``[..., 6]``.

    Returns:
        rigid poses ``[..., 4, 4]``.

    Example:
        >>> T = se3_exp(torch.tensor([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
        >>> T[:3, 3]
        tensor([1., 0., 0.])
    """
    from kornia.geometry.liegroup import Se3

    if not isinstance(xi, Tensor) or xi.ndim < 1 or xi.shape[-1] != 6:
        raise ValueError(f"xi: expected a tensor of shape [..., 6], got {getattr(xi, 'shape', xi)}")
    flat, batch = _flatten_batch(xi, 1)
    if flat.shape[0] == 0:
        return flat.new_zeros(*batch, 4, 4)
    if flat.requires_grad:
        M = Se3.exp(flat).matrix()
    else:
        with torch.no_grad():
            M = Se3.exp(flat).matrix()
    return M.reshape(*batch, 4, 4)


def so3_log(R: Tensor) -> Tensor:
    """Rotation vectors (axis · angle, angle in ``[0, π]``) of rotations ``[..., 3, 3]`` → ``[..., 3]``.

    Example:
        >>> R = so3_exp(torch.tensor([0.0, 0.0, 0.5], dtype=torch.float64))
        >>> so3_log(R)
        tensor([0.0000, 0.0000, 0.5000], dtype=torch.float64)
    """
    _check_rot_shape(R, "R")
    return se3_log(make_pose(R, R.new_zeros(R.shape[:-2] + (3,))))[..., 3:]


def so3_exp(omega: Tensor) -> Tensor:
    """Rotation matrices ``[..., 3, 3]`` of rotation vectors ``[..., 3]`` (Rodrigues).

    Example:
        >>> so3_exp(torch.tensor([0.0, 0.0, 0.0])).diagonal()
        tensor([1., 1., 1.])
    """
    if not isinstance(omega, Tensor) or omega.ndim < 1 or omega.shape[-1] != 3:
        raise ValueError(f"omega: expected shape [..., 3], got {getattr(omega, 'shape', omega)}")
    return se3_exp(torch.cat([torch.zeros_like(omega), omega], dim=-1))[..., :3, :3]


def matrix_to_quaternion(R: Tensor) -> Tensor:
    """Unit quaternions **(w, x, y, z)** of rotations ``[..., 3, 3]`` → ``[..., 4]`` (kornia), with
    ``w ≥ 0`` (the sign is fixed so round trips and comparisons are unambiguous).

    scipy, pypose and pytorch-kinematics' ``matrix_to_pos_rot`` use x, y, z, w: convert at the boundary.

    Example:
        >>> matrix_to_quaternion(torch.eye(3))
        tensor([1., 0., 0., 0.])
    """
    from kornia.geometry.conversions import rotation_matrix_to_quaternion

    _check_rot_shape(R, "R")
    q = rotation_matrix_to_quaternion(R.contiguous())
    return torch.where(q[..., :1] < 0, -q, q)


def quaternion_to_matrix(q: Tensor) -> Tensor:
    """Rotations ``[..., 3, 3]`` of quaternions **(w, x, y, z)** ``[..., 4]`` (normalised first; kornia).

    Example:
        >>> quaternion_to_matrix(torch.tensor([0.0, 0.0, 0.0, 1.0]))  # half turn about z
        tensor([[-1.,  0.,  0.],
                [ 0., -1.,  0.],
                [ 0.,  0.,  1.]])
    """
    from kornia.geometry.conversions import quaternion_to_rotation_matrix

    if not isinstance(q, Tensor) or q.ndim < 1 or q.shape[-1] != 4:
        raise ValueError(f"q: expected a tensor of shape [..., 4] (w, x, y, z), got {getattr(q, 'shape', q)}")
    norm = torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    if bool((norm == 0).any()):
        raise ValueError("q: zero quaternion")
    return quaternion_to_rotation_matrix(q / norm)


def geodesic_angle(R1: Tensor, R2: Tensor) -> Tensor:
    """Geodesic angle between rotations, in radians, ``θ ∈ [0, π]``.

    Uses the well-conditioned form on ``Q = R1ᵀ R2``:
    ``θ = atan2(‖vee(Q − Qᵀ)‖ / 2, (tr Q − 1) / 2)``, accurate near 0 and near π (the arccos form
    loses ~1e-8 rad near 0 in float64 and ~3e-4 rad in float32). Differentiable; the gradient at
    ``θ = 0`` is 0.

    Args:
        R1: rotations ``[..., 3, 3]``.
        R2: rotations ``[..., 3, 3]`` (broadcast against ``R1``).

    Returns:
        angles ``[...]``.

    Example:
        >>> Rz = so3_exp(torch.tensor([0.0, 0.0, 3.0], dtype=torch.float64))
        >>> round(geodesic_angle(torch.eye(3, dtype=torch.float64), Rz).item(), 12)
        3.0
    """
    _check_rot_shape(R1, "R1")
    _check_rot_shape(R2, "R2")
    Q = R1.transpose(-1, -2) @ R2
    vee = torch.stack(
        [Q[..., 2, 1] - Q[..., 1, 2], Q[..., 0, 2] - Q[..., 2, 0], Q[..., 1, 0] - Q[..., 0, 1]], dim=-1
    )
    s = torch.linalg.vector_norm(vee, dim=-1) / 2
    c = (Q.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.atan2(s, c)


def _flip(like: Tensor) -> Tensor:
    return torch.tensor(OPENCV_TO_OPENGL, dtype=like.dtype, device=like.device)


def opencv_to_opengl(c2w: Tensor) -> Tensor:
    """Camera-to-world OpenCV axes → OpenGL / nerfstudio axes: ``c2w · F``, F = diag(1, −1, −1, 1).

    Only for **camera-to-world** matrices (a world-to-camera matrix needs ``F · w2c``; use
    ``inverse(opencv_to_opengl(inverse(w2c)))`` for that). The same flip converts back.

    Args:
        c2w: ``[..., 4, 4]``.

    Returns:
        ``[..., 4, 4]`` with the y and z camera axes negated.

    Example:
        >>> opencv_to_opengl(torch.eye(4)).diagonal()
        tensor([ 1., -1., -1.,  1.])
    """
    _check_pose_shape(c2w, "c2w")
    return c2w * _flip(c2w)  # right-multiplying by a diagonal scales columns


def opengl_to_opencv(c2w: Tensor) -> Tensor:
    """Camera-to-world OpenGL / nerfstudio axes → OpenCV axes (the inverse of :func:`opencv_to_opengl`).

    Example:
        >>> c2w = torch.eye(4, dtype=torch.float64)
        >>> torch.equal(opengl_to_opencv(opencv_to_opengl(c2w)), c2w)
        True
    """
    _check_pose_shape(c2w, "c2w")
    return c2w * _flip(c2w)


def _index_str(name: str, flat_index: int, batch: torch.Size) -> str:
    if len(batch) == 0:
        return name
    idx = []
    rem = flat_index
    for size in reversed(batch):
        idx.append(rem % size)
        rem //= size
    return f"{name}[{', '.join(str(i) for i in reversed(idx))}]"


def validate_poses(c2w: Tensor, *, atol: float = 1e-4, name: str = "poses") -> Tensor:
    """Check that ``c2w [..., 4, 4]`` holds rigid poses; raise ``ValueError`` naming the first defect.

    Checks, in order: tensor with shape ``[..., 4, 4]``; every entry finite; bottom row
    ``[0, 0, 0, 1]`` within ``atol``; rotation orthonormal, ``max |RᵀR − I| ≤ atol``; ``det R > 0``
    (no reflection). The default ``atol = 1e-4`` accepts float32 poses and poses written with ~6
    significant digits, and rejects anything that is visibly not a rotation.

    Args:
        c2w: poses ``[..., 4, 4]``.
        atol: absolute tolerance of the bottom-row and orthonormality checks.
        name: how the tensor is named in the error message (e.g. a file name and field).

    Returns:
        ``c2w`` unchanged, so the call can be chained.

    Example:
        >>> bad = torch.eye(4).repeat(3, 1, 1)
        >>> bad[2, 0, 0] = 2.0
        >>> validate_poses(bad)
        Traceback (most recent call last):
        ...
        ValueError: poses[2]: rotation is not orthonormal (max |RᵀR - I| = 3 > atol = 0.0001)
    """
    if not isinstance(c2w, Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(c2w).__name__}")
    if c2w.ndim < 2 or c2w.shape[-2:] != (4, 4):
        raise ValueError(f"{name}: expected shape [..., 4, 4], got {tuple(c2w.shape)}")
    if not (c2w.is_floating_point()):
        raise ValueError(f"{name}: expected a floating-point tensor, got {c2w.dtype}")
    batch = c2w.shape[:-2]
    # Checked on the host in numpy: a handful of tiny batched ops, where torch's thread pool costs
    # more than the maths (10x slower on a busy 2-core machine); CUDA poses are copied once.
    flat_t = c2w.detach().reshape(-1, 4, 4).cpu()
    if flat_t.dtype not in (torch.float32, torch.float64):  # half / bfloat16 have no numpy view
        flat_t = flat_t.to(torch.float64)
    flat = flat_t.numpy()
    if flat.shape[0] == 0:
        return c2w

    def first(mask: np.ndarray) -> int | None:
        nz = np.flatnonzero(mask)
        return int(nz[0]) if nz.size else None

    bad = first(~np.isfinite(flat).all(axis=(-1, -2)))
    if bad is not None:
        raise ValueError(f"{_index_str(name, bad, batch)}: pose contains NaN or Inf: {flat[bad].tolist()}")
    row_err = np.abs(flat[:, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(-1)
    bad = first(row_err > atol)
    if bad is not None:
        raise ValueError(
            f"{_index_str(name, bad, batch)}: bottom row is {flat[bad, 3].tolist()}, expected [0, 0, 0, 1]"
        )
    R = flat[:, :3, :3].astype(np.float64)
    orth_err = np.abs(np.matmul(R.transpose(0, 2, 1), R) - np.eye(3)).max(axis=(-1, -2))
    bad = first(orth_err > atol)
    if bad is not None:
        raise ValueError(
            f"{_index_str(name, bad, batch)}: rotation is not orthonormal "
            f"(max |RᵀR - I| = {orth_err[bad]:.3g} > atol = {atol:g})"
        )
    det = np.einsum("ni,ni->n", R[:, :, 0], np.cross(R[:, :, 1], R[:, :, 2]))
    bad = first(det <= 0)
    if bad is not None:
        raise ValueError(f"{_index_str(name, bad, batch)}: rotation has det <= 0 (a reflection, not a rotation)")
    return c2w


def as_poses(c2w: Any, name: str = "c2w", *, batched: bool = True) -> Tensor:
    """``c2w`` as a floating-point pose tensor: the shape check every pose-taking function runs first.

    Arrays and nested lists become float64 tensors, integer tensors float64; float tensors pass
    through unchanged (dtype and device kept). Only the shape is checked here; the values are
    :func:`validate_poses`'s job.

    Args:
        c2w: poses ``[..., N, 4, 4]`` (``batched``) or exactly ``[N, 4, 4]``.
        name: how the input is named in the error message.
        batched: accept leading batch dimensions.

    Raises:
        ValueError: not numeric, or not of that shape.

    Example:
        >>> as_poses([[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]]).dtype
        torch.float64
    """
    shape_doc = "[..., N, 4, 4]" if batched else "[N, 4, 4]"
    if not isinstance(c2w, Tensor):
        try:
            c2w = torch.as_tensor(np.asarray(c2w, dtype=np.float64))
        except Exception as exc:  # noqa: BLE001 - re-raised as the documented error type
            raise ValueError(f"{name}: cannot be read as a {shape_doc} array: {exc}") from exc
    if (c2w.ndim < 3 if batched else c2w.ndim != 3) or c2w.shape[-2:] != (4, 4):
        raise ValueError(f"{name}: expected shape {shape_doc}, got {tuple(c2w.shape)}")
    if not c2w.is_floating_point():
        c2w = c2w.to(torch.float64)
    return c2w


def as_array(x: Any, name: str, shape_tail: tuple[int, ...]) -> np.ndarray:
    """``x`` (tensor, array or nested list) as a finite float64 numpy array ``[..., *shape_tail]``.

    Raises:
        ValueError: not numeric, a wrong trailing shape, or NaN / Inf, naming ``name``.

    Example:
        >>> as_array([[0, 1, 2]], "points", (3,)).dtype
        dtype('float64')
    """
    if isinstance(x, Tensor):
        x = x.detach().cpu().numpy()
    try:
        a = np.asarray(x, dtype=np.float64)
    except Exception as exc:  # noqa: BLE001
        raise ValueError(f"{name}: not a numeric array: {exc}") from exc
    if a.ndim < len(shape_tail) or tuple(a.shape[a.ndim - len(shape_tail) :]) != shape_tail:
        raise ValueError(f"{name}: expected shape [..., {', '.join(map(str, shape_tail))}], got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: contains NaN or Inf")
    return a


def pose_array(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """:func:`make_pose` in numpy: ``[N, 4, 4]`` float64 poses from ``R [N, 3, 3]`` and ``t [N, 3]``.

    Example:
        >>> pose_array(np.eye(3)[None], np.ones((1, 3)))[0, :, 3].tolist()
        [1.0, 1.0, 1.0, 1.0]
    """
    n = R.shape[0]
    M = np.zeros((n, 4, 4))
    M[:, :3, :3] = R
    M[:, :3, 3] = t
    M[:, 3, 3] = 1.0
    return M
