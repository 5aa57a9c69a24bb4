"""Keyframe samplers: SE(3)-FPS (the paper's), uniform, and the optical-flow proxy.

All samplers keep the first and the last frame and return **ascending** frame indices as a
``LongTensor``. They share one interface, :class:`FrameSampler`, so evaluation and data generation
accept any user-supplied sampler.

SE(3)-FPS reproduces the authors' script exactly (spec geometry.md §7): the distance between frames
``i`` and ``j`` is ``d = α·min(‖tᵢ − tⱼ‖ / D_max, 1) + (1 − α)·θᵢⱼ/π`` with the arccos-with-clip
geodesic angle, ``D_max`` the 95th percentile of all pairwise camera-centre distances (numpy's linear
interpolation) plus 1e-6, greedy farthest-point selection initialised with the first and last frame,
ties to the lowest index.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

from .se3 import validate_poses

__all__ = [
    "FrameSampler",
    "SE3FPSSampler",
    "UniformSampler",
    "FlowSampler",
    "se3_fps",
    "pairwise_distance_percentile",
    "uniform_frames",
    "flow_fps",
    "FlowFPSConfig",
    "DENSE_BLOCK_ELEMENTS",
]

#: Block bound for pairwise distances. On CPU the upper triangle is streamed from scipy in blocks of
#: at most half this many values (16 MiB; one block up to N = 2048); on other devices torch computes
#: full rows in blocks of at most this many (32 MiB). No N×N matrix is built above those sizes: D_max
#: comes from an exact selection over the blocks (memory ~ two blocks plus ~1 % of the values).
DENSE_BLOCK_ELEMENTS = 1 << 22

#: CPU tensors take numpy fast paths (scipy ``pdist``, numpy FPS loop); the torch paths serve other
#: devices. Tests switch this off to run the torch paths on CPU.
_CPU_NUMPY = True
_SELECT_CAP = 1 << 22  # values kept for the final exact partition (32 MiB of float64)
_HIST_BINS = 4096
_SAMPLE_SIZE = 1 << 16


def _check_k(k: int) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
        raise ValueError(f"k must be an integer, got {k!r}")
    if k < 0:
        raise ValueError(f"k must be >= 0, got {k}")
    return int(k)


def _as_poses(c2w: Any, name: str = "c2w") -> Tensor:
    if not isinstance(c2w, Tensor):
        try:
            c2w = torch.as_tensor(np.asarray(c2w, dtype=np.float64))
        except Exception as exc:  # noqa: BLE001
            raise ValueError(f"{name}: cannot be read as an [N, 4, 4] array: {exc}") from exc
    if c2w.ndim != 3 or c2w.shape[-2:] != (4, 4):
        raise ValueError(f"{name}: expected shape [N, 4, 4], got {tuple(c2w.shape)}")
    return c2w


# --------------------------------------------------------------------------------------------------
# Exact percentile of pairwise distances, memory-bounded
# --------------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------------
# SE(3)-FPS
# --------------------------------------------------------------------------------------------------


def _fps_distances(xp: Any, coords: Any, R9: Any, j: int, d_max: float, alpha: float) -> Any:
    """``α·min(‖tᵢ−tⱼ‖/D_max, 1) + (1−α)·θᵢⱼ/π`` of every frame to frame ``j`` ``[N]``.

    ``xp`` is ``numpy`` (CPU: no per-op dispatch or thread-pool cost for these short vectors) or
    ``torch``. ``coords`` are the centres as rows ``[3, N]``; ``R9`` the row-major rotations as
    columns ``[9, N]``, so ``Σ_c R9[c]·R9[c, j] = tr(RᵢᵀRⱼ)``; θ uses the authors' arccos-with-clip
    form. The trace is accumulated entry by entry rather than with a matrix-vector product: BLAS
    kernels round different rows differently, which would break exact ties between duplicated frames.
    """
    x, y, z = coords
    dx, dy, dz = x - x[j], y - y[j], z - z[j]
    dt = xp.sqrt((dx * dx + dy * dy) + dz * dz)
    tr = R9[0] * R9[0, j]
    for c in range(1, 9):
        tr = tr + R9[c] * R9[c, j]
    theta = xp.arccos(((tr - 1.0) / 2.0).clip(-1.0, 1.0))
    return alpha * (dt / d_max).clip(None, 1.0) + (1.0 - alpha) * theta / math.pi


def se3_fps(
    c2w: Tensor,
    k: int = 8,
    alpha: float = 0.7,
    *,
    d_max_mode: Literal["percentile", "max"] = "percentile",
    percentile: float = 95.0,
    validate: bool = True,
) -> Tensor:
    """Kinematic-adaptive SE(3) farthest-point keyframe selection (the paper's sampler).

    Edge cases, in the authors' order: ``N = 0 → []``; ``k ≤ 1 → [0]``; ``N ≤ k → [0 … N−1]``;
    ``k = 2 → [0, N−1]``. Otherwise greedy FPS from ``{0, N−1}``: repeatedly add the frame with the
    largest distance to the selected set (ties to the lowest index). ``D_max`` = ``percentile``-th
    percentile of pairwise camera-centre distances + 1e-6 (``"max"`` mode: the maximum + 1e-6);
    ``1.0`` when there are no pairs. Computed in float64 under ``no_grad``; cost O(N²) for D_max
    (blocked, bounded memory, see :data:`DENSE_BLOCK_ELEMENTS`) plus O(N·k) distances.

    The result is invariant to a similarity transform of the world and to a fixed camera-axis flip
    (OpenCV / OpenGL poses select the same frames).

    Args:
        c2w: camera-to-world poses of **all** frames ``[N, 4, 4]`` (any float dtype, any device).
        k: number of keyframes (8 in the paper), ``k ≥ 0``.
        alpha: translation weight α (0.7 in the paper).
        d_max_mode: ``"percentile"`` (default) or ``"max"``.
        percentile: percentile of ``"percentile"`` mode (95).
        validate: check the poses with :func:`~dyn3d.geometry.se3.validate_poses`.

    Returns:
        ascending frame indices, ``LongTensor [min(k, N)]`` on ``c2w``'s device.

    Example:
        >>> c2w = torch.eye(4, dtype=torch.float64).repeat(100, 1, 1)
        >>> c2w[:, 0, 3] = torch.linspace(0, 1, 100, dtype=torch.float64) ** 2
        >>> se3_fps(c2w, k=4).tolist()
        [0, 70, 86, 99]
    """
    c2w = _as_poses(c2w)
    k = _check_k(k)
    if not (isinstance(alpha, (int, float)) and 0.0 <= alpha <= 1.0):
        raise ValueError(f"alpha must be in [0, 1], got {alpha!r}")
    if d_max_mode not in ("percentile", "max"):
        raise ValueError(f"d_max_mode must be 'percentile' or 'max', got {d_max_mode!r}")
    n = c2w.shape[0]
    device = c2w.device
    if validate:
        validate_poses(c2w, name="c2w")
    if n == 0:
        return torch.zeros(0, dtype=torch.long, device=device)
    if k <= 1:
        return torch.zeros(1, dtype=torch.long, device=device)
    if n <= k:
        return torch.arange(n, dtype=torch.long, device=device)
    if k == 2:
        return torch.tensor([0, n - 1], dtype=torch.long, device=device)
    with torch.no_grad():
        q = percentile if d_max_mode == "percentile" else 100.0
        xp: Any = np if device.type == "cpu" and _CPU_NUMPY else torch
        if xp is np:
            P = c2w.detach().to(torch.float64).numpy()
            coords = np.ascontiguousarray(P[:, :3, 3].T)
            R9 = np.ascontiguousarray(P[:, :3, :3].reshape(n, 9).T)
            d_max = pairwise_distance_percentile(np.ascontiguousarray(P[:, :3, 3]), q) + 1e-6
        else:
            P = c2w.detach().to(torch.float64)
            coords = P[:, :3, 3].T.contiguous()
            R9 = P[:, :3, :3].reshape(n, 9).T.contiguous()
            d_max = pairwise_distance_percentile(P[:, :3, 3].contiguous(), q) + 1e-6
        min_dist = xp.minimum(
            _fps_distances(xp, coords, R9, 0, d_max, alpha),
            _fps_distances(xp, coords, R9, n - 1, d_max, alpha),
        )
        min_dist[0] = -math.inf
        min_dist[n - 1] = -math.inf
        selected = [0, n - 1]
        for _ in range(k - 2):
            j = int(xp.argmax(min_dist))  # first maximal index = ties to the lowest index
            selected.append(j)
            min_dist = xp.minimum(min_dist, _fps_distances(xp, coords, R9, j, d_max, alpha))
            min_dist[j] = -math.inf
    return torch.tensor(sorted(selected), dtype=torch.long, device=device)


# --------------------------------------------------------------------------------------------------
# Uniform
# --------------------------------------------------------------------------------------------------


def uniform_frames(num_frames: int, k: int = 8) -> Tensor:
    """Uniform keyframes ``⌊i·(N−1)/(k−1) + 0.5⌋``, ``i = 0 … k−1`` (first and last included).

    Integer arithmetic (no float rounding); de-duplicated; ``N ≤ k`` → all frames; ``N = 0`` → ``[]``;
    ``k ≤ 1`` → ``[0]`` (as SE(3)-FPS).

    Example:
        >>> uniform_frames(10, 4).tolist()
        [0, 3, 6, 9]
    """
    k = _check_k(k)
    if isinstance(num_frames, bool) or not isinstance(num_frames, (int, np.integer)) or num_frames < 0:
        raise ValueError(f"num_frames must be a non-negative integer, got {num_frames!r}")
    n = int(num_frames)
    if n == 0:
        return torch.zeros(0, dtype=torch.long)
    if k <= 1:
        return torch.zeros(1, dtype=torch.long)
    if n <= k:
        return torch.arange(n, dtype=torch.long)
    idx = sorted({(2 * i * (n - 1) + (k - 1)) // (2 * (k - 1)) for i in range(k)})
    return torch.tensor(idx, dtype=torch.long)


# --------------------------------------------------------------------------------------------------
# Optical-flow proxy FPS
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FlowFPSConfig:
    """Constants of the optical-flow proxy sampler (the authors' defaults, spec geometry.md §8).

    Attributes:
        alpha: weight of the flow magnitude term (0.7).
        max_side: long image side after resizing, never upscaled (224 px, INTER_AREA).
        crop_ratio: central crop fraction (of height and width) for the magnitude (0.5).
        scale_percentile: percentile of the first-frame mags/divs used as scales (95).
        stride: candidate stride (1).
        max_candidates: candidate cap (96).
        method: ``"dis"`` (OpenCV DIS, preset FAST) or ``"farneback"`` (the fallback).
        symmetric: average the flows of both directions (off).
    """

    alpha: float = 0.7
    max_side: int = 224
    crop_ratio: float = 0.5
    scale_percentile: float = 95.0
    stride: int = 1
    max_candidates: int = 96
    method: Literal["dis", "farneback"] = "dis"
    symmetric: bool = False


def _flow_candidates(n: int, stride: int, max_candidates: int) -> list[int]:
    cand = list(range(0, n, stride))
    if cand[-1] != n - 1:
        cand.append(n - 1)
    if len(cand) > max_candidates:
        pos = np.round(np.linspace(0, len(cand) - 1, max_candidates)).astype(int)
        picked = sorted({cand[p] for p in pos} | {cand[0], cand[-1]})
        cand = picked
    return cand


def _prep_gray(frame: np.ndarray, max_side: int):
    import cv2

    if frame.ndim == 3 and frame.shape[2] == 3:
        g = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    elif frame.ndim == 2:
        g = frame
    else:
        raise ValueError(f"frames: expected [H, W, 3] BGR or [H, W] grey images, got {frame.shape}")
    if g.dtype != np.uint8:
        g = np.clip(g, 0, 255).astype(np.uint8)
    h, w = g.shape
    s = min(1.0, max_side / max(h, w))
    if s < 1.0:
        size = (max(1, int(round(w * s))), max(1, int(round(h * s))))
        g = cv2.resize(g, size, interpolation=cv2.INTER_AREA)
    return g


def _read_frames(frames, indices: list[int], max_side: int) -> dict[int, np.ndarray]:
    wanted = set(indices)
    out: dict[int, np.ndarray] = {}
    if isinstance(frames, (str, Path)):
        import cv2

        cap = cv2.VideoCapture(str(frames))
        if not cap.isOpened():
            raise ValueError(f"frames: cannot open video {str(frames)!r}")
        try:
            last = max(indices)
            i = 0
            while i <= last:
                ok, img = cap.read()
                if not ok:
                    break
                if i in wanted:
                    out[i] = _prep_gray(img, max_side)
                i += 1
        finally:
            cap.release()
        missing = sorted(wanted - set(out))
        if missing:
            raise ValueError(f"frames: video {str(frames)!r} ended before frame {missing[0]}")
        return out
    for i in indices:
        f = frames[i]
        if isinstance(f, Tensor):
            f = f.detach().cpu().numpy()
        out[i] = _prep_gray(np.asarray(f), max_side)
    return out


def _video_frame_count(path: str | Path) -> int:
    import cv2

    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ValueError(f"frames: cannot open video {str(path)!r}")
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    return max(n, 0)


class _FlowMetric:
    def __init__(self, cfg: FlowFPSConfig):
        import cv2

        self.cfg = cfg
        self.cv2 = cv2
        self.dis = None
        if cfg.method == "dis" and hasattr(cv2, "DISOpticalFlow_create"):
            self.dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_FAST)
        elif cfg.method not in ("dis", "farneback"):
            raise ValueError(f"method must be 'dis' or 'farneback', got {cfg.method!r}")

    def flow(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        if self.dis is not None:
            return self.dis.calc(a, b, None)
        return self.cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 3, 21, 3, 5, 1.2, 0)

    def mag_div(self, a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
        f = self.flow(a, b).astype(np.float64)
        if self.cfg.symmetric:
            f = 0.5 * (f - self.flow(b, a).astype(np.float64))
        h, w = f.shape[:2]
        ch = max(1, int(round(h * self.cfg.crop_ratio)))
        cw = max(1, int(round(w * self.cfg.crop_ratio)))
        y0, x0 = (h - ch) // 2, (w - cw) // 2
        crop = f[y0 : y0 + ch, x0 : x0 + cw]
        mag = float(np.linalg.norm(crop, axis=-1).mean())
        u, v = f[..., 0], f[..., 1]
        du = np.gradient(u, axis=1) if w > 1 else np.zeros_like(u)
        dv = np.gradient(v, axis=0) if h > 1 else np.zeros_like(v)
        div = float(np.std(du + dv))
        return mag, div


def flow_fps(
    frames: str | Path | Sequence[np.ndarray] | np.ndarray | Tensor,
    k: int = 8,
    *,
    config: FlowFPSConfig | None = None,
    num_frames: int | None = None,
) -> Tensor:
    """Pose-free keyframe selection with an optical-flow distance (the paper's "flow proxy").

    Candidates are every ``stride``-th frame plus the last, thinned to ``max_candidates`` by
    ``round(linspace)``. Frames are converted to grey and resized (long side ≤ 224, INTER_AREA). For
    the flow F from the earlier to the later frame: ``mag`` = mean ‖F‖ over the central crop, ``div`` =
    std over the frame of ``∂u/∂x + ∂v/∂y`` (central differences). Scales ``M``, ``Dv`` = 95th
    percentiles of mag/div from the first candidate to all others (floored at 1e-6; 1.0 with ≤ 1
    candidate); ``d = α·min(mag/M, 1) + (1−α)·min(div/Dv, 1)``, memoised per pair. Greedy FPS as in
    :func:`se3_fps` over the candidates (first and last forced, ties to the lowest index, stop early
    if the best remaining value is not finite). Needs ``opencv-python-headless``.

    Crop placement: ``ch = round(H·crop_ratio)``, top row ``(H − ch) // 2`` (same for width).

    Args:
        frames: a video path (read with OpenCV, frame count from the container), or a sequence /
            array ``[N, H, W, 3]`` of BGR uint8 images (``[N, H, W]`` grey also accepted).
        k: number of keyframes, ``k ≥ 0``.
        config: :class:`FlowFPSConfig` (defaults are the authors').
        num_frames: override of the frame count.

    Returns:
        ascending frame indices ``LongTensor``.

    Example:
        >>> rng = np.random.default_rng(0)
        >>> base = (rng.random((64, 96)) * 255).astype(np.uint8)
        >>> video = [np.roll(base, 2 * i, axis=1) for i in range(12)]
        >>> flow_fps(video, k=3).tolist()[0], flow_fps(video, k=3).tolist()[-1]
        (0, 11)
    """
    cfg = config or FlowFPSConfig()
    k = _check_k(k)
    if cfg.stride < 1 or cfg.max_candidates < 2:
        raise ValueError(f"stride must be >= 1 and max_candidates >= 2, got {cfg.stride}, {cfg.max_candidates}")
    if isinstance(frames, (str, Path)):
        n = _video_frame_count(frames) if num_frames is None else int(num_frames)
    else:
        n = len(frames) if num_frames is None else int(num_frames)
    if n == 0:
        return torch.zeros(0, dtype=torch.long)
    cand = _flow_candidates(n, cfg.stride, cfg.max_candidates)
    if k <= 1:
        return torch.tensor([cand[0]], dtype=torch.long)
    if len(cand) <= k:
        return torch.tensor(cand, dtype=torch.long)
    imgs = _read_frames(frames, cand, cfg.max_side)
    metric = _FlowMetric(cfg)
    raw: dict[tuple[int, int], tuple[float, float]] = {}

    def mag_div(a: int, b: int) -> tuple[float, float]:
        key = (min(a, b), max(a, b))
        if key not in raw:
            raw[key] = metric.mag_div(imgs[key[0]], imgs[key[1]])
        return raw[key]

    if len(cand) > 1:
        first = [mag_div(cand[0], c) for c in cand[1:]]
        M = max(float(np.percentile([m for m, _ in first], cfg.scale_percentile)), 1e-6)
        Dv = max(float(np.percentile([d for _, d in first], cfg.scale_percentile)), 1e-6)
    else:
        M = Dv = 1.0

    def dist(a: int, b: int) -> float:
        if a == b:
            return 0.0
        m, d = mag_div(a, b)
        return cfg.alpha * min(m / M, 1.0) + (1.0 - cfg.alpha) * min(d / Dv, 1.0)

    if k == 2:
        return torch.tensor([cand[0], cand[-1]], dtype=torch.long)
    c = len(cand)
    min_dist = np.array([min(dist(x, cand[0]), dist(x, cand[-1])) for x in cand], dtype=np.float64)
    min_dist[0] = min_dist[c - 1] = -np.inf
    selected = [0, c - 1]
    while len(selected) < k:
        j = int(np.argmax(min_dist))
        if not np.isfinite(min_dist[j]):
            break
        selected.append(j)
        min_dist = np.minimum(min_dist, [dist(x, cand[j]) for x in cand])
        min_dist[j] = -np.inf
        for s in selected:
            min_dist[s] = -np.inf
    return torch.tensor(sorted(cand[s] for s in selected), dtype=torch.long)


# --------------------------------------------------------------------------------------------------
# The sampler interface
# --------------------------------------------------------------------------------------------------


@runtime_checkable
class FrameSampler(Protocol):
    """Anything that picks ``k`` keyframes of a video.

    A sampler receives whatever the caller has: the camera poses of every frame, the frames
    themselves (a video path or an image array), and the frame count; it uses what it needs and raises
    ``ValueError`` when that is missing. It returns ascending frame indices (``LongTensor``).

    Example:
        >>> class EveryOther:
        ...     name = "every_other"
        ...     def __call__(self, k, *, c2w=None, frames=None, num_frames=None):
        ...         return torch.arange(0, num_frames, 2)[:k]
        >>> isinstance(EveryOther(), FrameSampler)
        True
    """

    name: str

    def __call__(
        self,
        k: int,
        *,
        c2w: Tensor | None = None,
        frames: Any = None,
        num_frames: int | None = None,
    ) -> Tensor: ...


@dataclass
class SE3FPSSampler:
    """:func:`se3_fps` behind :class:`FrameSampler` (needs ``c2w``).

    Example:
        >>> c2w = torch.eye(4, dtype=torch.float64).repeat(20, 1, 1)
        >>> SE3FPSSampler()(3, c2w=c2w).tolist()
        [0, 1, 19]
    """

    alpha: float = 0.7
    d_max_mode: Literal["percentile", "max"] = "percentile"
    percentile: float = 95.0
    name: str = "se3fps"

    def __call__(self, k: int, *, c2w=None, frames=None, num_frames=None) -> Tensor:
        if c2w is None:
            raise ValueError("SE3FPSSampler needs the camera poses of every frame (c2w=...)")
        return se3_fps(c2w, k, self.alpha, d_max_mode=self.d_max_mode, percentile=self.percentile)


@dataclass
class UniformSampler:
    """:func:`uniform_frames` behind :class:`FrameSampler` (needs ``num_frames``, or ``c2w``/``frames``
    to count them).

    Example:
        >>> UniformSampler()(4, num_frames=10).tolist()
        [0, 3, 6, 9]
    """

    name: str = "uniform"

    def __call__(self, k: int, *, c2w=None, frames=None, num_frames=None) -> Tensor:
        if num_frames is None:
            if c2w is not None:
                num_frames = len(c2w)
            elif isinstance(frames, (str, Path)):
                num_frames = _video_frame_count(frames)
            elif frames is not None:
                num_frames = len(frames)
            else:
                raise ValueError("UniformSampler needs num_frames (or c2w / frames to count them)")
        return uniform_frames(int(num_frames), k)


@dataclass
class FlowSampler:
    """:func:`flow_fps` behind :class:`FrameSampler` (needs ``frames``)."""

    config: FlowFPSConfig = FlowFPSConfig()
    name: str = "flowfps"

    def __call__(self, k: int, *, c2w=None, frames=None, num_frames=None) -> Tensor:
        if frames is None:
            raise ValueError("FlowSampler needs the video frames (frames=path or image array)")
        return flow_fps(frames, k, config=self.config, num_frames=num_frames)
