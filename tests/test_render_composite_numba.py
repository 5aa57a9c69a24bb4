"""The compiled CPU compositor (dyn3d.render.composite_numba) against the torch scan, and its fallbacks.

Both compositors are checked against the float64 brute-force oracle in test_render_oracle.py (every
test there runs on each); here: agreement on a larger float32 scene, thread-count invariance, and
that every case the compiled kernel does not take falls back to the torch scan, or refuses in one
line when ``backend="numba"`` is asked for.
"""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from _render_fixtures import cameras, random_scene

from dyn3d.render import composite_numba as cn
from dyn3d.render import rasterization
from dyn3d.render.composite import rasterize_to_pixels
from dyn3d.render.tile_binning import isect_offset_encode, isect_tiles, tile_grid
from dyn3d.render.tile_binning_numba import isect_tiles_compiled

pytestmark = pytest.mark.skipif(not cn.available(), reason=f"compiled compositor unavailable: {cn.unavailable_reason()}")

W, H = 160, 120

#: Defines ``render_one()`` in a fresh interpreter: one Gaussian into a 32×24 image.
_ONE_GAUSSIAN = (
    "import torch\n"
    "from dyn3d.render import rasterization\n"
    "def render_one(_=None):\n"
    "    return rasterization(torch.tensor([[0.0, 0.0, 2.0]]), torch.tensor([[1.0, 0, 0, 0]]),\n"
    "        torch.full((1, 3), 0.1), torch.tensor([0.9]), torch.ones(1, 3), torch.eye(4)[None],\n"
    "        torch.tensor([[[40.0, 0, 16], [0, 40.0, 12], [0, 0, 1]]]), 32, 24)\n"
)


def _python(code: str, timeout: int = 120) -> str:
    """Run ``code`` in a fresh interpreter (the kernels' first use, a process's thread state) and return
    its standard output; a failure shows the child's standard error."""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stderr
    return out.stdout


def _scene(n: int = 3000, seed: int = 0):
    scene = random_scene(n, seed=seed, dtype=torch.float32)
    vms, Ks = cameras(W, H, dtype=torch.float32)
    Ks = Ks.clone()
    Ks[:, :2] *= 2.5  # the fixture's intrinsics are for 64×48
    return scene, vms, Ks


def test_agrees_with_the_torch_scan_and_evaluates_fewer_pairs():
    scene, vms, Ks = _scene()
    outs = {}
    for backend in ("numba", "torch"):
        img, alpha, meta = rasterization(*scene, vms, Ks, W, H, sh_degree=3, render_mode="RGB+D", backend=backend)
        assert meta["compositor"] == backend
        outs[backend] = (img, alpha, meta["pairs_evaluated"])
    (i1, a1, p1), (i0, a0, p0) = outs["numba"], outs["torch"]
    assert (a1 > 0.99).float().mean() > 0.05  # the stop rule is exercised
    assert (i1[..., :3] - i0[..., :3]).abs().max() <= 2e-6
    assert (a1 - a0).abs().max() <= 2e-6
    assert (i1[..., 3] - i0[..., 3]).abs().max() <= 2e-5  # depths of a few metres
    assert 0 < p1 < p0  # only pixel centres inside each ellipse, and never a stopped pixel


def test_image_does_not_depend_on_the_thread_count():
    # one thread owns a tile, so the compositor is bit-identical whatever the count (the projection
    # before it is torch's, whose matmuls may round differently with more threads: fixed here)
    scene, vms, Ks = _scene(seed=1)
    _, _, m = rasterization(*scene, vms, Ks, W, H, sh_degree=3, packed=False, render_mode="RGB+D")
    feats = torch.rand(*m["opacities"].shape, 4, generator=torch.Generator().manual_seed(0))
    args = (m["means2d"], m["conics"], feats, m["opacities"], W, H, m["tile_size"], m["isect_offsets"],
            m["flatten_ids"])
    before = torch.get_num_threads()
    try:
        outs = []
        for t in (1, 2):
            torch.set_num_threads(t)
            stats: dict = {}
            outs.append((*rasterize_to_pixels(*args, backend="numba", stats=stats), stats["pairs_evaluated"]))
    finally:
        torch.set_num_threads(before)
    (i1, a1, p1), (i2, a2, p2) = outs
    assert torch.equal(i1, i2) and torch.equal(a1, a2) and p1 == p2 > 0


def test_differentiable_renders_take_the_torch_scan():
    scene, vms, Ks = _scene(500)
    params = [t.clone().requires_grad_(True) for t in scene]
    img, _, meta = rasterization(*params, vms[:1], Ks[:1], W, H, sh_degree=3)
    assert meta["compositor"] == "torch" and img.requires_grad
    with pytest.raises(ValueError, match=r"^backend='numba' cannot run here: an input needs a gradient"):
        rasterization(*params, vms[:1], Ks[:1], W, H, sh_degree=3, backend="numba")


def test_environment_variable_selects_the_torch_scan(monkeypatch):
    scene, vms, Ks = _scene(300)
    monkeypatch.setenv("DYN3D_COMPOSITOR", "torch")
    assert not cn.available() and cn.unavailable_reason() == "DYN3D_COMPOSITOR=torch"
    _, _, meta = rasterization(*scene, vms[:1], Ks[:1], W, H, sh_degree=3)
    assert meta["compositor"] == "torch"
    with pytest.raises(ValueError, match="DYN3D_COMPOSITOR=torch"):
        rasterization(*scene, vms[:1], Ks[:1], W, H, sh_degree=3, backend="numba")
    with pytest.raises(ValueError, match="backend: expected 'auto', 'torch' or 'numba', got 'cuda'"):
        rasterization(*scene, vms[:1], Ks[:1], W, H, sh_degree=3, backend="cuda")


def _one_tile_inputs(conic: list[float], mean: tuple[float, float] = (8.0, 8.0)):
    means2d = torch.tensor([[list(mean), [4.0, 4.0]]])
    conics = torch.tensor([[conic, [0.2, 0.0, 0.2]]])
    colors = torch.tensor([[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])
    opac = torch.tensor([[0.8, 0.6]])
    return (means2d, conics, colors, opac, 16, 16, 16, torch.zeros(1, 1, 1, dtype=torch.int32),
            torch.tensor([0, 1], dtype=torch.int32))


def test_a_conic_that_is_not_positive_definite_keeps_the_torch_rule():
    # rasterize_to_pixels takes user conics: the kernel's ellipse bound needs a definite one, so the
    # spec's σ < 0 skip is applied by the torch scan instead
    args = _one_tile_inputs([0.1, 0.5, 0.1])  # det < 0
    stats: dict = {}
    img, alpha = rasterize_to_pixels(*args, stats=stats)
    assert stats["compositor"] == "torch"
    ref, ref_a = rasterize_to_pixels(*args, backend="torch")
    assert torch.equal(img, ref) and torch.equal(alpha, ref_a)
    with pytest.raises(ValueError, match="a binned conic is not positive definite"):
        rasterize_to_pixels(*args, backend="numba")


def test_nan_gaussians_are_skipped():
    # the projection never bins a NaN Gaussian; given one directly, the kernel skips it (the torch
    # scan's matmul would spread its NaN over the tile), so the image is the one without it
    args = _one_tile_inputs([0.3, 0.05, 0.2], mean=(float("nan"), 8.0))
    img, alpha = rasterize_to_pixels(*args, backend="numba")
    ref, ref_a = rasterize_to_pixels(*args[:-1], torch.tensor([1], dtype=torch.int32), backend="torch")
    assert alpha.max() > 0.5  # the second Gaussian still renders
    assert (img - ref).abs().max() <= 1e-6 and (alpha - ref_a).abs().max() <= 1e-6


def test_without_numba_rendering_falls_back_to_the_torch_scan():
    code = (
        "import sys; sys.modules['numba'] = None\n"  # makes `import numba` fail, as on a platform without it
        + _ONE_GAUSSIAN
        + "from dyn3d.render import composite_numba as cn\n"
        "img, a, m = render_one()\n"
        "print(cn.available(), m['compositor'], round(a.max().item(), 3), cn.unavailable_reason())\n"
    )
    assert _python(code).startswith("False torch 0.849 numba does not import")


@pytest.mark.parametrize(("tile_size", "culling"), [(16, True), (16, False), (8, True), (32, True)])
def test_compiled_binning_equals_the_torch_binning(tile_size, culling):
    scene, vms, Ks = _scene(seed=2)
    _, _, m = rasterization(*scene, vms, Ks, W, H, sh_degree=3, packed=False, backend="torch")
    tw, th = tile_grid(W, H, tile_size)
    args = (m["means2d"], m["radii"], m["depths"], tile_size, tw, th)
    kw = dict(conics=m["conics"], opacities=m["opacities"]) if culling else {}
    want = isect_tiles(*args, image_size=(W, H), **kw)
    want = (*want, isect_offset_encode(want[1], 3, tw, th))
    got = isect_tiles_compiled(*args, image_size=(W, H), **kw)
    assert want[1].numel() > 5000  # three cameras, thousands of intersections
    for name, a, b in zip(("tiles_per_gauss", "isect_ids", "flatten_ids", "isect_offsets"), want, got):
        assert a.dtype == b.dtype and torch.equal(a, b), name


def test_rasterization_meta_agrees_with_either_backend():
    # binning is equal given the same projection (above); the compiled projection reproduces the
    # torch one's bits on the AVX2 build (test_render_projection_numba), elsewhere its round-off, so
    # a radius may then flip by a pixel
    from test_render_projection_numba import BITWISE

    scene, vms, Ks = _scene(seed=3)
    out = {b: rasterization(*scene, vms, Ks, W, H, sh_degree=3, backend=b) for b in ("auto", "torch")}
    (ia, aa, ma), (it, at, mt) = out["auto"], out["torch"]
    if BITWISE:
        for key in ("isect_ids", "flatten_ids", "isect_offsets", "tiles_per_gauss", "radii", "means2d", "conics"):
            assert torch.equal(ma[key], mt[key]), key
    assert torch.equal(ma["gaussian_ids"], mt["gaussian_ids"])
    assert (ma["radii"] != mt["radii"]).any(-1).float().mean() <= 1e-3
    assert abs(ma["n_isects"] - mt["n_isects"]) <= 1e-3 * mt["n_isects"]
    assert (ia - it).abs().max() <= 2e-6 and (aa - at).abs().max() <= 2e-6


def test_torch_thread_budget_survives_the_first_compiled_render():
    # numba's OpenMP pool shares torch's runtime; starting it used to reset torch's thread count
    code = (
        "import torch\n"
        "torch.set_num_threads(1)\n"
        + _ONE_GAUSSIAN
        + "img, a, m = render_one()\n"
        "print(m['compositor'], torch.get_num_threads())\n"
    )
    assert _python(code).split() == ["numba", "1"]


def test_first_compiled_renders_from_two_threads_at_once():
    # build workers render side by side from a fresh process: the kernels' first use must not race
    code = (
        "import torch\n"
        "from concurrent.futures import ThreadPoolExecutor\n"
        "from dyn3d.render import rasterization\n"
        "def one(i):\n"
        "    g = torch.Generator().manual_seed(i)\n"
        "    means = torch.cat([torch.rand(200, 2, generator=g) - 0.5, torch.rand(200, 1, generator=g) + 2], 1)\n"
        "    return rasterization(means, torch.randn(200, 4, generator=g), torch.full((200, 3), 0.05),\n"
        "        torch.full((200,), 0.8), torch.rand(200, 3, generator=g), torch.eye(4)[None],\n"
        "        torch.tensor([[[40.0, 0, 16], [0, 40.0, 12], [0, 0, 1]]]), 32, 24)[2]['compositor']\n"
        "with ThreadPoolExecutor(2) as pool:\n"
        "    print(*pool.map(one, range(4)))\n"
    )
    assert _python(code, timeout=300).split() == ["numba"] * 4


def test_a_one_thread_render_leaves_the_process_safe_to_fork():
    # GNU OpenMP aborts a forked child of a process that started it; with one thread the compiled
    # path runs its serial builds and never starts numba's pool, as the torch path leaves torch's
    code = (
        "import multiprocessing as mp\n"
        + _ONE_GAUSSIAN
        + "def one(i):\n"
        "    return render_one()[2]['compositor']\n"
        "if __name__ == '__main__':\n"
        "    torch.set_num_threads(1)\n"
        "    print(one(0))\n"
        "    with mp.get_context('fork').Pool(2) as pool:\n"
        "        print(*pool.map(one, range(2)))\n"
    )
    assert _python(code).split() == ["numba"] * 3
