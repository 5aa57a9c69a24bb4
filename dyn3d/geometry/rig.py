"""Camera trajectories from a robot's kinematic chain (URDF → camera pose), via pytorch-kinematics.

This is how embodied, non-smooth ego-motion enters the benchmark: a joint trajectory of a robot
(a mobile base driving stop-and-go, a pan-tilt head looking around, a walking bob) goes through
batched forward kinematics to the camera's **optical frame**, whose axes are OpenCV's when the URDF
uses the ROS convention (a fixed joint with ``rpy = (−π/2, 0, −π/2)`` from the camera body link).
The result is camera-to-world poses that feed statistics, SE(3)-FPS and the renderer unchanged.

The shipped rig, ``assets/pan_tilt_base.urdf``: three virtual floor-plane joints ``base_x``,
``base_y`` (prismatic, m) and ``base_yaw`` (revolute about world z, rad), a 1.25 m mast, then ``pan``
(about z) and ``tilt`` (about the head's y axis; positive looks down) and ``camera_optical_frame``
1.35 m above the floor at zero tilt.

pytorch-kinematics is kept behind this adapter (single batch dimension, w-x-y-z vs x-y-z-w
quaternions, Euler reading of 3-vectors): everything here is plain ``[..., 4, 4]`` float64 tensors.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from dyn3d.spec import VIDEO_FPS, check_fps

from .se3 import validate_poses

__all__ = [
    "DEFAULT_RIG_URDF",
    "DEFAULT_CAMERA_LINK",
    "rig_urdf_path",
    "load_rig_chain",
    "rig_joint_names",
    "rig_joint_limits",
    "rig_trajectory",
    "embodied_joint_trajectory",
    "embodied_trajectory",
]

#: File name of the shipped rig (package data of ``dyn3d.geometry``).
DEFAULT_RIG_URDF = "pan_tilt_base.urdf"
#: The optical frame of the shipped rig (OpenCV axes).
DEFAULT_CAMERA_LINK = "camera_optical_frame"


def rig_urdf_path() -> Path:
    """Path of the shipped URDF (a mobile base with a pan-tilt camera).

    Example:
        >>> rig_urdf_path().name
        'pan_tilt_base.urdf'
    """
    return Path(str(resources.files("dyn3d.geometry").joinpath("assets", DEFAULT_RIG_URDF)))


def _urdf_text(urdf: str | Path | None) -> str:
    if urdf is None:
        return rig_urdf_path().read_text()
    if isinstance(urdf, Path) or (isinstance(urdf, str) and not urdf.lstrip().startswith("<")):
        p = Path(urdf)
        if not p.is_file():
            raise ValueError(f"urdf: no such file {str(p)!r}")
        return p.read_text()
    return urdf


@lru_cache(maxsize=8)
def _chain_cached(text: str, dtype: torch.dtype, device: str):
    try:
        import pytorch_kinematics as pk
    except ImportError as exc:  # pragma: no cover - a core dependency, but keep the message clear
        raise ImportError("dyn3d.geometry.rig needs pytorch-kinematics: pip install pytorch-kinematics") from exc
    try:
        chain = pk.build_chain_from_urdf(text)
    except Exception as exc:  # noqa: BLE001 - parser errors come in many types
        raise ValueError(f"urdf: cannot build a kinematic chain: {exc}") from exc
    return chain.to(dtype=dtype, device=device)


def load_rig_chain(
    urdf: str | Path | None = None, *, dtype: torch.dtype = torch.float64, device: str | torch.device = "cpu"
):
    """Build (and cache) a ``pytorch_kinematics.Chain`` from a URDF string or file (default: the shipped rig)."""
    return _chain_cached(_urdf_text(urdf), dtype, str(torch.device(device)))


def rig_joint_names(urdf: str | Path | None = None) -> list[str]:
    """Actuated joint names in the chain's parameter order.

    Example:
        >>> rig_joint_names()
        ['base_x', 'base_y', 'base_yaw', 'pan', 'tilt']
    """
    return list(load_rig_chain(urdf).get_joint_parameter_names())


def rig_joint_limits(urdf: str | Path | None = None) -> tuple[Tensor, Tensor]:
    """``(lower [J], upper [J])`` joint limits from the URDF (float64)."""
    lo, hi = load_rig_chain(urdf).get_joint_limits()
    return torch.as_tensor(lo, dtype=torch.float64), torch.as_tensor(hi, dtype=torch.float64)


def rig_trajectory(
    joint_values: Tensor | np.ndarray | Mapping[str, Any],
    urdf: str | Path | None = None,
    camera_link: str = DEFAULT_CAMERA_LINK,
    *,
    base_pose: Tensor | np.ndarray | None = None,
    check_limits: bool = True,
) -> Tensor:
    """Camera poses of a joint trajectory by batched forward kinematics.

    ``c2w = base_pose · FK(q)[camera_link]``.

    Args:
        joint_values: ``[..., N, J]`` (or ``[J]``) joint values in :func:`rig_joint_names` order, or a
            mapping ``{joint name: [...]}``.
        urdf: URDF text or file; default the shipped pan-tilt base.
        camera_link: the link whose pose is returned (its axes must be OpenCV's for dyn3d).
        base_pose: optional world pose of the URDF root ``[4, 4]`` (e.g. the floor height).
        check_limits: reject joint values outside the URDF limits (``ValueError`` naming the joint).

    Returns:
        camera-to-world poses ``[..., N, 4, 4]`` float64 on the input's device.

    Example:
        >>> q = torch.tensor([[1.0, 2.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
        >>> [round(v, 6) for v in rig_trajectory(q)[0, :3, 3].tolist()]  # 0.14 m ahead, 1.35 m up
        [1.14, 2.0, 1.35]
    """
    chain_cpu = load_rig_chain(urdf)
    names = list(chain_cpu.get_joint_parameter_names())
    if camera_link not in [f for f in chain_cpu.get_frame_names(exclude_fixed=False)]:
        raise ValueError(f"camera_link {camera_link!r} is not a frame of the URDF")
    if isinstance(joint_values, Mapping):
        missing = [n for n in names if n not in joint_values]
        extra = [k for k in joint_values if k not in names]
        if missing or extra:
            raise ValueError(f"joint_values: missing joints {missing}, unknown joints {extra} (expected {names})")
        q = torch.stack([torch.as_tensor(joint_values[n], dtype=torch.float64) for n in names], -1)
    else:
        q = torch.as_tensor(joint_values)
    if not q.is_floating_point():
        q = q.to(torch.float64)
    if q.ndim == 0 or q.shape[-1] != len(names):
        raise ValueError(f"joint_values: expected shape [..., {len(names)}] for joints {names}, got {tuple(q.shape)}")
    if not torch.isfinite(q).all():
        bad = torch.nonzero(~torch.isfinite(q))[0].tolist()
        raise ValueError(f"joint_values{bad}: NaN or Inf")
    device = q.device
    q64 = q.detach().to(torch.float64)
    if check_limits:
        lo, hi = rig_joint_limits(urdf)
        lo, hi = lo.to(device), hi.to(device)
        bad = (q64 < lo - 1e-9) | (q64 > hi + 1e-9)
        if bool(bad.any()):
            idx = torch.nonzero(bad)[0].tolist()
            j = idx[-1]
            raise ValueError(
                f"joint_values{idx[:-1]}: {names[j]} = {q64[tuple(idx)].item():.6g} outside its limits "
                f"[{lo[j].item():.6g}, {hi[j].item():.6g}]"
            )
    batch = q64.shape[:-1]
    flat = q64.reshape(-1, len(names))
    chain = load_rig_chain(urdf, device=device)
    if flat.shape[0] == 0:
        out = torch.zeros(*batch, 4, 4, dtype=torch.float64, device=device)
    else:
        with torch.no_grad():
            fk = chain.forward_kinematics(flat)
        out = fk[camera_link].get_matrix().reshape(*batch, 4, 4).clone()
        # pytorch-kinematics 0.10 parses URDF ``rpy`` in float32, so fixed-joint rotations carry
        # ~1e-7 of non-orthogonality (positions ~1e-9 m); project back onto SO(3) (polar factor).
        U, _, Vh = torch.linalg.svd(out[..., :3, :3])
        out[..., :3, :3] = U @ Vh
    if base_pose is not None:
        B = torch.as_tensor(base_pose, dtype=torch.float64, device=device)
        validate_poses(B, name="base_pose")
        out = B @ out
    return out


def embodied_joint_trajectory(
    scene_min: Any,
    scene_max: Any,
    *,
    num_frames: int = 300,
    fps: float = VIDEO_FPS,
    seed: int = 0,
    start: Any = None,
    max_speed: float = 0.6,
    max_yaw_rate: float = 0.9,
    margin: float = 0.5,
    bob_amplitude_deg: float = 1.5,
    bob_hz: float = 1.8,
) -> Tensor:
    """A deterministic, deliberately non-smooth joint trajectory for the shipped rig.

    The base drives in segments of 0.4–1.6 s, each with a speed drawn from
    ``{0, ½·max_speed, max_speed}`` and a yaw rate from ``{−max_yaw_rate, 0, +max_yaw_rate}``
    (stop-and-go with abrupt changes, not a spline); when the next step would leave the floor
    rectangle shrunk by ``margin`` it turns toward the centre in place. The head pans toward a new
    random target (±60°) at up to 1.5 rad/s in each segment, tilts between −5° and +15° and bobs at
    ``bob_hz`` with ``bob_amplitude_deg`` (a walking gait). All randomness comes from
    ``numpy.random.default_rng(seed)``: the same seed gives bit-identical joints.

    Args:
        scene_min, scene_max: scene bounds ``[3]`` (world, m, z up); the floor rectangle is their xy.
        num_frames, fps: length and rate of the trajectory.
        seed: RNG seed.
        start: optional start ``(x, y, yaw)``; default the floor centre, heading +x.

    Returns:
        joint values ``[num_frames, 5]`` (float64) in :func:`rig_joint_names` order.
    """
    lo = np.asarray(scene_min, dtype=np.float64).reshape(3)
    hi = np.asarray(scene_max, dtype=np.float64).reshape(3)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or np.any(hi < lo):
        raise ValueError(f"scene bounds must be finite with max >= min, got {lo.tolist()}, {hi.tolist()}")
    if isinstance(num_frames, bool) or not isinstance(num_frames, (int, np.integer)) or num_frames < 1:
        raise ValueError(f"num_frames must be a positive integer, got {num_frames!r}")
    fps = check_fps(fps)
    rng = np.random.default_rng(seed)
    dt = 1.0 / fps
    fx0, fy0 = lo[:2] + margin
    fx1, fy1 = hi[:2] - margin
    if fx1 <= fx0 or fy1 <= fy0:  # a tiny room: allow the whole floor
        fx0, fy0, fx1, fy1 = lo[0], lo[1], hi[0], hi[1]
    cx, cy = (lo[:2] + hi[:2]) / 2
    x, y, yaw = (cx, cy, 0.0) if start is None else (float(v) for v in start)
    pan, pan_target = 0.0, 0.0
    tilt_base = math.radians(rng.uniform(-5.0, 15.0))
    speeds = (0.0, 0.5 * max_speed, max_speed)
    rates = (-max_yaw_rate, 0.0, max_yaw_rate)
    q = np.zeros((num_frames, 5))
    seg_left = 0
    v = w = 0.0
    phase = rng.uniform(0, 2 * math.pi)
    for i in range(num_frames):
        if seg_left <= 0:
            seg_left = int(round(rng.uniform(0.4, 1.6) * fps))
            v = speeds[int(rng.integers(0, 3))]
            w = rates[int(rng.integers(0, 3))]
            pan_target = math.radians(rng.uniform(-60.0, 60.0))
            tilt_base = math.radians(rng.uniform(-5.0, 15.0))
        seg_left -= 1
        nx, ny = x + v * math.cos(yaw) * dt, y + v * math.sin(yaw) * dt
        if not (fx0 <= nx <= fx1 and fy0 <= ny <= fy1):
            # blocked: stop and turn toward the centre at the maximum rate
            want = math.atan2(cy - y, cx - x)
            err = (want - yaw + math.pi) % (2 * math.pi) - math.pi
            yaw += math.copysign(min(abs(err), max_yaw_rate * dt), err)
        else:
            x, y = nx, ny
            yaw += w * dt
        step = math.copysign(min(abs(pan_target - pan), 1.5 * dt), pan_target - pan)
        pan += step
        bob = math.radians(bob_amplitude_deg) * math.sin(2 * math.pi * bob_hz * i * dt + phase) if v > 0 else 0.0
        q[i] = (x, y, yaw, pan, tilt_base + bob)
    return torch.from_numpy(q)


def embodied_trajectory(
    scene_min: Any,
    scene_max: Any,
    *,
    num_frames: int = 300,
    fps: float = VIDEO_FPS,
    seed: int = 0,
    urdf: str | Path | None = None,
    camera_link: str = DEFAULT_CAMERA_LINK,
    **kwargs: Any,
) -> tuple[Tensor, Tensor]:
    """Non-smooth embodied ego-motion for a scene: :func:`embodied_joint_trajectory` through the rig.

    The rig's root is placed on the floor (``z = scene_min[2]``), so the camera rides 1.35 m above it.

    Returns:
        ``(c2w [num_frames, 4, 4], joint_values [num_frames, 5])``, float64.

    Example:
        >>> c2w, q = embodied_trajectory([0, 0, 0], [6, 4, 2.8], num_frames=60, seed=1)
        >>> c2w.shape, q.shape
        (torch.Size([60, 4, 4]), torch.Size([60, 5]))
    """
    q = embodied_joint_trajectory(scene_min, scene_max, num_frames=num_frames, fps=fps, seed=seed, **kwargs)
    base = torch.eye(4, dtype=torch.float64)
    base[2, 3] = float(np.asarray(scene_min, dtype=np.float64).reshape(3)[2])
    return rig_trajectory(q, urdf, camera_link, base_pose=base), q
