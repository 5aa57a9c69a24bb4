"""Benchmark: dyn3d's 3DGS PLY reader against plyfile and trimesh on a garden-sized file, in one run.

    python benchmarks/bench_ply.py                     # 138,766 Gaussians (gsplat's test_garden), SH degree 3
    python benchmarks/bench_ply.py --n 1000000 --repeat 3 --json out.json

The file is written once with :func:`dyn3d.io.ply.write_gaussian_ply` (binary little-endian float32,
Inria order: x y z nx ny nz f_dc_0..2 f_rest_0..44 opacity scale_0..2 rot_0..3, 248 bytes per
Gaussian): the centres of ``/work/shared/data/test_garden.npz`` (``--garden``; random centres
where it is absent), random quats / scales / opacities / SH as gsplat's tests draw them. Each reader
is timed reading every vertex property into numpy (best and median of ``--repeat`` runs, page cache
warm):

* ``dyn3d.read_ply_vertices`` — the structured vertex array (what the scene loaders call);
* ``dyn3d.read_gaussian_ply`` — the same plus the split into means / quats / scales / opacities / SH;
* ``bytes + copy (before)`` — how ``read_ply_vertices`` read before it used ``np.fromfile``;
* ``plyfile`` — ``np.array(PlyData.read(path)["vertex"].data)`` (its default memory map, read in);
  ``--plyfile-no-mmap`` adds ``mmap=False``, which plyfile 1.1.5 reads vertex by vertex in Python;
* ``trimesh`` — ``trimesh.exchange.ply.load_ply`` (vertices and every vertex attribute).

Every reader's arrays are checked equal to the written ones before the times are printed. The
ratios are peer time / dyn3d time: above 1 means dyn3d's reader is faster.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from dyn3d.io.ply import GaussianPly, read_gaussian_ply, read_ply_vertices, write_gaussian_ply

GARDEN = Path(__file__).resolve().parents[2] / "shared" / "data" / "test_garden.npz"


def make_ply(path: Path, n: int | None, garden: Path, seed: int = 0) -> GaussianPly:
    rng = np.random.default_rng(seed)
    if garden.is_file() and n is None:
        means = np.load(garden)["means3d"].astype(np.float32)
    else:
        means = rng.normal(size=(n or 138_766, 3)).astype(np.float32)
    m = means.shape[0]
    quats = rng.normal(size=(m, 4)).astype(np.float32)
    log_scales = np.log(rng.uniform(1e-4, 0.02, size=(m, 3))).astype(np.float32)
    logit_op = rng.normal(size=m).astype(np.float32)
    sh = rng.normal(scale=0.1, size=(m, 16, 3)).astype(np.float32)
    ply = GaussianPly(means, quats, log_scales, logit_op, sh)
    write_gaussian_ply(path, ply, normals=True)
    return ply


def _time(fn, repeat: int) -> tuple[float, float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=None, help="Gaussians (default: the garden's 138,766)")
    ap.add_argument("--garden", type=Path, default=GARDEN)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--plyfile-no-mmap", action="store_true", help="also time plyfile with mmap=False (slow)")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "garden.ply"
        ply = make_ply(path, args.n, args.garden)
        n, size = ply.means.shape[0], path.stat().st_size
        dtype = read_ply_vertices(path).dtype
        readers = {"dyn3d.read_ply_vertices": lambda: read_ply_vertices(path),
                   "dyn3d.read_gaussian_ply": lambda: read_gaussian_ply(path),
                   # dyn3d's reader before np.fromfile: the whole file as bytes, then a structured copy
                   "bytes + copy (before)": lambda: np.frombuffer(
                       path.read_bytes(), dtype=dtype, count=n, offset=size - n * dtype.itemsize).copy()}
        try:
            from plyfile import PlyData

            # its default memory map, read into memory (np.array) so every reader ends with the data
            readers["plyfile"] = lambda: np.array(PlyData.read(str(path))["vertex"].data)
            if args.plyfile_no_mmap:  # plyfile 1.1.5 then reads vertex by vertex in Python (minutes at 1 M)
                readers["plyfile mmap=False"] = lambda: PlyData.read(str(path), mmap=False)["vertex"].data
        except ImportError:
            print("plyfile not installed (pip install plyfile): left out")
        try:
            from trimesh.exchange.ply import load_ply

            def trimesh_read():
                with open(path, "rb") as fh:
                    return load_ply(fh)
            readers["trimesh"] = trimesh_read
        except ImportError:
            print("trimesh not installed: left out")

        results = {}
        for name, fn in readers.items():
            fn()  # warm the page cache and imports
            best, med, out = _time(fn, args.repeat)
            # the oracle: every reader returns the written centres and the last SH coefficient
            if name == "dyn3d.read_gaussian_ply":
                xyz, last = out.means, out.sh_coeffs[:, 15, 2]
            elif name == "trimesh":
                xyz, last = out["vertices"], out["metadata"]["_ply_raw"]["vertex"]["data"]["f_rest_44"]
            else:
                xyz, last = np.stack([out["x"], out["y"], out["z"]], 1), out["f_rest_44"]
            assert np.array_equal(np.asarray(xyz, np.float32), ply.means), name
            assert np.array_equal(np.asarray(last).ravel(), ply.sh_coeffs[:, 15, 2]), name
            results[name] = {"best_s": best, "median_s": med}
        base = results["dyn3d.read_ply_vertices"]["best_s"]
        print(f"{n:,} Gaussians, {size / 2**20:.1f} MiB, best / median of {args.repeat} (ratio = peer / dyn3d, best)")
        for name, r in results.items():
            r["ratio_vs_dyn3d"] = r["best_s"] / base
            print(f"  {name:24s} {r['best_s'] * 1e3:8.1f} ms  {r['median_s'] * 1e3:8.1f} ms  x{r['ratio_vs_dyn3d']:.2f}")
        if args.json:
            args.json.write_text(json.dumps({"n": n, "bytes": size, "repeat": args.repeat, "results": results},
                                            indent=1) + "\n")


if __name__ == "__main__":
    main()
