"""``dyn3d bench build`` and ``dyn3d bench merge``: build the Dyn-3D benchmark from scenes.

Examples::

    dyn3d bench build --synthetic 3 --out bench_out            # embedded rooms, no download
    dyn3d bench build --scenes data/scannetpp/data --out OUT --shard 0/4
    dyn3d bench build --captures my_3dgs_runs/ --metres-per-unit 0.42 --out OUT   # INRIA / nerfstudio / gsplat
    dyn3d bench build --synthetic 1 --out OUT --frame-sets se3fps --frame-sets mine=my_pkg.samplers:MySampler
    dyn3d bench merge --out OUT
    dyn3d bench export --out OUT --split split.json             # Dyn-3D-Instruct RL/SFT rows
    dyn3d bench export --out OUT --format trl                   # TRL rows (OUT/export/trl)
    dyn3d bench export --out OUT --format hf                    # a datasets folder (OUT/export/hf)
    dyn3d bench export --out OUT --format lmms-eval             # the lmms-eval task dyn3d
    dyn3d bench review --out OUT                                # per-type review sheets (PNG)
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from dyn3d.spec import NUM_KEYFRAMES, SE3FPS_ALPHA, VIDEO_FPS

if TYPE_CHECKING:
    from dyn3d.bench.build import BuildConfig

GROUP = "bench"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("build", help="render counterfactual videos, write frames, metadata, questions")
    p.add_argument("--scenes", nargs="+", default=[], metavar="DIR",
                   help="scene directories or folders of scene directories (ScanNet++ layout + splatfacto run)")
    p.add_argument("--captures", nargs="+", default=[], metavar="DIR",
                   help="Gaussian-splatting captures or folders of them: INRIA 3DGS outputs (cameras.json), nerfstudio "
                        "splatfacto exports (splat.ply + transforms.json + dataparser_transforms.json) or gsplat "
                        "simple_trainer runs (ckpts/ + sparse/0); kinematic and trajectory questions only; needs a "
                        "metric scale (docs/scenes.md section 5)")
    p.add_argument("--metres-per-unit", type=float, default=None, metavar="X",
                   help="--captures: metres per capture unit (COLMAP's units for INRIA and gsplat)")
    p.add_argument("--known-distance", nargs=3, default=None, metavar=("CAMERA_A", "CAMERA_B", "METRES"),
                   help="--captures: the true distance between two capture cameras (image names), instead of "
                        "--metres-per-unit")
    p.add_argument("--up", default=None, metavar="X,Y,Z",
                   help="--captures: the up direction in capture coordinates (default: the cameras' mean up vector)")
    p.add_argument("--floor", type=float, default=None, metavar="H",
                   help="--captures: the floor's height along the up direction, capture units (default: the 1st "
                        "percentile of the splat's heights)")
    p.add_argument("--synthetic", type=int, default=0, metavar="N",
                   help="also make N embedded scenes (seeds 0..N-1, or from --synthetic-seed; a mix of rooms, "
                        "apartments, corridors and halls) under OUT/rooms")
    p.add_argument("--synthetic-seed", type=int, default=0, help="first seed of --synthetic rooms (0)")
    p.add_argument("--synthetic-kind", default=None, choices=("room", "apartment", "corridor", "hall"),
                   help="make every --synthetic scene of this kind (default: the mix room, apartment, corridor, "
                        "hall by seed)")
    p.add_argument("--room-gaussians", type=int, default=None, metavar="N",
                   help="Gaussians per new --synthetic scene (default: each kind's, a room 32,000)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--shard", default="0/1", help="build only shard i of n, as i/n (default 0/1)")
    p.add_argument("--width", type=int, default=None, help="render width (default 1752, embedded rooms 240)")
    p.add_argument("--height", type=int, default=None, help="render height (default 1168, embedded rooms 160)")
    p.add_argument("--fps", type=float, default=VIDEO_FPS, help=f"video frame rate ({VIDEO_FPS:g})")
    p.add_argument("--k", type=int, default=NUM_KEYFRAMES, help=f"frames per frame set ({NUM_KEYFRAMES})")
    p.add_argument("--alpha", type=float, default=SE3FPS_ALPHA, help=f"SE(3)-FPS translation weight ({SE3FPS_ALPHA:g})")
    p.add_argument("--frame-sets", action="append", default=None, metavar="SPEC",
                   help="frame sets, comma-separated or repeated: a built-in name (se3fps, uniform, flow) or "
                        "NAME=module:Class, an importable FrameSampler class made with no arguments; se3fps is required "
                        "(default se3fps,uniform,flow)")
    p.add_argument("--trajectories", default="fast,smooth,slow,rotation,translation",
                   help="comma-separated trajectory names")
    p.add_argument("--trajectory-frames", default=None, metavar="NAME=N,...",
                   help="frames per trajectory video, e.g. fast=30,smooth=90 (default: the paper's 150/450/900/120/120)")
    p.add_argument("--rig", type=int, default=0, metavar="N",
                   help="add N embodied robot-rig videos rig_0..rig_{N-1} per scene (pan-tilt camera on a mobile base)")
    p.add_argument("--seed", type=int, default=0, help="seed of trajectories and questions (0)")
    p.add_argument("--device", default="cpu", help="torch device for rendering (cpu)")
    p.add_argument("--workers", type=int, default=0, metavar="N",
                   help="videos of a scene rendered at once, one thread each (default 0: torch's thread budget, i.e. "
                        "the cores or OMP_NUM_THREADS; the outputs do not depend on it)")
    p.add_argument("--profile", default="paper", metavar="NAME",
                   help="question proportions: paper (default; the paper's trap and per-type rates), balanced "
                        "(no answer text above 40 %% of a stem's questions of one type; varied durations and translation views), all")
    p.add_argument("--plan-only", action="store_true",
                   help="compute the question plan from trajectories and metadata without rendering: "
                        "OUT/plan.json and OUT/plan.md (B16 from mesh depths; the flow set is left out)")
    p.add_argument("--no-contact-sheets", action="store_true", help="skip the per-video PNG contact sheets")
    p.add_argument("--keyframes-only", action="store_true",
                   help="only what the benchmark's questions need: the SE(3)-FPS keyframes (no uniform or flow frame "
                        "set, so no low-resolution flow pass) and no contact sheets (README: what each output costs)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bars")
    p.set_defaults(func=run_build)

    m = subparsers.add_parser("merge", help="merge per-scene outputs of (sharded) builds into questions.jsonl + stats")
    m.add_argument("--out", required=True, help="build output directory")
    m.set_defaults(func=run_merge)

    e = subparsers.add_parser(
        "export", help="training rows (instruct, trl), a Hugging Face dataset (hf) or an lmms-eval task (lmms-eval)")
    e.add_argument("--out", required=True, help="build output directory")
    e.add_argument("--format", default="instruct", choices=("instruct", "trl", "hf", "lmms-eval"),
                   help="instruct: Dyn-3D-Instruct RL/SFT rows (OUT/instruct); trl: TRL's conversational "
                        "multimodal layout; hf: a datasets folder, one config per frame set; lmms-eval: the "
                        "task 'dyn3d' (default instruct; the others write OUT/export/<format>)")
    e.add_argument("--split", default=None,
                   help="split JSON {'train': [...], 'eval': [...]} (default OUT/split.json, made if absent)")
    e.add_argument("--eval-fraction", type=float, default=0.4,
                   help="fraction of scenes held out for evaluation when the split is made (0.4)")
    e.add_argument("--dest", default=None,
                   help="output folder (OUT/instruct for instruct, OUT/export/<format> for the others)")
    e.add_argument("--absolute-paths", action="store_true", help="instruct: write absolute image paths")
    e.add_argument("--sft-types", default=None, metavar="TYPES",
                   help="SFT rows: default the paper's six tasks (B12 nearest object, D4/D3/D2 direction, AO "
                        "appearance order, RT route turn); 'all' = every type; or comma-separated type ids")
    e.set_defaults(func=run_export)

    r = subparsers.add_parser("review", help="manual-review sheets: a seeded sample per type with projected boxes")
    r.add_argument("--out", required=True, help="build output directory (sheets go to OUT/review/)")
    r.add_argument("--per-type", type=int, default=20, help="questions per type (20)")
    r.add_argument("--seed", type=int, default=0, help="sampling seed (0)")
    r.set_defaults(func=run_review)


def _trajectory_frames(spec: str) -> dict[str, int]:
    """``"fast=30,smooth=90"`` → ``{"fast": 30, "smooth": 90}``; ValueError naming the bad item."""
    out: dict[str, int] = {}
    for item in (x.strip() for x in spec.split(",") if x.strip()):
        name, sep, n = item.partition("=")
        if not sep or not n.strip().isdigit() or int(n) < 2:
            raise ValueError(f"--trajectory-frames: {item!r} is not NAME=N with N >= 2")
        out[name.strip()] = int(n)
    return out


def run_build(args: argparse.Namespace) -> int:
    from dyn3d.bench.build import build_lock_name, parse_shard
    from dyn3d.io.lock import exclusive_lock

    # the lock covers making the --synthetic rooms too; a second run of this shard refuses at once
    with exclusive_lock(args.out, build_lock_name(parse_shard(args.shard))):
        return _run_build(args)


def build_config(args: argparse.Namespace, frame_sets: object) -> BuildConfig:
    """The :class:`~dyn3d.bench.build.BuildConfig` that ``dyn3d bench build`` arguments ask for (the
    training ablation's ``build_args`` and its own ``build_config()`` give the same digest)."""
    from dyn3d.bench.build import BuildConfig  # noqa: F811 (the runtime import of the annotation)

    return BuildConfig(
        width=args.width, height=args.height, fps=args.fps, k=args.k, alpha=args.alpha,
        frame_sets=frame_sets,  # type: ignore[arg-type]
        trajectories=tuple(t for t in args.trajectories.split(",") if t), seed=args.seed, rig_trajectories=args.rig,
        contact_sheets=not (args.no_contact_sheets or args.keyframes_only), device=args.device, workers=args.workers, profile=args.profile,
        trajectory_kwargs={"frames": _trajectory_frames(args.trajectory_frames)} if args.trajectory_frames else {},
    )


def _run_build(args: argparse.Namespace) -> int:
    from pathlib import Path

    from dyn3d.bench.build import build, parse_frame_sets, parse_shard
    from dyn3d.bench.profiles import get_profile
    from dyn3d.spec import DEFAULT_FRAME_SET, FRAME_SETS

    shard = parse_shard(args.shard)
    get_profile(args.profile)  # an unknown name fails before any scene is made
    if args.keyframes_only and args.frame_sets:
        raise ValueError("--keyframes-only builds the se3fps frame set only: leave out --frame-sets")
    frame_sets = parse_frame_sets(args.frame_sets or [DEFAULT_FRAME_SET if args.keyframes_only else ",".join(FRAME_SETS)])
    scenes = list(args.scenes)
    if args.synthetic:
        from dyn3d.scenes.synthetic import make_synthetic_scenes

        rooms = Path(args.out) / "rooms"
        # the default mix of kinds: room, apartment, corridor, hall by seed (docs/scenes.md)
        scenes += make_synthetic_scenes(args.synthetic, rooms, first_seed=args.synthetic_seed,
                                        kind=args.synthetic_kind, num_gaussians=args.room_gaussians)
    scenes += _capture_scenes(args)
    if not scenes:
        raise ValueError("give --scenes DIR..., --captures DIR... and/or --synthetic N")
    cfg = build_config(args, frame_sets)
    if args.plan_only:
        from dyn3d.bench.plan import plan_questions, write_plan

        plan = plan_questions(scenes, cfg, progress=not args.no_progress)
        _, md = write_plan(plan, args.out)
        st = plan["stats"]
        shares = ", ".join(f"{d} {v} %" for d, v in st.get("by_dimension_pct", {}).items())
        cost = f"; balancing dropped {st['balance']['dropped_total']}" if "balance" in st else ""
        print(f"planned {st['num_questions']} questions ({shares}) in {st.get('num_scenes', 0)} scenes, "
              f"profile {args.profile}{cost} -> {md}")
        return 0
    report = build(scenes, args.out, cfg, shard=shard, progress=not args.no_progress)
    rebuilt = f" ({len(report.rebuilt)} rebuilt: inputs changed)" if report.rebuilt else ""
    print(f"built {len(report.built)}{rebuilt}, skipped {len(report.skipped)} (already done), failed {len(report.failed)}; "
          f"{report.num_questions_built} new questions in {report.seconds:.1f} s; the output holds "
          f"{report.num_scenes} scenes, {report.num_questions} questions")
    for sid, msg in report.failed.items():
        print(f"  FAILED {sid}: {msg}")
    for sid, types in report.skipped_trajectories.items():
        for traj, why in types.items():
            print(f"  no {traj} video in {sid}: {why}")
    for sid, skipped in report.skipped_types.items():
        print(f"  {sid}: {len(skipped)} question types not built ({', '.join(skipped)}): no annotated objects "
              "(reasons in build_report.json and stats.md)")
    return 1 if report.failed else 0


def capture_options(args: argparse.Namespace) -> object:
    """The :class:`~dyn3d.scenes.captures.CaptureOptions` of ``--metres-per-unit`` / ``--known-distance``
    / ``--up`` / ``--floor`` (shared with ``dyn3d scene inspect``)."""
    from dyn3d.scenes.captures import CaptureOptions

    kd = None
    if args.known_distance is not None:
        a, b, metres = args.known_distance
        try:
            kd = (a, b, float(metres))
        except ValueError:
            raise ValueError(f"--known-distance: METRES must be a number, got {metres!r}") from None
    up = None
    if args.up is not None:
        try:
            up = tuple(float(x) for x in args.up.split(","))
        except ValueError:
            raise ValueError(f"--up must be X,Y,Z, got {args.up!r}") from None
    return CaptureOptions(args.metres_per_unit, kd, up, args.floor)  # type: ignore[arg-type]


def _capture_scenes(args: argparse.Namespace) -> list:
    """One ``OUT/captures/<id>/capture.json`` scene folder per ``--captures`` capture."""
    from pathlib import Path

    from dyn3d.scenes.captures import discover_captures, write_capture_spec

    opts = capture_options(args)
    if not args.captures:
        if any(v is not None for v in (args.metres_per_unit, args.known_distance, args.up, args.floor)):
            raise ValueError("--metres-per-unit, --known-distance, --up and --floor apply to --captures only")
        return []
    caps = discover_captures(args.captures)
    if not opts.has_scale:  # type: ignore[attr-defined]
        raise ValueError(f"--captures: no metric scale for {len(caps)} capture(s) ({', '.join(c.name for c in caps[:3])}"
                         f"{', ...' if len(caps) > 3 else ''}): give --metres-per-unit X or --known-distance CAMERA_A "
                         "CAMERA_B METRES (kinematic answers are in metres)")
    return [write_capture_spec(c, Path(args.out) / "captures", opts) for c in caps]  # type: ignore[arg-type]


def run_merge(args: argparse.Namespace) -> int:
    from dyn3d.bench.build import merge

    stats = merge(args.out)
    print(f"merged {stats['num_scenes']} scenes, {stats['num_questions']} questions -> {args.out}/questions.jsonl")
    return 0


def run_export(args: argparse.Namespace) -> int:
    from pathlib import Path

    from dyn3d.bench.export import default_dest, export_instruct

    dest = args.dest if args.dest is not None else default_dest(args.out, args.format)
    if args.format == "hf":
        from dyn3d.bench.export_hf import export_hf

        res = export_hf(args.out, dest)
        print(f"{res['rows']} questions in {len(res['configs'])} configs ({', '.join(res['configs'])}) -> {dest} "
              f"(datasets.load_dataset({str(dest)!r}, {res['configs'][0]!r}, split='test'); "
              "datasets comes with pip install 'dyn3d[trl]')")
        return 0
    if args.format == "lmms-eval":
        from dyn3d.bench.export_lmms import export_lmms_eval

        res = export_lmms_eval(args.out, dest)
        print(f"lmms-eval task {res['task']!r}: {res['rows']} questions -> {dest} "
              f"(lmms-eval --include_path {dest} --tasks {res['task']})")
        return 0
    # trl converts the RL rows: export them first (to OUT/instruct unless they are there)
    instruct_dest = args.dest if args.format == "instruct" else None
    res = export_instruct(args.out, split=args.split, eval_fraction=args.eval_fraction, dest=instruct_dest,
                          absolute_paths=args.absolute_paths, sft_types=args.sft_types)
    print(f"RL rows {res['rl_rows']}, SFT rows {res['sft_rows']} from {len(res['train_scenes'])} training scenes "
          f"-> {res['dest']}")
    if args.format == "trl":
        from dyn3d.rl.trl_dataset import export_trl

        t = export_trl(Path(res["dest"]) / "rl_train.jsonl", dest)
        print(f"TRL rows {t['rows']} ({t['images']} frames) -> {dest} (datasets.load_dataset({str(dest)!r}, "
              "split='train'); trl and datasets come with pip install 'dyn3d[trl]')")
    return 0


def run_review(args: argparse.Namespace) -> int:
    from dyn3d.bench.stats import review_sheets

    paths = review_sheets(args.out, per_type=args.per_type, seed=args.seed)
    print(f"wrote {len(paths)} review sheets to {args.out}/review/")
    return 0
