"""The command line shared by ``examples/table_*.py``: one parser, one entry point per script."""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["example_parser", "example_main"]


def example_parser(description: str, default_out: str, *, models: bool = True) -> argparse.ArgumentParser:
    """The shared arguments of ``examples/table_*.py``: ``--quick``, ``--model``, ``--data``,
    ``--out``, ``--paper``, ``--workdir``, ``--no-progress``.

    Example:
        >>> example_parser("t", "runs/t").parse_args(["--quick"]).out
        'runs/t'
    """
    p = argparse.ArgumentParser(
        description=description,
        epilog="Without --data: the embedded setting (tiny offline model and baselines on procedural rooms; "
        "no download). With --data (and --model): your benchmark and models, the paper's setting when "
        "they are the paper's.",
    )
    p.add_argument("--out", default=default_out, help=f"output folder for the .md/.csv/.png (default {default_out})")
    p.add_argument("--data", default=None, help="a built Dyn-3D benchmark (or VSI-Bench folder for table_vsi.py)")
    if models:
        p.add_argument("--model", action="append", default=None, metavar="[LABEL=]SPEC",
                       help="model SPEC (hf:PATH, internvl:PATH, openai:URL@MODEL, random, text-prior[:TRAIN.jsonl], type-prior[:TRAIN.jsonl] (uses metadata), visual-change[:TRAIN.jsonl], "
                       "oracle, geometry, tiny, py:module:factory); repeatable")
    p.add_argument("--quick", action="store_true", help="small embedded build (seconds to minutes; used by the tests)")
    p.add_argument("--paper", action="store_true",
                   help="also print the paper's numbers, in a separate section labelled as the paper's")
    p.add_argument("--workdir", default=None, help="where the embedded build, models and results go (default OUT/_work)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bars")
    return p


def example_main(runner: Callable[..., Path], description: str, default_out: str,
                 argv: Sequence[str] | None = None, *, models: bool = True, **extra: Any) -> Path:
    """Parse the example arguments, call ``runner`` and print where the report is (and the report)."""
    args = example_parser(description, default_out, models=models).parse_args(argv)
    kw: dict[str, Any] = dict(data=args.data, quick=args.quick, paper=args.paper, progress=not args.no_progress,
                              workdir=args.workdir, **extra)
    if models:
        kw["models"] = args.model
    path = runner(args.out, **kw)
    print(path.read_text(encoding="utf-8"))
    print(f"wrote {path} and {path.with_suffix('.csv')}")
    return path
