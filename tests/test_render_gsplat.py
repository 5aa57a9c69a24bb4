"""dyn3d's projection, SH and binning stages against gsplat 1.5.3's torch reference (optional oracle).

Skipped cleanly when gsplat is not installed (``pip install gsplat==1.5.3 --no-deps``). gsplat's CUDA
backend is stubbed before import (tests/_gsplat.py), so nothing is ever compiled.
"""

from __future__ import annotations

import pytest
import torch
from _gsplat import load_gsplat_torch_impl
from _render_fixtures import cameras, random_scene, single_thread

from dyn3d.render import (
    fully_fused_projection,
    isect_offset_encode,
    isect_tiles,
    quat_scale_to_covar,
    spherical_harmonics,
    tile_grid,
    world_to_cam,
)

gs = load_gsplat_torch_impl()
pytestmark = pytest.mark.skipif(gs is None, reason="gsplat 1.5.3 not installed (optional oracle)")
_single_thread = pytest.fixture(autouse=True)(single_thread)
W, H = 64, 48


@pytest.fixture(scope="module")
def scene():
    return random_scene(300, seed=7, dtype=torch.float32)


def test_covariance_and_world_to_cam(scene):
    means, quats, scales, _, _ = scene
    cov = quat_scale_to_covar(quats, scales)
    ref, _ = gs._quat_scale_to_covar_preci(quats, scales, compute_preci=False)
    assert (cov - ref).abs().max() <= 1e-6
    vms, _ = cameras(W, H, dtype=torch.float32)
    mc, cc = world_to_cam(means, cov, vms)
    rmc, rcc = gs._world_to_cam(means, ref, vms)
    assert (mc - rmc).abs().max() <= 1e-6 and (cc - rcc).abs().max() <= 1e-6


@pytest.mark.parametrize("antialiased", [False, True])
def test_fully_fused_projection(scene, antialiased):
    means, quats, scales, _, _ = scene
    vms, Ks = cameras(W, H, dtype=torch.float32)
    cov = quat_scale_to_covar(quats, scales)
    p = fully_fused_projection(means, cov, vms, Ks, W, H, calc_compensations=antialiased)
    radii, m2d, depths, conics, comp = gs._fully_fused_projection(
        means, cov, vms, Ks, W, H, calc_compensations=antialiased)
    assert torch.equal(p.radii, radii)  # same 3.33σ rule without opacities
    v = radii[..., 0] > 0
    assert v.sum() > 100
    assert (p.means2d - m2d)[v].abs().max() <= 1e-4  # pixels ~ 1e2: 1e-6 relative
    assert (p.depths - depths).abs().max() <= 1e-6
    rel = ((p.conics - conics).abs() / conics.abs().clamp(min=1e-3))[v]
    assert rel.max() <= 1e-5
    if antialiased:
        assert (p.compensations - comp)[v].abs().max() <= 1e-6


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_spherical_harmonics(degree):
    g = torch.Generator().manual_seed(degree)
    dirs = torch.randn(500, 3, generator=g)
    coeffs = torch.randn(500, 16, 3, generator=g)
    ours = spherical_harmonics(degree, dirs, coeffs)
    ref = gs._spherical_harmonics(degree, dirs, coeffs)
    assert (ours - ref).abs().max() <= 1e-5  # values ~ 1..10 in float32
    ours64 = spherical_harmonics(degree, dirs.double(), coeffs.double())
    ref64 = gs._spherical_harmonics(degree, dirs.double(), coeffs.double())
    assert (ours64 - ref64).abs().max() <= 1e-12


@pytest.mark.parametrize("tile_size", [16, 8])
def test_tile_binning_identical(scene, tile_size):
    means, quats, scales, _, _ = scene
    vms, Ks = cameras(W, H, dtype=torch.float32)
    cov = quat_scale_to_covar(quats, scales)
    p = fully_fused_projection(means, cov, vms, Ks, W, H)
    tw, th = tile_grid(W, H, tile_size)
    tpg, ids, flat = isect_tiles(p.means2d, p.radii, p.depths, tile_size, tw, th)
    rtpg, rids, rflat = gs._isect_tiles(p.means2d, p.radii, p.depths, tile_size, tw, th)
    assert torch.equal(tpg, rtpg) and torch.equal(ids, rids) and torch.equal(flat, rflat)
    off = isect_offset_encode(ids, vms.shape[0], tw, th)
    assert torch.equal(off, gs._isect_offset_encode(rids, vms.shape[0], tw, th))
