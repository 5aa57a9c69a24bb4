"""CUDA parity: the same code path on a GPU matches the CPU to 1e-4 (skipped without CUDA)."""

from __future__ import annotations

import pytest
import torch
from _render_fixtures import cameras, random_scene

from dyn3d.render import rasterization

pytestmark = [pytest.mark.gpu,
              pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")]


@pytest.mark.parametrize("rasterize_mode", ["classic", "antialiased"])
def test_cuda_matches_cpu_forward_and_backward(rasterize_mode):
    scene = random_scene(2000, seed=0, dtype=torch.float32)
    vms, Ks = cameras(128, 96, dtype=torch.float32)
    outs = {}
    for dev in ("cpu", "cuda"):
        params = [t.to(dev).requires_grad_(True) for t in scene]
        img, alpha, _ = rasterization(*params, vms.to(dev), Ks.to(dev), 128, 96, sh_degree=3,
                                      render_mode="RGB+D", rasterize_mode=rasterize_mode)
        assert img.device.type == dev
        (img[..., :3].sum() + img[..., 3].mean() + alpha.sum()).backward()
        outs[dev] = [img.detach().cpu(), alpha.detach().cpu()] + [p.grad.cpu() for p in params]
    for name, a, b in zip(["img", "alpha", "means", "quats", "scales", "opac", "sh"], outs["cpu"], outs["cuda"]):
        scale = max(1.0, a.abs().max().item())
        assert (a - b).abs().max().item() <= 1e-4 * scale, name
