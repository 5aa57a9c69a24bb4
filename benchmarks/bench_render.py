"""Benchmark dyn3d's CPU rasterizer against the speed peer of spec rasterizer.md §13.3.

Peer = gsplat 1.5.3's torch stages (covariance, projection, SH) + vectorised 64-bit-key binning
(bit-identical to gsplat's ``_isect_tiles``) + a straightforward vectorised compositor over
[intersections × tile pixels] (one float64 global scan of log(1 − α) with per-tile bases, so it
is exact, §11.2). Both run in the same invocation, each configuration in a fresh subprocess so
that its peak RSS can be measured (``ru_maxrss``).

Usage (results are appended to a JSON-lines file; finished entries are skipped on rerun)::

    python benchmarks/bench_render.py                      # 10k and 100k at 256², fwd and fwd+bwd
    python benchmarks/bench_render.py --sizes 10000 100000 1000000 --resolutions 256x256 448x300
    python benchmarks/bench_render.py --garden             # ../shared/data/test_garden.npz camera 0
    python benchmarks/bench_render.py --compile            # dyn3d compositor under torch.compile
    python benchmarks/bench_render.py --device cuda --impls dyn3d gsplat-cuda   # on a GPU

``gsplat-cuda`` is gsplat 1.5.3's own ``rasterization`` with its CUDA kernels (JIT-built on first
use, so it needs gsplat installed, nvcc and ninja); ``peer`` and ``dyn3d-t8`` are CPU-only.

Scene recipe (spec §13.3): seed 0; x, y ~ U(−1.2, 1.2), z ~ U(2, 5); quats randn; scales
exp(U(−4.5, −2.8)); opacity sigmoid(randn); SH degree 3, coefficients randn·0.3 with bands 1-3
scaled by a further 0.2; identity viewmat; f = 0.9·W; principal point at the image centre.
Garden (gsplat's test scene): crop to [−2, 2]³, seed 0, random quats, scales U(1e-4, 0.02),
opacities U(0, 1), the file's RGB colours as plain features, camera 0.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# ../shared/data beside the checkout (this machine) or shared/ inside it (a copied working tree)
GARDEN = next((p for p in (REPO.parent / "shared" / "data" / "test_garden.npz",
                           REPO / "shared" / "data" / "test_garden.npz") if p.is_file()),
              REPO.parent / "shared" / "data" / "test_garden.npz")


# --------------------------------------------------------------------------- scenes
def make_scene(n: int, width: int, height: int):
    import torch

    g = torch.Generator().manual_seed(0)
    means = torch.empty(n, 3)
    means[:, :2] = torch.rand(n, 2, generator=g) * 2.4 - 1.2
    means[:, 2] = torch.rand(n, generator=g) * 3 + 2
    quats = torch.randn(n, 4, generator=g)
    scales = torch.exp(torch.rand(n, 3, generator=g) * 1.7 - 4.5)
    opac = torch.sigmoid(torch.randn(n, generator=g))
    sh = torch.randn(n, 16, 3, generator=g) * 0.3
    sh[:, 1:] *= 0.2
    f = 0.9 * width
    K = torch.tensor([[[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]]])
    return dict(means=means, quats=quats, scales=scales, opacities=opac, colors=sh,
                viewmats=torch.eye(4)[None], Ks=K, width=width, height=height, sh_degree=3)


def make_garden(camera: int = 0):
    import numpy as np
    import torch

    d = np.load(GARDEN)
    means = torch.from_numpy(d["means3d"]).float()
    rgb = torch.from_numpy(d["colors"]).float() / 255.0
    keep = (means.abs() <= 2).all(-1)
    means, rgb = means[keep], rgb[keep]
    n = means.shape[0]
    g = torch.Generator().manual_seed(0)
    quats = torch.randn(n, 4, generator=g)
    scales = torch.rand(n, 3, generator=g) * (0.02 - 1e-4) + 1e-4
    opac = torch.rand(n, generator=g)
    vm = torch.from_numpy(d["viewmats"][camera : camera + 1]).float()
    K = torch.from_numpy(d["Ks"][camera : camera + 1]).float()
    return dict(means=means, quats=quats, scales=scales, opacities=opac, colors=rgb, viewmats=vm, Ks=K,
                width=int(d["width"]), height=int(d["height"]), sh_degree=None)


# --------------------------------------------------------------------------- peer
def _load_gsplat():
    sys.path.insert(0, str(REPO / "tests"))
    from _gsplat import load_gsplat_torch_impl

    gs = load_gsplat_torch_impl()
    if gs is None:
        raise SystemExit("peer needs gsplat==1.5.3 (pip install gsplat==1.5.3 --no-deps)")
    return gs


def peer_render(s: dict, gs):
    """gsplat torch stages + vectorised binning + vectorised [intersections × pixels] compositor."""
    import torch

    from dyn3d.render.tile_binning import isect_offset_encode, isect_tiles, tile_grid

    w, h, ts = s["width"], s["height"], 16
    covars, _ = gs._quat_scale_to_covar_preci(s["quats"], s["scales"], compute_preci=False)
    radii, means2d, depths, conics, _ = gs._fully_fused_projection(
        s["means"], covars, s["viewmats"], s["Ks"], w, h)
    if s["sh_degree"] is None:
        colors = s["colors"][None]
    else:
        campos = torch.linalg.inv(s["viewmats"])[:, :3, 3]
        dirs = s["means"][None] - campos[:, None]
        colors = torch.clamp_min(gs._spherical_harmonics(3, dirs, s["colors"][None].expand(1, -1, -1, -1)) + 0.5, 0)
    tw, th = tile_grid(w, h, ts)
    _, isect_ids, flat = isect_tiles(means2d, radii, depths, ts, tw, th)
    m = flat.numel()
    p = ts * ts
    tile = (isect_ids >> 32).long()  # image 0: the tile id
    offsets = isect_offset_encode(isect_ids, 1, tw, th).reshape(-1).long()
    seg_start = offsets[tile]
    ar = torch.arange(ts)
    py = ((tile // tw)[:, None] * ts + ar)[:, :, None].expand(m, ts, ts).reshape(m, p).float() + 0.5
    px = ((tile % tw)[:, None] * ts + ar)[:, None, :].expand(m, ts, ts).reshape(m, p).float() + 0.5
    g = flat.long()
    mu, con = means2d.reshape(-1, 2)[g], conics.reshape(-1, 3)[g]
    op, col = s["opacities"][g % s["means"].shape[0]], colors.reshape(-1, colors.shape[-1])[g]
    dx, dy = mu[:, 0:1] - px, mu[:, 1:2] - py
    sigma = 0.5 * (con[:, 0:1] * dx * dx + con[:, 2:3] * dy * dy) + con[:, 1:2] * dx * dy
    alpha = torch.clamp(op[:, None] * torch.exp(-sigma), max=0.999)
    alpha = torch.where((sigma >= 0) & (alpha >= 1 / 255), alpha, torch.zeros_like(alpha))
    la = torch.log1p(-alpha).double()
    cs = torch.cumsum(la, 0)
    base = torch.where(seg_start[:, None] > 0, cs[(seg_start - 1).clamp(min=0)], torch.zeros_like(cs[:1]))
    t_incl = torch.exp(cs - base)
    t_excl = torch.exp(cs - la - base)
    mask = (t_incl > 1e-4).detach()
    wgt = (alpha * t_excl.float()) * mask
    out = torch.zeros(tw * th, p, col.shape[-1]).index_add(0, tile, wgt[:, :, None] * col[:, None, :])
    log_t = torch.zeros(tw * th, p, dtype=torch.float64).index_add(0, tile, la * mask)
    trans = torch.exp(log_t).float()
    img = out.reshape(th, tw, ts, ts, -1).permute(0, 2, 1, 3, 4).reshape(th * ts, tw * ts, -1)[:h, :w]
    alpha_img = 1 - trans.reshape(th, tw, ts, ts).permute(0, 2, 1, 3).reshape(th * ts, tw * ts)[:h, :w]
    return img[None], alpha_img[None, ..., None], m


def gsplat_cuda_render(s: dict):
    """gsplat 1.5.3's CUDA ``rasterization`` with its defaults (packed=True)."""
    import gsplat

    img, alpha, meta = gsplat.rasterization(
        s["means"], s["quats"], s["scales"], s["opacities"], s["colors"], s["viewmats"], s["Ks"],
        s["width"], s["height"], sh_degree=s["sh_degree"])
    return img, alpha, int(meta["isect_ids"].numel())


def ours_render(s: dict, tile_size: int = 16):
    from dyn3d.render import rasterization

    img, alpha, meta = rasterization(
        s["means"], s["quats"], s["scales"], s["opacities"], s["colors"], s["viewmats"], s["Ks"],
        s["width"], s["height"], sh_degree=s["sh_degree"], tile_size=tile_size)
    return img, alpha, meta["n_isects"]


# --------------------------------------------------------------------------- worker
def worker(args: argparse.Namespace) -> None:
    import torch

    torch.set_num_threads(args.threads)
    s = make_garden() if args.scene == "garden" else make_scene(args.n, args.width, args.height)
    cuda = args.device.startswith("cuda")
    if cuda:
        s = {k: v.to(args.device) if isinstance(v, torch.Tensor) else v for k, v in s.items()}
        torch.cuda.reset_peak_memory_stats()

    def sync() -> None:
        if cuda:  # CUDA kernels run asynchronously: time only finished work
            torch.cuda.synchronize()

    gs = _load_gsplat() if args.impl == "peer" else None
    if args.impl != "peer" and args.compile:
        import dyn3d.render.composite as comp

        comp.composite_slice = torch.compile(comp.composite_slice, dynamic=True)
    grad = args.mode == "fwdbwd"
    keys = ("means", "quats", "scales", "opacities", "colors")
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    times, fwd_times, cpu_times = [], [], []
    cold_s = None
    for rep in range(args.repeats + 1):  # the first (cold) run is reported separately
        if grad:
            for k in keys:
                s[k] = s[k].detach().requires_grad_(True)
        sync()
        t0, c0 = time.perf_counter(), time.process_time()
        with torch.inference_mode(not grad):
            if args.impl == "peer":
                img, alpha, m = peer_render(s, gs)
            elif args.impl == "gsplat-cuda":
                img, alpha, m = gsplat_cuda_render(s)
            else:
                img, alpha, m = ours_render(s, tile_size=8 if args.impl == "dyn3d-t8" else 16)
            sync()
            t1 = time.perf_counter()
            if grad:
                (img.sum() + alpha.sum()).backward()
                sync()
        if rep == 0:
            cold_s = time.perf_counter() - t0
            del img, alpha
            continue
        times.append(time.perf_counter() - t0)
        cpu_times.append(time.process_time() - c0)
        fwd_times.append(t1 - t0)
        del img, alpha
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    p = 64 if args.impl == "dyn3d-t8" else 256  # pixels per tile
    print(json.dumps(dict(
        impl=args.impl, scene=args.scene, n=int(s["means"].shape[0]), width=s["width"], height=s["height"],
        mode=args.mode, threads=args.threads, compile=bool(args.compile), n_isects=int(m),
        best_s=min(times), median_s=sorted(times)[len(times) // 2], fwd_part_s=min(fwd_times),
        best_cpu_s=min(cpu_times), cold_s=cold_s, load_avg=os.getloadavg()[0],
        ns_per_pair=min(times) / max(1, m * p) * 1e9, peak_rss_mb=peak, render_peak_mb=peak - rss0,
        repeats=args.repeats, device=args.device,
        gpu_name=torch.cuda.get_device_name() if cuda else None,
        cuda_peak_mb=torch.cuda.max_memory_allocated() / 2**20 if cuda else None)))


# --------------------------------------------------------------------------- report
def table(path: Path) -> str:
    """Markdown table of a results file: dyn3d variants beside the peer of the same configuration."""
    rows = [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()]
    def key(r: dict) -> tuple:
        return (r["scene"], r["n"], r["width"], r["height"], r["mode"], r["threads"], r.get("device", "cpu"))

    # the reference of a row: the CPU peer on a CPU, gsplat's CUDA kernels on a GPU
    peer = {key(r): r for r in rows if r["impl"] in ("peer", "gsplat-cuda")}
    out = ["| scene | N | image | mode | impl | device | threads | wall ms | cpu ms | ns/pair | intersections "
           "| peak RSS MB (+render) | CUDA peak MB | vs peer (wall) | load |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    rows.sort(key=lambda r: (r.get("device", "cpu"), r["scene"], r["width"] * r["height"], r["n"], r["mode"],
                             r["threads"], r["impl"]))
    for r in rows:
        pix = 64 if r["impl"] == "dyn3d-t8" else 256  # pixels per tile (older files stored 256)
        r["ns_per_pair"] = r["best_s"] / max(1, r["n_isects"] * pix) * 1e9
        p = peer.get(key(r))
        ratio = f"{p['best_s'] / r['best_s']:.2f}x" if p and r["impl"] not in ("peer", "gsplat-cuda") else ""
        impl = r["impl"] + (" +compile" if r.get("compile") else "")
        dev = r.get("gpu_name") or r.get("device", "cpu")
        cuda_mb = f"{r['cuda_peak_mb']:.0f}" if r.get("cuda_peak_mb") is not None else ""
        out.append(f"| {r['scene']} | {r['n']:,} | {r['width']}x{r['height']} | {r['mode']} | {impl} | {dev} | "
                   f"{r['threads']} | {r['best_s'] * 1e3:.1f} | {r.get('best_cpu_s', float('nan')) * 1e3:.0f} | "
                   f"{r['ns_per_pair']:.1f} | {r['n_isects']:,} | {r['peak_rss_mb']:.0f} "
                   f"(+{r['render_peak_mb']:.0f}) | {cuda_mb} | {ratio} | {r.get('load_avg', float('nan')):.1f} |")
    return "\n".join(out)


# --------------------------------------------------------------------------- driver
def _runs_on(impl: str, device: str) -> bool:
    """peer and dyn3d-t8 are CPU configurations; gsplat-cuda needs a CUDA device."""
    if device.startswith("cuda"):
        return impl in ("dyn3d", "gsplat-cuda")
    return impl != "gsplat-cuda"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--resolutions", nargs="+", default=["256x256"])
    ap.add_argument("--modes", nargs="+", default=["fwd", "fwdbwd"], choices=["fwd", "fwdbwd"])
    ap.add_argument("--impls", nargs="+", default=["dyn3d", "dyn3d-t8", "peer"],
                    choices=["dyn3d", "dyn3d-t8", "peer", "gsplat-cuda"])
    ap.add_argument("--device", default="cpu", help="torch device of the renders (cpu, cuda, cuda:1)")
    ap.add_argument("--garden", action="store_true", help="only the garden scene (camera 0)")
    ap.add_argument("--peer-max-n", type=int, default=100_000,
                    help="skip the peer above this many Gaussians (its memory grows with pairs)")
    ap.add_argument("--peer-fwdbwd-max-n", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=2, help="timed runs after one cold run")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch intra-op threads for both implementations (1 is robust on a shared box)")
    ap.add_argument("--compile", action="store_true", help="torch.compile dyn3d's slice kernel")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "bench_render.jsonl")
    ap.add_argument("--timeout", type=int, default=900)
    ap.add_argument("--table", action="store_true", help="print the results file as markdown and exit")
    # worker-only
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--impl", default="dyn3d", help=argparse.SUPPRESS)
    ap.add_argument("--scene", default="random", help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, default=10_000, help=argparse.SUPPRESS)
    ap.add_argument("--width", type=int, default=256, help=argparse.SUPPRESS)
    ap.add_argument("--height", type=int, default=256, help=argparse.SUPPRESS)
    ap.add_argument("--mode", default="fwd", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        worker(args)
        return 0
    if args.table:
        print(table(args.out))
        return 0
    from tqdm import tqdm

    jobs = []
    if args.garden:
        for mode in args.modes:
            for impl in args.impls:
                if impl == "peer" and mode == "fwdbwd" or not _runs_on(impl, args.device):
                    continue
                jobs.append(dict(impl=impl, scene="garden", n=0, width=0, height=0, mode=mode))
    else:
        for res in args.resolutions:
            w, h = (int(x) for x in res.split("x"))
            for n in args.sizes:
                for mode in args.modes:
                    for impl in args.impls:
                        lim = args.peer_fwdbwd_max_n if mode == "fwdbwd" else args.peer_max_n
                        if impl == "peer" and n > lim or not _runs_on(impl, args.device):
                            continue
                        jobs.append(dict(impl=impl, scene="random", n=n, width=w, height=h, mode=mode))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    done = set()
    if args.out.exists():
        for line in args.out.read_text().splitlines():
            r = json.loads(line)
            done.add((r["impl"], r["scene"], r.get("req_n", r["n"]), r.get("req_w", r["width"]),
                      r.get("req_h", r["height"]), r["mode"], r["threads"], r["compile"],
                      r.get("device", "cpu")))
    for job in tqdm(jobs, desc="bench_render", unit="config"):
        key = (job["impl"], job["scene"], job["n"], job["width"], job["height"], job["mode"],
                      args.threads, bool(args.compile) and job["impl"] != "peer", args.device)
        if key in done:
            continue
        cmd = [sys.executable, __file__, "--worker", "--impl", job["impl"], "--scene", job["scene"],
               "--n", str(job["n"]), "--width", str(job["width"]), "--height", str(job["height"]),
               "--mode", job["mode"], "--repeats", str(args.repeats), "--threads", str(args.threads),
               "--device", args.device]
        if args.compile and job["impl"] != "peer":
            cmd.append("--compile")
        env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
        try:
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout, env=env)
        except subprocess.TimeoutExpired:
            tqdm.write(f"timeout: {job}")
            continue
        if res.returncode != 0:
            tqdm.write(f"failed: {job}\n{res.stderr[-2000:]}")
            continue
        r = json.loads(res.stdout.strip().splitlines()[-1])
        r.update(req_n=job["n"], req_w=job["width"], req_h=job["height"])
        # dyn3d imported lazily, as everywhere in this script
        from dyn3d.io.jsonl import append_jsonl

        append_jsonl(args.out, [r], allow_nan=True)  # one durable line per measurement
        tqdm.write(f"{r['impl']:8s} {r['scene']:6s} n={r['n']:>8d} {r['width']}x{r['height']} {r['mode']:7s} "
                   f"{r['best_s'] * 1e3:9.1f} ms (cpu {r['best_cpu_s'] * 1e3:8.1f})  {r['ns_per_pair']:6.1f} ns/pair  "
                   f"isects={r['n_isects']}  peak={r['peak_rss_mb']:.0f} MB (+{r['render_peak_mb']:.0f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
