"""Random scenes and cameras shared by the rasterizer tests."""

from __future__ import annotations

import math

import torch


def random_scene(n: int = 300, seed: int = 0, sh_degree: int = 3, dtype=torch.float64):
    """Gaussians in front of, behind and beside a camera at the origin looking down +z.

    About 10 % lie behind the camera, 10 % far off-screen, and a cluster of large, nearly opaque
    Gaussians makes pixels saturate so the T ≤ 1e-4 stop is exercised.
    """
    g = torch.Generator().manual_seed(seed)
    means = torch.empty(n, 3, dtype=torch.float64)
    means[:, :2] = torch.rand(n, 2, generator=g, dtype=torch.float64) * 2.4 - 1.2
    means[:, 2] = torch.rand(n, generator=g, dtype=torch.float64) * 3 + 1.5
    nb, no = n // 10, n // 10
    means[:nb, 2] = -torch.rand(nb, generator=g, dtype=torch.float64) * 2 - 0.1  # behind
    means[nb : nb + no, 0] += 8.0  # off-screen to the right
    quats = torch.randn(n, 4, generator=g, dtype=torch.float64)
    scales = torch.exp(torch.rand(n, 3, generator=g, dtype=torch.float64) * 1.8 - 4.2)
    opac = torch.sigmoid(torch.randn(n, generator=g, dtype=torch.float64) * 1.5)
    dense = slice(nb + no, nb + no + n // 5)
    scales[dense] = 0.1 + 0.1 * torch.rand(scales[dense].shape, generator=g, dtype=torch.float64)
    means[dense, :2] *= 0.5
    opac[dense] = 0.97 + 0.03 * torch.rand(opac[dense].shape, generator=g, dtype=torch.float64)
    k = (sh_degree + 1) ** 2
    sh = torch.randn(n, k, 3, generator=g, dtype=torch.float64) * 0.3
    sh[:, 1:] *= 0.4
    return [t.to(dtype) for t in (means, quats, scales, opac, sh)]


def cameras(width: int = 64, height: int = 48, dtype=torch.float64):
    """Three cameras: identity, a translated one, one yawed by 20° with an off-centre principal point."""
    vms = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
    vms[1, :3, 3] = torch.tensor([0.15, -0.1, 0.4], dtype=torch.float64)
    a = math.radians(20)
    vms[2, :3, :3] = torch.tensor([[math.cos(a), 0, -math.sin(a)], [0, 1, 0],
                                   [math.sin(a), 0, math.cos(a)]], dtype=torch.float64)
    vms[2, :3, 3] = torch.tensor([0.3, 0.05, 0.2], dtype=torch.float64)
    f = 0.9 * width
    Ks = torch.tensor([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]], dtype=torch.float64).repeat(3, 1, 1)
    Ks[2, 0, 2] += 5.3
    Ks[2, 1, 2] -= 3.1
    return vms.to(dtype), Ks.to(dtype)


def single_thread():
    """Generator for an autouse fixture: run with one intra-op thread, then restore.

    The CI machine is shared by several jobs; OpenMP parallel regions on oversubscribed cores make
    small renders 10-20× slower, one thread keeps these tests fast and their timing stable.
    """
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(old)
