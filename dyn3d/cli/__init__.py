"""The ``dyn3d`` command line.

Each command lives in its own module under :mod:`dyn3d.cli` and exposes
``register(subparsers)``; a module that adds to a command group (``bench``,
``train``, ``scene``) names it in ``GROUP``. Registration must stay cheap:
heavy imports (torch, transformers) happen inside the command's handler so that
``dyn3d --help`` answers at once. Handlers call library functions only.

User mistakes end in one line, never a traceback: :func:`main` catches ``ValueError`` (every
dyn3d error type derives from it or from ``FileNotFoundError``) and ``OSError``, prints
``dyn3d <command>: error: <message>`` on stderr and returns 2. ``--debug`` (anywhere on the
command line) or ``DYN3D_DEBUG=1`` re-raises instead, so the traceback shows.

Example:
    >>> from dyn3d.cli import main
    >>> main(["train", "gspo", "--config", "/nonexistent.yaml"])  # doctest: +SKIP
    2
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

# One entry per command module. Only commands that work are listed here.
COMMAND_MODULES: list[str] = [
    "dyn3d.cli.info",
    "dyn3d.cli.bench_eval",
    "dyn3d.cli.scene",
    "dyn3d.cli.render",
    "dyn3d.cli.bench_build",
    "dyn3d.cli.train",
    "dyn3d.cli.model",
    "dyn3d.cli.demo",
]

GROUP_HELP = {
    "bench": "build and evaluate the Dyn-3D benchmark",
    "scene": "make and inspect scenes",
    "train": "train VLMs (SFT, Kinematic-GSPO)",
    "model": "make models (the offline tiny VLM)",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dyn3d",
        description="Dyn-3D: counterfactual 3DGS ego-motion benchmark and Kinematic-GSPO.",
    )
    from dyn3d import __version__

    parser.add_argument("--version", action="version", version=f"dyn3d {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show the full traceback of an error (also DYN3D_DEBUG=1; allowed anywhere)")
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


#: What a user's input can raise: the library's own errors derive from ValueError or
#: FileNotFoundError (an OSError); anything else is a bug and keeps its traceback.
USER_ERRORS: tuple[type[BaseException], ...] = (ValueError, OSError)


def debug_enabled(argv: Sequence[str]) -> bool:
    """``--debug`` on the command line or ``DYN3D_DEBUG`` set to anything but ``""``/``0``."""
    return "--debug" in argv or os.environ.get("DYN3D_DEBUG", "").strip() not in ("", "0")


def one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line (a multi-line message is joined with `` | ``).

    Example:
        >>> one_line(ValueError("a.json: line 3: bad\\nsecond"))
        'a.json: line 3: bad | second'
        >>> one_line(FileNotFoundError(2, "No such file or directory", "x.yaml"))
        'x.yaml: No such file or directory'
    """
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        text = f"{exc.filename}: {exc.strerror}"
    else:
        text = str(exc) or type(exc).__name__
    return " | ".join(part.strip() for part in text.splitlines() if part.strip())


def _command_name(args: argparse.Namespace) -> str:
    name = getattr(args, "command", None) or ""
    sub = getattr(args, f"{name}_command", None)
    return f"{name} {sub}" if sub else name


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # OpenMP threads waiting for a core spin by default; on shared cores that multiplied a build's
    # CPU time 5-6x (docs/benchmarks.md, issue 23). Wait passively unless the user chose otherwise
    # (read when torch loads, which the commands do after this line).
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    debug = debug_enabled(argv)
    # --debug may follow a subcommand too; strip it so that no subparser has to know it.
    argv = [a for a in argv if a != "--debug"]
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args) or 0)
    except USER_ERRORS as exc:
        if debug:
            raise
        print(f"dyn3d {_command_name(args)}: error: {one_line(exc)}", file=sys.stderr)
        return 2
