"""Front-to-back alpha compositing as a per-tile padded scan (spec §10.3-§11).

For one pixel, Gaussians are visited in ascending depth with T = 1, C = 0:
σ = ½(a·Δx² + c·Δy²) + b·Δx·Δy with Δ = μ2D − (j + ½, i + ½); skip if σ < 0 (vacuous for the
positive-definite conics that reach the compositor, see :func:`composite_slice`);
α = min(alpha_max, o·exp(−σ)); skip if α < alpha_min; T_next = T·(1 − α); stop **without adding**
if T_next ≤ t_min; else C += f·α·T, T = T_next. Output colour C + T·background, alpha 1 − T.

The vectorised form (§10.4) evaluates this exactly on ``[tiles, K, pixels]`` blocks: skipped
entries get α = 0 (a factor of exactly 1), the scan runs inside each tile only (no global-cumsum
drift, §11.2), and the stop becomes a prefix mask treated as a constant for autograd.

Memory is bounded by ``max_pairs`` (Gaussian-pixel pairs held at once):

* **Inference** (no input needs a gradient): tiles are processed in groups of
  ``max_pairs // (slice_size · tile_size²)`` tiles and each tile's depth list in slices of
  ``slice_size``; T is carried between slices (0 once a pixel stopped) and a tile leaves the
  loop as soon as all its pixels stopped (early exit). Peak ≈ 10 temporaries × 4 B × max_pairs.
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
import torch.nn.functional as F
from torch import Tensor
from torch.utils.checkpoint import checkpoint as _checkpoint

__all__ = ["composite_slice", "rasterize_to_pixels", "scan_threads"]

# Packed per-Gaussian attribute layout: [mx, my, a, b, c, opacity, f_0 .. f_{D-1}, 1].
_NPACK = 6


class _AbsTap(torch.autograd.Function):
    """Identity on ``log α [A, S, P]`` whose backward also returns Σ_pixels |∂L/∂μ2D| (AbsGS).

    μ2D enters a pixel's α only through σ, so the pixel's share of ∂L/∂μx is
    G_p · (−(a·Δx_p + b·Δy_p)) with G_p = ∂L/∂log α_p (and ∂L/∂μy likewise with c, b). Autograd
    sums these signed shares; gsplat's ``absgrad`` sums their absolute values instead, which this
    function hands to the zero-valued ``probe`` columns of the packed rows.
    """

    @staticmethod
    def forward(ctx, log_alpha, probe_x, probe_y, dx, dy, a, b, c):  # type: ignore[override]
        ctx.save_for_backward(dx, dy, a, b, c)
        return log_alpha.clone()

    @staticmethod
    def backward(ctx, grad):  # type: ignore[override]
        dx, dy, a, b, c = ctx.saved_tensors  # dx: [A, S, ts] per column, dy per row; a, b, c: [A, S]
        ts = dx.shape[-1]
        g = grad.reshape(*grad.shape[:2], ts, ts)  # [A, S, rows, cols]
        dxp, dyp = dx[..., None, :], dy[..., :, None]
        gx = (g * (a[..., None, None] * dxp + b[..., None, None] * dyp)).abs().sum((-1, -2))
        gy = (g * (c[..., None, None] * dyp + b[..., None, None] * dxp)).abs().sum((-1, -2))
        return grad, gx, gy, None, None, None, None, None


def _below(x: float, dtype: torch.dtype) -> float:
    """Largest ``dtype`` value below ``x``: ``threshold(α, _below(m))`` keeps exactly α ≥ m."""
    t = torch.tensor(x, dtype=dtype)
    return float(torch.nextafter(t, torch.zeros((), dtype=dtype)))


def composite_slice(
    T: Tensor,
    gauss: Tensor,
    px: Tensor,
    py: Tensor,
    *,
    alpha_max: float = 0.999,
    alpha_min: float = 1.0 / 255.0,
    t_min: float = 1e-4,
    with_colors: bool = True,
    need_any: bool = False,
    absgrad: bool = False,
) -> tuple[Tensor | None, Tensor, Tensor, Tensor | None]:
    """One depth slice of the exact compositing rule for a batch of tiles.

    Transmittance of a pixel that has stopped is carried as exactly 0, so its ``T·∏(1 − α)`` can
    never pass the ``> t_min`` test again and it needs no separate flag. The σ < 0 skip of the
    rule is vacuous here: every conic that survives culling is positive definite (det > 0 and
    Σ₁₁ ≥ eps2d), so σ ≥ 0 in exact arithmetic; a rounding-level negative σ (cancellation along
    the major axis of a thin splat) is treated as the ≈ 0 it is, as the float64 oracle does. ``log α = log o − σ`` is
    evaluated as one broadcast sum of per-row and per-column terms (σ is separable up to the
    cross term), and the exclusive and inclusive transmittances come from one cumprod.

    Args:
        T: ``[A, P]`` transmittance before the slice (P = ts² pixels, row-major in the tile); 0 for
            stopped pixels and pixels outside the image.
        gauss: ``[A, S, 7 + D]`` packed ``(mx, my, a, b, c, opacity, features..., 1)`` of the
            slice's Gaussians in depth order (the trailing 1 accumulates Σ weights); padding rows
            have opacity 0.
        px: ``[A, ts]`` pixel-centre x of the tile's columns; py: ``[A, ts]`` of its rows.
        with_colors: compute ``dC`` and ``T_final`` (False: only the scan state).
        need_any: also return which (tile, slice position) any pixel accepted.
        absgrad: ``gauss`` carries two zero probe columns after the opacity
            (``mx, my, a, b, c, o, probe_x, probe_y, f..., 1``) that receive Σ_pixels |∂L/∂μ2D|.

    Returns:
        ``dC [A, P, D]`` colour added (or None), ``T_scan [A, P]`` transmittance to carry (0 once
        stopped), ``T_final [A, P]`` last accepted transmittance (or None) and
        ``accepted_any [A, S]`` (or None).

    Example:
        >>> import torch
        >>> g = torch.tensor([[[0.5, 0.5, 1.0, 0.0, 1.0, 0.5, 1.0, 1.0]]])  # one Gaussian, centre pixel
        >>> dC, T, T_final, _ = composite_slice(torch.ones(1, 1), g, torch.tensor([[0.5]]), torch.tensor([[0.5]]))
        >>> dC.flatten().tolist(), T.flatten().tolist()
        ([0.5], [0.5])
    """
    a_, s_ = gauss.shape[:2]
    ts = px.shape[-1]
    p_ = ts * ts
    inplace = not (torch.is_grad_enabled() and (gauss.requires_grad or T.requires_grad))
    log_o = torch.log(gauss[..., 5, None].clamp(min=1e-30))  # [A, S, 1]; padding: α ≈ 0
    dx = gauss[..., 0, None] - px[:, None, :]  # [A, S, ts]
    dy = gauss[..., 1, None] - py[:, None, :]
    row = log_o - 0.5 * gauss[..., 4, None] * dy * dy  # log o − ½c·Δy²
    col = -0.5 * gauss[..., 2, None] * dx * dx  # −½a·Δx²
    cross = -gauss[..., 3, None] * dx  # −b·Δx
    log_alpha = torch.addcmul(row[..., :, None], dy[..., :, None], cross[..., None, :])
    log_alpha = (log_alpha.add_(col[..., None, :]) if inplace else log_alpha + col[..., None, :])
    log_alpha = log_alpha.reshape(a_, s_, p_)
    fs = _NPACK + 2 if absgrad else _NPACK  # first feature column
    if absgrad and not inplace:
        log_alpha = _AbsTap.apply(log_alpha, gauss[..., 6], gauss[..., 7], dx.detach(), dy.detach(),
                                  gauss[..., 2].detach(), gauss[..., 3].detach(), gauss[..., 4].detach())
    clamp_max = float(gauss[..., 5].detach().max()) > alpha_max  # α ≤ o, so usually a no-op
    if inplace:
        alpha = F.threshold_(log_alpha.exp_(), _below(alpha_min, log_alpha.dtype), 0.0)
        if clamp_max:
            alpha.clamp_(max=alpha_max)
        ext = alpha.new_empty(a_, s_ + 1, p_)
        ext[:, 0] = 1
        torch.sub(torch.ones((), dtype=alpha.dtype, device=alpha.device), alpha, out=ext[:, 1:])
        trans = torch.cumprod(ext, dim=1).mul_(T[:, None, :])
    else:
        alpha = F.threshold(torch.exp(log_alpha), _below(alpha_min, log_alpha.dtype), 0.0)
        if clamp_max:
            alpha = torch.clamp(alpha, max=alpha_max)
        ext = torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha], dim=1)
        trans = torch.cumprod(ext, dim=1) * T[:, None, :]
    t_excl, t_incl = trans[:, :-1], trans[:, 1:]
    mask = t_incl.detach() > t_min
    t_last = t_incl[:, -1]
    alive = mask[:, -1]
    t_scan = torch.where(alive, t_last, torch.zeros((), dtype=T.dtype, device=T.device))
    accepted_any = mask.any(2) if need_any else None
    if not with_colors:
        return None, t_scan, None, accepted_any
    w = alpha.mul_(t_excl).mul_(mask) if inplace else alpha * t_excl * mask
    acc = torch.bmm(w.transpose(1, 2), gauss[..., fs:])  # [A, P, D + 1]
    t_final = torch.where(alive, t_last, T - acc[..., -1])
    return acc[..., :-1], t_scan, t_final, accepted_any


def _segment(
    C: Tensor, T: Tensor, T_final: Tensor, gauss: Tensor, px: Tensor, py: Tensor,
    slice_size: int, alpha_max: float, alpha_min: float, t_min: float, absgrad: bool = False,
) -> tuple[Tensor, Tensor, Tensor]:
    for k0 in range(0, gauss.shape[1], slice_size):
        d_c, t_scan, t_fin, _ = composite_slice(
            T, gauss[:, k0 : k0 + slice_size], px, py,
            alpha_max=alpha_max, alpha_min=alpha_min, t_min=t_min, absgrad=absgrad,
        )
        C = C + d_c
        # pixels alive before the slice take its final T; stopped ones keep theirs
        T_final = torch.where(T.detach() > 0, t_fin, T_final)
        T = t_scan
    return C, T, T_final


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


def _scan_group(
    pos: Tensor, packed: Tensor, fid: Tensor, starts: Tensor, counts: Tensor, px: Tensor, py: Tensor,
    inside: Tensor, slice_size: int, consts: dict, with_colors: bool,
) -> tuple[list[tuple[Tensor, Tensor | None, Tensor, Tensor]], int]:
    """Early-exit scan of one group of tiles (positions ``pos``): ``[(finished positions, C, T_final,
    need)]`` in the order they finished, and the pairs evaluated. ``fid`` maps sorted intersections
    (and the padding entry, last) to rows of ``packed``; each slice gathers only its own rows."""
    p_ = inside.shape[1]
    d_ = packed.shape[1] - _NPACK - 1
    pad = fid.shape[0] - 1
    device = packed.device
    ar = torch.arange(slice_size, device=device)
    ar1 = ar + 1
    st, cnt = starts[pos], counts[pos]
    T = inside[pos].to(packed.dtype)  # 1 inside the image, 0 (= stopped) outside
    T_fin = packed.new_ones(pos.numel(), p_)
    C = packed.new_zeros(pos.numel(), p_, d_) if with_colors else None
    gx, gy = px[pos], py[pos]
    nd = torch.zeros(pos.numel(), dtype=torch.long, device=device)
    done_parts: list[tuple[Tensor, Tensor | None, Tensor, Tensor]] = []
    pairs = 0
    k0 = 0
    while pos.numel() > 0:
        k = k0 + ar
        idx = torch.where(k < cnt[:, None], st[:, None] + k, pad)
        gauss = packed[fid[idx]]
        d_c, t_scan, t_fin, acc_any = composite_slice(
            T, gauss, gx, gy, with_colors=with_colors, need_any=not with_colors, **consts)
        pairs += gauss.shape[0] * gauss.shape[1] * p_
        if with_colors:
            C += d_c
            T_fin = torch.where(T > 0, t_fin, T_fin)
        else:  # first pass of the training path: only the per-tile depth actually used
            nd = torch.maximum(nd, k0 + (acc_any * ar1).amax(1))
        T = t_scan
        k0 += slice_size
        done = (T.amax(1) <= 0) | (cnt <= k0)
        if bool(done.any()):
            done_parts.append((pos[done], C[done] if with_colors else None, T_fin[done],
                               torch.minimum(nd[done], cnt[done])))
            keep = ~done
            pos, st, cnt, T, T_fin, gx, gy, nd = (
                pos[keep], st[keep], cnt[keep], T[keep], T_fin[keep], gx[keep], gy[keep], nd[keep]
            )
            if with_colors:
                C = C[keep]
    return done_parts, pairs


def scan_threads(n_groups: int) -> int:
    """Threads the inference scan spreads its tile groups over: torch's intra-op thread budget
    (``torch.get_num_threads()``) on the CPU, at most one per group.

    Example:
        >>> import torch
        >>> scan_threads(1), scan_threads(10) == min(10, torch.get_num_threads())
        (1, True)
    """
    return max(1, min(n_groups, torch.get_num_threads()))


def _scan_inference(
    packed: Tensor, fid: Tensor, starts: Tensor, counts: Tensor, px: Tensor, py: Tensor,
    inside: Tensor, slice_size: int, max_pairs: int, consts: dict, with_colors: bool,
) -> tuple[Tensor | None, Tensor, Tensor, int]:
    """Early-exit scan of tiles; returns colours, final T, ``need`` per tile and pairs evaluated.

    ``packed`` holds one attribute row per Gaussian and the padding row last; ``fid`` lists the
    rows in sorted-intersection order, then the padding row. Gathering per slice instead of for all
    intersections at once keeps ``[intersections, attributes]`` out of memory (1.4 GB at 1M
    Gaussians and 1752×1136). Tiles
    are scanned in groups of ``max_pairs // (slice_size · tile pixels)``. On the CPU with more than
    one intra-op thread the groups run side by side, one Python thread each with single-threaded
    kernels (torch releases the GIL inside them): the thousands of small operations of a scan
    scale far better that way than with intra-op threads, which synchronise at every operation.
    Every group runs the same operations either way, so the image is bit-identical.
    """
    n_act, p_ = inside.shape
    d_ = packed.shape[1] - _NPACK - 1
    device = packed.device
    out_c = packed.new_zeros(n_act, p_, d_) if with_colors else None
    out_t = packed.new_ones(n_act, p_)
    need = torch.zeros(n_act, dtype=torch.long, device=device)
    group = max(1, max_pairs // (slice_size * p_))
    groups = [torch.arange(g0, min(g0 + group, n_act), device=device) for g0 in range(0, n_act, group)]

    def run(pos: Tensor) -> tuple[list[tuple[Tensor, Tensor | None, Tensor, Tensor]], int]:
        return _scan_group(pos, packed, fid, starts, counts, px, py, inside, slice_size, consts, with_colors)

    threads = scan_threads(len(groups)) if device.type == "cpu" else 1
    if threads > 1:
        from concurrent.futures import ThreadPoolExecutor

        before = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="dyn3d-scan") as pool:
                results = list(pool.map(run, groups))
        finally:
            torch.set_num_threads(before)
    else:
        results = [run(pos) for pos in groups]
    pairs = 0
    for parts, n_pairs in results:
        pairs += n_pairs
        for fin, c_done, t_done, need_done in parts:
            if with_colors:
                out_c[fin] = c_done
            out_t[fin] = t_done
            need[fin] = need_done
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
    max_pairs: int = 1 << 20,
    slice_size: int = 32,
    checkpoint: bool = True,
    stats: dict | None = None,
    absgrad_probe: Tensor | None = None,
    backend: str = "auto",
) -> tuple[Tensor, Tensor]:
    """Composite sorted, binned Gaussians into images with the exact per-pixel rule.

    Args:
        means2d: ``[C, N, 2]`` pixel means. conics: ``[C, N, 3]`` (a, b, c) of Σ2D⁻¹.
        colors: ``[C, N, D]`` features. opacities: ``[C, N]`` (including compensation).
        isect_offsets: ``[C, tile_height, tile_width]`` from
            :func:`~dyn3d.render.tile_binning.isect_offset_encode`; flatten_ids: ``[M]`` sorted indices
            into the flattened ``C * N`` Gaussians.
        backgrounds: ``[C, D]`` or None (= 0).
        max_pairs: memory budget in Gaussian-pixel pairs per block (see module docstring).
        slice_size: depth-slice length of the scan (also the early-exit granularity).
        checkpoint: recompute each block in backward instead of storing its graph.
        stats: optional dict filled with ``pairs_evaluated`` and ``pairs_differentiable``.
        absgrad_probe: optional ``[C, N, 2]`` zeros with ``requires_grad``; after backward its
            ``.grad`` holds Σ over pixels of |∂L/∂means2d| per Gaussian (gsplat's ``absgrad``).
        backend: ``"auto"`` (default): the compiled compositor of
            :mod:`~dyn3d.render.composite_numba` when no input needs a gradient, the tensors are
            on the CPU and it is available, else the torch scan; ``"torch"``: always the torch
            scan; ``"numba"``: the compiled one (an error where it cannot run). Both give the same
            image to float32 round-off; ``max_pairs`` and ``slice_size`` only concern the scan.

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
    if backend not in ("auto", "torch", "numba"):
        raise ValueError(f"backend: expected 'auto', 'torch' or 'numba', got {backend!r}")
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
    consts = dict(alpha_max=alpha_max, alpha_min=alpha_min, t_min=t_min)
    needs_grad = torch.is_grad_enabled() and any(
        t.requires_grad for t in (means2d, conics, colors, opacities))
    st, cnt = offsets[tiles], counts[tiles]
    compiled = _use_compiled(backend, needs_grad, device)
    if compiled:
        from dyn3d.render.composite_numba import composite_tiles

        with torch.no_grad():
            out = composite_tiles(
                tiles, st, cnt, flatten_ids, means2d.reshape(-1, 2), conics.reshape(-1, 3),
                opacities.reshape(-1), colors.to(dtype).reshape(n_cam * n, d_), tile_w, tile_h, ts,
                image_width, image_height, **consts)
        if out is None:  # a binned conic that is not positive definite: the torch scan's rule
            if backend == "numba":
                raise ValueError("backend='numba' cannot run here: a binned conic is not positive definite "
                                 "(use backend='auto' or 'torch')")
            compiled = False
        else:
            c_t, t_t, pairs = out
    if not compiled:
        ones = torch.ones_like(opacities[..., None])
        packed = torch.cat([means2d, conics, opacities[..., None], colors.to(dtype), ones], -1)
        packed = packed.reshape(n_cam * n, _NPACK + d_ + 1)
        packed = torch.cat([packed, packed.new_zeros(1, packed.shape[1])])  # padding row, opacity 0
        fid = torch.cat([flatten_ids.long(), flatten_ids.new_full((1,), n_cam * n).long()])
        px, py, inside = _tile_pixels(tiles, tile_w, tile_h, ts, image_width, image_height, dtype)
        absgrad = absgrad_probe is not None and needs_grad
        if absgrad:
            if absgrad_probe.shape != (n_cam, n, 2):
                raise ValueError(f"absgrad_probe: expected [{n_cam}, {n}, 2], got {tuple(absgrad_probe.shape)}")
            probe = torch.cat([absgrad_probe.to(dtype).reshape(n_cam * n, 2), packed.new_zeros(1, 2)])
            packed_grad = torch.cat([packed[:, :_NPACK], probe, packed[:, _NPACK:]], 1)
        else:
            packed_grad = packed
        with torch.no_grad():
            # each slice gathers its rows through fid (sorted intersections, then the padding row)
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
        gathered = packed_grad[fid[torch.cat(idx_all)]] if idx_all else packed_grad[:0]
        parts = torch.split(gathered, [sel.numel() * kc for sel, kc in chunks])
        outs_c, outs_t = [], []
        for (sel, kc), part in zip(chunks, parts):
            gauss = part.reshape(sel.numel(), kc, -1)
            C = packed.new_zeros(sel.numel(), p_, d_)
            T = inside[sel].to(dtype)
            T_final = packed.new_ones(sel.numel(), p_)
            for s0 in range(0, kc, kseg):
                args = (C, T, T_final, gauss[:, s0 : s0 + kseg], px[sel], py[sel], slice_size,
                        alpha_max, alpha_min, t_min, absgrad)
                if checkpoint:
                    C, T, T_final = _checkpoint(_segment, *args, use_reentrant=False)
                else:
                    C, T, T_final = _segment(*args)
            pairs_grad += sel.numel() * kc * p_
            outs_c.append(C)
            outs_t.append(T_final)
        sel_all = torch.cat([sel for sel, _ in chunks]) if chunks else order
        tiles_out = tiles[sel_all]
        # empty views of `packed` keep an image without intersections attached to the graph
        c_t = torch.cat(outs_c) if outs_c else packed[:0, None, _NPACK:-1].expand(0, p_, d_)
        t_t = torch.cat(outs_t) if outs_t else packed[:0, None, 5].expand(0, p_)
    else:
        tiles_out = tiles
    full_c = torch.zeros(n_tiles, p_, d_, dtype=dtype, device=device).index_copy(0, tiles_out, c_t)
    full_t = torch.ones(n_tiles, p_, dtype=dtype, device=device).index_copy(0, tiles_out, t_t)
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
        stats["compositor"] = "numba" if compiled else "torch"
    return img, 1.0 - trans


def _use_compiled(backend: str, needs_grad: bool, device: torch.device) -> bool:
    """Whether :func:`rasterize_to_pixels` tries the compiled compositor (see its ``backend``)."""
    if backend == "torch":
        return False
    from dyn3d.render import composite_numba

    why = None
    if needs_grad:
        why = "an input needs a gradient"
    elif device.type != "cpu":
        why = f"the tensors are on {device}"
    elif not composite_numba.available():
        why = composite_numba.unavailable_reason()
    if why is not None and backend == "numba":
        raise ValueError(f"backend='numba' cannot run here: {why} (use backend='auto' or 'torch')")
    return why is None
