"""Geometry stages of the rasterizer: covariance, world -> camera, EWA projection, culling.

Conventions (spec ``rasterizer.md`` §2-§8): quaternions are **w, x, y, z** (normalised inside),
scales and opacities are **activated**, ``viewmats`` are world-to-camera 4x4 matrices in OpenCV axes
(x right, y down, z forward), ``Ks`` are pinhole intrinsics in pixels with pixel centres at +0.5.
Every function is stateless, differentiable where it makes sense, and allocates on its inputs'
device and dtype.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

__all__ = [
    "Projection",
    "covars2d_to_conics",
    "dilate_covars2d",
    "footprint_radii",
    "fully_fused_projection",
    "ortho_proj",
    "persp_proj",
    "quat_scale_to_covar",
    "quat_to_rotmat",
    "world_to_cam",
]


def _check_last(name: str, x: Tensor, dims: tuple[int, ...]) -> None:
    if x.shape[x.dim() - len(dims) :] != dims:
        raise ValueError(f"{name}: expected shape [..., {', '.join(map(str, dims))}], got {tuple(x.shape)}")


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """Rotation matrices from (unnormalised) **w, x, y, z** quaternions.

    Args:
        quats: ``[..., 4]`` scalar-first quaternions; normalised inside.

    Returns:
        ``[..., 3, 3]`` rotation matrices (spec §2.1 table).

    Example:
        >>> import torch
        >>> quat_to_rotmat(torch.tensor([2.0, 0.0, 0.0, 0.0]))
        tensor([[1., 0., 0.],
                [0., 1., 0.],
                [0., 0., 1.]])
    """
    _check_last("quats", quats, (4,))
    q = quats / quats.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    rot = torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    )  # fmt: skip
    return rot.reshape(q.shape[:-1] + (3, 3))


def quat_scale_to_covar(quats: Tensor, scales: Tensor) -> Tensor:
    """3D covariances Σ = R·diag(s²)·Rᵀ from quaternions and activated scales.

    Args:
        quats: ``[..., 4]`` w, x, y, z quaternions.
        scales: ``[..., 3]`` activated (positive) scales.

    Returns:
        ``[..., 3, 3]`` symmetric positive semi-definite covariances.

    Example:
        >>> import torch
        >>> quat_scale_to_covar(torch.tensor([[1.0, 0, 0, 0]]), torch.tensor([[1.0, 2.0, 3.0]]))[0].diagonal()
        tensor([1., 4., 9.])
    """
    _check_last("quats", quats, (4,))
    _check_last("scales", scales, (3,))
    if quats.shape[:-1] != scales.shape[:-1]:
        raise ValueError(f"quats {tuple(quats.shape)} and scales {tuple(scales.shape)} disagree")
    m = quat_to_rotmat(quats) * scales[..., None, :]  # R·diag(s)
    return m @ m.transpose(-1, -2)


def world_to_cam(means: Tensor, covars: Tensor, viewmats: Tensor) -> tuple[Tensor, Tensor]:
    """Move Gaussians into each camera's frame (OpenCV axes).

    Args:
        means: ``[N, 3]`` world positions.
        covars: ``[N, 3, 3]`` world covariances.
        viewmats: ``[C, 4, 4]`` world-to-camera matrices ``[[R, t], [0, 1]]``.

    Returns:
        ``means_c [C, N, 3]`` (= R·μ + t) and ``covars_c [C, N, 3, 3]`` (= R·Σ·Rᵀ).

    Example:
        >>> import torch
        >>> vm = torch.eye(4)[None].clone(); vm[0, 2, 3] = 2.0
        >>> world_to_cam(torch.zeros(1, 3), torch.eye(3)[None], vm)[0]
        tensor([[[0., 0., 2.]]])
    """
    _check_last("means", means, (3,))
    _check_last("covars", covars, (3, 3))
    _check_last("viewmats", viewmats, (4, 4))
    return _world_to_cam_rows(means, covars.permute(1, 0, 2).reshape(3, covars.shape[0] * 3), viewmats)


def _world_to_cam_rows(means: Tensor, covar_rows: Tensor, viewmats: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`world_to_cam` with the covariances given as ``[3, N·3]`` (row i of every Σ side by side),
    the layout its first product takes; the compiled projection writes that layout directly."""
    rot = viewmats[:, :3, :3]  # [C, 3, 3]
    t = viewmats[:, :3, 3]
    means_c = torch.einsum("cij,nj->cni", rot, means) + t[:, None, :]
    # (R·Σ)·Rᵀ as two GEMMs per camera instead of C·N broadcast 3×3 products (2x faster on the
    # CPU); the same products summed in the same order (bit-identical on the CPU, measured).
    c, n = rot.shape[0], covar_rows.shape[1] // 3
    r_sigma = (rot @ covar_rows).reshape(c, 3, n, 3).permute(0, 2, 1, 3)
    covars_c = (r_sigma.reshape(c, n * 3, 3) @ rot.transpose(-1, -2)).reshape(c, n, 3, 3)
    return means_c, covars_c


def persp_proj(
    means_c: Tensor, covars_c: Tensor, Ks: Tensor, width: int, height: int
) -> tuple[Tensor, Tensor]:
    """Pinhole EWA projection with gsplat's Jacobian clamp (spec §4).

    The projected mean uses the unclamped camera coordinates; only the Jacobian uses x/z, y/z
    clamped to the field of view widened by 30 %, so far-off-screen Gaussians keep bounded footprints.

    Args:
        means_c: ``[C, N, 3]`` camera-frame means.
        covars_c: ``[C, N, 3, 3]`` camera-frame covariances.
        Ks: ``[C, 3, 3]`` intrinsics (not differentiated).
        width, height: image size in pixels.

    Returns:
        ``means2d [C, N, 2]`` (pixels) and ``covars2d [C, N, 2, 2]`` (undilated J·Σ·Jᵀ).

    Example:
        >>> import torch
        >>> K = torch.tensor([[[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]]])
        >>> m2d, c2d = persp_proj(torch.tensor([[[0.0, 0.0, 2.0]]]), torch.eye(3)[None, None], K, 64, 48)
        >>> m2d
        tensor([[[32., 24.]]])
        >>> c2d[0, 0]
        tensor([[2500.,    0.],
                [   0., 2500.]])
    """
    _check_last("means_c", means_c, (3,))
    _check_last("Ks", Ks, (3, 3))
    Ks = Ks.detach()
    x, y, z = means_c.unbind(-1)  # [C, N]
    fx, fy = Ks[:, 0, 0, None], Ks[:, 1, 1, None]
    cx, cy = Ks[:, 0, 2, None], Ks[:, 1, 2, None]
    tan_fovx, tan_fovy = 0.5 * width / fx, 0.5 * height / fy
    lim_xp, lim_xn = (width - cx) / fx + 0.3 * tan_fovx, cx / fx + 0.3 * tan_fovx
    lim_yp, lim_yn = (height - cy) / fy + 0.3 * tan_fovy, cy / fy + 0.3 * tan_fovy
    xc = z * torch.maximum(torch.minimum(x / z, lim_xp), -lim_xn)
    yc = z * torch.maximum(torch.minimum(y / z, lim_yp), -lim_yn)
    zero = torch.zeros_like(z)
    jac = torch.stack(
        [fx / z, zero, -fx * xc / (z * z), zero, fy / z, -fy * yc / (z * z)], dim=-1
    ).reshape(z.shape + (2, 3))
    covars2d = jac @ covars_c @ jac.transpose(-1, -2)
    means2d = torch.stack([fx * x / z + cx, fy * y / z + cy], dim=-1)
    return means2d, covars2d


def ortho_proj(means_c: Tensor, covars_c: Tensor, Ks: Tensor) -> tuple[Tensor, Tensor]:
    """Orthographic projection (gsplat's ``camera_model="ortho"``): u = fx·x + cx, v = fy·y + cy.

    ``fx``, ``fy`` are pixels per world unit; depth does not scale the footprint, so the Jacobian is
    the constant ``[[fx, 0, 0], [0, fy, 0]]``.

    Args:
        means_c: ``[C, N, 3]`` camera-frame means. covars_c: ``[C, N, 3, 3]``.
        Ks: ``[C, 3, 3]`` intrinsics (not differentiated).

    Returns:
        ``means2d [C, N, 2]`` and ``covars2d [C, N, 2, 2]`` (undilated).

    Example:
        >>> import torch
        >>> K = torch.tensor([[[10.0, 0, 16], [0, 10.0, 12], [0, 0, 1]]])
        >>> m2d, c2d = ortho_proj(torch.tensor([[[0.5, -0.25, 7.0]]]), torch.eye(3)[None, None], K)
        >>> m2d.tolist(), c2d[0, 0].diagonal().tolist()
        ([[[21.0, 9.5]]], [100.0, 100.0])
    """
    _check_last("means_c", means_c, (3,))
    _check_last("Ks", Ks, (3, 3))
    Ks = Ks.detach()
    fx, fy = Ks[:, 0, 0, None], Ks[:, 1, 1, None]
    cx, cy = Ks[:, 0, 2, None], Ks[:, 1, 2, None]
    x, y = means_c[..., 0], means_c[..., 1]
    # J·Σ·Jᵀ with J = diag(fx, fy) on the x/y block: scale rows and columns of Σ's 2x2 block.
    f = torch.stack([fx, fy], -1)[:, :, :, None].expand(*x.shape, 2, 1)  # [C, N, 2, 1]
    covars2d = covars_c[..., :2, :2] * f * f.transpose(-1, -2)
    means2d = torch.stack([fx * x + cx, fy * y + cy], dim=-1)
    return means2d, covars2d


def dilate_covars2d(
    covars2d: Tensor, eps2d: float = 0.3, *, calc_compensations: bool = False,
    compensation_floor: float = 0.0,
) -> tuple[Tensor, Tensor | None]:
    """Add ``eps2d`` px² to the diagonal; optionally the antialiasing compensation ρ (spec §5).

    ρ = sqrt(max(det(Σ) / det(Σ + eps2d·I), 0)) with the numerator taken before dilation and the
    denominator after (clamped at 1e-10 like gsplat), then floored at ``compensation_floor``
    (0 = gsplat 1.5.3; gsplat main uses 0.005).

    Args:
        covars2d: ``[..., 2, 2]`` projected covariances.

    Returns:
        ``covars2d_dilated [..., 2, 2]`` and ``compensations [...]`` (or None).

    Example:
        >>> import torch
        >>> cov, rho = dilate_covars2d(torch.eye(2)[None] * 0.3, calc_compensations=True)
        >>> cov[0].diagonal(), rho
        (tensor([0.6000, 0.6000]), tensor([0.5000]))
    """
    _check_last("covars2d", covars2d, (2, 2))
    eye = torch.eye(2, device=covars2d.device, dtype=covars2d.dtype)
    dilated = covars2d + eps2d * eye
    if not calc_compensations:
        return dilated, None
    det_orig = covars2d[..., 0, 0] * covars2d[..., 1, 1] - covars2d[..., 0, 1] * covars2d[..., 1, 0]
    det = dilated[..., 0, 0] * dilated[..., 1, 1] - dilated[..., 0, 1] * dilated[..., 1, 0]
    rho = torch.sqrt(torch.clamp(det_orig / det.clamp(min=1e-10), min=0.0))
    if compensation_floor > 0:
        rho = rho.clamp(min=compensation_floor)
    return dilated, rho


def covars2d_to_conics(covars2d: Tensor) -> tuple[Tensor, Tensor]:
    """Upper triangle (a, b, c) of Σ⁻¹ for dilated 2D covariances (spec §6).

    Args:
        covars2d: ``[..., 2, 2]`` dilated covariances.

    Returns:
        ``conics [..., 3]`` and the unclamped determinant ``det [...]`` (for culling det ≤ 0).

    Example:
        >>> import torch
        >>> covars2d_to_conics(torch.tensor([[2.0, 0.0], [0.0, 4.0]]))
        (tensor([0.5000, -0.0000, 0.2500]), tensor(8.))
    """
    _check_last("covars2d", covars2d, (2, 2))
    det = covars2d[..., 0, 0] * covars2d[..., 1, 1] - covars2d[..., 0, 1] * covars2d[..., 1, 0]
    detc = det.clamp(min=1e-10)
    offdiag = 0.5 * (covars2d[..., 0, 1] + covars2d[..., 1, 0])
    conics = torch.stack([covars2d[..., 1, 1] / detc, -offdiag / detc, covars2d[..., 0, 0] / detc], -1)
    return conics, det


@torch.no_grad()
def footprint_radii(
    covars2d: Tensor, opacities: Tensor | None = None, *, alpha_min: float = 1.0 / 255.0
) -> Tensor:
    """Conservative per-axis pixel radii of the α ≥ ``alpha_min`` region (spec §8).

    Without ``opacities`` this is gsplat's torch rule r = ceil(3.33·sqrt(Σ_ii)). With opacities
    (after compensation) it is the opacity-aware box r = ceil(e·sqrt(Σ_ii)),
    e = min(3.33, sqrt(2·ln(o / alpha_min))), and 0 where o ≤ alpha_min. Both enclose every pixel
    the compositor would not skip, so both give identical images; the second yields fewer tiles.
    Non-differentiable status output.

    Args:
        covars2d: ``[..., 2, 2]`` dilated covariances.
        opacities: ``[...]`` activated opacities times compensation, or None.

    Returns:
        ``radii [..., 2]`` int32.

    Example:
        >>> import torch
        >>> footprint_radii(torch.eye(2)[None] * 4.0)
        tensor([[7, 7]], dtype=torch.int32)
        >>> footprint_radii(torch.eye(2)[None] * 4.0, torch.tensor([0.01]))
        tensor([[3, 3]], dtype=torch.int32)
    """
    _check_last("covars2d", covars2d, (2, 2))
    sd = torch.stack([covars2d[..., 0, 0], covars2d[..., 1, 1]], -1).clamp(min=0).sqrt()
    if opacities is None:
        return torch.ceil(3.33 * sd).int()
    radii = torch.ceil(_opacity_extent(opacities, alpha_min)[..., None] * sd)
    radii = torch.where((opacities > alpha_min)[..., None], radii, torch.zeros_like(radii))
    return radii.int()


def _opacity_extent(opacities: Tensor, alpha_min: float) -> Tensor:
    """e = min(3.33, sqrt(2·ln(o / alpha_min))) of the opacity-aware radius (the compiled projection
    takes it from here, so both paths use torch's logarithm and square root)."""
    ratio = (opacities / alpha_min).clamp(min=1.0)
    # A relative slack of 1e-4 keeps the box conservative under float round-off of the conic.
    return torch.sqrt(2.0 * torch.log(ratio)).clamp(max=3.33) * (1.0 + 1e-4)


class Projection(NamedTuple):
    """Output of :func:`fully_fused_projection` (all ``[C, N, ...]``).

    ``radii`` (int32, 0 = culled) is a non-differentiable status output; ``means2d``, ``depths``,
    ``conics`` and ``compensations`` are differentiable.
    """

    radii: Tensor
    means2d: Tensor
    depths: Tensor
    conics: Tensor
    compensations: Tensor | None


def fully_fused_projection(
    means: Tensor,
    covars: Tensor,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    *,
    eps2d: float = 0.3,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    calc_compensations: bool = False,
    compensation_floor: float = 0.0,
    opacities: Tensor | None = None,
    alpha_min: float = 1.0 / 255.0,
    radius_clip: float = 0.0,
    camera_model: str = "pinhole",
) -> Projection:
    """World -> camera -> EWA projection -> dilation -> conic -> radii -> culling (spec §3-§8).

    Args:
        means: ``[N, 3]``; covars: ``[N, 3, 3]``; viewmats: ``[C, 4, 4]``; Ks: ``[C, 3, 3]``.
        opacities: ``[N]`` or ``[C, N]`` activated opacities; when given, radii use the
            opacity-aware box (including the compensation), else gsplat's 3.33σ box.
        camera_model: ``"pinhole"`` (:func:`persp_proj`) or ``"ortho"`` (:func:`ortho_proj`);
            ``"fisheye"`` / ``"ftheta"`` raise NotImplementedError.

    Returns:
        :class:`Projection` with radii ``[C, N, 2]``, means2d ``[C, N, 2]``, depths ``[C, N]``
        (camera z), conics ``[C, N, 3]``, compensations ``[C, N]`` or None. Culled Gaussians
        (z outside (near, far), det ≤ 0, box off-image, radius ≤ radius_clip) get radius 0.

    Example:
        >>> import torch
        >>> K = torch.tensor([[[50.0, 0, 16], [0, 50.0, 16], [0, 0, 1]]])
        >>> p = fully_fused_projection(torch.tensor([[0.0, 0, 2], [0, 0, -2]]),
        ...                            torch.eye(3).expand(2, 3, 3) * 1e-3, torch.eye(4)[None], K, 32, 32)
        >>> p.radii[0].tolist()
        [[4, 4], [0, 0]]
    """
    if camera_model not in ("pinhole", "ortho"):
        raise NotImplementedError(
            f"camera_model={camera_model!r} is not implemented in dyn3d's rasterizer (only 'pinhole' "
            "and 'ortho'); render distorted cameras with gsplat's CUDA rasterization (with_ut=True)")
    means_c, covars_c = world_to_cam(means, covars, viewmats)
    if camera_model == "ortho":
        means2d, covars2d = ortho_proj(means_c, covars_c, Ks)
    else:
        means2d, covars2d = persp_proj(means_c, covars_c, Ks, width, height)
    covars2d, comp = dilate_covars2d(
        covars2d, eps2d, calc_compensations=calc_compensations, compensation_floor=compensation_floor
    )
    conics, det = covars2d_to_conics(covars2d)
    depths = means_c[..., 2]
    with torch.no_grad():
        o = None
        if opacities is not None:
            o = opacities.detach().expand(depths.shape)
            if comp is not None:
                o = o * comp.detach()
        radii = footprint_radii(covars2d.detach(), o)
        m2 = means2d.detach()
        valid = (det > 0) & (depths > near_plane) & (depths < far_plane)
        valid &= (m2[..., 0] + radii[..., 0] > 0) & (m2[..., 0] - radii[..., 0] < width)
        valid &= (m2[..., 1] + radii[..., 1] > 0) & (m2[..., 1] - radii[..., 1] < height)
        valid &= (radii > radius_clip).all(-1)
        radii = torch.where(valid[..., None], radii, torch.zeros_like(radii))
    return Projection(radii, means2d, depths, conics, comp)
