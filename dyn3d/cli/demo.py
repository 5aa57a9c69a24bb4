"""``dyn3d demo``: the whole pipeline on embedded rooms, offline (:func:`dyn3d.demo.run_demo`)."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo",
        help="build a small benchmark from embedded rooms, evaluate baselines and a tiny VLM, "
        "train it briefly with Kinematic-GSPO, write report.md",
        description="Offline end-to-end demo: embedded rooms -> counterfactual benchmark -> evaluation "
        "(random, prior, geometry, oracle, tiny VLM) -> a few Kinematic-GSPO steps -> report.md. "
        "A rerun resumes (finished stages are skipped).",
    )
    p.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    p.add_argument("--quick", action="store_true",
                   help="small variant (2 rooms, low resolution, short trajectories, 2 steps)")
    p.add_argument("--rooms", type=int, default=None, help="embedded rooms (default 3; --quick 2)")
    p.add_argument("--steps", type=int, default=None, help="Kinematic-GSPO steps (default 4; --quick 2)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bars")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from dyn3d.demo import run_demo

    run_demo(args.out, quick=args.quick, num_rooms=args.rooms, train_steps=args.steps,
             progress=not args.no_progress)
    return 0
