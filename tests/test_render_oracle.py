"""dyn3d.rasterization against a float64 brute-force sequential compositor (spec §10.3, §13.1)."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch
from _render_fixtures import cameras, random_scene, single_thread

from dyn3d import spec
from dyn3d.render import rasterization, sh
from dyn3d.render.reference import C0, C1, C2, C3, render_reference

W, H = 64, 48
BG = [0.1, 0.2, 0.3]
_single_thread = pytest.fixture(autouse=True)(single_thread)


@pytest.fixture(autouse=True, params=["numba", "torch"])
def compositor(request, monkeypatch):
    """Every test here runs on both compositors: the compiled one (the CPU default for renders
    without gradients) and the torch scan (the fallback, and the differentiable path)."""
    if request.param == "torch":
        monkeypatch.setenv("DYN3D_COMPOSITOR", "torch")
    else:
        monkeypatch.delenv("DYN3D_COMPOSITOR", raising=False)
        from dyn3d.render import composite_numba

        if not composite_numba.available():
            pytest.skip(f"compiled compositor unavailable: {composite_numba.unavailable_reason()}")
    return request.param


def test_reference_sh_constants_match_the_tables():
    # the reference derives them from closed forms, so a typo in either table shows up here
    assert (C0, C1) == (spec.SH_C0, sh.SH_C1) == (sh.SH_C0, sh.SH_C1)
    assert C2 == sh.SH_C2 and C3 == sh.SH_C3


def _oracle(scene, vms, Ks, stats=None, **kw):
    means, quats, scales, opac, sh = (t.double().numpy() for t in scene)
    outs = [render_reference(means, quats, scales, opac, sh, vms[c].double().numpy(),
                             Ks[c].double().numpy(), W, H, stats=stats, **kw)
            for c in range(vms.shape[0])]
    return np.stack([o[0] for o in outs]), np.stack([o[1] for o in outs])


def _render(scene, vms, Ks, **kw):
    means, quats, scales, opac, sh = scene
    bg = kw.pop("background", None)
    if bg is not None:
        kw["backgrounds"] = torch.tensor([bg] * vms.shape[0], dtype=means.dtype)
    img, alpha, meta = rasterization(means, quats, scales, opac, sh, vms, Ks, W, H, **kw)
    want = "torch" if os.environ.get("DYN3D_COMPOSITOR") == "torch" else "numba"
    assert meta["compositor"] == want
    return img.double().numpy(), alpha.double().numpy(), meta


@pytest.mark.parametrize("rasterize_mode", ["classic", "antialiased"])
@pytest.mark.parametrize("alpha_max", [0.999, 0.99])
@pytest.mark.parametrize("render_mode", ["RGB+D", "RGB+ED"])
def test_matches_sequential_oracle_float64(rasterize_mode, alpha_max, render_mode):
    scene = random_scene(300, seed=1)
    vms, Ks = cameras(W, H)
    kw = dict(sh_degree=3, render_mode=render_mode, rasterize_mode=rasterize_mode, alpha_max=alpha_max)
    stats: dict = {}
    ref_img, ref_alpha = _oracle(scene, vms, Ks, stats=stats, background=BG, **kw)
    img, alpha, meta = _render(scene, vms, Ks, background=BG, **kw)
    assert img.shape == (3, H, W, 4) and alpha.shape == (3, H, W, 1)
    assert np.abs(img - ref_img).max() <= 1e-6
    assert np.abs(alpha - ref_alpha).max() <= 1e-6
    # the scene really exercises the stop rule, and culls behind-camera / off-screen Gaussians
    assert stats["stopped"] > 0.02 * ref_alpha.size
    assert meta["gaussian_ids"].min() >= 60  # packed (gsplat's default): culled pairs are absent


@pytest.mark.parametrize("render_mode", ["RGB", "D", "ED"])
def test_single_mode_outputs(render_mode):
    scene = random_scene(300, seed=2, sh_degree=2)
    vms, Ks = cameras(W, H)
    kw = dict(sh_degree=2, render_mode=render_mode)
    ref_img, ref_alpha = _oracle(scene, vms, Ks, **kw)
    img, alpha, _ = _render(scene, vms, Ks, **kw)
    assert img.shape[-1] == (3 if render_mode == "RGB" else 1)
    assert np.abs(img - ref_img).max() <= 1e-6
    assert np.abs(alpha - ref_alpha).max() <= 1e-6


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("alpha_max", [0.999, 0.99])
def test_two_saturated_gaussians_hand_computed(alpha_max, dtype):
    """Spec §10.3: T after two saturated Gaussians is (1 − ALPHA_MAX)²; it stops iff that is ≤ 1e-4.

    In float32 (what gsplat's kernels use) the second Gaussian triggers the exclusive stop for both
    ALPHA_MAX values, so alpha = ALPHA_MAX. In float64 (1 − 0.99)² = 1.0000000000000018e-4 > 1e-4, so
    under 0.99 the second Gaussian is still added and alpha = 1 − (1 − 0.99)².
    """
    npt = np.float32 if dtype == torch.float32 else np.float64
    one_m = npt(1) - npt(alpha_max)
    stops = one_m * one_m <= npt(1e-4)
    want_alpha = float(npt(1) - one_m) if stops else float(npt(1) - one_m * one_m)
    want_rgb = [float(npt(alpha_max)), 0.0 if stops else float(npt(alpha_max) * one_m),
                float(one_m if stops else one_m * one_m)]
    means = torch.tensor([[0.0, 0.0, 2.0], [0.0, 0.0, 3.0]], dtype=dtype)
    quats = torch.tensor([[1.0, 0, 0, 0]] * 2, dtype=dtype)
    scales = torch.full((2, 3), 0.2, dtype=dtype)
    opac = torch.ones(2, dtype=dtype)
    colors = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], dtype=dtype)
    K = torch.tensor([[[32.0, 0, 8.5], [0, 32.0, 8.5], [0, 0, 1]]], dtype=dtype)
    bg = torch.tensor([[0.0, 0.0, 1.0]], dtype=dtype)
    img, alpha, _ = rasterization(means, quats, scales, opac, colors, torch.eye(4, dtype=dtype)[None],
                                  K, 17, 17, backgrounds=bg, alpha_max=alpha_max)
    # pixel (8, 8) has its centre (8.5, 8.5) exactly on both means: α = ALPHA_MAX for both
    assert stops == (dtype == torch.float32 or alpha_max == 0.999)
    assert alpha[0, 8, 8, 0].item() == pytest.approx(want_alpha, abs=1e-7)
    assert img[0, 8, 8].tolist() == pytest.approx(want_rgb, abs=1e-7)


def test_float32_close_to_oracle():
    scene = random_scene(300, seed=1, dtype=torch.float32)
    vms, Ks = cameras(W, H, dtype=torch.float32)
    ref_img, ref_alpha = _oracle(scene, vms, Ks, sh_degree=3, render_mode="RGB+D")
    img, alpha, _ = _render(scene, vms, Ks, sh_degree=3, render_mode="RGB+D")
    # float32 projection round-off (conics of ~1e3) dominates; the compositor itself is ~1e-7
    assert np.abs(img[..., :3] - ref_img[..., :3]).max() <= 2e-5
    assert np.abs(alpha - ref_alpha).max() <= 2e-5
    assert np.abs(img[..., 3] - ref_img[..., 3]).max() <= 1e-4


def test_plain_features_and_per_camera_colors():
    means, quats, scales, opac, _ = random_scene(200, seed=3)
    vms, Ks = cameras(W, H)
    feats = torch.rand(3, 200, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    img, alpha, _ = rasterization(means, quats, scales, opac, feats, vms, Ks, W, H)
    for c in range(3):
        ref, ref_a = render_reference(means.numpy(), quats.numpy(), scales.numpy(), opac.numpy(),
                                      feats[c].numpy(), vms[c].numpy(), Ks[c].numpy(), W, H)
        assert np.abs(img[c].numpy() - ref).max() <= 1e-6
        assert np.abs(alpha[c].numpy() - ref_a).max() <= 1e-6


@pytest.mark.parametrize(("tile_size", "radius_mode", "tile_culling"), [
    (8, "3.33", False), (8, "opacity", True), (32, "3.33", True), (64, "opacity", False), (4, "opacity", True),
])
def test_tile_size_radius_rule_and_tile_culling_invariance(tile_size, radius_mode, tile_culling):
    """Binning is only an acceleration: any conservative tile set gives the same image (spec §8)."""
    scene = random_scene(300, seed=4, dtype=torch.float32)
    vms, Ks = cameras(W, H, dtype=torch.float32)
    base, base_a, m0 = _render(scene, vms, Ks, sh_degree=3, render_mode="RGB+D", radius_mode="3.33",
                               tile_culling=False)
    img, alpha, m1 = _render(scene, vms, Ks, sh_degree=3, render_mode="RGB+D", tile_size=tile_size,
                             radius_mode=radius_mode, tile_culling=tile_culling)
    assert np.abs(img[..., :3] - base[..., :3]).max() <= 1e-6
    assert np.abs(alpha - base_a).max() <= 1e-6
    assert np.abs(img[..., 3] - base[..., 3]).max() <= 1e-5  # depth ~ 5 m: 1e-6 relative
    if tile_size == 8 and not tile_culling:
        assert m1["n_isects"] > m0["n_isects"] * 1.5
    if tile_size == 8 and tile_culling:  # the exact ellipse test removes box corners
        _, _, m2 = _render(scene, vms, Ks, sh_degree=3, tile_size=8, radius_mode=radius_mode,
                           tile_culling=False)
        assert m1["n_isects"] < m2["n_isects"]


@pytest.mark.slow
def test_training_path_equals_inference_path_and_budget_does_not_matter():
    scene = random_scene(300, seed=5)
    vms, Ks = cameras(W, H)
    kw = dict(sh_degree=3, render_mode="RGB+ED", backgrounds=torch.tensor([BG] * 3, dtype=torch.float64))
    with torch.no_grad():
        ref, ref_a, _ = rasterization(*scene, vms, Ks, W, H, **kw)
    params = [t.clone().requires_grad_(True) for t in scene]
    for max_pairs, slice_size in [(1 << 22, 32), (2048, 8), (300, 4)]:
        img, alpha, meta = rasterization(*params, vms, Ks, W, H, max_pairs=max_pairs,
                                         slice_size=slice_size, **kw)
        assert img.requires_grad
        assert torch.equal(alpha.detach(), ref_a) or (alpha.detach() - ref_a).abs().max() < 1e-12
        assert (img.detach() - ref).abs().max() < 1e-12
        assert meta["pairs_differentiable"] > 0


def test_early_exit_skips_saturated_depth():
    """Tiles stop once all their pixels stopped: far fewer pairs than intersections × pixels."""
    g = torch.Generator().manual_seed(0)
    n = 2000
    means = torch.cat([torch.rand(n, 2, generator=g) * 2 - 1, torch.rand(n, 1, generator=g) * 2 + 2], 1)
    quats = torch.randn(n, 4, generator=g)
    scales = torch.full((n, 3), 0.3)
    opac = torch.full((n,), 0.95)
    colors = torch.rand(n, 3, generator=g)
    vm, K = cameras(W, H, dtype=torch.float32)
    _, alpha, meta = rasterization(means, quats, scales, opac, colors, vm[:1], K[:1], W, H)
    assert meta["pairs_evaluated"] < 0.2 * meta["n_isects"] * 256
    assert alpha.min() > 0.99
