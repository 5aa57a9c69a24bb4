"""The compositor's threaded tile-group scan (issue 23): the same image, bit for bit, whatever the
number of threads, and torch's thread setting left as it was."""

from __future__ import annotations

import pytest
import torch

from dyn3d.render import rasterization
from dyn3d.render.composite import scan_threads


def _scene(n: int = 3000, size: int = 64):
    g = torch.Generator().manual_seed(0)
    means = torch.empty(n, 3)
    means[:, :2] = torch.rand(n, 2, generator=g) * 2.4 - 1.2
    means[:, 2] = torch.rand(n, generator=g) * 3 + 2
    K = torch.tensor([[[0.9 * size, 0, size / 2], [0, 0.9 * size, size / 2], [0, 0, 1]]])
    return (means, torch.randn(n, 4, generator=g), torch.exp(torch.rand(n, 3, generator=g) * 1.7 - 4.5),
            torch.sigmoid(torch.randn(n, generator=g)), torch.rand(n, 3, generator=g), torch.eye(4)[None], K,
            size, size)


@pytest.mark.parametrize("mode", ["RGB", "RGB+ED"])
def test_threads_give_the_same_image(mode):
    args = _scene()
    before = torch.get_num_threads()
    try:
        images = {}
        for threads in (1, 2):
            torch.set_num_threads(threads)
            with torch.no_grad():  # max_pairs small: many tile groups, so two threads share them
                img, alpha, meta = rasterization(*args, tile_size=8, max_pairs=1 << 12, render_mode=mode)
            images[threads] = (img, alpha, meta["pairs_evaluated"])
            assert torch.get_num_threads() == threads  # restored after the scan
        assert torch.equal(images[1][0], images[2][0]) and torch.equal(images[1][1], images[2][1])
        assert images[1][2] == images[2][2] > 0
    finally:
        torch.set_num_threads(before)


def test_training_path_unchanged_by_threads():
    args = list(_scene(n=800, size=32))
    before = torch.get_num_threads()
    grads = []
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            means = args[0].clone().requires_grad_(True)
            img, _, _ = rasterization(means, *args[1:], tile_size=8, max_pairs=1 << 12)
            img.sum().backward()
            grads.append(means.grad)
    finally:
        torch.set_num_threads(before)
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-5, atol=1e-6)


def test_scan_threads_bounds():
    assert scan_threads(1) == 1
    assert 1 <= scan_threads(100) <= torch.get_num_threads()
