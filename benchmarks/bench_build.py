"""Benchmark of the Dyn-3D benchmark builder: what each output costs, and the build's speed-ups.

1. **Build variants on the same scenes, in one run** (the scenes of ``dyn3d bench build --synthetic N``):

   * ``default``: ``BuildConfig()``, i.e. all three frame sets, contact sheets, and
     ``workers`` = torch's thread budget (one intra-op thread per worker);
   * ``sequential``: the peer, the same build with one worker and torch's default intra-op threads
     (how every build ran before issue 23);
   * ``keyframes-only``: ``dyn3d bench build --keyframes-only`` (SE(3)-FPS frames, no uniform or
     flow set, so no low-resolution pass, no contact sheets).

   Each variant reports wall and CPU time (this process, all threads), the per-stage times summed
   over its scenes' ``DONE.json`` (flow pass = the low-resolution renders plus the flow proxy;
   render = the union of the frame sets at full resolution; contact sheets; metadata; questions and
   QC) and the sha256 of its ``questions.jsonl``. ``default`` and ``sequential`` must give the same
   bytes; ``--expect`` also compares them with a digest recorded before a change.
2. **Full videos** (not written by the build; what ``--videos``-style output would cost): every
   frame of one video rendered with :func:`dyn3d.render.render_video`, reported per frame and
   scaled to a scene's 5,220 frames (fast 150 + smooth 450 + slow 900 + rotation 120 + translation 120).
3. Question-generation throughput from metadata, with the independent QC recomputation of the
   same questions as the peer (``--skip-build`` reuses an earlier output).

Usage::

    python benchmarks/bench_build.py --synthetic 2 --out /tmp/dyn3d_bench_build
    python benchmarks/bench_build.py --synthetic 2 --variants default sequential \\
        --expect 41e1a93bdbfd25345989b99e820640fc595967ab3613aa9873ae97cfe8ec67e8
    python benchmarks/bench_build.py --skip-build --out /tmp/dyn3d_bench_build   # throughput only

Numbers depend on the machine and on what else runs on it; read the ratios of variants measured
in the same run, and the CPU time next to the wall time on a shared machine.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import resource
import shutil
import time
from pathlib import Path

VARIANTS = ("default", "sequential", "keyframes-only")
#: frames of the paper's five videos of one scene
SCENE_FRAMES = 150 + 450 + 900 + 120 + 120


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _config(variant: str):
    from dyn3d.bench.build import BuildConfig

    if variant == "default":
        return BuildConfig()
    if variant == "sequential":
        return BuildConfig(workers=1)
    if variant == "keyframes-only":
        return BuildConfig(frame_sets=("se3fps",), contact_sheets=False)
    raise ValueError(f"unknown variant {variant!r}; known: {VARIANTS}")


def _run_variant(variant: str, scenes: list[Path], out: Path) -> dict:
    from dyn3d.bench.build import build

    if out.exists():
        shutil.rmtree(out)
    t0, c0 = time.perf_counter(), _cpu()
    rep = build(scenes, out, _config(variant), progress=False)
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    stages: dict[str, float] = {}
    frames = {"rendered_full": 0, "rendered_low_res": 0}
    workers = set()
    for p in sorted((out / "scenes").glob("*/DONE.json")):
        d = json.loads(p.read_text())
        for k, v in d["timings_s"].items():
            stages[k] = round(stages.get(k, 0.0) + v, 2)
        for k in frames:
            frames[k] += d["rendered_frames"][k]
        workers.add(d.get("workers"))
    return {
        "variant": variant, "scenes": len(rep.built), "failed": rep.failed, "questions": rep.num_questions,
        "wall_s": round(wall, 1), "cpu_s": round(cpu, 1), "workers": sorted(workers, key=str),
        "stages_s": stages, "frames": frames,
        "questions_sha256": hashlib.sha256((out / "questions.jsonl").read_bytes()).hexdigest(),
    }


def _full_video(scene_dir: Path) -> dict:
    """Every frame of one scene's rotation video (120 frames) at the embedded resolution."""
    import torch

    from dyn3d.bench.build import EMBEDDED_RESOLUTION, BuildConfig
    from dyn3d.bench.scene_build import default_trajectories
    from dyn3d.render import render_video
    from dyn3d.scenes import load_scene

    scene = load_scene(scene_dir)
    gaussians = scene.load_gaussians()
    c2w = torch.as_tensor(default_trajectories(scene, BuildConfig())["rotation"])
    W, H = EMBEDDED_RESOLUTION
    K = torch.as_tensor(scene.intrinsics.scaled(W, H).K, dtype=torch.float32)
    t0, c0 = time.perf_counter(), _cpu()
    frames = render_video(gaussians, c2w, K, W, H, batch_size=8, progress=False)
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    n = len(frames)
    return {"scene": scene_dir.name, "frames": n, "wall_s": round(wall, 1), "cpu_s": round(cpu, 1),
            "wall_per_frame_s": round(wall / n, 4),
            "scene_5220_frames_wall_s_estimate": round(wall / n * SCENE_FRAMES, 1)}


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
    rows_by_video: dict = {}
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
    ap.add_argument("--synthetic", type=int, default=2, help="scenes, as dyn3d bench build --synthetic N (2)")
    ap.add_argument("--out", default="/tmp/dyn3d_bench_build")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    ap.add_argument("--no-video", action="store_true", help="skip the full-video measurement")
    ap.add_argument("--expect", default=None, metavar="SHA256",
                    help="the questions.jsonl digest every variant with all frame sets must give")
    ap.add_argument("--skip-build", action="store_true", help="reuse an existing build in --out/default")
    ap.add_argument("--reps", type=int, default=20, help="repetitions of the generation pass")
    args = ap.parse_args()
    out = Path(args.out)
    result: dict = {"variants": []}
    if not args.skip_build:
        import torch

        from dyn3d.scenes.synthetic import make_synthetic_scenes

        if out.exists():
            shutil.rmtree(out)
        result["torch_threads"] = torch.get_num_threads()
        t0 = time.perf_counter()
        scenes = [Path(p) for p in make_synthetic_scenes(args.synthetic, out / "rooms")]
        result["make_rooms_wall_s"] = round(time.perf_counter() - t0, 1)
        for v in args.variants:
            r = _run_variant(v, scenes, out / v)
            result["variants"].append(r)
            print(json.dumps(r), flush=True)
        full = {r["variant"]: r for r in result["variants"]}
        if "default" in full and "sequential" in full:
            d, s = full["default"], full["sequential"]
            result["default_vs_sequential"] = {
                "wall_speedup": round(s["wall_s"] / d["wall_s"], 2), "cpu_ratio": round(d["cpu_s"] / s["cpu_s"], 2),
                "same_questions": d["questions_sha256"] == s["questions_sha256"]}
            print(json.dumps(result["default_vs_sequential"]))
        if args.expect:
            result["expected_digest"] = {v: full[v]["questions_sha256"] == args.expect
                                         for v in full if v != "keyframes-only"}
            print(json.dumps({"expected_digest": result["expected_digest"]}))
        if not args.no_video:
            result["full_video"] = _full_video(scenes[0])
            print(json.dumps(result["full_video"]))
    base = out / "default"
    if base.is_dir():
        result["throughput"] = _throughput(base, args.reps)
        print(json.dumps(result["throughput"]))
    (out / "bench_build.json").write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
