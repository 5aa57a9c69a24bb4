"""Benchmark of the Dyn-3D benchmark builder.

1. Question-generation throughput from metadata (target ≥ 5,000 questions/s on one core), with the
   independent QC recomputation of the same questions measured in the same run as the peer.
2. Wall time of a full embedded build: N rooms × 5 trajectories (fast 150 / smooth 450 / slow 900 /
   rotation 120 / translation 120 frames) with all three frame sets at the embedded defaults
   (target: 3 rooms in under 10 minutes on 2 cores).

Usage::

    python benchmarks/bench_build.py --rooms 3 --out /tmp/dyn3d_bench_build
    python benchmarks/bench_build.py --skip-build --out /tmp/dyn3d_bench_build   # throughput only

Numbers depend on the machine and on what else runs on it; the report prints CPU time next to wall
time so a shared machine can be read.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def _throughput(out: Path, reps: int) -> dict:
    import torch

    from dyn3d.bench.metadata import load_metadata
    from dyn3d.bench.qc import VideoEvidence, verify_questions
    from dyn3d.bench.questions import GenerationConfig, generate_scene_questions

    torch.set_num_threads(1)
    cfg = GenerationConfig()
    scenes = sorted(p for p in (out / "metadata").iterdir() if p.is_dir())
    metas = {s.name: [load_metadata(p) for p in sorted(s.glob("*.meta.json"))] for s in scenes}
    generate_scene_questions(next(iter(metas.values())), cfg)  # warm-up
    n, t_cpu, t_wall = 0, time.process_time(), time.perf_counter()
    for _ in range(reps):
        for ms in metas.values():
            n += len(generate_scene_questions(ms, cfg))
    gen_cpu, gen_wall = time.process_time() - t_cpu, time.perf_counter() - t_wall

    # peer: QC recomputation of the same questions from the raw poses and boxes
    rows_by_video = {}
    for sid, ms in metas.items():
        for r in generate_scene_questions(ms, cfg):
            rows_by_video.setdefault((sid, r["trajectory_name"]), []).append(r)
    evidence = {}
    for (sid, traj) in rows_by_video:
        done = json.loads((out / "scenes" / sid / "DONE.json").read_text())
        evidence[(sid, traj)] = VideoEvidence.from_files(
            out / "videos" / f"{sid}_hq" / f"video_{traj}.json", Path(done["scene_dir"]) / "scans" / "segments_anno.json")
    nq, t_cpu = 0, time.process_time()
    for key, rows in rows_by_video.items():
        rows = [r for r in rows if r["type_id"] != "B16"]  # B16 needs the depth maps of the build
        verify_questions(rows, evidence[key], cfg)
        nq += len(rows)
    qc_cpu = time.process_time() - t_cpu
    return {
        "questions": n, "generation_cpu_s": round(gen_cpu, 3), "generation_wall_s": round(gen_wall, 3),
        "questions_per_cpu_s": round(n / gen_cpu), "questions_per_wall_s": round(n / gen_wall),
        "qc_questions": nq, "qc_cpu_s": round(qc_cpu, 3), "qc_questions_per_cpu_s": round(nq / qc_cpu),
        "generation_vs_qc_speed": round((n / gen_cpu) / (nq / qc_cpu), 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rooms", type=int, default=3)
    ap.add_argument("--out", default="/tmp/dyn3d_bench_build")
    ap.add_argument("--skip-build", action="store_true", help="reuse an existing build in --out")
    ap.add_argument("--reps", type=int, default=20, help="repetitions of the generation pass")
    args = ap.parse_args()
    out = Path(args.out)
    result: dict = {}
    if not args.skip_build:
        import shutil

        from dyn3d.bench.build import BuildConfig, build
        from dyn3d.scenes import make_room

        if out.exists():
            shutil.rmtree(out)
        t0, c0 = time.perf_counter(), time.process_time()
        rooms = out / "rooms"
        for s in range(args.rooms):
            make_room(s, rooms)
        t_rooms = time.perf_counter() - t0
        rep = build([rooms], out, BuildConfig(), progress=True)
        wall = time.perf_counter() - t0
        result["build"] = {
            "rooms": args.rooms, "videos": 5 * len(rep.built), "failed": rep.failed,
            "questions": rep.num_questions, "make_rooms_wall_s": round(t_rooms, 1),
            "build_wall_s": round(rep.seconds, 1), "total_wall_s": round(wall, 1),
            "main_process_cpu_s": round(time.process_time() - c0, 1),
        }
        print(json.dumps(result["build"], indent=1))
    result["throughput"] = _throughput(out, args.reps)
    print(json.dumps(result["throughput"], indent=1))
    (out / "bench_build.json").write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
