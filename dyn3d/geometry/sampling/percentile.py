"""Exact percentiles of pairwise camera-centre distances with bounded memory (SE(3)-FPS's D_max).

:func:`pairwise_distance_percentile` equals ``numpy.percentile(scipy.spatial.distance.pdist(t), q)``
(linear interpolation) bit for bit, without building the ``N(N−1)/2`` distances: blocks of squared
distances are streamed and the two order statistics the interpolation needs are found by exact
selection. CPU tensors take numpy/scipy fast paths, other devices torch paths (``_CPU_NUMPY``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

__all__ = ["DENSE_BLOCK_ELEMENTS", "pairwise_distance_percentile"]

#: Block bound for pairwise distances. On CPU the upper triangle is streamed from scipy in blocks of
#: at most half this many values (16 MiB; one block up to N = 2048); on other devices torch computes
#: full rows in blocks of at most this many (32 MiB). No N×N matrix is built above those sizes: D_max
#: comes from an exact selection over the blocks (memory ~ two blocks plus ~1 % of the values).
DENSE_BLOCK_ELEMENTS = 1 << 22

#: CPU tensors take numpy fast paths (scipy ``pdist`` here, the numpy FPS loop of
#: :mod:`~dyn3d.geometry.sampling.se3fps`, which reads this flag); the torch paths serve other devices.
#: Tests switch this off to run the torch paths on CPU.
_CPU_NUMPY = True
_SELECT_CAP = 1 << 22  # values kept for the final exact partition (32 MiB of float64)
_HIST_BINS = 4096
_SAMPLE_SIZE = 1 << 16


def _sq_dist_block(t: Tensor, r0: int, r1: int, buf: tuple[Tensor, Tensor] | None = None) -> Tensor:
    """Squared distances of rows r0:r1 to all points, by coordinate differences (exact 0 for
    duplicates; the Gram-matrix trick would leave ~1e-8 m of noise that dominates a static camera's
    D_max of 1e-6). With ``buf`` (two ``[rows, N]`` tensors) the result is written into ``buf[0]``:
    reusing two buffers keeps the peak at two blocks, where fresh 30 MB temporaries per block
    fragment the allocator's arenas (measured: +1 GB RSS at N = 10,000 without it)."""
    x, y, z = t  # coordinate rows [3, N], contiguous
    if buf is None:
        d = (x[r0:r1, None] - x).square_()
        d += (y[r0:r1, None] - y).square_()
        d += (z[r0:r1, None] - z).square_()
        return d
    d, tmp = buf[0][: r1 - r0], buf[1][: r1 - r0]
    torch.sub(x[r0:r1, None], x, out=d).square_()
    d.add_(torch.sub(y[r0:r1, None], y, out=tmp).square_())
    d.add_(torch.sub(z[r0:r1, None], z, out=tmp).square_())
    return d


def _count_less(v: Tensor, lo: float) -> int:
    if v.device.type == "cpu":  # numpy's boolean reductions are ~50x faster than torch's on CPU
        return int(np.count_nonzero(v.numpy() < lo))
    return int(torch.count_nonzero(v < lo))


def _in_window(v: Tensor, lo: float, hi: float) -> Tensor:
    if v.device.type == "cpu":
        a = v.numpy()
        return torch.from_numpy(a[(a >= lo) & (a < hi)])
    return v[(v >= lo) & (v < hi)]


def _select_ranks_stream(
    each_block: Any, total: int, ranks: Sequence[int], sample_np: np.ndarray, device: torch.device
) -> list[float]:
    """Exact values of the given ascending ranks among ``total`` values that ``each_block()``
    regenerates block by block (1-D tensors), with memory bounded by the blocks and ``_SELECT_CAP``.

    A window ``[lo, hi)`` is guessed from ``sample_np`` (±6 standard deviations of the sample
    quantile) and verified by counting; only values inside it are kept and partitioned. A missed guess
    repeats the pass without a window; a window holding more than ``_SELECT_CAP`` values is narrowed by
    a histogram pass.
    """
    r_min, r_max = min(ranks), max(ranks)
    m = sample_np.size
    p = r_min / total
    margin = 6.0 * math.sqrt(max(p * (1.0 - p), 1e-4) / max(m, 1)) + 2.0 / max(m, 1)
    q_lo, q_hi = p - margin, (r_max + 1) / total + margin
    lo, hi = -math.inf, math.inf
    if m >= 64:
        i_lo, i_hi = int(q_lo * (m - 1)), min(m - 1, int(math.ceil(q_hi * (m - 1))))
        if 0 < q_lo and q_hi < 1:
            part = np.partition(sample_np, [i_lo, i_hi])
            lo, hi = float(part[i_lo]), float(part[i_hi])
        elif 0 < q_lo:
            lo = float(np.partition(sample_np, i_lo)[i_lo])
        elif q_hi < 1:
            hi = float(np.partition(sample_np, i_hi)[i_hi])
        if not lo < hi:
            lo, hi = -math.inf, math.inf
    for _ in range(64):
        count_lo, inside, vmin, vmax = 0, 0, math.inf, -math.inf
        kept: list[Tensor] | None = []
        for v in each_block():
            count_lo += _count_less(v, lo)
            sel = _in_window(v, lo, hi)
            if sel.numel() == 0:
                continue
            inside += sel.numel()
            vmin = min(vmin, float(sel.min()))
            vmax = max(vmax, float(sel.max()))
            if kept is not None:
                kept.append(sel)
                if inside > _SELECT_CAP:
                    kept = None  # too many: refine by histogram below
        if not (count_lo <= r_min and count_lo + inside > r_max):
            lo, hi = -math.inf, math.inf  # the sampled window missed a rank: start over exactly
            continue
        local = [r - count_lo for r in ranks]
        if kept is not None:
            vals = torch.cat(kept).cpu().numpy()
            part = np.partition(vals, sorted(set(local)))
            return [float(part[r]) for r in local]
        if vmin == vmax:
            return [vmin for _ in local]
        # Histogram the window over [vmin, vmax] and narrow it to the bins holding the wanted ranks.
        # Bin b is [edges[b], edges[b+1]) (the last also holds vmax): the same comparisons as the
        # window test, so the next pass's counts agree with this one's.
        edges = torch.linspace(vmin, vmax, _HIST_BINS + 1, dtype=torch.float64, device=device)
        hist = torch.zeros(_HIST_BINS, dtype=torch.int64, device=device)
        for v in each_block():
            sel = _in_window(v, lo, hi)
            b = (torch.bucketize(sel, edges, right=True) - 1).clamp_(0, _HIST_BINS - 1)
            hist += torch.bincount(b, minlength=_HIST_BINS)
        cum = torch.cumsum(hist, 0).cpu()
        b_lo = int(torch.searchsorted(cum, torch.tensor(min(local) + 1)))
        b_hi = int(torch.searchsorted(cum, torch.tensor(max(local) + 1)))
        lo = float(edges[b_lo]) if b_lo > 0 else lo
        hi = float(edges[b_hi + 1]) if b_hi + 1 < _HIST_BINS else hi
    raise RuntimeError("pairwise percentile selection did not converge")  # pragma: no cover


def _select_ranks_full(t: Tensor, ranks: Sequence[int], block_rows: int) -> list[float]:
    """Torch path (any device): ranks among all N² squared distances (full matrix, both triangles
    and the zero diagonal), from row blocks written into two reused buffers."""
    n = t.shape[0]
    total = n * n
    coords = t.T.contiguous()
    blocks = [(r0, min(n, r0 + block_rows)) for r0 in range(0, n, block_rows)]
    cache = _sq_dist_block(coords, 0, n).reshape(-1) if len(blocks) == 1 else None
    buf = None
    if cache is None:
        buf = (t.new_empty(block_rows, n), t.new_empty(block_rows, n))

    def each_block():
        if cache is not None:
            yield cache
        else:
            for r0, r1 in blocks:
                yield _sq_dist_block(coords, r0, r1, buf).reshape(-1)

    gen = torch.Generator(device="cpu").manual_seed(0)
    m = min(max(total // 32, 4096), _SAMPLE_SIZE, total)
    flat_idx = torch.randint(0, total, (m,), generator=gen).to(t.device)
    if cache is not None:
        sample = cache[flat_idx]
    else:
        diff = (t[flat_idx // n] - t[flat_idx % n]).square()
        sample = (diff[:, 0] + diff[:, 1]) + diff[:, 2]  # same summation order as the blocks
    return _select_ranks_stream(each_block, total, ranks, sample.cpu().numpy(), t.device)


def _select_ranks_condensed(t: np.ndarray, ranks: Sequence[int], block_elements: int) -> list[float]:
    """CPU path: ranks among the M = N(N−1)/2 condensed squared distances (upper triangle only,
    scipy's C loops: ``pdist`` for the whole set when it fits one block, else per row block ``pdist``
    inside the block plus ``cdist`` to the rows after it)."""
    from scipy.spatial.distance import cdist, pdist

    n = len(t)
    total = n * (n - 1) // 2
    if total <= block_elements:
        d = torch.from_numpy(pdist(t, "sqeuclidean"))

        def each_block():
            yield d

        step = max(1, total // 16384)
        sample = d.numpy()[step // 2 :: step]
    else:
        rows = max(1, block_elements // n)

        def each_block():
            for r0 in range(0, n, rows):
                r1 = min(n, r0 + rows)
                if r1 - r0 > 1:
                    yield torch.from_numpy(pdist(t[r0:r1], "sqeuclidean"))
                if r1 < n:
                    yield torch.from_numpy(cdist(t[r0:r1], t[r1:], "sqeuclidean").reshape(-1))

        rng = np.random.default_rng(0)
        i = rng.integers(0, n, size=_SAMPLE_SIZE)
        j = rng.integers(0, n, size=_SAMPLE_SIZE)
        keep = i != j
        diff = (t[i[keep]] - t[j[keep]]) ** 2
        sample = (diff[:, 0] + diff[:, 1]) + diff[:, 2]
    return _select_ranks_stream(each_block, total, ranks, np.ascontiguousarray(sample), torch.device("cpu"))


def pairwise_distance_percentile(
    t: Tensor | np.ndarray, q: float = 95.0, *, block_elements: int = DENSE_BLOCK_ELEMENTS
) -> float:
    """``numpy.percentile(pdist(t), q)`` (linear interpolation), exactly, with bounded memory.

    The ``M = N(N−1)/2`` unordered pairwise distances are never materialised beyond one block:
    squared distances are evaluated in blocks (see :data:`DENSE_BLOCK_ELEMENTS`) and the two order
    statistics that the linear interpolation needs are found by exact selection (a sampled window,
    verified by counting, then a partition; a histogram refinement pass when the window is too large).

    Args:
        t: points ``[N, 3]``, ``N ≥ 2``.
        q: percentile in ``[0, 100]``.
        block_elements: block size bound.

    Returns:
        the percentile, a Python float.

    Example:
        >>> pts = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [3.0, 0, 0]], dtype=torch.float64)
        >>> pairwise_distance_percentile(pts, 50.0)  # distances 1, 2, 3
        2.0
    """
    if t.ndim != 2 or t.shape[-1] != 3:
        raise ValueError(f"t: expected shape [N, 3], got {tuple(t.shape)}")
    n = t.shape[0]
    if n < 2:
        raise ValueError(f"t: need at least 2 points for pairwise distances, got {n}")
    if not 0.0 <= q <= 100.0:
        raise ValueError(f"q must be in [0, 100], got {q}")
    if isinstance(t, np.ndarray):
        t = torch.from_numpy(np.ascontiguousarray(t, dtype=np.float64))
    t = t.detach().to(torch.float64)
    m = n * (n - 1) // 2
    # numpy's "linear" method: virtual index h = (M − 1)·q/100, lerp between floor(h) and floor(h)+1.
    h = (m - 1) * (np.float64(q) / 100.0)
    a = int(math.floor(h))
    b = min(a + 1, m - 1)
    gamma = float(h - a)
    if t.device.type == "cpu" and _CPU_NUMPY:
        va, vb = _select_ranks_condensed(t.numpy(), [a, b], block_elements // 2)
    else:
        # Among the full N×N matrix (zero diagonal first, every pair twice), unordered rank r sits
        # at N + 2r; blocks of whole rows keep that bookkeeping trivial.
        block_rows = max(1, block_elements // n)
        va, vb = _select_ranks_full(t, [n + 2 * a, n + 2 * b], block_rows)
    va, vb = math.sqrt(va), math.sqrt(vb)
    # numpy's _lerp: a + (b − a)·γ, computed from the top end when γ ≥ 0.5.
    diff = vb - va
    return vb - diff * (1.0 - gamma) if gamma >= 0.5 else va + diff * gamma
