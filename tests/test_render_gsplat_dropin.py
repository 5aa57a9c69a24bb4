"""dyn3d.render.rasterization as a drop-in for gsplat 1.5.3's ``rasterization`` (CPU).

gsplat itself is the oracle where it can run without CUDA: its signature, its torch reference
stages (``gsplat.cuda._torch_impl``, CUDA backend stubbed by tests/_gsplat.py) and its
``DefaultStrategy`` (pure-torch densification). The tests that need gsplat skip cleanly without
it; the others (ortho hand case, batching, absgrad against a per-pixel brute force) do not.
"""

from __future__ import annotations

import inspect
import math
import types

import pytest
import torch
from _gsplat import load_gsplat_torch_impl
from _render_fixtures import cameras, random_scene, single_thread

from dyn3d.render import GaussianRasterizer, GaussianScene, rasterization

gs = load_gsplat_torch_impl()
needs_gsplat = pytest.mark.skipif(gs is None, reason="gsplat 1.5.3 not installed (optional oracle)")
_single_thread = pytest.fixture(autouse=True)(single_thread)
W, H = 40, 30

# gsplat 1.5.3's rasterization() meta keys (its docstring and rendering.py)
GSPLAT_META_KEYS = {"batch_ids", "camera_ids", "gaussian_ids", "radii", "means2d", "depths", "conics",
                    "opacities", "tile_width", "tile_height", "tiles_per_gauss", "isect_ids",
                    "flatten_ids", "isect_offsets", "width", "height", "tile_size", "n_batches",
                    "n_cameras"}


@pytest.fixture(scope="module")
def scene():
    return random_scene(120, seed=3, sh_degree=1, dtype=torch.float32)


def _cams(dtype=torch.float32):
    vms, Ks = cameras(W, H, dtype=dtype)
    return vms[:2].contiguous(), Ks[:2].contiguous()


@needs_gsplat
def test_signature_is_gsplats_in_order_with_its_defaults():
    import gsplat

    ref = inspect.signature(gsplat.rasterization).parameters
    ours = inspect.signature(rasterization).parameters
    names = list(ref)
    assert list(ours)[: len(names)] == names  # same order: positional calls bind the same way
    for name in names:
        if name == "rolling_shutter":  # gsplat's enum default GLOBAL; dyn3d: None (= global)
            continue
        assert ours[name].default == ref[name].default, name
        assert ours[name].kind == inspect.Parameter.POSITIONAL_OR_KEYWORD, name
    # dyn3d's own options come after, keyword-only
    extra = [p for n, p in ours.items() if n not in ref and p.kind != inspect.Parameter.VAR_KEYWORD]
    assert extra and all(p.kind == inspect.Parameter.KEYWORD_ONLY for p in extra)


@pytest.mark.parametrize("packed", [True, False])
def test_simple_trainer_call_runs_unchanged(scene, packed):
    """The keyword set of gsplat 1.5.3's examples/simple_trainer.py ``rasterize_splats``."""
    means, quats, scales, opac, sh = (t.clone().requires_grad_(True) for t in scene)
    vms, Ks = _cams()
    camtoworlds = torch.linalg.inv(vms)
    render_colors, render_alphas, info = rasterization(
        means=means, quats=quats, scales=scales, opacities=opac, colors=sh,
        viewmats=torch.linalg.inv(camtoworlds), Ks=Ks, width=W, height=H,
        packed=packed, absgrad=True, sparse_grad=False, rasterize_mode="classic",
        distributed=False, camera_model="pinhole", with_ut=False, with_eval3d=False, tile_size=16,
        sh_degree=1, near_plane=0.01, far_plane=1e10, render_mode="RGB+ED",
    )
    assert render_colors.shape == (2, H, W, 4) and render_alphas.shape == (2, H, W, 1)
    assert GSPLAT_META_KEYS <= set(info)
    info["means2d"].retain_grad()  # what DefaultStrategy.step_pre_backward does
    (render_colors[..., :3].square().sum() + render_alphas.sum()).backward()
    m2 = info["means2d"]
    nnz = int((info["radii"] > 0).all(-1).sum())
    if packed:
        assert m2.shape == (nnz, 2) == (info["gaussian_ids"].numel(), 2)
        assert info["camera_ids"].shape == info["gaussian_ids"].shape == info["depths"].shape
        assert info["radii"].shape == (nnz, 2) and info["conics"].shape == (nnz, 3)
        assert info["tiles_per_gauss"].shape == (nnz,)
    else:
        assert m2.shape == (2, 120, 2) and info["gaussian_ids"] is None
        assert info["radii"].shape == (2, 120, 2) and info["tiles_per_gauss"].shape == (2, 120)
    assert info["isect_offsets"].shape == (2, info["tile_height"], info["tile_width"])
    assert (info["n_cameras"], info["n_batches"], info["width"], info["height"]) == (2, 1, W, H)
    assert m2.grad is not None and m2.grad.abs().sum() > 0
    assert m2.absgrad.shape == m2.shape
    # |Σ_p g_p| ≤ Σ_p |g_p|, strictly for Gaussians whose pixels pull in opposite directions
    assert (m2.absgrad >= m2.grad.abs() - 1e-5).all()
    assert (m2.absgrad > m2.grad.abs() + 1e-3).any()
    assert means.grad.abs().sum() > 0 and sh.grad.abs().sum() > 0


def test_packed_and_unpacked_agree(scene):
    vms, Ks = _cams()
    outs = {}
    for packed in (True, False):
        params = [t.clone().requires_grad_(True) for t in scene]
        img, alpha, meta = rasterization(*params, vms, Ks, W, H, sh_degree=1, packed=packed,
                                         render_mode="RGB+D", rasterize_mode="antialiased")
        meta["means2d"].retain_grad()
        (img.sum() + alpha.square().sum()).backward()
        outs[packed] = (img.detach(), alpha.detach(), meta, [p.grad for p in params])
    (ip, ap, mp, gp), (iu, au, mu, gu) = outs[True], outs[False]
    assert torch.equal(ip, iu) and torch.equal(ap, au)
    for a, b in zip(gp, gu):
        assert torch.allclose(a, b, atol=1e-6, rtol=1e-5)
    cam, gid = mp["camera_ids"], mp["gaussian_ids"]
    assert torch.equal(torch.stack([cam, gid], 1), torch.nonzero((mu["radii"] > 0).all(-1)))
    for key in ("radii", "means2d", "depths", "conics", "opacities", "compensations", "tiles_per_gauss"):
        assert torch.equal(mp[key].detach(), mu[key][cam, gid].detach()), key
    assert torch.equal(mp["means2d"].grad, mu["means2d"].grad[cam, gid])
    assert torch.equal(mp["isect_ids"], mu["isect_ids"]) and torch.equal(mp["isect_offsets"], mu["isect_offsets"])
    # packed flatten_ids index the pairs; unpacked ones the flattened C·N Gaussians
    n = scene[0].shape[0]
    dense = mu["flatten_ids"].long()
    pair = mp["flatten_ids"].long()
    assert torch.equal(cam[pair] * n + gid[pair], dense)


@needs_gsplat
@pytest.mark.parametrize("packed", [False, True])
def test_meta_matches_gsplat_torch_reference(scene, packed):
    """Projection and binning meta against gsplat's torch stages (its 3.33σ boxes, no culling)."""
    means, quats, scales, opac, sh = scene
    vms, Ks = _cams()
    _, _, meta = rasterization(means, quats, scales, opac, sh, vms, Ks, W, H, sh_degree=1,
                               packed=packed, radius_mode="3.33", tile_culling=False)
    covars, _ = gs._quat_scale_to_covar_preci(quats, scales, compute_preci=False)
    radii, m2d, depths, conics, _ = gs._fully_fused_projection(means, covars, vms, Ks, W, H)
    tpg, ids, flat = gs._isect_tiles(m2d, radii, depths, 16, meta["tile_width"], meta["tile_height"])
    offsets = gs._isect_offset_encode(ids, 2, meta["tile_width"], meta["tile_height"])
    if packed:  # gsplat's packing = the visible pairs of its dense output in row-major order
        cam, gid = torch.nonzero((radii > 0).all(-1), as_tuple=True)
        assert torch.equal(meta["camera_ids"], cam) and torch.equal(meta["gaussian_ids"], gid)
        radii, m2d, depths, conics, tpg = radii[cam, gid], m2d[cam, gid], depths[cam, gid], \
            conics[cam, gid], tpg[cam, gid]
        lookup = torch.full((2 * scene[0].shape[0],), -1, dtype=torch.long)
        lookup[cam * scene[0].shape[0] + gid] = torch.arange(cam.numel())
        flat = lookup[flat.long()]
    assert torch.equal(meta["radii"], radii)
    v = (radii > 0).all(-1)
    assert (meta["means2d"] - m2d)[v].abs().max() <= 1e-4
    assert (meta["depths"] - depths).abs().max() <= 1e-6
    assert ((meta["conics"] - conics).abs() / conics.abs().clamp(min=1e-3))[v].max() <= 1e-5
    assert torch.equal(meta["tiles_per_gauss"], tpg)
    assert torch.equal(meta["isect_ids"], ids) and torch.equal(meta["flatten_ids"].long(), flat.long())
    assert torch.equal(meta["isect_offsets"], offsets)


def _brute_force(means2d, conics, opac, feats, order, width, height, alpha_max=0.999):
    """Per-pixel exact compositing of 2D Gaussians (all Gaussians, no tiles), autograd-friendly.

    ``means2d`` may be ``[P, G, 2]`` (one copy per pixel) so that one backward yields every
    pixel's own ∂L_p/∂μ2D.
    """
    ys, xs = torch.meshgrid(torch.arange(height, dtype=feats.dtype) + 0.5,
                            torch.arange(width, dtype=feats.dtype) + 0.5, indexing="ij")
    pix = torch.stack([xs.reshape(-1), ys.reshape(-1)], -1)  # [P, 2]
    T = torch.ones(pix.shape[0], dtype=feats.dtype)
    alive = torch.ones(pix.shape[0], dtype=torch.bool)
    col = torch.zeros(pix.shape[0], feats.shape[-1], dtype=feats.dtype)
    for g in order.tolist():
        d = means2d[..., g, :] - pix  # [P, 2]
        a, b, c = conics[g]
        sigma = 0.5 * (a * d[:, 0] ** 2 + c * d[:, 1] ** 2) + b * d[:, 0] * d[:, 1]
        alpha = torch.clamp(opac[g] * torch.exp(-sigma), max=alpha_max)
        use = alive & (sigma >= 0) & (alpha >= 1 / 255)
        t_next = T * (1 - alpha)
        stop = use & (t_next <= 1e-4)
        alive = alive & ~stop
        use = use & ~stop
        col = col + torch.where(use[:, None], feats[g] * (alpha * T)[:, None], torch.zeros_like(col))
        T = torch.where(use, t_next, T)
    return col, 1 - T


@pytest.mark.parametrize("packed", [False, True])
def test_absgrad_is_the_per_pixel_absolute_gradient(packed):
    """means2d.absgrad = Σ_p |∂L_p/∂μ2D| from an independent per-pixel brute force (float64)."""
    g = torch.Generator().manual_seed(5)
    n, w, h = 6, 14, 10
    means = torch.cat([torch.rand(n, 2, generator=g, dtype=torch.float64) * 0.6 - 0.3,
                       torch.rand(n, 1, generator=g, dtype=torch.float64) * 2 + 2], 1)
    quats = torch.randn(n, 4, generator=g, dtype=torch.float64)
    scales = torch.rand(n, 3, generator=g, dtype=torch.float64) * 0.15 + 0.05
    opac = torch.rand(n, generator=g, dtype=torch.float64) * 0.6 + 0.3
    feats = torch.rand(n, 3, generator=g, dtype=torch.float64)
    K = torch.tensor([[[12.0, 0, 7], [0, 12.0, 5], [0, 0, 1]]], dtype=torch.float64)
    vm = torch.eye(4, dtype=torch.float64)[None]
    wimg = torch.randn(1, h, w, 3, generator=g, dtype=torch.float64)
    walpha = torch.randn(1, h, w, 1, generator=g, dtype=torch.float64)
    img, alpha, meta = rasterization(means.requires_grad_(True), quats, scales, opac, feats, vm, K, w, h,
                                     packed=packed, absgrad=True, tile_size=4)
    ((img * wimg).sum() + (alpha * walpha).sum()).backward()
    absgrad = meta["means2d"].absgrad
    if packed:
        assert meta["gaussian_ids"].numel() == n  # all visible
    absgrad = absgrad.reshape(n, 2)
    m2 = meta["means2d"].detach().reshape(n, 2)
    conics = meta["conics"].detach().reshape(n, 3)
    op = meta["opacities"].detach().reshape(n)
    per_pixel = m2.expand(w * h, n, 2).clone().requires_grad_(True)
    order = torch.argsort(meta["depths"].detach().reshape(n), stable=True)
    col, a_ = _brute_force(per_pixel, conics, op, feats, order, w, h)
    assert torch.allclose(col.reshape(1, h, w, 3), img.detach(), atol=1e-10)
    ((col * wimg.reshape(-1, 3)).sum() + (a_ * walpha.reshape(-1)).sum()).backward()
    ref = per_pixel.grad.abs().sum(0)
    assert ref.min() > 0
    assert torch.allclose(absgrad, ref, rtol=1e-8, atol=1e-10)


@needs_gsplat
def test_default_strategy_densifies_on_absgrad():
    """gsplat's own DefaultStrategy (pure torch) grows and prunes Gaussians from our absgrad."""
    from gsplat.strategy import DefaultStrategy

    means, quats, scales, opac, sh = random_scene(150, seed=11, sh_degree=0, dtype=torch.float32)
    opac = opac.clone()
    opac[::10] = 0.002  # below prune_opa: these must go
    params = torch.nn.ParameterDict({
        "means": means, "quats": quats, "scales": torch.log(scales),
        "opacities": torch.logit(opac), "sh0": sh[:, :1],
    })
    optimizers = {k: torch.optim.Adam([p], lr=1e-3) for k, p in params.items()}
    strategy = DefaultStrategy(absgrad=True, refine_start_iter=1, refine_every=2, reset_every=1000,
                               grow_grad2d=1e-4, prune_opa=0.005)
    strategy.check_sanity(params, optimizers)
    state = strategy.initialize_state(scene_scale=1.0)
    vms, Ks = _cams()
    target = torch.rand(2, H, W, 3, generator=torch.Generator().manual_seed(0))
    counts = [len(params["means"])]
    for step in range(3):
        img, _, info = rasterization(
            params["means"], params["quats"], torch.exp(params["scales"]),
            torch.sigmoid(params["opacities"]), params["sh0"], vms, Ks, W, H, sh_degree=0,
            packed=False, absgrad=True)
        strategy.step_pre_backward(params, optimizers, state, step, info)
        (img - target).abs().mean().backward()
        strategy.step_post_backward(params, optimizers, state, step, info, packed=False)
        for opt in optimizers.values():
            opt.step()
            opt.zero_grad(set_to_none=True)
        counts.append(len(params["means"]))
    assert counts[:3] == [150] * 3  # no refinement before step 2
    assert int((torch.sigmoid(params["opacities"]) < 0.005).sum()) == 0  # the 15 were pruned
    assert counts[3] > counts[0] - 15  # and absgrad-driven growth added Gaussians
    assert state["grad2d"].shape == (counts[-1],)


def test_ortho_camera_hand_case():
    """One isotropic Gaussian under an orthographic camera: position and footprint by hand."""
    s, o, f = 0.2, 0.8, 10.0
    K = torch.tensor([[[f, 0, 16.0], [0, f, 12.0], [0, 0, 1]]], dtype=torch.float64)
    quat = torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64)
    scale = torch.full((1, 3), s, dtype=torch.float64)
    outs = []
    for z in (3.0, 9.0):  # depth must not change an orthographic image
        mean = torch.tensor([[0.55, -0.25, z]], dtype=torch.float64)
        img, alpha, meta = rasterization(mean, quat, scale, torch.tensor([o], dtype=torch.float64),
                                         torch.ones(1, 1, dtype=torch.float64), torch.eye(4, dtype=torch.float64)[None],
                                         K, 32, 24, camera_model="ortho", packed=False, render_mode="RGB+D")
        outs.append(alpha)
        assert meta["means2d"][0, 0].tolist() == pytest.approx([16 + f * 0.55, 12 - f * 0.25])
        var = (f * s) ** 2 + 0.3  # J Σ Jᵀ + eps2d
        # pixel (row 9, col 21): centre (21.5, 9.5); Gaussian at (21.5, 9.5) exactly
        assert alpha[0, 9, 21, 0].item() == pytest.approx(o)
        d2 = 3.0**2  # pixel (row 9, col 24): 3 px to the right
        assert alpha[0, 9, 24, 0].item() == pytest.approx(o * math.exp(-0.5 * d2 / var), rel=1e-9)
        assert img[0, 9, 21, 1].item() == pytest.approx(o * z)  # accumulated depth = α·z
    assert torch.equal(outs[0], outs[1])
    pin = rasterization(mean, quat, scale, torch.tensor([o], dtype=torch.float64), torch.ones(1, 1, dtype=torch.float64),
                        torch.eye(4, dtype=torch.float64)[None], K, 32, 24)[1]
    assert not torch.allclose(pin, outs[1])  # and it is not the pinhole image


def test_batch_dims_equal_separate_calls(scene):
    means, quats, scales, opac, sh = scene
    vms, Ks = _cams()
    other = [t.flip(0) for t in scene]  # a second, different batch of the same size
    other[0] = other[0] + torch.tensor([0.1, 0.0, 0.2])
    stack = [torch.stack([a, b]) for a, b in zip(scene, other)]
    vms_b, Ks_b = torch.stack([vms, vms.flip(0)]), torch.stack([Ks, Ks.flip(0)])
    bg = torch.rand(2, 2, 3, generator=torch.Generator().manual_seed(1))
    img, alpha, meta = rasterization(*stack, vms_b, Ks_b, W, H, sh_degree=1, packed=False,
                                     backgrounds=bg)
    assert img.shape == (2, 2, H, W, 3) and meta["radii"].shape == (2, 2, 120, 2)
    assert meta["isect_offsets"].shape == (2, 2, meta["tile_height"], meta["tile_width"])
    assert meta["n_batches"] == 2 and meta["n_cameras"] == 2
    for b, (sc, v, k) in enumerate([(scene, vms, Ks), (other, vms.flip(0), Ks.flip(0))]):
        ref, ref_a, ref_m = rasterization(*sc, v, k, W, H, sh_degree=1, packed=False, backgrounds=bg[b])
        assert torch.equal(img[b], ref) and torch.equal(alpha[b], ref_a)
        assert torch.equal(meta["radii"][b], ref_m["radii"])
    _, _, pm = rasterization(*stack, vms_b, Ks_b, W, H, sh_degree=1, packed=True)
    nnz = (meta["radii"] > 0).all(-1)
    assert torch.equal(torch.stack([pm["batch_ids"], pm["camera_ids"], pm["gaussian_ids"]], 1),
                       torch.nonzero(nnz))


def test_covars_instead_of_quats_and_scales(scene):
    from dyn3d.render import quat_scale_to_covar

    means, quats, scales, opac, sh = scene
    vms, Ks = _cams()
    ref, ref_a, _ = rasterization(means, quats, scales, opac, sh, vms, Ks, W, H, sh_degree=1)
    img, alpha, _ = rasterization(means, None, None, opac, sh, vms, Ks, W, H, sh_degree=1,
                                  covars=quat_scale_to_covar(quats, scales))
    assert torch.equal(img, ref) and torch.equal(alpha, ref_a)


def test_compat_flags_accepted_positional_args_and_clear_errors(scene):
    means, quats, scales, opac, sh = scene
    vms, Ks = _cams()
    ref, _, ref_m = rasterization(means, quats, scales, opac, sh, vms, Ks, W, H, sh_degree=1)
    img, _, _ = rasterization(means, quats, scales, opac, sh, vms, Ks, W, H, sh_degree=1,
                              sparse_grad=False, channel_chunk=1, segmented=True)
    assert torch.equal(img, ref)  # accepted, documented as without effect on the image
    # near_plane positionally (10th argument, as gsplat): everything nearer than 3.5 is culled
    _, _, m = rasterization(means, quats, scales, opac, sh, vms, Ks, W, H, 3.5, 1e10, 0.0, 0.3, 1)
    assert (m["depths"] > 3.5).all() and m["depths"].numel() < ref_m["depths"].numel()
    with pytest.raises(NotImplementedError, match="fisheye"):
        rasterization(means, quats, scales, opac, sh, vms, Ks, W, H, sh_degree=1, camera_model="fisheye")
    with pytest.raises(NotImplementedError, match=r"sparse_grad=True .* dense"):  # SparseAdam would fail later
        rasterization(means, quats, scales, opac, sh, vms, Ks, W, H, sh_degree=1, sparse_grad=True)
    with pytest.raises(NotImplementedError, match="with_ut"):
        rasterization(means, quats, scales, opac, sh, vms, Ks, W, H, sh_degree=1, with_ut=True)
    with pytest.raises(NotImplementedError, match="distributed"):
        rasterization(means, quats, scales, opac, sh, vms, Ks, W, H, sh_degree=1, distributed=True)
    with pytest.raises(TypeError, match=r"\['antialias', 'packd'\]"):
        rasterization(means, quats, scales, opac, sh, vms, Ks, W, H, packd=False, antialias=True)
    assert GaussianRasterizer(packed=False, absgrad=True, alpha_max=0.99).options["packed"] is False
    with pytest.raises(ValueError, match="packd"):
        GaussianRasterizer(packd=False)


# ------------------------------------------------------------ a pluggable backend for GaussianScene
def _torch_reference_rasterization(means, quats, scales, opacities, colors, viewmats, Ks, width,
                                   height, near_plane=0.01, far_plane=1e10, radius_clip=0.0,
                                   eps2d=0.3, sh_degree=None, packed=True, tile_size=16,
                                   backgrounds=None, render_mode="RGB", rasterize_mode="classic",
                                   **gsplat_options):
    """A stand-in with gsplat's signature: gsplat's torch projection and SH stages, then the
    per-pixel brute-force compositor above (gsplat's own torch compositor needs nerfacc)."""
    covars, _ = gs._quat_scale_to_covar_preci(quats, scales, compute_preci=False)
    radii, m2d, depths, conics, comp = gs._fully_fused_projection(
        means, covars, viewmats, Ks, width, height, eps2d=eps2d, near_plane=near_plane,
        far_plane=far_plane, calc_compensations=rasterize_mode == "antialiased")
    campos = torch.linalg.inv(viewmats)[:, :3, 3]
    imgs, alphas = [], []
    for c in range(viewmats.shape[0]):
        feats = torch.clamp_min(gs._spherical_harmonics(sh_degree, means - campos[c], colors) + 0.5, 0)
        if render_mode == "RGB+ED":
            feats = torch.cat([feats, depths[c, :, None]], -1)
        op = opacities if comp is None else opacities * comp[c]
        vis = torch.nonzero((radii[c] > 0).all(-1)).flatten()
        order = vis[torch.argsort(depths[c, vis], stable=True)]
        col, a = _brute_force(m2d[c], conics[c], op, feats, order, width, height)
        col, a = col.reshape(height, width, -1), a.reshape(height, width, 1)
        if backgrounds is not None:
            bg = torch.cat([backgrounds[c], backgrounds.new_zeros(feats.shape[-1] - 3)])
            col = col + (1 - a) * bg
        if render_mode == "RGB+ED":
            col = torch.cat([col[..., :-1], col[..., -1:] / a.clamp(min=1e-10)], -1)
        imgs.append(col)
        alphas.append(a)
    return torch.stack(imgs), torch.stack(alphas), {"radii": radii}


@needs_gsplat
def test_gaussian_scene_takes_a_rasterizer():
    means, quats, scales, opac, sh = random_scene(40, seed=2, sh_degree=1, dtype=torch.float64)
    w2n = torch.diag(torch.tensor([2.0, 2.0, 2.0, 1.0], dtype=torch.float64))
    kw = dict(world_to_normalized=w2n, background=torch.tensor([0.2, 0.3, 0.4], dtype=torch.float64))
    args = (means / 2, quats, torch.log(scales / 2), torch.logit(opac), sh)
    vms, Ks = cameras(24, 18, dtype=torch.float64)
    ref, ref_a, _ = GaussianScene(*args, **kw).render(vms[:2], Ks[:2], 24, 18, render_mode="RGB+ED")
    for backend in (_torch_reference_rasterization,
                    types.SimpleNamespace(rasterization=_torch_reference_rasterization)):  # a module
        scene = GaussianScene(*args, rasterizer=backend, **kw)
        assert scene.rasterizer is _torch_reference_rasterization
        assert "rasterizer" not in dict(scene.named_modules()) and len(scene.state_dict()) == 7
        img, alpha, meta = scene.render(vms[:2], Ks[:2], 24, 18, render_mode="RGB+ED")
        assert meta["normalization_scale"] == 2.0
        assert torch.allclose(alpha, ref_a, atol=1e-9)
        assert torch.allclose(img[..., :3], ref[..., :3], atol=1e-9)
        on = ref_a[..., 0] > 0.05  # expected depth is ill-conditioned where α ≈ 0
        assert torch.allclose(img[..., 3][on], ref[..., 3][on], rtol=1e-7)
    with pytest.raises(TypeError, match="rasterizer"):
        GaussianScene(*args, rasterizer=42)
