"""Compiled tile binning for the CPU: :func:`~dyn3d.render.tile_binning.isect_tiles` (sorted) and
:func:`~dyn3d.render.tile_binning.isect_offset_encode` in one pass, with the same outputs.

At 1M Gaussians and 1752×1136 the torch binning enumerates ~50 M candidate (Gaussian, tile) pairs
as tensors and sorts ~33 M 64-bit keys: about 10 s and most of the peak memory. Here each Gaussian
enumerates its kept tiles (the same rectangle rule and the same ellipse test, evaluated with the
same float operations in the same order) twice, the Gaussians taken in the order of one stable
sort of the N depths: once to count them per tile, once to write each id at its place in its
tile's run. That counting sort gives exactly the order of one stable sort of the keys
``image | tile | depth bits`` (M ≫ N entries are never compared, nor stored twice), so
``isect_ids``, ``flatten_ids``,
``tiles_per_gauss`` and ``isect_offsets`` are equal to the torch path's, element for element
(tests/test_render_composite_numba.py). The per-Gaussian quantities that need a logarithm are
computed by torch beforehand, so both paths see the same bits.

numba comes from :mod:`dyn3d.render.composite_numba`'s import (the same availability rules).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from dyn3d.render import composite_numba as _cn
from dyn3d.render.tile_binning import _SLACK_PX, _ellipse_extent

__all__ = ["gather_int32", "isect_tiles_compiled"]

_prange = _cn._prange


def _rect(m, r, ts, lim):  # pragma: no cover - compiled
    lo = int(np.floor(m / ts - r / ts))
    hi = int(np.ceil(m / ts + r / ts))
    return min(max(lo, 0), lim), min(max(hi, 0), lim)


def _centres(t, ts, size, clip):  # pragma: no cover - compiled
    # first and last pixel centre of tile t along one axis (the last clipped to the image), as
    # tile_binning._tile_reaches_ellipse computes them
    half = np.float32(0.5)
    first = np.float32(t * ts) + half
    last = first + np.float32(ts - 1)
    if clip:
        last = min(last, np.float32(size) - half)
    return first, last


def _side(a, b, two_al, det, dy, sign):  # pragma: no cover - compiled
    # tile_binning._tile_reaches_ellipse's right(dy) (sign +1) / left(dy) (sign −1), op for op
    return (-b * dy + sign * np.float32(np.sqrt(max(two_al - det * dy * dy, np.float32(0.0))))) / a


def _walk(means2d, radii, conics, ext, ts, tile_w, tile_h, img_w, img_h, clip, cull, n_per_img, by_depth,
          n_chunks, write, counts, hist, out_ids):  # pragma: no cover - compiled
    # Each Gaussian's kept tiles, row-major over its rectangle, the Gaussians taken in (depth, index)
    # order and cut into n_chunks runs of that order. write=False counts them into `counts` and
    # into hist[chunk, tile]; write=True (hist now each chunk's next position in each tile's run)
    # scatters the Gaussian ids. A tile's run thus comes out sorted by depth, ties by index: the
    # order of one stable sort of the keys image | tile | depth, whatever the number of chunks.
    # The ellipse test is the torch one, split as its float operations allow: per Gaussian (ext:
    # dxm, rady, 2aL, det, from torch), per tile row (the extent), per tile (two comparisons).
    # means2d, radii, conics and ext come already in depth order (row j is Gaussian by_depth[j]), so
    # both walks read them front to back instead of missing the cache on every Gaussian.
    per_img = tile_w * tile_h
    slack = np.float32(_SLACK_PX)
    n_all = by_depth.shape[0]
    step = (n_all + n_chunks - 1) // n_chunks
    for ch in _prange(n_chunks):
        for j in range(ch * step, min(n_all, (ch + 1) * step)):
            g = by_depth[j]
            if radii[j, 0] <= 0 or radii[j, 1] <= 0:
                if not write:
                    counts[g] = 0
                continue
            mx = means2d[j, 0]
            my = means2d[j, 1]
            x_lo, x_hi = _rect(mx, np.float32(radii[j, 0]), np.float32(ts), tile_w)
            y_lo, y_hi = _rect(my, np.float32(radii[j, 1]), np.float32(ts), tile_h)
            base = (g // n_per_img) * per_img
            a = conics[j, 0]
            b = conics[j, 1]
            dxm = ext[j, 0]
            rady = ext[j, 1]
            two_al = ext[j, 2]
            det = ext[j, 3]
            test = cull and a > 0 and det > 0  # otherwise every tile is kept, as the torch test does
            tip = -b * dxm / conics[j, 2] if test else np.float32(0.0)
            hi = lo = np.float32(0.0)
            k = 0
            for ty in range(y_lo, y_hi):
                if test:
                    y0, y1 = _centres(ty, ts, img_h, clip)
                    yl = max(y0 - my, -rady)
                    yh = min(y1 - my, rady)
                    if not yl <= yh:
                        continue
                    hi = _side(a, b, two_al, det, min(max(tip, yl), yh), np.float32(1.0)) + slack
                    lo = _side(a, b, two_al, det, min(max(-tip, yl), yh), np.float32(-1.0)) - slack
                for tx in range(x_lo, x_hi):
                    if test:
                        x0, x1 = _centres(tx, ts, img_w, clip)
                        if not (x0 - mx <= hi and x1 - mx >= lo):
                            continue
                    t = base + ty * tile_w + tx
                    if write:
                        p = hist[ch, t]
                        out_ids[p] = g
                        hist[ch, t] = p + 1
                    else:
                        hist[ch, t] += 1
                    k += 1
            if not write:
                counts[g] = k


def _keys(offsets, n_total, ids, depth_bits, per_img, tile_bits, out_keys):  # pragma: no cover - compiled
    # the 64-bit keys tile by tile, from the sorted ids (the scatter moves 4 bytes per entry, not 12)
    n_tiles = offsets.shape[0]
    for t in _prange(n_tiles):
        high = ((t // per_img) << (32 + tile_bits)) | ((t % per_img) << 32)
        end = offsets[t + 1] if t + 1 < n_tiles else n_total
        for p in range(offsets[t], end):
            out_keys[p] = high | np.int64(depth_bits[ids[p]])


def _rows_in_order(order, m2, rad, con, ext, m2_o, rad_o, con_o, ext_o):  # pragma: no cover - compiled
    for j in _prange(order.shape[0]):
        g = order[j]
        m2_o[j, 0] = m2[g, 0]
        m2_o[j, 1] = m2[g, 1]
        rad_o[j, 0] = rad[g, 0]
        rad_o[j, 1] = rad[g, 1]
        for c in range(3):
            con_o[j, c] = con[g, c]
        for c in range(4):
            ext_o[j, c] = ext[g, c]


def _gather(table, ids, out):  # pragma: no cover - compiled
    for i in _prange(ids.shape[0]):
        out[i] = table[ids[i]]


if _cn._nb is not None:
    # compiled here, at import, not on first use: two build workers rendering at once must not both
    # wrap the helpers (a lazy initialiser raced exactly so); numba compiles them on first call
    _jit = _cn._nb.njit(cache=True, nogil=True, inline="always")
    _rect, _side, _centres = _jit(_rect), _jit(_side), _jit(_centres)
    _KERNELS = tuple(_cn.compile_pair(f) for f in (_walk, _keys, _gather, _rows_in_order))  # (parallel, serial)
else:  # pragma: no cover - only without numba
    _KERNELS = None


@torch.no_grad()
def isect_tiles_compiled(
    means2d: Tensor, radii: Tensor, depths: Tensor, tile_size: int, tile_width: int, tile_height: int, *,
    conics: Tensor | None = None, opacities: Tensor | None = None, alpha_min: float = 1.0 / 255.0,
    image_size: tuple[int, int] | None = None,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Sorted intersections and per-tile offsets, as ``isect_tiles(..., sort=True)`` followed by
    ``isect_offset_encode``.

    Args: as :func:`~dyn3d.render.tile_binning.isect_tiles` (float32 ``means2d`` on the CPU).

    Returns:
        ``tiles_per_gauss [C, N]`` int32, ``isect_ids [M]`` int64, ``flatten_ids [M]`` int32 and
        ``isect_offsets [C, tile_height, tile_width]`` int32.

    Example:
        >>> import torch
        >>> if _cn.available():
        ...     t, ids, fl, off = isect_tiles_compiled(torch.tensor([[[16.0, 8.0]]]), torch.tensor([[[2, 2]]]),
        ...                                           torch.tensor([[1.0]]), 16, 2, 1)
        ...     print(t.tolist(), (ids >> 32).tolist(), fl.tolist(), off.tolist())
        ... else:
        ...     print([[2]], [0, 1], [0, 0], [[[0, 1]]])
        [[2]] [0, 1] [0, 0] [[[0, 1]]]
    """
    if not _cn.available():
        raise RuntimeError(f"compiled binning unavailable: {_cn.unavailable_reason()}")
    if means2d.dtype != torch.float32 or means2d.device.type != "cpu":
        raise ValueError(f"isect_tiles_compiled takes float32 CPU means2d, got {means2d.dtype} on {means2d.device}")
    n_img, n = means2d.shape[:2]
    if radii.shape != (n_img, n, 2) or depths.shape != (n_img, n):
        raise ValueError(f"radii {tuple(radii.shape)} / depths {tuple(depths.shape)} do not match "
                         f"means2d {tuple(means2d.shape)}")
    tile_bits = (tile_width * tile_height).bit_length()
    if n_img.bit_length() + tile_bits + 32 > 63:
        raise ValueError(f"too many images/tiles for 64-bit keys: {n_img} images, "
                         f"{tile_width * tile_height} tiles")
    with _cn.numba_threads() as threads:
        walk_k, keys_k, _, rows_k = (k[0 if threads > 1 else 1] for k in _KERNELS)
        cull = conics is not None and opacities is not None
        m2 = means2d.detach().reshape(-1, 2).contiguous().numpy()
        rad = radii.detach().reshape(-1, 2).to(torch.int32).contiguous().numpy()
        if cull:
            con_t = conics.detach().reshape(-1, 3).to(torch.float32)
            op = opacities.detach().reshape(-1).to(torch.float32)
            dxm, rady, two_al, det = _ellipse_extent(*con_t.unbind(-1), op, alpha_min)  # torch's ops, as its test
            ext = torch.stack([dxm, rady, two_al, det], -1).contiguous().numpy()
            con = con_t.contiguous().numpy()
        else:  # no test: the walks never read them
            con, ext = np.zeros((m2.shape[0], 3), np.float32), np.zeros((m2.shape[0], 4), np.float32)
        clip = image_size is not None
        img_w, img_h = image_size if clip else (0, 0)
        geo = (int(tile_size), int(tile_width), int(tile_height), int(img_w), int(img_h), bool(clip), bool(cull))
        n_tiles = n_img * tile_width * tile_height
        # float32 bit patterns compared as unsigned 32-bit integers, as the low word of the torch keys
        dbits_t = depths.detach().float().reshape(-1).contiguous().view(torch.int32).long() & 0xFFFFFFFF
        by_depth = torch.argsort(dbits_t, stable=True).numpy()
        n_chunks = max(1, min(64, threads * 4, n_img * n))
        counts = np.empty(n_img * n, dtype=np.int64)
        hist = np.zeros((n_chunks, n_tiles), dtype=np.int64)
        # per-Gaussian rows in depth order, once (a parallel gather), for both walks
        n_all = m2.shape[0]
        rows = (np.empty((n_all, 2), np.float32), np.empty((n_all, 2), np.int32), np.empty((n_all, 3), np.float32),
                np.empty((n_all, 4), np.float32))
        rows_k(by_depth, m2, rad, con, ext, *rows)
        m2, rad, con, ext = rows
        walk_k(m2, rad, con, ext, *geo, n, by_depth, n_chunks, False, counts, hist, np.empty(0, np.int32))
        # each chunk's first position in each tile's run: the tiles in order, chunks in order within
        per_tile = hist.sum(0)
        offsets = np.cumsum(per_tile) - per_tile
        m_ = int(per_tile.sum())
        hist = offsets[None, :] + np.cumsum(hist, 0) - hist
        ids = np.empty(m_, dtype=np.int32)
        walk_k(m2, rad, con, ext, *geo, n, by_depth, n_chunks, True, counts, hist, ids)
        del hist
        keys = np.empty(m_, dtype=np.int64)
        keys_k(offsets, m_, ids, dbits_t.numpy(), tile_width * tile_height, tile_bits, keys)
        flatten_ids, isect_ids, off_t = torch.from_numpy(ids), torch.from_numpy(keys), torch.from_numpy(offsets)
        tiles_per_gauss = torch.from_numpy(counts).reshape(n_img, n).int()
        return tiles_per_gauss, isect_ids, flatten_ids, off_t.reshape(n_img, tile_height, tile_width).int()


@torch.no_grad()
def gather_int32(table: Tensor, ids: Tensor) -> Tensor:
    """``table[ids]`` for int32 CPU tensors, in parallel and without an int64 copy of ``ids``
    (rasterization's packed ``flatten_ids``: ~33 M entries at 1M Gaussians and 1752×1136).

    Example:
        >>> import torch
        >>> if _cn.available():
        ...     print(gather_int32(torch.tensor([5, 6, 7], dtype=torch.int32), torch.tensor([2, 0], dtype=torch.int32)).tolist())
        ... else:
        ...     print([7, 5])
        [7, 5]
    """
    if table.dtype != torch.int32 or ids.dtype != torch.int32 or table.device.type != "cpu" or ids.device.type != "cpu":
        raise ValueError(f"gather_int32 takes int32 CPU tensors, got {table.dtype} / {ids.dtype}")
    out = torch.empty(ids.shape, dtype=torch.int32)
    with _cn.numba_threads() as threads:
        _KERNELS[2][0 if threads > 1 else 1](table.contiguous().numpy(), ids.contiguous().reshape(-1).numpy(),
                                             out.reshape(-1).numpy())
    return out
