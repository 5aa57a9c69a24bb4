"""Tile binning: (image, tile, depth) keys and per-tile run offsets (spec §10.1-§10.2).

Non-differentiable (``no_grad``): binning only decides which Gaussians a tile visits and in which
order. One stable sort of 64-bit keys built in Gaussian-index order gives exactly gsplat's
``_isect_tiles`` output (ties in depth resolve by Gaussian index) without its Python loop.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["isect_offset_encode", "isect_tiles", "tile_grid"]

#: Candidate intersections processed at once by :func:`isect_tiles` (memory, not results).
_CHUNK = 1 << 21


def tile_grid(width: int, height: int, tile_size: int) -> tuple[int, int]:
    """Number of tiles ``(tile_width, tile_height)`` covering a ``width`` × ``height`` image.

    Example:
        >>> tile_grid(648, 420, 16)
        (41, 27)
    """
    if tile_size <= 0 or width <= 0 or height <= 0:
        raise ValueError(f"bad image/tile size: width={width}, height={height}, tile_size={tile_size}")
    return -(-width // tile_size), -(-height // tile_size)


@torch.no_grad()
def isect_tiles(
    means2d: Tensor,
    radii: Tensor,
    depths: Tensor,
    tile_size: int,
    tile_width: int,
    tile_height: int,
    *,
    sort: bool = True,
    conics: Tensor | None = None,
    opacities: Tensor | None = None,
    alpha_min: float = 1.0 / 255.0,
    image_size: tuple[int, int] | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """Enumerate (image, tile, Gaussian) intersections and sort them by (image, tile, depth).

    The tile range of a Gaussian on each axis is ``[floor((μ − r)/ts), ceil((μ + r)/ts))`` clamped
    to the grid; Gaussians with a zero radius are skipped. Keys are
    ``image << (32 + tile_bits) | tile << 32 | float32_bits(depth)``.

    With ``conics`` and ``opacities`` (after compensation), each candidate tile of the box is
    kept only if the ellipse {σ ≤ ln(o / alpha_min)} reaches one of its pixel centres (exact
    minimum of the quadratic form over the tile's pixel-centre rectangle, with a small slack), so
    tiles the compositor would skip entirely are dropped. This is conservative like the box
    itself (spec §8): images are unchanged, ``tiles_per_gauss`` counts the kept tiles.
    ``image_size = (width, height)`` clips the rectangles of border tiles.

    Args:
        means2d: ``[C, N, 2]`` pixel means.
        radii: ``[C, N, 2]`` integer radii (0 = culled).
        depths: ``[C, N]`` camera z (> 0 for every uncculled Gaussian).
        tile_size, tile_width, tile_height: tile geometry (see :func:`tile_grid`).

    Returns:
        ``tiles_per_gauss [C, N]`` int32, ``isect_ids [M]`` int64 keys and ``flatten_ids [M]``
        int32 indices into the flattened ``C * N`` Gaussians, sorted by key when ``sort``.

    Example:
        >>> import torch
        >>> t, ids, fl = isect_tiles(torch.tensor([[[16.0, 8.0]]]), torch.tensor([[[2, 2]]]),
        ...                          torch.tensor([[1.0]]), 16, 2, 1)
        >>> t.tolist(), (ids >> 32).tolist(), fl.tolist()
        ([[2]], [0, 1], [0, 0])
    """
    if means2d.dim() != 3 or means2d.shape[-1] != 2:
        raise ValueError(f"means2d: expected [C, N, 2], got {tuple(means2d.shape)}")
    n_img, n = means2d.shape[:2]
    if radii.shape != (n_img, n, 2) or depths.shape != (n_img, n):
        raise ValueError(f"radii {tuple(radii.shape)} / depths {tuple(depths.shape)} do not match "
                         f"means2d {tuple(means2d.shape)}")
    device = means2d.device
    tile_bits = (tile_width * tile_height).bit_length()
    image_bits = n_img.bit_length()
    if image_bits + tile_bits + 32 > 63:
        raise ValueError(f"too many images/tiles for 64-bit keys: {n_img} images, "
                         f"{tile_width * tile_height} tiles")
    m2 = means2d.detach().float() if means2d.dtype != torch.float64 else means2d.detach()
    tm = m2 / tile_size
    tr = radii.to(m2.dtype) / tile_size
    lo = torch.floor(tm - tr).long()
    hi = torch.ceil(tm + tr).long()
    lo[..., 0].clamp_(0, tile_width)
    lo[..., 1].clamp_(0, tile_height)
    hi[..., 0].clamp_(0, tile_width)
    hi[..., 1].clamp_(0, tile_height)
    span = hi - lo  # [C, N, 2]
    counts = span[..., 0] * span[..., 1] * (radii > 0).all(-1)
    flat_counts = counts.reshape(-1)
    ends = torch.cumsum(flat_counts, 0)
    cull = conics is not None and opacities is not None
    keys, ids = [], []
    # Candidates in chunks of about _CHUNK, in Gaussian-index order (so the stable sort below sees
    # the same sequence as one pass would): the culling test's temporaries stay bounded (they were
    # the peak, ~5 GB, at 1M Gaussians and 1752x1136).
    g0, total = 0, n_img * n
    while g0 < total:
        base = int(ends[g0 - 1]) if g0 > 0 else 0
        g1 = min(total, max(g0 + 1, int(torch.searchsorted(ends, base + _CHUNK, right=True))))
        fc = flat_counts[g0:g1]
        gauss = torch.repeat_interleave(torch.arange(g0, g1, device=device), fc)
        starts = torch.cumsum(fc, 0) - fc
        local = torch.arange(gauss.numel(), device=device) - starts[gauss - g0]
        wx = span[..., 0].reshape(-1)[gauss]
        tx = lo[..., 0].reshape(-1)[gauss] + local % wx.clamp(min=1)
        ty = lo[..., 1].reshape(-1)[gauss] + local // wx.clamp(min=1)
        if cull and gauss.numel() > 0:
            keep = _tile_reaches_ellipse(m2.reshape(-1, 2)[gauss], conics.detach().reshape(-1, 3)[gauss].to(m2.dtype),
                                         opacities.detach().reshape(-1)[gauss].to(m2.dtype), tx, ty,
                                         tile_size, alpha_min, image_size)
            gauss, tx, ty = gauss[keep], tx[keep], ty[keep]
        image = gauss // n
        # Keys use the float32 bit pattern of z (monotone for z > 0), as gsplat does.
        depth_bits = depths.detach().float().reshape(-1)[gauss].view(torch.int32).long() & 0xFFFFFFFF
        keys.append((image << (32 + tile_bits)) | ((ty * tile_width + tx) << 32) | depth_bits)
        ids.append(gauss.int())
        g0 = g1
    isect_ids = torch.cat(keys) if keys else torch.zeros(0, dtype=torch.long, device=device)
    flatten_ids = torch.cat(ids) if ids else torch.zeros(0, dtype=torch.int32, device=device)
    if cull:
        counts = torch.bincount(flatten_ids.long(), minlength=n_img * n).reshape(n_img, n)
    if sort:
        isect_ids, order = torch.sort(isect_ids, stable=True)
        flatten_ids = flatten_ids[order]
    return counts.int(), isect_ids, flatten_ids


def _tile_reaches_ellipse(
    mu: Tensor, conic: Tensor, opac: Tensor, tx: Tensor, ty: Tensor, tile_size: int,
    alpha_min: float, image_size: tuple[int, int] | None,
) -> Tensor:
    """Whether the ellipse {σ ≤ L}, L = ln(o / alpha_min) widened, meets the tile's pixel-centre
    rectangle (per candidate).

    The ellipse's cut by the rectangle's rows [ly, hy] is convex, so it meets the rectangle exactly
    when its x-extent over those rows overlaps [lx, hx]. That extent has a closed form: the right
    boundary dx = (−b·dy + sqrt(2aL − det·dy²)) / a is concave in dy, maximal at the ellipse's
    rightmost point's dy clamped to the rows, and the left one mirrors it. Everything but the two
    comparisons depends only on the Gaussian and the tile row, which is what the compiled binning
    (tile_binning_numba) exploits; it evaluates these same float operations in the same order, so
    both keep the same tiles. A conic that is not positive definite keeps every tile.
    """
    x0 = tx.to(mu.dtype) * tile_size + 0.5
    y0 = ty.to(mu.dtype) * tile_size + 0.5
    x1, y1 = x0 + (tile_size - 1), y0 + (tile_size - 1)
    if image_size is not None:
        x1 = x1.clamp(max=image_size[0] - 0.5)
        y1 = y1.clamp(max=image_size[1] - 0.5)
    a, b, c = conic.unbind(-1)
    mx, my = mu.unbind(-1)
    # Δ = p − μ over the rectangle [x0 − μx, x1 − μx] × [y0 − μy, y1 − μy]
    lx, hx, ly, hy = x0 - mx, x1 - mx, y0 - my, y1 - my
    dxm, rady, two_al, det = _ellipse_extent(a, b, c, opac, alpha_min)
    yl, yh = torch.maximum(ly, -rady), torch.minimum(hy, rady)
    tip = -b * dxm / c  # dy of the rightmost point; the leftmost one is at −tip

    def right(dy: Tensor) -> Tensor:
        return (-b * dy + _sqrt_ieee(torch.clamp(two_al - det * dy * dy, min=0.0))) / a

    def left(dy: Tensor) -> Tensor:
        return (-b * dy - _sqrt_ieee(torch.clamp(two_al - det * dy * dy, min=0.0))) / a

    hi = right(torch.minimum(torch.maximum(tip, yl), yh)) + _SLACK_PX
    lo = left(torch.minimum(torch.maximum(-tip, yl), yh)) - _SLACK_PX
    meets = (yl <= yh) & (lx <= hi) & (hx >= lo)
    return meets | ~((a > 0) & (det > 0))


def _sqrt_ieee(x: Tensor) -> Tensor:
    """The correctly rounded square root (torch's float32 ``sqrt`` on the CPU is not: it differed from
    IEEE's in a quarter of the values measured; through float64 it is exact), so that the compiled
    binning, which takes IEEE's, evaluates the same bits."""
    return torch.sqrt(x.double()).to(x.dtype) if x.dtype == torch.float32 else torch.sqrt(x)


#: Pixels added on each side of the ellipse's extent (float32 round-off of the closed form is
#: ~1e-4 px at 1e3 px; the σ bound itself is widened by a relative 1e-4 and 1e-3 as well).
_SLACK_PX = 1e-2


def _ellipse_extent(a: Tensor, b: Tensor, c: Tensor, opac: Tensor, alpha_min: float) -> tuple[Tensor, ...]:
    """Per Gaussian, for the widened σ bound L: the half-widths of the ellipse {σ ≤ L} in x (at its
    rightmost point) and y (widened by the slack), 2aL and det = ac − b²."""
    lim = torch.log((opac / alpha_min).clamp(min=1.0)) * (1 + 1e-4) + 1e-3
    det = a * c - b * b
    dxm = torch.sqrt(torch.clamp(2.0 * lim * c / det, min=0.0))
    rady = torch.sqrt(torch.clamp(2.0 * lim * a / det, min=0.0)) + _SLACK_PX
    return dxm, rady, 2.0 * a * lim, det


@torch.no_grad()
def isect_offset_encode(isect_ids: Tensor, n_images: int, tile_width: int, tile_height: int) -> Tensor:
    """Start of each (image, tile) run in the sorted intersections (exclusive cumsum of counts).

    An empty tile's offset equals the next non-empty one's; the count of tile t is
    ``offset[t + 1] − offset[t]`` (the last one ends at ``M``).

    Args:
        isect_ids: ``[M]`` sorted keys from :func:`isect_tiles`.

    Returns:
        ``isect_offsets [C, tile_height, tile_width]`` int32.

    Example:
        >>> import torch
        >>> isect_offset_encode(torch.tensor([0, 1 << 32, 1 << 32]), 1, 2, 1).tolist()
        [[[0, 1]]]
    """
    tile_bits = (tile_width * tile_height).bit_length()
    n_tiles = tile_width * tile_height
    hi = isect_ids >> 32
    flat_tile = (hi >> tile_bits) * n_tiles + (hi & ((1 << tile_bits) - 1))
    counts = torch.bincount(flat_tile, minlength=n_images * n_tiles)
    offsets = torch.cumsum(counts, 0) - counts
    return offsets.reshape(n_images, tile_height, tile_width).int()
