"""A compiled CPU compositor for inference: the exact per-pixel rule of :mod:`.composite`, per tile.

:func:`~dyn3d.render.composite.rasterize_to_pixels` hands its tiles here when nothing needs a
gradient, the tensors live on the CPU and `numba <https://numba.pydata.org>`_ imports (it is a
dependency, but the torch scan stays as the fallback, so a platform without numba only renders
slower). Nothing is compiled at install time: numba's LLVM (shipped in the llvmlite wheel) compiles
the kernels on first use (5–10 s with the binning's) and caches them on disk.

The rule is the torch scan's (spec §10.3): per pixel, Gaussians in depth order, α = min(alpha_max,
o·exp(−σ)), skip α < alpha_min, stop **without adding** once T·(1 − α) ≤ t_min. What differs is
only which (pixel, Gaussian) pairs are looked at:

* a tile visits its depth list Gaussian by Gaussian (the list stays in cache) and each Gaussian
  only the pixel centres inside its ellipse {σ ≤ ln(o / alpha_min)} (an interval per row of its
  box), widened by a relative 1e-3 in σ and 1e-3 px so that rounding can never drop a pixel the
  rule accepts; outside it α < alpha_min holds exactly, so the pixels skipped are those the rule
  skips;
* a stopped pixel, a row whose pixels all stopped and a tile whose pixels all stopped are never
  evaluated again;
* one thread owns a tile, so the image does not depend on the thread count (bit-identical with 1
  or 8 threads); each thread takes one contiguous run of tiles, cut at equal shares of the summed
  depth-list lengths, because tiles cost very different amounts.

α along a row is not an ``exp`` per pixel: ln α is quadratic in the column, so each row of a
Gaussian's ellipse starts from one ``exp`` (in float64, where the terms of ln α do not cancel) and
steps by two float64 products per pixel (α(q+1) = α(q)·R, R ← R·exp(−a)); the drift over a row is
~1e-15, and α is rounded to the image dtype before the rule applies it.

Images agree with the torch scan to float32 round-off, and with the float64 oracle as closely as
the scan does: on the garden scene both are within 1.2e-3 of a float64 render at ~70 of 272,160
pixels (where α or T sits on a threshold, 1/255 or 1e-4, within round-off) and within 1e-5
elsewhere; compiled and scan differ by more than 1e-5 at one pixel. The float64 brute-force oracle
tests (tests/test_render_oracle.py) run on both compositors, and
tests/test_render_composite_numba.py covers the agreement, threads and fallbacks.
"""

from __future__ import annotations

import math
import os
import types
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import torch
from torch import Tensor

__all__ = ["available", "composite_tiles", "unavailable_reason"]

_REASON: str | None = None
try:  # numba is a dependency; a platform without its wheel falls back to the torch scan
    import numba as _nb
except Exception as _exc:  # noqa: BLE001 - any import failure means the fallback, with its reason
    _nb = None
    _REASON = f"numba does not import ({type(_exc).__name__}: {_exc})"


def available() -> bool:
    """Whether the compiled compositor can run here (numba imports and ``DYN3D_COMPOSITOR`` is not
    ``torch``).

    Example:
        >>> isinstance(available(), bool)
        True
    """
    return _nb is not None and os.environ.get("DYN3D_COMPOSITOR", "auto") != "torch"


def unavailable_reason() -> str | None:
    """Why :func:`available` is False (None when it is True).

    Example:
        >>> (unavailable_reason() is None) == available()
        True
    """
    if os.environ.get("DYN3D_COMPOSITOR", "auto") == "torch":
        return "DYN3D_COMPOSITOR=torch"
    return _REASON


def _prepare_source(means2d, conics, opac, consts, flags, log_os, smaxs, boxes):  # pragma: no cover - compiled
    # per Gaussian, once (not once per tile it touches): whether it can add colour (0), is skipped (1)
    # or has a conic that is not positive definite (2); log o; the σ bound; its box half-widths
    alpha_min = consts[1]
    grow = np.float32(1.001)
    for g in _prange(opac.shape[0]):
        o = opac[g]
        flags[g] = 1
        if not o >= alpha_min:  # α ≤ o < alpha_min everywhere (also catches NaN)
            continue
        a = conics[g, 0]
        b = conics[g, 1]
        c = conics[g, 2]
        det = a * c - b * b
        if not (a > 0 and det > 0):
            if not (a != a or det != det):  # NaN conics are skipped like NaN means
                flags[g] = 2
            continue
        if not (abs(means2d[g, 0]) < 1e7 and abs(means2d[g, 1]) < 1e7):
            continue
        flags[g] = 0
        log_os[g] = math.log(np.float64(o))
        smax = math.log(o / alpha_min) * grow + np.float32(1e-4)
        smaxs[g] = smax
        boxes[g, 0] = min(math.sqrt(2.0 * smax * c / det), 1e7)
        boxes[g, 1] = min(math.sqrt(2.0 * smax * a / det), 1e7)
        boxes[g, 2] = 1.0 / a
        boxes[g, 3] = math.exp(-np.float64(a))


@contextmanager
def numba_threads() -> Iterator[int]:
    """Run numba's parallel kernels on torch's intra-op thread budget, and leave that budget as it was.

    numba's OpenMP pool shares torch's OpenMP runtime: starting it, or setting its thread count,
    also sets torch's (a ``torch.set_num_threads(1)`` made before the first compiled render came
    back as 2, so build workers would have oversubscribed the cores). This reads torch's count
    first, gives numba the same, and restores torch's afterwards.

    Example:
        >>> import torch
        >>> before = torch.get_num_threads()
        >>> with numba_threads() as n:
        ...     pass
        >>> n == before or n == _nb.config.NUMBA_NUM_THREADS, torch.get_num_threads() == before
        (True, True)
    """
    before = torch.get_num_threads()
    threads = max(1, min(before, _nb.config.NUMBA_NUM_THREADS))
    try:
        if threads > 1:  # one thread runs the serial builds: numba's pool is never started for it
            _nb.set_num_threads(threads)
        yield threads
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)


def _as_dtype_of(x, like):  # noqa: ARG001 - typed by its numba overload below
    """``x`` cast to the float type of ``like`` (in compiled code; see the overload)."""
    return type(like)(x)


def _kernel_source(bounds, tiles, starts, counts, fid, means2d, conics, flags, log_os, smaxs, boxes, feats, tile_w,
                   tile_h, ts, width, height, consts, out_c, out_t, pairs, indefinite):  # pragma: no cover - compiled
    # the thresholds come in an array of the image dtype, so float32 images stay float32 throughout
    alpha_max = consts[0]
    alpha_min = consts[1]
    t_min = consts[2]
    d_ = feats.shape[1]
    p_ = ts * ts
    per_img = tile_w * tile_h
    one = np.float32(1.0)
    for w in _prange(bounds.shape[0] - 1):
        for i in range(bounds[w], bounds[w + 1]):
            tile = tiles[i]
            local = tile % per_img
            x0 = (local % tile_w) * ts
            y0 = (local // tile_w) * ts
            nx = min(ts, width - x0)
            ny = min(ts, height - y0)
            T = np.ones(p_, dtype=out_t.dtype)
            C = np.zeros((p_, d_), dtype=out_c.dtype)
            alive = nx * ny
            row_alive = np.full(ts, nx, dtype=np.int64)
            n_pairs = 0
            st = starts[i]
            for k in range(counts[i]):
                g = fid[st + k]
                state = flags[g]
                if state != 0:
                    if state == 2:
                        indefinite[i] += 1
                    continue
                mx = means2d[g, 0]
                my = means2d[g, 1]
                a = conics[g, 0]
                b = conics[g, 1]
                c = conics[g, 2]
                log_o = log_os[g]
                smax = smaxs[g]
                hx = boxes[g, 0]
                hy = boxes[g, 1]
                inv_a = boxes[g, 2]
                # loaded once: LLVM cannot prove that the stores into C leave feats alone
                f0 = feats[g, 0]
                f1 = feats[g, 1] if d_ > 1 else f0
                f2 = feats[g, 2] if d_ > 2 else f0
                # pixel centres x0 + q + ½ inside [mx − hx, mx + hx]
                q0 = max(0, int(math.ceil(mx - hx - 0.5 - x0)))
                q1 = min(nx - 1, int(math.floor(mx + hx - 0.5 - x0)))
                r0 = max(0, int(math.ceil(my - hy - 0.5 - y0)))
                r1 = min(ny - 1, int(math.floor(my + hy - 0.5 - y0)))
                if q0 > q1 or r0 > r1:
                    continue
                for r in range(r0, r1 + 1):
                    if row_alive[r] == 0:
                        continue
                    dy = my - (np.float32(y0 + r) + np.float32(0.5))
                    # σ(dx) = ½a·dx² + b·dy·dx + ½c·dy² ≤ smax: dx between the roots (with slack)
                    bdy = b * dy
                    disc = bdy * bdy - a * (c * dy * dy - 2.0 * smax)
                    if disc < 0:
                        continue
                    sq = math.sqrt(disc)
                    # dx = mx − centre; centre = x0 + q + ½ ⇒ q = mx − dx − ½ − x0
                    dlo = (-bdy - sq) * inv_a
                    dhi = (-bdy + sq) * inv_a
                    qa = max(q0, int(math.ceil(mx - dhi - 0.5 - x0 - 1e-3)))
                    qb = min(q1, int(math.floor(mx - dlo - 0.5 - x0 + 1e-3)))
                    if qa > qb:
                        continue
                    # exp(σ) along the row by its recurrence: ln α is quadratic in the column, so
                    # α(q + 1) = α(q)·R(q) with R(q + 1) = R(q)·exp(−a). Two float64 products per
                    # pixel instead of an exp (the kernel's cost); float64 keeps the drift over a
                    # tile's row at ~1e-15, far inside float32 round-off of σ itself.
                    # the start in float64 too: in float32 the terms of ln α cancel (|b·dx·dy| ≫ σ
                    # for thin Gaussians), which cost up to 3e-6 of α
                    dx = np.float64(mx) - (np.float64(x0 + qa) + 0.5)
                    dy64 = np.float64(my) - (np.float64(y0 + r) + 0.5)
                    a64 = np.float64(a)
                    b64 = np.float64(b)
                    e = math.exp(log_o - (0.5 * (a64 * dx * dx + np.float64(c) * dy64 * dy64) + b64 * dx * dy64))
                    ratio = math.exp(a64 * (dx - 0.5) + b64 * dy64)
                    shrink = boxes[g, 3]
                    for q in range(qa, qb + 1):
                        alpha = _as_dtype_of(e, alpha_max)  # float32 images composite in float32
                        e *= ratio
                        ratio *= shrink
                        p = r * ts + q
                        t = T[p]
                        if t <= 0:
                            continue
                        n_pairs += 1
                        if alpha < alpha_min:
                            continue
                        if alpha > alpha_max:
                            alpha = alpha_max
                        t_next = t * (one - alpha)
                        if t_next <= t_min:
                            T[p] = -t  # stopped: keep the last accepted T (negated = stopped)
                            alive -= 1
                            row_alive[r] -= 1
                            continue
                        w = alpha * t
                        if d_ == 3:  # RGB, the common case, unrolled
                            C[p, 0] += w * f0
                            C[p, 1] += w * f1
                            C[p, 2] += w * f2
                        else:
                            for d in range(d_):
                                C[p, d] += w * feats[g, d]
                        T[p] = t_next
                if alive == 0:
                    break
            for r in range(ny):
                for q in range(nx):
                    p = r * ts + q
                    out_t[i, p] = abs(T[p])
                    for d in range(d_):
                        out_c[i, p, d] = C[p, d]
            pairs[i] = n_pairs


def _serial_twin(fn):  # noqa: ANN001, ANN201 - a plain-Python function in, its renamed copy out
    """A copy of ``fn`` under another qualified name, so that numba caches its serial build apart."""
    twin = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__ + "_serial", fn.__defaults__, fn.__closure__)
    twin.__qualname__ = fn.__qualname__ + "_serial"
    return twin


def compile_pair(fn):  # noqa: ANN001, ANN201
    """``(parallel, serial)`` numba builds of ``fn``. The serial one (prange runs as range) never
    starts numba's OpenMP pool: with one thread a render then leaves the process safe to fork, as the
    torch path does (GNU OpenMP aborts a forked child of a process that used it)."""
    return (_nb.njit(parallel=True, cache=True, nogil=True)(fn),
            _nb.njit(parallel=False, cache=True, nogil=True)(_serial_twin(fn)))


_KERNEL = _PREPARE = None
if _nb is not None:
    _prange = _nb.prange

    @_nb.extending.overload(_as_dtype_of)
    def _as_dtype_of_typed(x, like):  # noqa: ANN001, ANN202
        if like == _nb.types.float32:
            return lambda x, like: np.float32(x)
        return lambda x, like: np.float64(x)

    try:
        _PREPARE = compile_pair(_prepare_source)
        _KERNEL = compile_pair(_kernel_source)
    except Exception as _exc:  # noqa: BLE001
        _nb, _REASON = None, f"numba cannot compile the compositor ({type(_exc).__name__}: {_exc})"
else:  # pragma: no cover - only without numba
    _prange = range


def composite_tiles(
    tiles: Tensor, starts: Tensor, counts: Tensor, fid: Tensor, means2d: Tensor, conics: Tensor,
    opacities: Tensor, colors: Tensor, tile_w: int, tile_h: int, tile_size: int, width: int, height: int,
    *, alpha_max: float, alpha_min: float, t_min: float,
) -> tuple[Tensor, Tensor, int] | None:
    """Composite the non-empty tiles ``tiles [A]`` of a binned scene, without autograd.

    Args:
        tiles: ``[A]`` flat tile ids (image · tile_h · tile_w + row · tile_w + column).
        starts, counts: ``[A]`` the tile's run in ``fid``.
        fid: ``[M]`` rows of the flattened Gaussians, sorted by (tile, depth).
        means2d: ``[G, 2]``; conics ``[G, 3]`` (a, b, c); opacities ``[G]``; colors ``[G, D]``
            (``G`` = images · Gaussians, the rows ``fid`` points at).

    Returns:
        ``colors [A, ts², D]`` (no background), final transmittance ``[A, ts²]`` (1 outside the
        image) and the number of (pixel, Gaussian) pairs evaluated; None when a binned Gaussian
        that could add colour has a conic that is not positive definite (the kernel's ellipse
        bound needs one; the torch scan applies the rule to any conic).

    Example:
        >>> import torch
        >>> if available():
        ...     c, t, n = composite_tiles(
        ...         torch.tensor([0]), torch.tensor([0]), torch.tensor([1]), torch.tensor([0]),
        ...         torch.tensor([[0.5, 0.5]]), torch.tensor([[1.0, 0.0, 1.0]]), torch.tensor([0.5]),
        ...         torch.ones(1, 1), 1, 1, 1, 1, 1, alpha_max=0.999, alpha_min=1 / 255, t_min=1e-4)
        ...     print(c.flatten().tolist(), t.flatten().tolist(), n)
        ... else:
        ...     print([0.5], [0.5], 1)
        [0.5] [0.5] 1
    """
    if _KERNEL is None:
        raise RuntimeError(f"the compiled compositor is unavailable: {unavailable_reason()}")
    if tiles.device.type != "cpu":
        raise ValueError(f"composite_tiles runs on the CPU, got tensors on {tiles.device}")
    dtype = means2d.dtype
    n_act, p_, d_ = tiles.numel(), tile_size * tile_size, colors.shape[-1]
    out_c = torch.zeros(n_act, p_, d_, dtype=dtype)  # pixels of border tiles outside the image stay 0 / 1
    out_t = torch.ones(n_act, p_, dtype=dtype)
    pairs = torch.zeros(n_act, dtype=torch.int64)
    indefinite = torch.zeros(n_act, dtype=torch.int64)
    if n_act == 0:
        return out_c, out_t, 0

    def arr(x: Tensor, dt: torch.dtype | None = None) -> np.ndarray:
        return x.detach().to(dt or x.dtype).contiguous().numpy()

    with numba_threads() as threads:
        # one contiguous run of tiles per thread (neighbouring tiles share Gaussians, which stay in
        # cache), cut where the summed depth-list lengths, a proxy of the cost, reach equal shares:
        # tiles cost very different amounts, and an even split by count left 36 / 64 %
        cum = torch.cumsum(counts.double(), 0)
        cuts = torch.searchsorted(cum, cum[-1] * torch.arange(1, threads, dtype=torch.float64) / threads)
        bounds = torch.cat([cuts.new_zeros(1), cuts, cuts.new_full((1,), n_act)])
        # int32 ids stay int32 (numba compiles one kernel per dtype): no copy of the [M] list
        fid_dt = fid.dtype if fid.dtype in (torch.int32, torch.int64) else torch.int64
        consts = np.array([alpha_max, alpha_min, t_min], dtype=out_t.numpy().dtype)
        m2, con, op = arr(means2d, dtype), arr(conics, dtype), arr(opacities, dtype)
        n_g = op.shape[0]
        flags = np.empty(n_g, dtype=np.int8)
        log_os = np.empty(n_g, dtype=np.float64)  # the kernel's α is evaluated in float64
        smaxs = np.empty(n_g, dtype=op.dtype)
        boxes = np.empty((n_g, 4), dtype=np.float64)
        pick = 0 if threads > 1 else 1
        _PREPARE[pick](m2, con, op, consts, flags, log_os, smaxs, boxes)
        _KERNEL[pick](arr(bounds, torch.int64), arr(tiles, torch.int64), arr(starts, torch.int64),
                      arr(counts, torch.int64), arr(fid, fid_dt), m2, con, flags, log_os, smaxs, boxes,
                      arr(colors, dtype), int(tile_w), int(tile_h), int(tile_size), int(width), int(height),
                      consts, out_c.numpy(), out_t.numpy(), pairs.numpy(), indefinite.numpy())
        if int(indefinite.sum()) > 0:
            return None
        return out_c, out_t, int(pairs.sum())
