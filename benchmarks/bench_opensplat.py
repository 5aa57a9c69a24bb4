"""dyn3d's CPU rasterizer against OpenSplat's C++ CPU compositor, an optional peer (issue 23 §1).

OpenSplat (pierotofy/OpenSplat, AGPL-3.0) ships a single-threaded C++ CPU rasterizer,
``rasterizer/gsplat-cpu/gsplat_cpu.cpp``: one global depth sort, a loop over each Gaussian's
3σ box (+2 px), and a per-pixel "done" flag. This harness compiles that file **from a local
OpenSplat checkout** (``--opensplat DIR``; nothing of it is copied into dyn3d) with
``-O3 -march=native`` through ``torch.utils.cpp_extension`` (it is written against libtorch, which
the torch wheel ships), together with a 10-line binding of its ``rasterize_forward_tensor_cpu``. No
checkout, no C++ compiler or no ninja: it says why and skips the peer (exit status 0), and still
times dyn3d.

Both render gsplat's garden test scene (``shared/data/test_garden.npz``, camera 0, the recipe of
benchmarks/bench_render.py). OpenSplat gets the Gaussians projected by dyn3d (untimed; its own
projection is left out, as in the issue's measurement) with the means shifted by −½ px, because it
puts pixel centres at integers and dyn3d at +½: the per-pixel rule is then the same (α = min(0.999,
o·exp(−σ)), skip below 1/255, stop before T ≤ 1e-4). dyn3d is timed **end to end**
(``rasterization``: projection, binning, compositing) with 1 and 2 intra-op threads, in the same
process. Each round times OpenSplat and dyn3d at every thread count back to back. Reported:
best-of-rounds and median wall times, the ratios (the median of the per-round ratios is the robust
one on a shared or virtual machine), the same rounds' speed-up of a perfectly parallel numba kernel
(``machine_scaling``: what the machine's cores give any kernel; on a virtual machine whose second
core is shared it is well below 2), ns per evaluated (pixel, Gaussian)
pair (dyn3d: the compositor's ``pairs_evaluated``; OpenSplat: the pixels of its boxes, an upper bound
of what it evaluates), and the largest image difference between the two.

Usage::

    git clone https://github.com/pierotofy/OpenSplat ~/src/OpenSplat     # once, anywhere
    python benchmarks/bench_opensplat.py --opensplat ~/src/OpenSplat
    python benchmarks/bench_opensplat.py                                  # dyn3d alone (peer skipped)
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

# as the dyn3d CLI: idle OpenMP threads sleep instead of spinning against the other pool
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

SOURCE = Path("rasterizer") / "gsplat-cpu" / "gsplat_cpu.cpp"

#: Our binding of OpenSplat's forward compositor (the peer's own code is compiled from the checkout).
BINDING = r"""
#include <torch/extension.h>
#include <vector>
#include "bindings.h"

torch::Tensor forward(int width, int height, torch::Tensor xys, torch::Tensor conics, torch::Tensor colors,
                      torch::Tensor opacities, torch::Tensor background, torch::Tensor cov2d, torch::Tensor depths) {
    auto out = rasterize_forward_tensor_cpu(width, height, xys, conics, colors, opacities, background, cov2d,
                                            depths);
    delete[] std::get<2>(out);  // per-pixel Gaussian lists, kept by OpenSplat for its backward
    return std::get<0>(out);
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) { m.def("forward", &forward); }
"""


def load_peer(checkout: str | None, verbose: bool = False):
    """The compiled peer module, or ``(None, reason)`` when it cannot be built here."""
    if not checkout:
        return None, "no --opensplat checkout given"
    src = Path(checkout).expanduser() / SOURCE
    if not src.is_file():
        return None, f"{src} not found (give the root of an OpenSplat checkout)"
    cxx = shutil.which("c++") or shutil.which("g++") or shutil.which("clang++")
    if cxx is None:
        return None, "no C++ compiler (c++, g++ or clang++) on PATH"
    if shutil.which("ninja") is None:
        try:
            import ninja  # noqa: F401
        except ImportError:
            return None, "torch.utils.cpp_extension needs ninja (apt install ninja-build or pip install ninja)"
    from torch.utils.cpp_extension import load

    build = Path(tempfile.gettempdir()) / "dyn3d_opensplat_peer"
    build.mkdir(parents=True, exist_ok=True)
    binding = build / "binding.cpp"
    if not binding.is_file() or binding.read_text() != BINDING:
        binding.write_text(BINDING)
    try:
        mod = load(name="dyn3d_opensplat_peer", sources=[str(binding), str(src)],
                   extra_include_paths=[str(src.parent)], extra_cflags=["-O3", "-march=native"],
                   build_directory=str(build), verbose=verbose)
    except Exception as exc:  # noqa: BLE001 - any build failure is a skip with its reason
        return None, f"compiling {src} failed: {type(exc).__name__}: {str(exc).splitlines()[0][:200]}"
    return mod, None


def make_probe():
    """A perfectly parallel, compute-bound numba kernel (one exp-and-add chain per thread, no shared
    memory): its two-thread speed-up is what this machine gives any kernel, the ceiling against
    which dyn3d's own scaling is read. Returns ``probe(threads) -> seconds``."""
    import numba
    import numpy as np

    @numba.njit(parallel=True, cache=False)
    def chains(n_chunks, n):  # noqa: ANN001, ANN202
        out = np.zeros(n_chunks)
        for ch in numba.prange(n_chunks):
            s = 0.0
            for i in range(n):
                s += np.exp(-(i % 1000) * 1e-3)
            out[ch] = s
        return out

    def probe(threads: int, work: int = 24_000_000) -> float:
        numba.set_num_threads(threads)
        t0 = time.perf_counter()
        chains(threads, work // threads)
        return time.perf_counter() - t0

    probe(1, 1000)
    probe(2, 1000)
    return probe


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--opensplat", default=None, metavar="DIR", help="root of a local OpenSplat checkout")
    ap.add_argument("--repeats", type=int, default=9, help="timed rounds (best of them is reported)")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="dyn3d intra-op threads to time")
    ap.add_argument("--tile-size", type=int, default=16, help="dyn3d tile size (16, rasterization's default)")
    ap.add_argument("--backend", default="auto", choices=["auto", "numba", "torch"],
                    help="dyn3d's compositor (rasterization's backend=); run both to compare")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "bench_opensplat.json")
    ap.add_argument("--verbose", action="store_true", help="show the peer's compiler output")
    args = ap.parse_args()

    import torch
    from bench_render import make_garden

    from dyn3d.render import rasterization
    from dyn3d.render.projection import fully_fused_projection, quat_scale_to_covar

    torch.set_grad_enabled(False)
    s = make_garden()
    w, h = s["width"], s["height"]
    res: dict = {"scene": "garden cam 0", "n": int(s["means"].shape[0]), "image": f"{w}x{h}",
                 "torch": torch.__version__, "tile_size": args.tile_size}

    def dyn3d():
        return rasterization(s["means"], s["quats"], s["scales"], s["opacities"], s["colors"], s["viewmats"],
                             s["Ks"], w, h, tile_size=args.tile_size, backend=args.backend)

    mod, why = load_peer(args.opensplat, args.verbose)
    peer = None
    if mod is None:
        res["opensplat"] = f"skipped: {why}"
        print(f"OpenSplat peer skipped: {why}", file=sys.stderr)
    else:
        p = fully_fused_projection(s["means"], quat_scale_to_covar(s["quats"], s["scales"]), s["viewmats"], s["Ks"],
                                   w, h)
        vis = (p.radii[0] > 0).all(-1)
        a, b, c = p.conics[0, vis].unbind(-1)
        det = a * c - b * b
        cov2d = torch.stack([c / det, -b / det, -b / det, a / det], -1).reshape(-1, 2, 2).contiguous()
        xys = (p.means2d[0, vis] - 0.5).contiguous()
        args_peer = (w, h, xys, p.conics[0, vis].contiguous(), s["colors"][vis].contiguous(),
                     s["opacities"][vis, None].contiguous(), torch.zeros(3), cov2d, p.depths[0, vis].contiguous())

        def peer():
            return mod.forward(*args_peer)

    # Every round times the peer (one thread) and dyn3d at each thread count back to back, so a
    # slow spell of a shared or virtual machine hits them alike: the per-round ratios' median is
    # the robust figure, best-of-rounds seconds are reported beside it.
    probe = make_probe()
    names = ([("opensplat", 1)] if peer else []) + [("dyn3d", t) for t in args.threads]
    names += [("probe", t) for t in args.threads]
    runs: dict = {k: [] for k in names}
    fns = {"opensplat": peer, "dyn3d": dyn3d}
    outs: dict = {}
    for _ in range(args.repeats + 1):  # the first round warms up (numba's kernels load or compile)
        for name, t in names:
            torch.set_num_threads(t)
            if name == "probe":
                runs[(name, t)].append(probe(t))
                continue
            t0 = time.perf_counter()
            outs[name] = fns[name]()
            runs[(name, t)].append(time.perf_counter() - t0)
    torch.set_num_threads(1)
    runs = {k: v[1:] for k, v in runs.items()}
    img, _, meta = outs["dyn3d"]
    res["dyn3d_compositor"] = meta.get("compositor", "torch")
    res["dyn3d_pairs"] = int(meta["pairs_evaluated"])
    res["rounds"] = args.repeats
    for t in args.threads:
        best = min(runs[("dyn3d", t)])
        res[f"dyn3d_{t}t_s"] = round(best, 4)
        res[f"dyn3d_{t}t_median_s"] = round(statistics.median(runs[("dyn3d", t)]), 4)
        res[f"dyn3d_{t}t_ns_per_pair"] = round(best / meta["pairs_evaluated"] * 1e9, 2)

    def ratio(num: tuple, den: tuple) -> dict:
        per_round = [x / y for x, y in zip(runs[num], runs[den])]
        return {"median_of_rounds": round(statistics.median(per_round), 2),
                "min_of_rounds": round(min(per_round), 2), "of_best": round(min(runs[num]) / min(runs[den]), 2)}

    if 1 in args.threads:
        res["dyn3d_scaling"] = {f"{t}t": ratio(("dyn3d", 1), ("dyn3d", t)) for t in args.threads if t != 1}
        # the same rounds' ceiling: a perfectly parallel kernel's speed-up on this machine
        res["machine_scaling"] = {f"{t}t": ratio(("probe", 1), ("probe", t)) for t in args.threads if t != 1}
    if peer:
        out = outs["opensplat"]
        ref = img[0]
        # the pixels of OpenSplat's boxes (3σ + 2 px, clipped): what it may evaluate at most
        sx, sy = 3 * cov2d[:, 0, 0].sqrt(), 3 * cov2d[:, 1, 1].sqrt()
        rows = ((xys[:, 1] + sy).ceil() + 2).clamp(max=h) - ((xys[:, 1] - sy).floor() - 2).clamp(min=0)
        cols = ((xys[:, 0] + sx).ceil() + 2).clamp(max=w) - ((xys[:, 0] - sx).floor() - 2).clamp(min=0)
        box_pairs = int((rows.clamp(min=0) * cols.clamp(min=0)).sum())
        sec = min(runs[("opensplat", 1)])
        res.update(opensplat_visible=int(vis.sum()), opensplat_1t_s=round(sec, 4),
                   opensplat_1t_median_s=round(statistics.median(runs[("opensplat", 1)]), 4),
                   opensplat_box_pairs=box_pairs, opensplat_ns_per_box_pair=round(sec / box_pairs * 1e9, 2),
                   image_max_abs_diff=round(float((out - ref).abs().max()), 5),
                   image_mean_abs_diff=round(float((out - ref).abs().mean()), 6))
        for t in args.threads:
            res[f"dyn3d_{t}t_vs_opensplat_1t"] = ratio(("opensplat", 1), ("dyn3d", t))
    print(json.dumps(res, indent=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
