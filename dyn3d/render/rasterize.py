"""``rasterization()``: the full 3DGS pipeline with gsplat's argument names, and its module."""

from __future__ import annotations

import inspect
import math
from typing import Any

import torch
from torch import Tensor, nn

from dyn3d.render.composite import rasterize_to_pixels
from dyn3d.render.projection import fully_fused_projection, quat_scale_to_covar
from dyn3d.render.sh import spherical_harmonics
from dyn3d.render.tile_binning import isect_offset_encode, isect_tiles, tile_grid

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


def _check_unsupported(
    distributed: bool, with_ut: bool, with_eval3d: bool, distortion: dict[str, Any], rolling_shutter: Any,
    viewmats_rs: Tensor | None,
) -> None:
    """gsplat 1.5 options dyn3d accepts by name but does not implement: a clear error each."""
    if distributed:
        raise NotImplementedError("rasterization(distributed=True) is not implemented in dyn3d: render "
                                  "each rank's cameras with all Gaussians, or use gsplat's CUDA rasterization")
    if with_ut or with_eval3d:
        raise NotImplementedError("rasterization(with_ut=True / with_eval3d=True) (3DGUT) is not implemented "
                                  "in dyn3d; use gsplat's CUDA rasterization")
    given = sorted(k for k, v in distortion.items() if v is not None)
    if given:
        raise NotImplementedError(f"rasterization: camera distortion ({', '.join(given)}) is not "
                                  "implemented in dyn3d; use gsplat's CUDA rasterization with with_ut=True")
    if rolling_shutter is not None and getattr(rolling_shutter, "name", rolling_shutter) != "GLOBAL":
        raise NotImplementedError(f"rasterization: rolling_shutter={rolling_shutter!r} is not implemented "
                                  "in dyn3d (global shutter only)")
    if viewmats_rs is not None:
        raise NotImplementedError("rasterization: viewmats_rs (rolling shutter) is not implemented in dyn3d")


def _set_absgrad(target: Tensor, probe: Tensor, index: tuple[Tensor, ...] | None) -> None:
    """After each backward, expose the probe's gradient as ``target.absgrad`` (gsplat's attribute)."""
    target.absgrad = torch.zeros_like(target)  # type: ignore[attr-defined]

    def hook(p: Tensor) -> None:
        g = p.grad if index is None else p.grad[index]
        target.absgrad = g.reshape(target.shape).to(target.dtype)  # type: ignore[attr-defined]

    probe.register_post_accumulate_grad_hook(hook)


def rasterization(
    means: Tensor,
    quats: Tensor | None,
    scales: Tensor | None,
    opacities: Tensor,
    colors: Tensor,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    radius_clip: float = 0.0,
    eps2d: float = 0.3,
    sh_degree: int | None = None,
    packed: bool = True,
    tile_size: int = 16,
    backgrounds: Tensor | None = None,
    render_mode: str = "RGB",
    sparse_grad: bool = False,
    absgrad: bool = False,
    rasterize_mode: str = "classic",
    channel_chunk: int = 32,
    distributed: bool = False,
    camera_model: str = "pinhole",
    segmented: bool = False,
    covars: Tensor | None = None,
    with_ut: bool = False,
    with_eval3d: bool = False,
    radial_coeffs: Tensor | None = None,
    tangential_coeffs: Tensor | None = None,
    thin_prism_coeffs: Tensor | None = None,
    ftheta_coeffs: Any = None,
    rolling_shutter: Any = None,
    viewmats_rs: Tensor | None = None,
    *,
    alpha_max: float = 0.999,
    alpha_min: float = 1.0 / 255.0,
    t_min: float = 1e-4,
    radius_mode: str = "opacity",
    tile_culling: bool = True,
    compensation_floor: float = 0.0,
    max_pairs: int = 1 << 20,
    slice_size: int = 32,
    checkpoint: bool = True,
    backend: str = "auto",
    **unknown: Any,
) -> tuple[Tensor, Tensor, dict[str, Any]]:
    """Render 3D Gaussians into C cameras: gsplat 1.5.3's ``rasterization``, in pure torch.

    The positional and keyword arguments are gsplat 1.5.3's, in its order and with its defaults
    (``packed=True`` included), so gsplat code calls it unchanged; dyn3d's own options follow
    as keyword-only arguments. Every tensor may carry leading batch dimensions ``[...]`` as in
    gsplat (each batch its own Gaussians and cameras).

    Args:
        means: ``[..., N, 3]`` world positions.
        quats: ``[..., N, 4]`` **w, x, y, z** quaternions (unnormalised accepted); ignored when
            ``covars`` is given (may then be None), like ``scales``.
        scales: ``[..., N, 3]`` **activated** scales. opacities: ``[..., N]`` **activated**.
        colors: SH coefficients ``[..., N, K, 3]`` / ``[..., C, N, K, 3]`` when ``sh_degree`` is an
            int, plain features ``[..., N, D]`` / ``[..., C, N, D]`` when it is None.
        viewmats: ``[..., C, 4, 4]`` world-to-camera, OpenCV axes. Ks: ``[..., C, 3, 3]`` pixels.
        width, height: image size.
        near_plane, far_plane, radius_clip, eps2d: culling and dilation as gsplat.
        sh_degree: SH degree to evaluate (≤ stored), or None for plain features.
        packed: True (gsplat's default) returns per-visible-pair meta tensors ``[nnz, ...]`` with
            ``batch_ids`` / ``camera_ids`` / ``gaussian_ids``; False returns ``[..., C, N, ...]``.
            Images are identical; internally dyn3d always composites the dense layout.
        tile_size: tile edge in pixels; changes speed only (images equal up to round-off).
        backgrounds: ``[..., C, D]`` colour behind the splats, or None (= 0).
        render_mode: ``"RGB" | "D" | "ED" | "RGB+D" | "RGB+ED"`` (depth = camera z; background 0).
        sparse_grad: False only (NotImplementedError otherwise): gradients are **dense** here, and
            a sparse optimiser such as ``SparseAdam`` needs gsplat's CUDA backend.
        absgrad: after backward, ``meta["means2d"].absgrad`` holds Σ over pixels of |∂L/∂μ2D|
            per (camera, Gaussian) — the AbsGS statistic gsplat's ``DefaultStrategy(absgrad=True)``
            reads.
        rasterize_mode: ``"classic"`` or ``"antialiased"`` (opacity × compensation ρ).
        channel_chunk, segmented: accepted for compatibility and without effect: the compositor's
            memory is bounded by ``max_pairs`` whatever the channel count, and binning is one
            stable sort either way.
        distributed, with_ut, with_eval3d, the distortion coefficients, ``rolling_shutter``
            (other than global) and ``viewmats_rs``: NotImplementedError.
        camera_model: ``"pinhole"`` or ``"ortho"``; ``"fisheye"`` / ``"ftheta"``:
            NotImplementedError.
        covars: ``[..., N, 3, 3]`` world covariances used instead of ``quats`` / ``scales``.
        alpha_max: 0.999 (released gsplat, D5) or 0.99 (Inria, gsplat main).
        alpha_min, t_min: skip and exclusive-stop thresholds (1/255, 1e-4).
        radius_mode: ``"opacity"`` (opacity-aware boxes, fewer tiles) or ``"3.33"`` (gsplat torch);
            both are exact (spec §8).
        tile_culling: drop the tiles of a Gaussian's box that its α ≥ alpha_min ellipse misses
            (exact test over the tile's pixel centres; conservative, images unchanged).
        compensation_floor: lower bound of ρ in antialiased mode (0 = gsplat 1.5.3).
        max_pairs, slice_size, checkpoint: compositor memory budget and scan controls
            (see :mod:`dyn3d.render.composite`).
        backend: kernels for renders that need no gradient: ``"auto"`` (on the CPU where numba
            imports, the compiled compositor of :mod:`dyn3d.render.composite_numba`, and for
            float32 inputs the compiled projection and SH colours of
            :mod:`dyn3d.render.projection_numba` and binning of
            :mod:`dyn3d.render.tile_binning_numba`; else the torch stages), ``"torch"`` or
            ``"numba"``; differentiable renders always take the torch stages.

    Returns:
        ``render_colors [..., C, H, W, X]``, ``render_alphas [..., C, H, W, 1]`` and ``meta`` with
        gsplat's keys (``batch_ids``, ``camera_ids``, ``gaussian_ids`` (None unless packed),
        ``radii``, ``means2d``, ``depths``, ``conics``, ``opacities`` (after compensation),
        ``tile_width``, ``tile_height``, ``tiles_per_gauss``, ``isect_ids``, ``flatten_ids``,
        ``isect_offsets``, ``width``, ``height``, ``tile_size``, ``n_batches``, ``n_cameras``) in
        its shapes, plus dyn3d's ``compensations``, ``n_isects`` and compositor statistics.
        Radii, ids, binning outputs and statistics are non-differentiable status outputs.

    Raises:
        TypeError: a keyword neither gsplat 1.5.3 nor dyn3d knows (all such names listed).

    Example:
        >>> import torch
        >>> K = torch.tensor([[[40.0, 0, 16], [0, 40.0, 12], [0, 0, 1]]])
        >>> img, alpha, meta = rasterization(
        ...     torch.tensor([[0.0, 0.0, 2.0]]), torch.tensor([[1.0, 0, 0, 0]]),
        ...     torch.full((1, 3), 0.1), torch.tensor([0.9]), torch.ones(1, 3),
        ...     torch.eye(4)[None], K, 32, 24, render_mode="RGB+ED")
        >>> img.shape, round(img[0, 12, 16, 3].item(), 4), round(alpha.max().item(), 3)
        (torch.Size([1, 24, 32, 4]), 2.0, 0.849)
        >>> meta["gaussian_ids"].tolist(), meta["radii"].shape  # packed=True, as gsplat
        ([0], torch.Size([1, 2]))
    """
    if unknown:
        raise TypeError(f"rasterization: unknown keyword argument(s) {sorted(unknown)}; accepted are "
                        "gsplat 1.5.3's arguments and dyn3d's " + ", ".join(_DYN3D_OPTIONS))
    _check_unsupported(distributed, with_ut, with_eval3d,
                       dict(radial_coeffs=radial_coeffs, tangential_coeffs=tangential_coeffs,
                            thin_prism_coeffs=thin_prism_coeffs, ftheta_coeffs=ftheta_coeffs),
                       rolling_shutter, viewmats_rs)
    if sparse_grad:  # dense gradients under a sparse_grad=True caller would break SparseAdam late
        raise NotImplementedError("sparse_grad=True is not implemented in dyn3d's rasterizer (its gradients are "
                                  "dense); use sparse_grad=False with a dense optimiser such as torch.optim.Adam")
    if render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be one of {RENDER_MODES}, got {render_mode!r}")
    if rasterize_mode not in RASTERIZE_MODES:
        raise ValueError(f"rasterize_mode must be one of {RASTERIZE_MODES}, got {rasterize_mode!r}")
    if radius_mode not in ("opacity", "3.33"):
        raise ValueError(f"radius_mode must be 'opacity' or '3.33', got {radius_mode!r}")
    if camera_model not in ("pinhole", "ortho"):
        raise NotImplementedError(
            f"camera_model={camera_model!r} is not implemented in dyn3d's rasterizer (only 'pinhole' "
            "and 'ortho'); use gsplat's CUDA rasterization for fisheye / ftheta cameras")
    if means.dim() < 2 or means.shape[-1] != 3:
        raise ValueError(f"means: expected [..., N, 3], got {tuple(means.shape)}")
    batch_dims = tuple(means.shape[:-2])
    n = means.shape[-2]
    n_batch = math.prod(batch_dims)
    if covars is not None:
        if covars.shape != (*batch_dims, n, 3, 3):
            raise ValueError(f"covars: expected {[*batch_dims, n, 3, 3]}, got {tuple(covars.shape)}")
    elif quats is None or scales is None or quats.shape != (*batch_dims, n, 4) or \
            scales.shape != (*batch_dims, n, 3):
        raise ValueError(f"quats {None if quats is None else tuple(quats.shape)}, scales "
                         f"{None if scales is None else tuple(scales.shape)} must be "
                         f"{[*batch_dims, n, 4]} and {[*batch_dims, n, 3]} (or pass covars)")
    if opacities.shape != (*batch_dims, n):
        raise ValueError(f"opacities: expected {[*batch_dims, n]}, got {tuple(opacities.shape)}")
    if viewmats.dim() != len(batch_dims) + 3 or viewmats.shape[:-3] != batch_dims or \
            viewmats.shape[-2:] != (4, 4) or Ks.shape != (*viewmats.shape[:-2], 3, 3):
        raise ValueError(f"viewmats {tuple(viewmats.shape)} / Ks {tuple(Ks.shape)}: expected "
                         f"{[*batch_dims, 'C', 4, 4]} and {[*batch_dims, 'C', 3, 3]}")
    width, height = int(width), int(height)
    n_cam = viewmats.shape[-3]
    n_img = n_batch * n_cam
    dtype = means.dtype
    means_b = means.reshape(n_batch, n, 3)
    viewmats_b = viewmats.to(dtype).reshape(n_batch, n_cam, 4, 4)
    Ks_b = Ks.to(dtype).reshape(n_batch, n_cam, 3, 3)
    opac_b = opacities.reshape(n_batch, n)
    colors_b = colors.reshape(n_batch, *colors.shape[len(batch_dims):])
    compiled = _compiled_projection(backend, n, n_cam, sh_degree, tuple(colors_b.shape[1:]), means, quats, scales,
                                    covars, opacities, colors, viewmats, Ks)
    covars_b = quats_b = scales_b = None
    if covars is not None:
        covars_b = covars.reshape(n_batch, n, 3, 3)
    elif compiled:  # the compiled projection builds the covariances itself
        quats_b, scales_b = quats.reshape(n_batch, n, 4), scales.reshape(n_batch, n, 3)
    else:
        covars_b = quat_scale_to_covar(quats.reshape(n_batch, n, 4), scales.reshape(n_batch, n, 3))

    # Each batch is its own (Gaussians, cameras) problem; its images are stacked along the camera
    # axis (image i = b·C + c, gsplat's image ids), so binning and compositing see I = B·C images.
    projs, feats_l = [], []
    for b in range(n_batch):
        if compiled:  # the same stages in one compiled pass (projection_numba)
            from dyn3d.render.projection_numba import project_compiled

            proj, feats_c = project_compiled(
                means_b[b], *(None if x is None else x[b] for x in (covars_b, quats_b, scales_b)),
                viewmats_b[b], Ks_b[b], width, height, eps2d=eps2d, near_plane=near_plane, far_plane=far_plane,
                calc_compensations=rasterize_mode == "antialiased", compensation_floor=compensation_floor,
                opacities=opac_b[b] if radius_mode == "opacity" else None, alpha_min=alpha_min,
                radius_clip=radius_clip, camera_model=camera_model, colors=colors_b[b], sh_degree=sh_degree)
            projs.append(proj)
            feats_l.append(feats_c if feats_c is not None else
                           _features(colors_b[b], sh_degree, means_b[b], viewmats_b[b], n_cam, n))
            continue
        projs.append(fully_fused_projection(
            means_b[b], covars_b[b], viewmats_b[b], Ks_b[b], width, height, eps2d=eps2d,
            near_plane=near_plane, far_plane=far_plane,
            calc_compensations=rasterize_mode == "antialiased", compensation_floor=compensation_floor,
            opacities=opac_b[b] if radius_mode == "opacity" else None,
            alpha_min=alpha_min, radius_clip=radius_clip, camera_model=camera_model,
        ))
        feats_l.append(_features(colors_b[b], sh_degree, means_b[b], viewmats_b[b], n_cam, n))
    radii = torch.cat([p.radii for p in projs])
    means2d = torch.cat([p.means2d for p in projs])
    depths = torch.cat([p.depths for p in projs])
    conics = torch.cat([p.conics for p in projs])
    comps = torch.cat([p.compensations for p in projs]) if projs[0].compensations is not None else None
    feats = torch.cat(feats_l)
    opac = opac_b[:, None, :].expand(n_batch, n_cam, n).reshape(n_img, n)
    if comps is not None:
        opac = opac * comps

    # Packed mode: the meta tensors are the visible (image, Gaussian) pairs in row-major order,
    # as gsplat's CUDA packing. means2d is scattered back for the compositor so that its .grad
    # (retain_grad) and .absgrad are those of the packed tensor users hold.
    if packed:
        with torch.no_grad():
            img_ids, gauss_ids = torch.nonzero((radii > 0).all(-1), as_tuple=True)
        means2d_meta = means2d[img_ids, gauss_ids]
        means2d = means2d.detach().index_put((img_ids, gauss_ids), means2d_meta)
    else:
        # the compositor reads a view of the tensor handed out, so its .grad is the real one
        means2d_meta = means2d.reshape(*batch_dims, n_cam, n, 2)
        means2d = means2d_meta.reshape(n_img, n, 2)

    n_color = feats.shape[-1]
    if render_mode in ("D", "ED"):
        feats = depths[..., None]
    elif render_mode in ("RGB+D", "RGB+ED"):
        feats = torch.cat([feats, depths[..., None]], -1)
    if backgrounds is not None:
        if render_mode in ("D", "ED"):
            backgrounds = None
        else:
            if backgrounds.shape != (*batch_dims, n_cam, n_color):
                raise ValueError(f"backgrounds: expected [..., C, D] = {[*batch_dims, n_cam, n_color]}, "
                                 f"got {tuple(backgrounds.shape)}")
            backgrounds = backgrounds.reshape(n_img, n_color)
            if feats.shape[-1] != n_color:  # depth channel's background is 0
                backgrounds = torch.cat([backgrounds, backgrounds.new_zeros(n_img, 1)], -1)

    tile_w, tile_h = tile_grid(width, height, tile_size)
    bin_kw = dict(conics=conics if tile_culling else None, opacities=opac if tile_culling else None,
                  alpha_min=alpha_min, image_size=(width, height))
    if _compiled_binning(backend, means2d):
        from dyn3d.render.tile_binning_numba import isect_tiles_compiled

        tiles_per_gauss, isect_ids, flatten_ids, isect_offsets = isect_tiles_compiled(
            means2d, radii, depths, tile_size, tile_w, tile_h, **bin_kw)
    else:
        tiles_per_gauss, isect_ids, flatten_ids = isect_tiles(
            means2d, radii, depths, tile_size, tile_w, tile_h, **bin_kw)
        isect_offsets = isect_offset_encode(isect_ids, n_img, tile_w, tile_h)
    probe = None
    if absgrad and torch.is_grad_enabled():
        probe = torch.zeros(n_img, n, 2, dtype=dtype, device=means.device, requires_grad=True)
        _set_absgrad(means2d_meta, probe, (img_ids, gauss_ids) if packed else None)
    stats: dict[str, int] = {}
    render_colors, render_alphas = rasterize_to_pixels(
        means2d, conics, feats, opac, width, height, tile_size, isect_offsets, flatten_ids,
        backgrounds=backgrounds, alpha_max=alpha_max, alpha_min=alpha_min, t_min=t_min,
        max_pairs=max_pairs, slice_size=slice_size, checkpoint=checkpoint, stats=stats,
        absgrad_probe=probe, backend=backend,
    )
    if render_mode in ("ED", "RGB+ED"):
        ed = render_colors[..., -1:] / render_alphas.clamp(min=1e-10)
        render_colors = torch.cat([render_colors[..., :-1], ed], -1)

    def dense(x: Tensor | None) -> Tensor | None:
        return None if x is None else x.reshape(*batch_dims, n_cam, n, *x.shape[2:])

    meta: dict[str, Any] = {}
    if packed:
        with torch.no_grad():
            # flatten_ids index the packed pairs: a dense map from each pair's flat index (i·N + g)
            # to its position (a gather per intersection, not a binary search: M is ~33 N)
            pair_of = torch.empty(n_img * n, dtype=torch.int32, device=flatten_ids.device)
            pair_of[img_ids * n + gauss_ids] = torch.arange(img_ids.numel(), dtype=torch.int32,
                                                            device=flatten_ids.device)
            if _compiled_binning(backend, means2d) and flatten_ids.dtype == torch.int32:
                from dyn3d.render.tile_binning_numba import gather_int32

                flatten_ids = gather_int32(pair_of, flatten_ids)
            else:
                flatten_ids = pair_of[flatten_ids.long()]
        meta.update(
            batch_ids=img_ids // n_cam, camera_ids=img_ids % n_cam, gaussian_ids=gauss_ids,
            radii=radii[img_ids, gauss_ids], means2d=means2d_meta, depths=depths[img_ids, gauss_ids],
            conics=conics[img_ids, gauss_ids], opacities=opac[img_ids, gauss_ids],
            compensations=None if comps is None else comps[img_ids, gauss_ids],
            tiles_per_gauss=tiles_per_gauss[img_ids, gauss_ids],
        )
    else:
        meta.update(
            batch_ids=None, camera_ids=None, gaussian_ids=None, radii=dense(radii),
            means2d=means2d_meta, depths=dense(depths), conics=dense(conics),
            opacities=dense(opac), compensations=dense(comps), tiles_per_gauss=dense(tiles_per_gauss),
        )
    meta.update(
        tile_width=tile_w, tile_height=tile_h, isect_ids=isect_ids, flatten_ids=flatten_ids,
        isect_offsets=isect_offsets.reshape(*batch_dims, n_cam, tile_h, tile_w), width=width,
        height=height, tile_size=tile_size, n_batches=n_batch, n_cameras=n_cam,
        n_isects=int(isect_ids.numel()), **stats,
    )
    out_shape = (*batch_dims, n_cam, height, width)
    return (render_colors.reshape(*out_shape, render_colors.shape[-1]),
            render_alphas.reshape(*out_shape, 1), meta)


def _compiled_projection(backend: str, n: int, n_cam: int, sh_degree: int | None, colors_shape: tuple[int, ...],
                         *tensors: Tensor | None) -> bool:
    """Whether projection and SH colours take :mod:`dyn3d.render.projection_numba` (the same stages,
    compiled): float32 CPU inputs that need no gradient, where the compiled compositor is available,
    unless ``backend="torch"``; inputs the torch stages would refuse go there for their error."""
    if backend == "torch":
        return False
    from dyn3d.render import composite_numba

    given = [t for t in tensors if t is not None]
    if any(t.dtype != torch.float32 or t.device.type != "cpu" for t in given):
        return False
    if torch.is_grad_enabled() and any(t.requires_grad for t in given):
        return False
    if sh_degree is not None:  # coefficients [N, K, 3] or [C, N, K, 3], as _features takes them
        cs = colors_shape
        if sh_degree not in (0, 1, 2, 3) or cs[-1] != 3 or cs[-2] < (sh_degree + 1) ** 2:
            return False
        if not ((len(cs) == 3 and cs[0] == n) or (len(cs) == 4 and cs[:2] == (n_cam, n))):
            return False
    return composite_numba.available()


def _compiled_binning(backend: str, means2d: Tensor) -> bool:
    """Whether binning takes :mod:`dyn3d.render.tile_binning_numba` (same outputs as the torch path):
    float32 means on the CPU where the compiled compositor is available, unless ``backend="torch"``."""
    from dyn3d.render import composite_numba

    return (backend != "torch" and means2d.dtype == torch.float32 and means2d.device.type == "cpu"
            and composite_numba.available())


_DYN3D_OPTIONS = ("alpha_max", "alpha_min", "t_min", "radius_mode", "tile_culling",
                  "compensation_floor", "max_pairs", "slice_size", "checkpoint", "backend")


# every keyword after (width, height): gsplat 1.5.3's options and dyn3d's extras
_OPTION_NAMES = tuple(list(inspect.signature(rasterization).parameters)[9:-1])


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
        bad = set(options) - set(_OPTION_NAMES)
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
