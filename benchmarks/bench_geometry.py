"""Benchmark: dyn3d.geometry.se3_fps against a plain per-pair Python SE(3)-FPS, in the same run.

    python benchmarks/bench_geometry.py                # N = 150, 900, 10000; k = 8
    python benchmarks/bench_geometry.py --json out.json --plain-full

For each N the script times ``se3_fps`` (best and median of several runs) and a plain Python
transcription of the same formula (pure-Python floats, one pair at a time, sorted-list percentile),
checks that both select the same frames, and prints the speed ratio (best of 3 runs of the plain
version against the best and the median of ``se3_fps``; the pass/fail check uses best vs best). The plain version is O(N²) in
the interpreter; above ``--plain-max-n`` (default 900) its time is extrapolated from the largest
measured N with the N² law unless ``--plain-full`` is given (N = 10,000 then takes minutes and
~2 GB for the list of 5·10⁷ distances). Peak memory of ``se3_fps`` at each N is measured in a fresh
subprocess as the growth of the peak resident set size (``ru_maxrss``) over the RSS just before the
call, so torch's own allocations count (tracemalloc would miss them).

Targets (issue 2): ≥ 50× faster than the plain version at N = 900 and under 5 ms there; N = 10,000
under 2 GB peak.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import time

import numpy as np
import torch


def make_trajectory(n: int, seed: int = 0) -> torch.Tensor:
    """A wandering camera: random-walk centres and slowly drifting rotations (float64)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    M = np.tile(np.eye(4), (n, 1, 1))
    M[:, :3, 3] = np.cumsum(rng.normal(size=(n, 3)) * 0.02, 0)
    M[:, :3, :3] = Rotation.from_rotvec(np.cumsum(rng.normal(size=(n, 3)) * 0.01, 0)).as_matrix()
    return torch.from_numpy(M)


def plain_se3_fps(c2w: list, k: int = 8, alpha: float = 0.7) -> list[int]:
    """The authors' formula, one pair at a time in plain Python (the peer of the benchmark)."""
    n = len(c2w)
    if n == 0:
        return []
    if k <= 1:
        return [0]
    if n <= k:
        return list(range(n))
    if k == 2:
        return [0, n - 1]
    t = [(m[0][3], m[1][3], m[2][3]) for m in c2w]
    R = [[m[r][c] for r in range(3) for c in range(3)] for m in c2w]
    d = sorted(math.dist(t[i], t[j]) for i in range(n) for j in range(i + 1, n))
    h = (len(d) - 1) * 0.95
    lo = math.floor(h)
    hi = min(lo + 1, len(d) - 1)
    d_max = d[lo] + (h - lo) * (d[hi] - d[lo]) + 1e-6

    def dist(i: int, j: int) -> float:
        tr = sum(a * b for a, b in zip(R[i], R[j], strict=True))
        theta = math.acos(min(1.0, max(-1.0, (tr - 1.0) / 2.0)))
        return alpha * min(math.dist(t[i], t[j]) / d_max, 1.0) + (1.0 - alpha) * theta / math.pi

    selected = [0, n - 1]
    min_dist = [min(dist(i, 0), dist(i, n - 1)) for i in range(n)]
    min_dist[0] = min_dist[n - 1] = -math.inf
    while len(selected) < k:
        j = max(range(n), key=lambda i: (min_dist[i], -i))
        selected.append(j)
        for i in range(n):
            min_dist[i] = min(min_dist[i], dist(i, j))
        min_dist[j] = -math.inf
    return sorted(selected)


def _rss_bytes() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


def memory_probe(n: int, k: int) -> dict:
    """Run in a fresh process: peak RSS growth of one se3_fps call."""
    from dyn3d.geometry import se3_fps

    c2w = make_trajectory(n)
    se3_fps(make_trajectory(200), k)  # warm up imports and kernels outside the measurement
    before = _rss_bytes()
    t0 = time.perf_counter()
    out = se3_fps(c2w, k)
    dt = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux reports KiB
    return {"n": n, "rss_before": before, "peak_rss": peak, "peak_growth": max(0, peak - before),
            "seconds": dt, "indices": out.tolist()}  # fmt: skip


def time_call(fn, repeats: int) -> tuple[float, float]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[150, 900, 10000])
    ap.add_argument("-k", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=30, help="timed runs of se3_fps per size (N <= 1000)")
    ap.add_argument("--plain-max-n", type=int, default=900)
    ap.add_argument("--plain-full", action="store_true", help="run the plain version at every size")
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--memory-probe", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.memory_probe is not None:
        print(json.dumps(memory_probe(args.memory_probe, args.k)))
        return 0

    from dyn3d.geometry import se3_fps

    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, cpu count {os.cpu_count()}")
    rows = []
    plain_ref: tuple[int, float] | None = None
    for n in args.sizes:
        c2w = make_trajectory(n)
        se3_fps(c2w, args.k)  # warm-up
        reps = args.repeats if n <= 1000 else 3
        best, med = time_call(lambda c2w=c2w: se3_fps(c2w, args.k), reps)
        ours = se3_fps(c2w, args.k).tolist()
        row = {"n": n, "k": args.k, "se3_fps_best_s": best, "se3_fps_median_s": med}
        if args.plain_full or n <= args.plain_max_n:
            as_list = c2w.tolist()
            p_best, _ = time_call(lambda as_list=as_list: plain_se3_fps(as_list, args.k), 3 if n <= 1000 else 1)
            row.update(plain_s=p_best, plain_measured=True, same_frames=plain_se3_fps(as_list, args.k) == ours)
            plain_ref = (n, p_best)
        elif plain_ref is not None:
            n0, t0 = plain_ref
            row.update(plain_s=t0 * (n / n0) ** 2, plain_measured=False, same_frames=None)
        if "plain_s" in row:
            row["ratio_best"] = row["plain_s"] / best
            row["ratio_median"] = row["plain_s"] / med
        probe = subprocess.run([sys.executable, __file__, "--memory-probe", str(n), "-k", str(args.k)],
                               capture_output=True, text=True, check=True)  # fmt: skip
        mem = json.loads(probe.stdout.strip().splitlines()[-1])
        row["peak_mem_growth_bytes"] = mem["peak_growth"]
        row["peak_rss_bytes"] = mem["peak_rss"]
        rows.append(row)
        plain = (f"plain {row['plain_s'] * 1e3:10.1f} ms{'' if row.get('plain_measured') else ' (extrapolated N²)'}"
                 if "plain_s" in row else "plain n/a")  # fmt: skip
        ratio = f"ratio {row['ratio_best']:7.1f}x (median {row['ratio_median']:.1f}x)" if "ratio_best" in row else ""
        same = "" if row.get("same_frames") is None else f" same frames: {row['same_frames']}"
        print(f"N={n:6d} k={args.k}: se3_fps best {best * 1e3:8.2f} ms, median {med * 1e3:8.2f} ms | {plain} | "
              f"{ratio} | peak mem +{mem['peak_growth'] / 2**20:.0f} MiB (RSS {mem['peak_rss'] / 2**20:.0f} MiB)"
              f"{same}")  # fmt: skip
    by_n = {r["n"]: r for r in rows}
    checks = []
    if 900 in by_n:
        r = by_n[900]
        # best-of-runs on both sides: the robust statistic on a shared machine (as timeit advises)
        checks.append(("N=900 >= 50x faster than plain (best vs best)", r.get("ratio_best", 0) >= 50))
        checks.append(("N=900 under 5 ms (best)", r["se3_fps_best_s"] < 5e-3))
    if 10000 in by_n:
        checks.append(("N=10000 peak memory < 2 GB", by_n[10000]["peak_mem_growth_bytes"] < 2e9))
    for name, ok in checks:
        print(f"[{'PASS' if ok else 'FAIL'}] {name}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "checks": dict(checks), "torch": torch.__version__}, f, indent=1)
    return 0 if all(ok for _, ok in checks) else 1


if __name__ == "__main__":
    sys.exit(main())
