"""The ``dyn3d`` command line.

Each command lives in its own module under :mod:`dyn3d.cli` and exposes
``register(subparsers)``; a module that adds to a command group (``bench``,
``train``, ``scene``) names it in ``GROUP``. Registration must stay cheap:
heavy imports (torch, transformers) happen inside the command's handler so that
``dyn3d --help`` answers at once. Handlers call library functions only.
"""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Sequence

# One entry per command module. Only commands that work are listed here.
COMMAND_MODULES: list[str] = [
    "dyn3d.cli.info",
    "dyn3d.cli.bench_eval",
    "dyn3d.cli.scene",
    "dyn3d.cli.render",
    "dyn3d.cli.bench_build",
    "dyn3d.cli.train",
    "dyn3d.cli.demo",
]

GROUP_HELP = {
    "bench": "build and evaluate the Dyn-3D benchmark",
    "scene": "make and inspect scenes",
    "train": "train VLMs (SFT, Kinematic-GSPO)",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dyn3d",
        description="Dyn-3D: counterfactual 3DGS ego-motion benchmark and Kinematic-GSPO.",
    )
    from dyn3d import __version__

    parser.add_argument("--version", action="version", version=f"dyn3d {__version__}")
    top = parser.add_subparsers(dest="command", metavar="COMMAND")
    groups: dict[str, argparse._SubParsersAction] = {}
    for name in COMMAND_MODULES:
        module = importlib.import_module(name)
        group = getattr(module, "GROUP", None)
        if group is None:
            module.register(top)
            continue
        if group not in groups:
            gp = top.add_parser(group, help=GROUP_HELP.get(group, group))
            groups[group] = gp.add_subparsers(dest=f"{group}_command", metavar="SUBCOMMAND")
            gp.set_defaults(func=lambda args, _gp=gp: _gp.print_help() or 2)
        module.register(groups[group])
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    return int(func(args) or 0)
