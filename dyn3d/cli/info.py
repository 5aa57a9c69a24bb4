"""``dyn3d info``: versions of dyn3d and its dependencies, and the devices torch sees."""

from __future__ import annotations

import argparse
import importlib.metadata


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("info", help="print versions and available devices")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from dyn3d import __version__

    print(f"dyn3d {__version__}")
    for dist in ("torch", "kornia", "pytorch-kinematics", "transformers", "peft", "accelerate"):
        try:
            print(f"{dist} {importlib.metadata.version(dist)}")
        except importlib.metadata.PackageNotFoundError:
            print(f"{dist} (not installed)")
    print(f"cuda available: {torch.cuda.is_available()}")
    return 0
