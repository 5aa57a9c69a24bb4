"""Perf smoke test against the spec's speed-peer numbers (rasterizer.md §13.3), generous margins."""

from __future__ import annotations

import time

import pytest
import torch
from _render_fixtures import single_thread

from dyn3d.render import rasterization

_single_thread = pytest.fixture(autouse=True)(single_thread)


def _bench_scene(n: int, w: int, h: int):
    """The spec's benchmark recipe (seed 0, SH degree 3, identity camera, f = 0.9·W)."""
    g = torch.Generator().manual_seed(0)
    means = torch.cat([torch.rand(n, 2, generator=g) * 2.4 - 1.2, torch.rand(n, 1, generator=g) * 3 + 2], 1)
    quats = torch.randn(n, 4, generator=g)
    scales = torch.exp(torch.rand(n, 3, generator=g) * 1.7 - 4.5)
    opac = torch.sigmoid(torch.randn(n, generator=g))
    sh = torch.randn(n, 16, 3, generator=g) * 0.3
    sh[:, 1:] *= 0.2
    K = torch.tensor([[[0.9 * w, 0, w / 2], [0, 0.9 * w, h / 2], [0, 0, 1]]])
    return means, quats, scales, opac, sh, torch.eye(4)[None], K


@pytest.mark.slow
def test_forward_10k_256_faster_than_the_peer():
    """The peer (gsplat torch stages + vectorised compositor) takes ≈ 0.59 s on an idle 2-core CPU.

    CPU time of this process is used, not wall time, so that other jobs on a shared machine do
    not make the test flaky; dyn3d typically needs 0.1-0.2 s of one core here.
    """
    args = _bench_scene(10_000, 256, 256)
    with torch.inference_mode():
        rasterization(*args, 256, 256, sh_degree=3)  # warm-up
        best = float("inf")
        for _ in range(3):
            t0 = time.process_time()
            img, alpha, meta = rasterization(*args, 256, 256, sh_degree=3)
            best = min(best, time.process_time() - t0)
    assert meta["n_isects"] > 20_000 and alpha.mean() > 0.3
    assert best < 0.59, best
