"""The command line of ``examples/table_training_ablation.py``: the embedded setting (a named
:data:`~dyn3d.experiments.training_setting.SETTINGS` entry) or the user's own four checkpoints."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from dyn3d.experiments.training_ablation import run_training_ablation_embedded
from dyn3d.experiments.training_setting import (
    QUICK_SETTING,
    SETTINGS,
    TRAINING_SETTING,
    get_setting,
)

__all__ = ["parser", "main"]


def parser() -> argparse.ArgumentParser:
    """The command line of ``examples/table_training_ablation.py``."""
    p = argparse.ArgumentParser(
        description="Training ablation: a small VLM trained from scratch on embedded rooms (untrained, SFT only, "
        "Base GSPO, Kinematic-GSPO), evaluated on held-out rooms with real, swapped and blank frames.",
        epilog="With --data and four --model LABEL=SPEC: evaluate your own four checkpoints instead (the paper's setting).",
    )
    p.add_argument("--out", default="runs/tables/table_training_ablation", help="output folder")
    p.add_argument("--setting", default=None, choices=sorted(SETTINGS),
                   help=f"named embedded setting (default {TRAINING_SETTING}; --quick: {QUICK_SETTING})")
    p.add_argument("--quick", action="store_true", help=f"the {QUICK_SETTING} setting (a few minutes: the pipeline, not a result)")
    p.add_argument("--seeds", default=None, help="comma-separated training seeds (default: the setting's, 1,2,3)")
    p.add_argument("--data", default=None, help="user setting: a built Dyn-3D benchmark")
    p.add_argument("--model", action="append", default=None, metavar="[LABEL=]SPEC",
                   help="user setting: the four trained checkpoints, in the order (a)-(d)")
    p.add_argument("--workdir", default=None, help="user setting: where results go (default OUT/_work)")
    p.add_argument("--jobs", type=int, default=None,
                   help="worker processes that train and evaluate seeds in parallel (default: one per seed, at most "
                   "one per CPU core; 1 = everything in this process)")
    p.add_argument("--paper", action="store_true", help="also print the paper's numbers, in their own section")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bars")
    return p


def main(argv: Sequence[str] | None = None) -> Path:
    """Entry point of ``examples/table_training_ablation.py``; prints the table and returns its path."""
    args = parser().parse_args(argv)
    if args.data is not None:
        from dyn3d.experiments.runners import run_training_ablation

        path = run_training_ablation(args.out, models=args.model, data=args.data, paper=args.paper,
                                     progress=not args.no_progress, workdir=args.workdir)
    else:
        name = args.setting or (QUICK_SETTING if args.quick else TRAINING_SETTING)
        over = {"seeds": tuple(int(x) for x in args.seeds.split(",") if x.strip())} if args.seeds else {}
        try:
            path = run_training_ablation_embedded(args.out, setting=get_setting(name, **over),
                                                  progress=not args.no_progress, paper=args.paper, jobs=args.jobs)
        except ValueError as e:  # bad input: one line, no traceback (work already done stays on disk)
            raise SystemExit(f"table_training_ablation: error: {e}") from None
    print(path.read_text(encoding="utf-8"))
    print(f"wrote {path} and {path.with_suffix('.csv')}")
    return path
