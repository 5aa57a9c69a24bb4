"""``dyn3d scene make`` / ``dyn3d scene inspect``: embedded synthetic rooms and scene summaries (ScanNet++
scenes and Gaussian-splatting captures)."""

from __future__ import annotations

import argparse

GROUP = "scene"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "make",
        help="write procedural furnished rooms in the ScanNet++ + splatfacto layout",
        description="Write one scene per seed to OUT/synth_<seed>/ (mesh, segments_anno.json, "
        "transforms.json, splatfacto run). Same seed -> byte-identical files.",
    )
    p.add_argument("--seed", type=int, nargs="+", required=True, metavar="S", help="one or more seeds")
    p.add_argument("--out", required=True, metavar="DIR", help="parent folder of the scene folders")
    p.add_argument("--num-gaussians", type=int, default=None, metavar="N",
                   help="approximate Gaussian budget per scene (default: each kind's, a room 32000)")  # fmt: skip
    p.add_argument("--kind", default="room", choices=("room", "apartment", "corridor", "hall"),
                   help="room (4-8 m, the default), apartment (two rooms and a corridor), corridor (12-28 m) "
                        "or hall (15-25 m); folders synth_<seed> for rooms, synth_<kind>_<seed> otherwise")
    p.add_argument("--preview", action="store_true",
                   help="also write <scene>/preview.png (top-down map + rendered capture views)")  # fmt: skip
    p.set_defaults(func=run_make)

    q = subparsers.add_parser(
        "inspect",
        help="load a scene directory (ScanNet++ layout) or a capture (INRIA, nerfstudio, gsplat) and print a summary",
    )
    q.add_argument("scene_dir", nargs="+", metavar="SCENE_DIR")
    q.add_argument("--metres-per-unit", type=float, default=None, metavar="X",
                   help="captures: metres per capture unit (shows the metric world)")
    q.add_argument("--known-distance", nargs=3, default=None, metavar=("CAMERA_A", "CAMERA_B", "METRES"),
                   help="captures: the true distance between two capture cameras, instead of --metres-per-unit")
    q.add_argument("--up", default=None, metavar="X,Y,Z", help="captures: up in capture coordinates")
    q.add_argument("--floor", type=float, default=None, metavar="H", help="captures: floor height along up")
    q.add_argument("--preview", metavar="PNG", default=None,
                   help="write a preview PNG (single scene only)")  # fmt: skip
    q.set_defaults(func=run_inspect)


def run_make(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from dyn3d.scenes import load_scene, make_room

    for seed in tqdm(args.seed, desc="rooms", unit="room", disable=len(args.seed) < 2):
        root = make_room(seed, args.out, num_gaussians=args.num_gaussians, kind=args.kind)
        scene = load_scene(root)
        labels = ", ".join(o.label for o in scene.objects)
        tqdm.write(f"{root}: {len(scene.objects)} objects ({labels}), {len(scene.capture_c2w)} capture poses")
        if args.preview:
            from dyn3d.scenes import save_scene_preview

            tqdm.write(f"  preview: {save_scene_preview(scene, root / 'preview.png')}")
    return 0


def run_inspect(args: argparse.Namespace) -> int:
    from dyn3d.cli.bench_build import capture_options
    from dyn3d.scenes import load_scenes
    from dyn3d.scenes.captures import describe_capture, is_capture_dir

    captures = [d for d in args.scene_dir if is_capture_dir(d)]
    scenes, failures = load_scenes([d for d in args.scene_dir if d not in captures])
    opts = capture_options(args)
    for d in captures:
        try:
            print("\n".join(describe_capture(d, opts)))
        except (ValueError, OSError) as exc:
            failures[str(d)] = f"{type(exc).__name__}: {exc}"
    for scene in scenes:
        lo, hi = scene.bounds
        print(f"{scene.scene_id} ({scene.root})")
        print(f"  bounds: {lo.round(3).tolist()} .. {hi.round(3).tolist()} m")
        print(f"  capture poses: {len(scene.capture_c2w)}, intrinsics {scene.intrinsics.width}x"
              f"{scene.intrinsics.height} fx={scene.intrinsics.fx:.1f}")  # fmt: skip
        print(f"  splatfacto run: {scene.splat_run}")
        print(f"  objects: {len(scene.objects)}")
        for obj in scene.objects:
            print(f"    #{obj.object_id:<5} {obj.label:<20} centre {obj.centroid.round(3).tolist()} "
                  f"extent {obj.axes_lengths.round(3).tolist()}")  # fmt: skip
        if scene.skipped:
            print("  skipped: " + ", ".join(f"{k}={v}" for k, v in sorted(scene.skipped.items())))
        if args.preview and len(args.scene_dir) == 1:
            from dyn3d.scenes import save_scene_preview

            print(f"  preview: {save_scene_preview(scene, args.preview)}")
    for d, msg in failures.items():
        print(f"FAILED {d}: {msg}")
    return 1 if failures else 0
