"""``dyn3d bench build`` and ``dyn3d bench merge``: build the Dyn-3D benchmark from scenes.

Examples::

    dyn3d bench build --synthetic 3 --out bench_out            # embedded rooms, no download
    dyn3d bench build --scenes data/scannetpp/data --out OUT --shard 0/4
    dyn3d bench build --synthetic 1 --out OUT --frame-sets se3fps --frame-sets mine=my_pkg.samplers:MySampler
    dyn3d bench merge --out OUT
    dyn3d bench export --out OUT --split split.json             # Dyn-3D-Instruct RL/SFT rows
    dyn3d bench review --out OUT                                # per-type review sheets (PNG)
"""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Callable

GROUP = "bench"


def _user_errors(func: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
    """Bad input (a ValueError naming the file, field and value) → one line on stderr, exit 2."""

    @functools.wraps(func)
    def run(args: argparse.Namespace) -> int:
        try:
            return func(args)
        except ValueError as exc:
            print(f"dyn3d bench {args.bench_command}: error: {exc}", file=sys.stderr)
            return 2

    return run


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("build", help="render counterfactual videos, write frames, metadata, questions")
    p.add_argument("--scenes", nargs="+", default=[], metavar="DIR",
                   help="scene directories or folders of scene directories (ScanNet++ layout + splatfacto run)")
    p.add_argument("--synthetic", type=int, default=0, metavar="N",
                   help="also make N embedded rooms (seeds 0..N-1, or from --synthetic-seed) under OUT/rooms")
    p.add_argument("--synthetic-seed", type=int, default=0, help="first seed of --synthetic rooms (0)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--shard", default="0/1", help="build only shard i of n, as i/n (default 0/1)")
    p.add_argument("--width", type=int, default=None, help="render width (default 1752, embedded rooms 240)")
    p.add_argument("--height", type=int, default=None, help="render height (default 1168, embedded rooms 160)")
    p.add_argument("--fps", type=float, default=30.0, help="video frame rate (30)")
    p.add_argument("--k", type=int, default=8, help="frames per frame set (8)")
    p.add_argument("--alpha", type=float, default=0.7, help="SE(3)-FPS translation weight (0.7)")
    p.add_argument("--frame-sets", action="append", default=None, metavar="SPEC",
                   help="frame sets, comma-separated or repeated: a built-in name (se3fps, uniform, flow) or "
                        "NAME=module:Class, an importable FrameSampler class made with no arguments; se3fps is required "
                        "(default se3fps,uniform,flow)")
    p.add_argument("--trajectories", default="fast,smooth,slow,rotation,translation",
                   help="comma-separated trajectory names")
    p.add_argument("--rig", type=int, default=0, metavar="N",
                   help="add N embodied robot-rig videos rig_0..rig_{N-1} per scene (pan-tilt camera on a mobile base)")
    p.add_argument("--seed", type=int, default=0, help="seed of trajectories and questions (0)")
    p.add_argument("--device", default="cpu", help="torch device for rendering (cpu)")
    p.add_argument("--no-contact-sheets", action="store_true", help="skip the per-video PNG contact sheets")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bars")
    p.set_defaults(func=run_build)

    m = subparsers.add_parser("merge", help="merge per-scene outputs of (sharded) builds into questions.jsonl + stats")
    m.add_argument("--out", required=True, help="build output directory")
    m.set_defaults(func=run_merge)

    e = subparsers.add_parser("export", help="Dyn-3D-Instruct RL and SFT rows from the training scenes of a build")
    e.add_argument("--out", required=True, help="build output directory")
    e.add_argument("--split", default=None,
                   help="split JSON {'train': [...], 'eval': [...]} (default OUT/split.json, made if absent)")
    e.add_argument("--eval-fraction", type=float, default=0.4,
                   help="fraction of scenes held out for evaluation when the split is made (0.4)")
    e.add_argument("--dest", default=None, help="folder of rl_train.jsonl / sft_train.jsonl (OUT/instruct)")
    e.add_argument("--absolute-paths", action="store_true", help="write absolute image paths")
    e.set_defaults(func=run_export)

    r = subparsers.add_parser("review", help="manual-review sheets: a seeded sample per type with projected boxes")
    r.add_argument("--out", required=True, help="build output directory (sheets go to OUT/review/)")
    r.add_argument("--per-type", type=int, default=20, help="questions per type (20)")
    r.add_argument("--seed", type=int, default=0, help="sampling seed (0)")
    r.set_defaults(func=run_review)


@_user_errors
def run_build(args: argparse.Namespace) -> int:
    from pathlib import Path

    from dyn3d.bench.build import BuildConfig, build, parse_frame_sets, parse_shard
    from dyn3d.spec import FRAME_SETS

    shard = parse_shard(args.shard)
    frame_sets = parse_frame_sets(args.frame_sets or [",".join(FRAME_SETS)])
    scenes = list(args.scenes)
    if args.synthetic:
        from dyn3d.scenes import make_room

        rooms = Path(args.out) / "rooms"
        for s in range(args.synthetic_seed, args.synthetic_seed + args.synthetic):
            if not (rooms / f"synth_{s:05d}").is_dir():
                make_room(s, rooms)
        scenes.append(rooms)
    if not scenes:
        print("dyn3d bench build: give --scenes DIR... and/or --synthetic N")
        return 2
    cfg = BuildConfig(
        width=args.width, height=args.height, fps=args.fps, k=args.k, alpha=args.alpha,
        frame_sets=frame_sets,
        trajectories=tuple(t for t in args.trajectories.split(",") if t), seed=args.seed, rig_trajectories=args.rig,
        contact_sheets=not args.no_contact_sheets, device=args.device,
    )
    report = build(scenes, args.out, cfg, shard=shard, progress=not args.no_progress)
    print(f"built {len(report.built)}, skipped {len(report.skipped)} (already done), failed {len(report.failed)}; "
          f"{report.num_questions} questions in {report.seconds:.1f} s")
    for sid, msg in report.failed.items():
        print(f"  FAILED {sid}: {msg}")
    return 1 if report.failed else 0


@_user_errors
def run_merge(args: argparse.Namespace) -> int:
    from dyn3d.bench.build import merge

    stats = merge(args.out)
    print(f"merged {stats['num_scenes']} scenes, {stats['num_questions']} questions -> {args.out}/questions.jsonl")
    return 0


@_user_errors
def run_export(args: argparse.Namespace) -> int:
    from dyn3d.bench.export import export_instruct

    res = export_instruct(args.out, split=args.split, eval_fraction=args.eval_fraction, dest=args.dest,
                          absolute_paths=args.absolute_paths)
    print(f"RL rows {res['rl_rows']}, SFT rows {res['sft_rows']} from {len(res['train_scenes'])} training scenes "
          f"-> {res['dest']}")
    return 0


@_user_errors
def run_review(args: argparse.Namespace) -> int:
    from dyn3d.bench.stats import review_sheets

    paths = review_sheets(args.out, per_type=args.per_type, seed=args.seed)
    print(f"wrote {len(paths)} review sheets to {args.out}/review/")
    return 0
