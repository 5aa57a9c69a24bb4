"""``rasterization()``: the full 3DGS pipeline with gsplat's argument names, and its module."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from dyn3d.render.binning import isect_offset_encode, isect_tiles, tile_grid
from dyn3d.render.composite import rasterize_to_pixels
from dyn3d.render.projection import fully_fused_projection, quat_scale_to_covar
from dyn3d.render.sh import spherical_harmonics

__all__ = ["RENDER_MODES", "GaussianRasterizer", "rasterization"]

RENDER_MODES = ("RGB", "D", "ED", "RGB+D", "RGB+ED")
RASTERIZE_MODES = ("classic", "antialiased")


def _features(
    colors: Tensor, sh_degree: int | None, means: Tensor, viewmats: Tensor, n_cam: int, n: int
) -> Tensor:
    """Per-camera features ``[C, N, D]``: SH colour (+0.5, clamp ≥ 0) or plain features."""
    if sh_degree is None:
        if colors.dim() == 2 and colors.shape[0] == n:
            return colors[None].expand(n_cam, n, colors.shape[-1])
        if colors.dim() == 3 and colors.shape[:2] == (n_cam, n):
            return colors
        raise ValueError(f"colors: with sh_degree=None expected [N, D] or [C, N, D] with N={n}, "
                         f"C={n_cam}, got {tuple(colors.shape)}")
    if colors.dim() == 3 and colors.shape[0] == n and colors.shape[-1] == 3:
        coeffs = colors[None].expand(n_cam, *colors.shape)
    elif colors.dim() == 4 and colors.shape[:2] == (n_cam, n) and colors.shape[-1] == 3:
        coeffs = colors
    else:
        raise ValueError(f"colors: with sh_degree={sh_degree} expected SH coefficients [N, K, 3] or "
                         f"[C, N, K, 3] with N={n}, got {tuple(colors.shape)}")
    rot, t = viewmats[:, :3, :3], viewmats[:, :3, 3]
    campos = -torch.einsum("cji,cj->ci", rot, t)  # −Rᵀt
    dirs = means[None, :, :] - campos[:, None, :]
    return torch.clamp_min(spherical_harmonics(sh_degree, dirs, coeffs) + 0.5, 0.0)


def rasterization(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    *,
    sh_degree: int | None = None,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    eps2d: float = 0.3,
    render_mode: str = "RGB",
    rasterize_mode: str = "classic",
    backgrounds: Tensor | None = None,
    tile_size: int = 16,
    alpha_max: float = 0.999,
    alpha_min: float = 1.0 / 255.0,
    t_min: float = 1e-4,
    radius_clip: float = 0.0,
    radius_mode: str = "opacity",
    tile_culling: bool = True,
    compensation_floor: float = 0.0,
    max_pairs: int = 1 << 20,
    slice_size: int = 32,
    checkpoint: bool = True,
) -> tuple[Tensor, Tensor, dict[str, Any]]:
    """Render 3D Gaussians into C pinhole cameras (gsplat 1.5.3 semantics, pure torch).

    Args:
        means: ``[N, 3]`` world positions.
        quats: ``[N, 4]`` **w, x, y, z** quaternions (unnormalised accepted).
        scales: ``[N, 3]`` **activated** scales. opacities: ``[N]`` **activated** opacities.
        colors: SH coefficients ``[N, K, 3]`` / ``[C, N, K, 3]`` when ``sh_degree`` is an int, plain
            features ``[N, D]`` / ``[C, N, D]`` when it is None.
        viewmats: ``[C, 4, 4]`` world-to-camera, OpenCV axes. Ks: ``[C, 3, 3]`` pixels.
        width, height: image size.
        sh_degree: SH degree to evaluate (≤ stored), or None for plain features.
        render_mode: ``"RGB" | "D" | "ED" | "RGB+D" | "RGB+ED"`` (depth = camera z; background 0).
        rasterize_mode: ``"classic"`` or ``"antialiased"`` (opacity × compensation ρ).
        backgrounds: ``[C, D]`` colour behind the splats (D = colour channels), or None (= 0).
        tile_size: tile edge in pixels; changes speed only (images equal up to round-off).
        alpha_max: 0.999 (released gsplat, D5) or 0.99 (Inria, gsplat main).
        alpha_min, t_min: skip and exclusive-stop thresholds (1/255, 1e-4).
        radius_mode: ``"opacity"`` (opacity-aware boxes, fewer tiles) or ``"3.33"`` (gsplat torch);
            both are exact (spec §8).
        tile_culling: drop the tiles of a Gaussian's box that its α ≥ alpha_min ellipse misses
            (exact test over the tile's pixel centres; conservative, images unchanged).
        compensation_floor: lower bound of ρ in antialiased mode (0 = gsplat 1.5.3).
        max_pairs, slice_size, checkpoint: compositor memory budget and scan controls
            (see :mod:`dyn3d.render.composite`).

    Returns:
        ``render_colors [C, H, W, X]``, ``render_alphas [C, H, W, 1]`` and ``meta`` with
        ``radii``, ``means2d``, ``depths``, ``conics``, ``opacities`` (after compensation),
        ``compensations``, ``tile_width``, ``tile_height``, ``tiles_per_gauss``, ``isect_ids``,
        ``flatten_ids``, ``isect_offsets``, ``n_isects`` and compositor statistics. Radii, binning
        outputs and statistics are non-differentiable status outputs.

    Example:
        >>> import torch
        >>> K = torch.tensor([[[40.0, 0, 16], [0, 40.0, 12], [0, 0, 1]]])
        >>> img, alpha, meta = rasterization(
        ...     torch.tensor([[0.0, 0.0, 2.0]]), torch.tensor([[1.0, 0, 0, 0]]),
        ...     torch.full((1, 3), 0.1), torch.tensor([0.9]), torch.ones(1, 3),
        ...     torch.eye(4)[None], K, 32, 24, render_mode="RGB+ED")
        >>> img.shape, round(img[0, 12, 16, 3].item(), 4), round(alpha.max().item(), 3)
        (torch.Size([1, 24, 32, 4]), 2.0, 0.849)
    """
    if render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be one of {RENDER_MODES}, got {render_mode!r}")
    if rasterize_mode not in RASTERIZE_MODES:
        raise ValueError(f"rasterize_mode must be one of {RASTERIZE_MODES}, got {rasterize_mode!r}")
    if radius_mode not in ("opacity", "3.33"):
        raise ValueError(f"radius_mode must be 'opacity' or '3.33', got {radius_mode!r}")
    if means.dim() != 2 or means.shape[-1] != 3:
        raise ValueError(f"means: expected [N, 3], got {tuple(means.shape)}")
    n = means.shape[0]
    if quats.shape != (n, 4) or scales.shape != (n, 3) or opacities.shape != (n,):
        raise ValueError(f"quats {tuple(quats.shape)}, scales {tuple(scales.shape)}, opacities "
                         f"{tuple(opacities.shape)} must be [N, 4], [N, 3], [N] with N={n}")
    if viewmats.dim() != 3 or viewmats.shape[1:] != (4, 4) or Ks.shape != (viewmats.shape[0], 3, 3):
        raise ValueError(f"viewmats {tuple(viewmats.shape)} / Ks {tuple(Ks.shape)}: expected "
                         "[C, 4, 4] and [C, 3, 3]")
    width, height = int(width), int(height)
    n_cam = viewmats.shape[0]
    dtype = means.dtype
    viewmats, Ks = viewmats.to(dtype), Ks.to(dtype)

    covars = quat_scale_to_covar(quats, scales)
    proj = fully_fused_projection(
        means, covars, viewmats, Ks, width, height, eps2d=eps2d, near_plane=near_plane,
        far_plane=far_plane, calc_compensations=rasterize_mode == "antialiased",
        compensation_floor=compensation_floor,
        opacities=opacities if radius_mode == "opacity" else None,
        alpha_min=alpha_min, radius_clip=radius_clip,
    )
    opac = opacities[None, :].expand(n_cam, n)
    if proj.compensations is not None:
        opac = opac * proj.compensations

    feats = _features(colors, sh_degree, means, viewmats, n_cam, n)
    n_color = feats.shape[-1]
    if render_mode in ("D", "ED"):
        feats = proj.depths[..., None]
    elif render_mode in ("RGB+D", "RGB+ED"):
        feats = torch.cat([feats, proj.depths[..., None]], -1)
    if backgrounds is not None:
        if render_mode in ("D", "ED"):
            backgrounds = None
        else:
            if backgrounds.shape != (n_cam, n_color):
                raise ValueError(f"backgrounds: expected [C, D] = [{n_cam}, {n_color}], "
                                 f"got {tuple(backgrounds.shape)}")
            if feats.shape[-1] != n_color:  # depth channel's background is 0
                backgrounds = torch.cat([backgrounds, backgrounds.new_zeros(n_cam, 1)], -1)

    tile_w, tile_h = tile_grid(width, height, tile_size)
    tiles_per_gauss, isect_ids, flatten_ids = isect_tiles(
        proj.means2d, proj.radii, proj.depths, tile_size, tile_w, tile_h,
        conics=proj.conics if tile_culling else None, opacities=opac if tile_culling else None,
        alpha_min=alpha_min, image_size=(width, height),
    )
    isect_offsets = isect_offset_encode(isect_ids, n_cam, tile_w, tile_h)
    stats: dict[str, int] = {}
    render_colors, render_alphas = rasterize_to_pixels(
        proj.means2d, proj.conics, feats, opac, width, height, tile_size, isect_offsets, flatten_ids,
        backgrounds=backgrounds, alpha_max=alpha_max, alpha_min=alpha_min, t_min=t_min,
        max_pairs=max_pairs, slice_size=slice_size, checkpoint=checkpoint, stats=stats,
    )
    if render_mode in ("ED", "RGB+ED"):
        ed = render_colors[..., -1:] / render_alphas.clamp(min=1e-10)
        render_colors = torch.cat([render_colors[..., :-1], ed], -1)
    meta: dict[str, Any] = dict(
        radii=proj.radii, means2d=proj.means2d, depths=proj.depths, conics=proj.conics,
        opacities=opac, compensations=proj.compensations, tile_width=tile_w, tile_height=tile_h,
        tile_size=tile_size, tiles_per_gauss=tiles_per_gauss, isect_ids=isect_ids,
        flatten_ids=flatten_ids, isect_offsets=isect_offsets, n_isects=int(isect_ids.numel()),
        width=width, height=height, n_cameras=n_cam, **stats,
    )
    return render_colors, render_alphas, meta


class GaussianRasterizer(nn.Module):
    """Module form of :func:`rasterization`; holds the rendering options, no parameters.

    Example:
        >>> import torch
        >>> r = GaussianRasterizer(render_mode="RGB+D", alpha_max=0.99)
        >>> K = torch.tensor([[[40.0, 0, 16], [0, 40.0, 12], [0, 0, 1]]])
        >>> img, alpha, _ = r(torch.tensor([[0.0, 0.0, 2.0]]), torch.tensor([[1.0, 0, 0, 0]]),
        ...                   torch.full((1, 3), 0.1), torch.tensor([0.9]), torch.ones(1, 3),
        ...                   torch.eye(4)[None], K, 32, 24)
        >>> img.shape
        torch.Size([1, 24, 32, 4])
    """

    def __init__(self, **options: Any) -> None:
        super().__init__()
        bad = set(options) - set(rasterization.__kwdefaults__)
        if bad:
            raise ValueError(f"unknown rasterization options: {sorted(bad)}")
        self.options = options

    def forward(
        self, means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, colors: Tensor,
        viewmats: Tensor, Ks: Tensor, width: int, height: int, **overrides: Any,
    ) -> tuple[Tensor, Tensor, dict[str, Any]]:
        return rasterization(means, quats, scales, opacities, colors, viewmats, Ks, width, height,
                             **{**self.options, **overrides})

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v!r}" for k, v in self.options.items())
