"""The compiled projection (dyn3d.render.projection_numba) against the torch stages, the conservative
closed-form tile test shared by both binnings, and the packed-id gather."""

from __future__ import annotations

import math
import platform

import pytest
import torch
from _render_fixtures import cameras, random_scene

from dyn3d.render import composite_numba as cn
from dyn3d.render import rasterization
from dyn3d.render import rasterize as rz
from dyn3d.render.projection import fully_fused_projection, quat_scale_to_covar
from dyn3d.render.rasterize import _features
from dyn3d.render.tile_binning import _tile_reaches_ellipse, isect_tiles, tile_grid

W, H = 160, 120
needs_numba = pytest.mark.skipif(not cn.available(), reason=f"compiled kernels unavailable: {cn.unavailable_reason()}")


def _scene(n: int = 2000, seed: int = 0):
    means, quats, scales, opac, sh = random_scene(n, seed=seed, dtype=torch.float32)
    quats[:5] *= 7.0  # unnormalised quaternions are normalised inside, by both
    means[5] = float("nan")  # a NaN Gaussian is culled by both
    vms, Ks = cameras(W, H, dtype=torch.float32)
    Ks = Ks.clone()
    Ks[:, :2] *= 2.5
    return means, quats, scales, opac, sh, vms, Ks


#: where the torch CPU kernels are the AVX2 build this was measured on, the compiled projection
#: reproduces their bits (their sum orders included); elsewhere it agrees to round-off
BITWISE = platform.machine() in ("x86_64", "AMD64") and torch.backends.cpu.get_cpu_capability() == "AVX2"


def _assert_same_projection(got, want, feats_got=None, feats_want=None):
    if BITWISE:
        vis = (want.radii > 0).all(-1)
        assert torch.equal(got.radii, want.radii) and vis.sum() > 500
        for name in ("means2d", "depths", "conics", "compensations"):
            a, b = getattr(got, name), getattr(want, name)
            assert (a is None) == (b is None) and (a is None or torch.equal(a[vis], b[vis])), name
        assert feats_want is None or torch.equal(feats_got[vis], feats_want[vis])
        return
    assert got.radii.dtype == torch.int32 and got.radii.shape == want.radii.shape
    off = (got.radii != want.radii).any(-1)
    assert off.float().mean() <= 1e-3  # a ceil() within one ulp of an integer may flip
    assert (got.radii - want.radii).abs().max() <= 1
    vis = (want.radii > 0).all(-1) & ~off
    assert vis.sum() > 500
    # float32 round-off: torch's matrix products may sum in another order (x/z amplifies it in means2d)
    for name, rtol, atol in (("means2d", 1e-6, 1e-4), ("depths", 1e-6, 1e-6), ("conics", 1e-5, 1e-7)):
        a, b = getattr(got, name)[vis], getattr(want, name)[vis]
        assert torch.allclose(a, b, rtol=rtol, atol=atol), name
    if want.compensations is not None:
        assert torch.allclose(got.compensations[vis], want.compensations[vis], rtol=1e-5, atol=1e-7)
    if feats_want is not None:
        assert torch.allclose(feats_got[vis], feats_want[vis], rtol=1e-5, atol=1e-6)


@needs_numba
@pytest.mark.parametrize(("mode", "radius", "camera", "sh_degree", "use_covars"), [
    ("classic", "opacity", "pinhole", 3, False),
    ("antialiased", "opacity", "pinhole", 2, False),
    ("classic", "3.33", "pinhole", 1, True),
    ("classic", "opacity", "ortho", 0, False),
])
def test_compiled_projection_equals_the_torch_stages(mode, radius, camera, sh_degree, use_covars):
    from dyn3d.render.projection_numba import project_compiled

    means, quats, scales, opac, sh, vms, Ks = _scene()
    if camera == "ortho":
        Ks = Ks.clone()
        Ks[:, :2, :2] = torch.tensor([[60.0, 0], [0, 60.0]])
    covars = quat_scale_to_covar(quats, scales)
    kw = dict(calc_compensations=mode == "antialiased", opacities=opac if radius == "opacity" else None,
              camera_model=camera)
    want = fully_fused_projection(means, covars, vms, Ks, W, H, **kw)
    feats_want = _features(sh, sh_degree, means, vms, 3, means.shape[0])
    got, feats = project_compiled(means, covars if use_covars else None, None if use_covars else quats,
                                  None if use_covars else scales, vms, Ks, W, H, colors=sh, sh_degree=sh_degree, **kw)
    assert (want.radii[:, 5] == 0).all() and (got.radii[:, 5] == 0).all()
    _assert_same_projection(got, want, feats, feats_want)


@needs_numba
def test_per_camera_sh_coefficients_and_no_colours():
    from dyn3d.render.projection_numba import project_compiled

    means, quats, scales, opac, sh, vms, Ks = _scene(seed=1)
    per_cam = sh[None].repeat(3, 1, 1, 1) * torch.tensor([1.0, 0.5, -1.0])[:, None, None, None]
    want = fully_fused_projection(means, quat_scale_to_covar(quats, scales), vms, Ks, W, H, opacities=opac)
    feats_want = _features(per_cam, 3, means, vms, 3, means.shape[0])
    got, feats = project_compiled(means, None, quats, scales, vms, Ks, W, H, opacities=opac, colors=per_cam,
                                  sh_degree=3)
    _assert_same_projection(got, want, feats, feats_want)
    got2, none = project_compiled(means, None, quats, scales, vms, Ks, W, H, opacities=opac)
    assert none is None and torch.equal(got2.radii, got.radii)


@needs_numba
def test_rasterization_takes_the_compiled_projection_only_where_it_may(monkeypatch):
    from dyn3d.render import projection_numba

    calls = []
    real = projection_numba.project_compiled
    monkeypatch.setattr(projection_numba, "project_compiled", lambda *a, **k: calls.append(1) or real(*a, **k))
    means, quats, scales, opac, sh, vms, Ks = _scene(300)
    args = (means, quats, scales, opac, sh, vms, Ks, W, H)
    img, _, _ = rasterization(*args, sh_degree=3)
    assert calls == [1]
    ref, _, _ = rasterization(*args, sh_degree=3, backend="torch")
    assert calls == [1] and (img - ref).abs().max() <= 2e-6
    rasterization(*[a.double() if torch.is_tensor(a) else a for a in args], sh_degree=3)  # float64: torch stages
    params = [t.clone().requires_grad_(True) for t in (means, quats, scales, opac, sh)]
    out, _, _ = rasterization(*params, vms, Ks, W, H, sh_degree=3)  # a gradient is needed: torch stages
    assert out.requires_grad and calls == [1]
    # coefficients the torch stages refuse go there for their error message
    with pytest.raises(ValueError, match="SH coefficients"):
        rasterization(*args[:4], sh[:, :, :2], *args[5:], sh_degree=3)
    assert calls == [1]
    assert not rz._compiled_projection("auto", 300, 3, 4, (300, 25, 3), means)  # degree 4: torch (its error)


@needs_numba
def test_gather_int32():
    from dyn3d.render.tile_binning_numba import gather_int32

    table = torch.randperm(1000, generator=torch.Generator().manual_seed(0)).int()
    ids = torch.randint(0, 1000, (5000,), generator=torch.Generator().manual_seed(1)).int()
    assert torch.equal(gather_int32(table, ids), table[ids.long()])
    with pytest.raises(ValueError, match="int32"):
        gather_int32(table.long(), ids)


def _brute_reaches(mu, conic, opac, tx, ty, ts, alpha_min=1 / 255):
    """Per candidate: whether any pixel centre of its tile has α = o·exp(−σ) ≥ alpha_min (float64)."""
    q = torch.arange(ts, dtype=torch.float64) + 0.5
    xs = tx.double()[:, None] * ts + q  # [M, ts]
    ys = ty.double()[:, None] * ts + q
    dx = (xs - mu[:, 0:1].double())[:, None, :]  # [M, 1, ts]
    dy = (ys - mu[:, 1:2].double())[:, :, None]  # [M, ts, 1]
    a, b, c = (conic.double()[:, i, None, None] for i in range(3))
    sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
    return (opac.double()[:, None, None] * torch.exp(-sigma) >= alpha_min).flatten(1).any(1)


def test_closed_form_tile_test_is_conservative_and_tight():
    # thin, rotated, tiny and huge ellipses against every tile around them
    g = torch.Generator().manual_seed(4)
    n, ts = 400, 8
    mu = torch.rand(n, 2, generator=g) * 64
    ang = torch.rand(n, generator=g) * math.pi
    s1 = torch.exp(torch.rand(n, generator=g) * 4 - 1)  # 0.4 .. 20 px
    s2 = s1 * torch.exp(-torch.rand(n, generator=g) * 4)  # down to 1/55 as wide
    cos, sin = torch.cos(ang), torch.sin(ang)
    cxx = cos**2 * s1**2 + sin**2 * s2**2 + 0.3
    cyy = sin**2 * s1**2 + cos**2 * s2**2 + 0.3
    cxy = cos * sin * (s1**2 - s2**2)
    det = cxx * cyy - cxy**2
    conic = torch.stack([cyy / det, -cxy / det, cxx / det], -1)
    opac = torch.rand(n, generator=g) * 0.99 + 0.01
    tiles = torch.cartesian_prod(torch.arange(12), torch.arange(12))  # tx, ty over a 96×96 area
    gi = torch.arange(n).repeat_interleave(tiles.shape[0])
    tx, ty = tiles[:, 0].repeat(n), tiles[:, 1].repeat(n)
    keep = _tile_reaches_ellipse(mu[gi], conic[gi], opac[gi], tx, ty, ts, 1 / 255, None)
    truth = _brute_reaches(mu[gi], conic[gi], opac[gi], tx, ty, ts)
    missed = int((truth & ~keep).sum())
    extra = int((keep & ~truth).sum())
    assert missed == 0
    assert extra <= 0.02 * int(keep.sum())  # the slack keeps only a few tiles the ellipse misses


def test_a_conic_that_is_not_positive_definite_keeps_every_tile():
    mu = torch.tensor([[20.0, 20.0]]).expand(4, 2)
    conic = torch.tensor([[1.0, 2.0, 1.0]]).expand(4, 3)  # det < 0
    keep = _tile_reaches_ellipse(mu, conic, torch.full((4,), 0.9), torch.tensor([0, 1, 5, 9]),
                                 torch.tensor([0, 3, 5, 9]), 8, 1 / 255, None)
    assert keep.all()
    radii = torch.tensor([[[40, 40]]], dtype=torch.int32)
    t, ids, _ = isect_tiles(mu[None, :1], radii, torch.ones(1, 1), 8, *tile_grid(64, 64, 8),
                            conics=conic[None, :1], opacities=torch.full((1, 1), 0.9))
    assert int(t) == 64  # the whole clamped 8×8 box
    if cn.available():
        from dyn3d.render.tile_binning_numba import isect_tiles_compiled

        t2, ids2, _, _ = isect_tiles_compiled(mu[None, :1].contiguous(), radii, torch.ones(1, 1), 8,
                                              *tile_grid(64, 64, 8), conics=conic[None, :1],
                                              opacities=torch.full((1, 1), 0.9))
        assert torch.equal(t, t2) and torch.equal(ids, ids2)
