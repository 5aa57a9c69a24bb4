"""Front-to-back alpha compositing as a per-tile padded scan (spec §10.3-§11).

For one pixel, Gaussians are visited in ascending depth with T = 1, C = 0:
σ = ½(a·Δx² + c·Δy²) + b·Δx·Δy with Δ = μ2D − (j + ½, i + ½); skip if σ < 0;
α = min(alpha_max, o·exp(−σ)); skip if α < alpha_min; T_next = T·(1 − α); stop **without adding**
if T_next ≤ t_min; else C += f·α·T, T = T_next. Output colour C + T·background, alpha 1 − T.

The vectorised form (§10.4) evaluates this exactly on ``[tiles, K, pixels]`` blocks: skipped
entries get α = 0 (a factor of exactly 1), the scan runs inside each tile only (no global-cumsum
drift, §11.2), and the stop becomes a prefix mask treated as a constant for autograd.

Memory is bounded by ``max_pairs`` (Gaussian-pixel pairs held at once):

* **Inference** (no input needs a gradient): tiles are processed in groups of
  ``max_pairs // (slice_size · tile_size²)`` tiles and each tile's depth list in slices of
  ``slice_size``; T and a per-pixel ``alive`` flag are carried between slices and a tile leaves the
  loop as soon as all its pixels stopped (early exit). Peak ≈ 25 temporaries × 4 B × max_pairs.
* **Training**: a first inference-style pass (no graph) finds, per tile, how many Gaussians any of
  its pixels visits before stopping (``need``); Gaussians beyond it have exactly zero weight and
  zero gradient, so the differentiable pass sees only the first ``need`` per tile. That pass runs
  over chunks of tiles grouped by ``need`` and depth segments, each of at most ``max_pairs`` pairs,
  wrapped in ``torch.utils.checkpoint`` so the graph of one segment lives only while its backward
  runs: forward+backward memory is bounded by the same budget (plus the per-tile gathered
  Gaussian attributes, which are ``tile_size²`` times smaller). Both passes use the same slice
  boundaries, so the stop decisions are bit-identical between them.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.utils.checkpoint import checkpoint as _checkpoint

__all__ = ["composite_slice", "rasterize_to_pixels"]

# Packed per-Gaussian attribute layout: [mx, my, a, b, c, opacity, f_0 .. f_{D-1}].
_NPACK = 6


def composite_slice(
    T: Tensor,
    alive: Tensor,
    gauss: Tensor,
    px: Tensor,
    py: Tensor,
    *,
    alpha_max: float = 0.999,
    alpha_min: float = 1.0 / 255.0,
    t_min: float = 1e-4,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """One depth slice of the exact compositing rule for a batch of tiles.

    Args:
        T: ``[A, P]`` transmittance before the slice (P = ts² pixels, row-major in the tile).
        alive: ``[A, P]`` bool, pixel has not stopped (and lies inside the image).
        gauss: ``[A, S, 6 + D]`` packed ``(mx, my, a, b, c, opacity, features...)`` of the slice's
            Gaussians in depth order; padding rows have opacity 0.
        px: ``[A, ts]`` pixel-centre x of the tile's columns; py: ``[A, ts]`` of its rows.

    Returns:
        ``dC [A, P, D]`` colour added, ``T_new [A, P]`` last accepted transmittance,
        ``alive_new [A, P]`` and ``n_acc [A, P]`` (Gaussians of the slice before the stop).

    Example:
        >>> import torch
        >>> g = torch.tensor([[[0.5, 0.5, 1.0, 0.0, 1.0, 0.5, 1.0]]])  # one Gaussian, centre pixel
        >>> dC, T, alive, n = composite_slice(torch.ones(1, 1), torch.ones(1, 1, dtype=torch.bool),
        ...                                   g, torch.tensor([[0.5]]), torch.tensor([[0.5]]))
        >>> dC.flatten().tolist(), T.flatten().tolist()
        ([0.5], [0.5])
    """
    a_, s_ = gauss.shape[:2]
    ts = px.shape[-1]
    dx = gauss[..., 0, None] - px[:, None, :]  # [A, S, ts]
    dy = gauss[..., 1, None] - py[:, None, :]
    sx = 0.5 * gauss[..., 2, None] * dx * dx
    sy = 0.5 * gauss[..., 4, None] * dy * dy
    bdx = gauss[..., 3, None] * dx
    # σ[a, s, row, col] from separable row/column terms: 3 full-size ops instead of ~8.
    sigma = torch.addcmul(sy[..., :, None], dy[..., :, None], bdx[..., None, :]) + sx[..., None, :]
    sigma = sigma.reshape(a_, s_, ts * ts)
    alpha = torch.clamp(gauss[..., 5, None] * torch.exp(-sigma), max=alpha_max)
    keep = (sigma >= 0) & (alpha >= alpha_min)
    alpha = torch.where(keep, alpha, torch.zeros((), dtype=alpha.dtype, device=alpha.device))
    t_incl = T[:, None, :] * torch.cumprod(1.0 - alpha, dim=1)
    mask = (t_incl.detach() > t_min) & alive[:, None, :]
    t_excl = torch.cat([T[:, None, :], t_incl[:, :-1]], dim=1)
    w = torch.where(mask, alpha * t_excl, torch.zeros((), dtype=alpha.dtype, device=alpha.device))
    d_c = torch.bmm(w.transpose(1, 2), gauss[..., _NPACK:])  # [A, P, D]
    n_acc = mask.sum(1)
    t_last = t_incl.gather(1, (n_acc - 1).clamp(min=0)[:, None, :]).squeeze(1)
    t_new = torch.where(n_acc > 0, t_last, T)
    return d_c, t_new, mask[:, -1, :], n_acc


def _segment(
    C: Tensor, T: Tensor, alive: Tensor, gauss: Tensor, px: Tensor, py: Tensor,
    slice_size: int, alpha_max: float, alpha_min: float, t_min: float,
) -> tuple[Tensor, Tensor, Tensor]:
    for k0 in range(0, gauss.shape[1], slice_size):
        d_c, T, alive, _ = composite_slice(
            T, alive, gauss[:, k0 : k0 + slice_size], px, py,
            alpha_max=alpha_max, alpha_min=alpha_min, t_min=t_min,
        )
        C = C + d_c
    return C, T, alive


def _tile_pixels(
    tiles: Tensor, tile_w: int, tile_h: int, ts: int, width: int, height: int, dtype: torch.dtype
) -> tuple[Tensor, Tensor, Tensor]:
    """Pixel-centre coordinates ``[A, ts]`` (x, y) and in-image mask ``[A, ts²]`` of flat tile ids."""
    local = tiles % (tile_w * tile_h)
    tx, ty = local % tile_w, local // tile_w
    ar = torch.arange(ts, device=tiles.device)
    cols = tx[:, None] * ts + ar
    rows = ty[:, None] * ts + ar
    inside = (rows[:, :, None] < height) & (cols[:, None, :] < width)
    return cols.to(dtype) + 0.5, rows.to(dtype) + 0.5, inside.reshape(-1, ts * ts)


def _scan_inference(
    packed: Tensor, fid: Tensor, starts: Tensor, counts: Tensor, px: Tensor, py: Tensor,
    inside: Tensor, slice_size: int, max_pairs: int, consts: dict, with_colors: bool,
) -> tuple[Tensor | None, Tensor, Tensor, int]:
    """Early-exit scan of tiles; returns colours, final T, ``need`` per tile and pairs evaluated."""
    n_act, p_ = inside.shape
    d_ = packed.shape[1] - _NPACK
    pad = fid.numel() - 1
    out_c = packed.new_zeros(n_act, p_, d_) if with_colors else None
    out_t = packed.new_ones(n_act, p_)
    need = torch.zeros(n_act, dtype=torch.long, device=packed.device)
    pairs = 0
    group = max(1, max_pairs // (slice_size * p_))
    ar = torch.arange(slice_size, device=packed.device)
    for g0 in range(0, n_act, group):
        pos = torch.arange(g0, min(g0 + group, n_act), device=packed.device)
        st, cnt = starts[pos], counts[pos]
        T = packed.new_ones(pos.numel(), p_)
        alive = inside[pos].clone()
        C = packed.new_zeros(pos.numel(), p_, d_) if with_colors else None
        gx, gy = px[pos], py[pos]
        nd = torch.zeros(pos.numel(), dtype=torch.long, device=packed.device)
        k0 = 0
        while pos.numel() > 0:
            k = k0 + ar
            idx = torch.where(k < cnt[:, None], st[:, None] + k, pad)
            gauss = packed[fid[idx]]
            if not with_colors:
                gauss = gauss[..., :_NPACK + 1]  # one dummy channel keeps shapes valid
            d_c, T, alive, n_acc = composite_slice(T, alive, gauss, gx, gy, **consts)
            pairs += gauss.shape[0] * gauss.shape[1] * p_
            if with_colors:
                C += d_c
            nd = torch.maximum(nd, k0 + n_acc.amax(1))
            k0 += slice_size
            done = ~alive.any(1) | (cnt <= k0)
            if bool(done.any()):
                fin = pos[done]
                if with_colors:
                    out_c[fin] = C[done]
                out_t[fin] = T[done]
                need[fin] = torch.minimum(nd[done], cnt[done])
                keep = ~done
                pos, st, cnt, T, alive, gx, gy, nd = (
                    pos[keep], st[keep], cnt[keep], T[keep], alive[keep], gx[keep], gy[keep], nd[keep]
                )
                if with_colors:
                    C = C[keep]
    return out_c, out_t, need, pairs


def rasterize_to_pixels(
    means2d: Tensor,
    conics: Tensor,
    colors: Tensor,
    opacities: Tensor,
    image_width: int,
    image_height: int,
    tile_size: int,
    isect_offsets: Tensor,
    flatten_ids: Tensor,
    *,
    backgrounds: Tensor | None = None,
    alpha_max: float = 0.999,
    alpha_min: float = 1.0 / 255.0,
    t_min: float = 1e-4,
    max_pairs: int = 1 << 22,
    slice_size: int = 32,
    checkpoint: bool = True,
    stats: dict | None = None,
) -> tuple[Tensor, Tensor]:
    """Composite sorted, binned Gaussians into images with the exact per-pixel rule.

    Args:
        means2d: ``[C, N, 2]`` pixel means. conics: ``[C, N, 3]`` (a, b, c) of Σ2D⁻¹.
        colors: ``[C, N, D]`` features. opacities: ``[C, N]`` (including compensation).
        isect_offsets: ``[C, tile_height, tile_width]`` from
            :func:`~dyn3d.render.binning.isect_offset_encode`; flatten_ids: ``[M]`` sorted indices
            into the flattened ``C * N`` Gaussians.
        backgrounds: ``[C, D]`` or None (= 0).
        max_pairs: memory budget in Gaussian-pixel pairs per block (see module docstring).
        slice_size: depth-slice length of the scan (also the early-exit granularity).
        checkpoint: recompute each block in backward instead of storing its graph.
        stats: optional dict filled with ``pairs_evaluated`` and ``pairs_differentiable``.

    Returns:
        ``render_colors [C, H, W, D]`` and ``render_alphas [C, H, W, 1]``.

    Example:
        >>> import torch
        >>> img, alpha = rasterize_to_pixels(
        ...     torch.tensor([[[8.0, 8.0]]]), torch.tensor([[[0.1, 0.0, 0.1]]]),
        ...     torch.ones(1, 1, 3), torch.tensor([[0.5]]), 16, 16, 16,
        ...     torch.zeros(1, 1, 1, dtype=torch.int32), torch.zeros(1, dtype=torch.int32))
        >>> img.shape, round(alpha.max().item(), 4)
        (torch.Size([1, 16, 16, 3]), 0.4877)
    """
    if means2d.dim() != 3 or means2d.shape[-1] != 2:
        raise ValueError(f"means2d: expected [C, N, 2], got {tuple(means2d.shape)}")
    n_cam, n = means2d.shape[:2]
    if conics.shape != (n_cam, n, 3) or opacities.shape != (n_cam, n) or colors.shape[:2] != (n_cam, n):
        raise ValueError(f"conics {tuple(conics.shape)}, opacities {tuple(opacities.shape)}, colors "
                         f"{tuple(colors.shape)} must match means2d {tuple(means2d.shape)}")
    if not 0 < alpha_min < alpha_max < 1:
        raise ValueError(f"need 0 < alpha_min < alpha_max < 1, got {alpha_min}, {alpha_max}")
    tile_h, tile_w = isect_offsets.shape[1:]
    d_ = colors.shape[-1]
    ts, p_ = tile_size, tile_size * tile_size
    dtype, device = means2d.dtype, means2d.device
    n_tiles = n_cam * tile_h * tile_w
    m_ = flatten_ids.numel()
    offsets = isect_offsets.reshape(-1).long()
    ends = torch.cat([offsets[1:], offsets.new_full((1,), m_)])
    counts = ends - offsets
    tiles = torch.nonzero(counts > 0).flatten()
    packed = torch.cat([means2d, conics, opacities[..., None], colors.to(dtype)], -1)
    packed = packed.reshape(n_cam * n, _NPACK + d_)
    packed = torch.cat([packed, packed.new_zeros(1, packed.shape[1])])  # padding row, opacity 0
    fid = torch.cat([flatten_ids.long(), flatten_ids.new_full((1,), n_cam * n).long()])
    px, py, inside = _tile_pixels(tiles, tile_w, tile_h, ts, image_width, image_height, dtype)
    consts = dict(alpha_max=alpha_max, alpha_min=alpha_min, t_min=t_min)
    needs_grad = torch.is_grad_enabled() and packed.requires_grad
    st, cnt = offsets[tiles], counts[tiles]

    with torch.no_grad():
        c_t, t_t, need, pairs = _scan_inference(
            packed.detach(), fid, st, cnt, px, py, inside, slice_size, max_pairs, consts,
            with_colors=not needs_grad,
        )
    pairs_grad = 0
    if needs_grad:
        order = torch.argsort(need, descending=True)
        need_sorted = need[order].tolist()
        kseg = max(slice_size, (max_pairs // p_) // slice_size * slice_size)
        chunks: list[tuple[Tensor, int]] = []
        i = 0
        while i < len(need_sorted):
            kc = -(-max(need_sorted[i], 1) // slice_size) * slice_size
            tc = max(1, max_pairs // (p_ * min(kc, kseg)))
            chunks.append((order[i : i + tc], kc))
            i += tc
        idx_all = []
        for sel, kc in chunks:
            k = torch.arange(kc, device=device)
            idx_all.append(torch.where(k < need[sel, None], st[sel, None] + k, m_).reshape(-1))
        gathered = packed[fid[torch.cat(idx_all)]] if idx_all else packed[:0]
        parts = torch.split(gathered, [sel.numel() * kc for sel, kc in chunks])
        outs_c, outs_t = [], []
        for (sel, kc), part in zip(chunks, parts):
            gauss = part.reshape(sel.numel(), kc, -1)
            C = packed.new_zeros(sel.numel(), p_, d_)
            T = packed.new_ones(sel.numel(), p_)
            alive = inside[sel]
            for s0 in range(0, kc, kseg):
                args = (C, T, alive, gauss[:, s0 : s0 + kseg], px[sel], py[sel], slice_size,
                        alpha_max, alpha_min, t_min)
                if checkpoint:
                    C, T, alive = _checkpoint(_segment, *args, use_reentrant=False)
                else:
                    C, T, alive = _segment(*args)
            pairs_grad += sel.numel() * kc * p_
            outs_c.append(C)
            outs_t.append(T)
        sel_all = torch.cat([sel for sel, _ in chunks]) if chunks else order
        tiles_out = tiles[sel_all]
        c_t = torch.cat(outs_c) if outs_c else packed.new_zeros(0, p_, d_)
        t_t = torch.cat(outs_t) if outs_t else packed.new_ones(0, p_)
    else:
        tiles_out = tiles
    full_c = packed.new_zeros(n_tiles, p_, d_).index_copy(0, tiles_out, c_t)
    full_t = packed.new_ones(n_tiles, p_).index_copy(0, tiles_out, t_t)
    img = full_c.reshape(n_cam, tile_h, tile_w, ts, ts, d_).permute(0, 1, 3, 2, 4, 5)
    img = img.reshape(n_cam, tile_h * ts, tile_w * ts, d_)[:, :image_height, :image_width]
    trans = full_t.reshape(n_cam, tile_h, tile_w, ts, ts).permute(0, 1, 3, 2, 4)
    trans = trans.reshape(n_cam, tile_h * ts, tile_w * ts)[:, :image_height, :image_width, None]
    if backgrounds is not None:
        if backgrounds.shape != (n_cam, d_):
            raise ValueError(f"backgrounds: expected [{n_cam}, {d_}], got {tuple(backgrounds.shape)}")
        img = img + trans * backgrounds[:, None, None, :].to(dtype)
    if stats is not None:
        stats["pairs_evaluated"] = pairs
        stats["pairs_differentiable"] = pairs_grad
        stats["n_tiles_nonempty"] = int(tiles.numel())
    return img, 1.0 - trans
