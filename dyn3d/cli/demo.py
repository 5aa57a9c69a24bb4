"""``dyn3d demo``: the whole pipeline on embedded rooms, offline (:func:`dyn3d.demo.run_demo`)."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo",
        help="build a small benchmark from embedded rooms, evaluate baselines and a tiny VLM with real, swapped "
        "and blank frames, warm-start it by SFT, train it with Kinematic-GSPO, write report.md",
        description="Offline end-to-end demo: embedded rooms -> counterfactual benchmark -> evaluation "
        "(random, text-prior, type-prior, visual-change, geometry, oracle, tiny VLM; real, swapped, blank frames) "
        "-> SFT warm start -> Kinematic-GSPO from it -> report.md. A rerun resumes (finished stages are skipped).",
    )
    p.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    p.add_argument("--quick", action="store_true",
                   help="small variant (2 rooms, low resolution, short trajectories, 40 SFT and 4 GSPO steps)")
    p.add_argument("--rooms", type=int, default=None, help="embedded rooms (default 3; --quick 2)")
    p.add_argument("--steps", type=int, default=None, help="Kinematic-GSPO steps (default 12; --quick 4)")
    p.add_argument("--sft-steps", type=int, default=None, help="SFT warm-start steps (default 150; --quick 40)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bars")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from dyn3d.demo import run_demo

    run_demo(args.out, quick=args.quick, num_rooms=args.rooms, train_steps=args.steps, sft_steps=args.sft_steps,
             progress=not args.no_progress)
    return 0
