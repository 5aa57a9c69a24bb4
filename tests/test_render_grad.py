"""Gradients of the rasterizer: float64 gradcheck through the whole chain, and a fitting test."""

from __future__ import annotations

import pytest
import torch
from _render_fixtures import single_thread

from dyn3d.render import rasterization

_single_thread = pytest.fixture(autouse=True)(single_thread)


def _tiny(seed: int, n: int = 4):
    g = torch.Generator().manual_seed(seed)
    d = torch.float64
    means = torch.cat([torch.rand(n, 2, generator=g, dtype=d) * 0.6 - 0.3,
                       torch.rand(n, 1, generator=g, dtype=d) + 2.0], 1)
    quats = torch.randn(n, 4, generator=g, dtype=d)
    scales = torch.rand(n, 3, generator=g, dtype=d) * 0.1 + 0.08
    opac = torch.rand(n, generator=g, dtype=d) * 0.5 + 0.3
    sh = torch.randn(n, 4, 3, generator=g, dtype=d) * 0.3
    return means, quats, scales, opac, sh


@pytest.mark.parametrize(("rasterize_mode", "render_mode", "max_pairs", "fast_mode"), [
    pytest.param("antialiased", "RGB+D", 1 << 22, False, marks=pytest.mark.slow),
    ("classic", "RGB+ED", 32, True),  # a tiny budget: many chunks and checkpointed depth segments
])
def test_gradcheck_float64(rasterize_mode, render_mode, max_pairs, fast_mode):
    means, quats, scales, opac, sh = _tiny(0, n=3)
    vm = torch.eye(4, dtype=torch.float64)[None]
    vm[0, :3, 3] = torch.tensor([0.02, -0.03, 0.1], dtype=torch.float64)
    K = torch.tensor([[[10.0, 0, 4.0], [0, 10.0, 3.0], [0, 0, 1]]], dtype=torch.float64)
    bg = torch.tensor([[0.2, 0.3, 0.4]], dtype=torch.float64)

    def fn(m, q, s, o, c, b, v):
        img, alpha, _ = rasterization(m, q, s, o, c, v, K, 8, 6, sh_degree=1, tile_size=4,
                                      render_mode=render_mode, rasterize_mode=rasterize_mode,
                                      backgrounds=b, max_pairs=max_pairs, slice_size=2)
        return img, alpha

    inputs = [t.clone().requires_grad_(True) for t in (means, quats, scales, opac, sh, bg, vm)]
    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-5, rtol=1e-4, fast_mode=fast_mode)


def test_gradients_zero_for_gaussians_behind_the_stop():
    """Gaussians every pixel stops before get exactly zero gradient (truncation is exact)."""
    d = torch.float64
    means = torch.tensor([[0.0, 0, 2.0], [0.0, 0, 2.1], [0.0, 0, 2.2], [0.0, 0, 3.0]], dtype=d,
                         requires_grad=True)
    quats = torch.tensor([[1.0, 0, 0, 0]] * 4, dtype=d)
    scales = torch.tensor([[2.0, 2.0, 0.1]] * 3 + [[0.1, 0.1, 0.1]], dtype=d)
    opac = torch.tensor([0.99, 0.99, 0.99, 0.9], dtype=d, requires_grad=True)
    colors = torch.rand(4, 3, dtype=d, requires_grad=True)
    K = torch.tensor([[[8.0, 0, 4], [0, 8.0, 4], [0, 0, 1]]], dtype=d)
    img, alpha, _ = rasterization(means, quats, scales, opac, colors, torch.eye(4, dtype=d)[None], K, 8, 8)
    (img.sum() + alpha.sum()).backward()
    assert colors.grad[3].abs().max() == 0 and opac.grad[3] == 0 and means.grad[3].abs().max() == 0
    assert colors.grad[:2].abs().min() > 0


@pytest.mark.slow
def test_fitting_reduces_l2_tenfold():
    """200 Adam steps on a few hundred Gaussians fit a target image (gradients are usable)."""
    torch.manual_seed(0)
    w, h, n = 24, 16, 160
    K = torch.tensor([[[28.0, 0, 16], [0, 28.0, 12], [0, 0, 1]]])
    vm = torch.eye(4)[None]
    yy, xx = torch.meshgrid(torch.linspace(0, 1, h), torch.linspace(0, 1, w), indexing="ij")
    target = torch.stack([xx, yy, 0.5 + 0.5 * torch.sin(6 * xx) * torch.cos(4 * yy)], -1)[None]
    means = torch.cat([torch.rand(n, 2) * 1.4 - 0.7, torch.rand(n, 1) * 0.5 + 1.2], 1).requires_grad_()
    quats = torch.randn(n, 4).requires_grad_()
    log_scales = torch.full((n, 3), -3.0).requires_grad_()
    logit_opac = torch.zeros(n).requires_grad_()
    colors = torch.full((n, 3), 0.5).requires_grad_()
    opt = torch.optim.Adam([
        {"params": [means], "lr": 2e-3}, {"params": [quats], "lr": 1e-2},
        {"params": [log_scales, logit_opac], "lr": 5e-2}, {"params": [colors], "lr": 5e-2},
    ])

    def loss_fn():
        img, _, _ = rasterization(means, quats, log_scales.exp(), torch.sigmoid(logit_opac), colors,
                                  vm, K, w, h)
        return ((img - target) ** 2).mean()

    with torch.no_grad():
        first = loss_fn().item()
    for _ in range(200):
        opt.zero_grad()
        loss = loss_fn()
        loss.backward()
        opt.step()
    with torch.no_grad():
        last = loss_fn().item()
    assert last * 10 <= first, (first, last)
