"""``dyn3d model``: make models a new user starts from.

* ``dyn3d model tiny --out DIR [--arch qwen2_5_vl|qwen2_vl|qwen3_vl] [--seed 0]`` writes the
  offline tiny Qwen-VL (:func:`dyn3d.models.tiny.ensure_tiny_vlm`, ≈ 0.2 M parameters, no download)
  that ``examples/configs/sft_tiny.yaml`` trains; ``dyn3d bench eval --model tiny`` evaluates the
  same model from dyn3d's cache. A folder that already holds it is kept; one holding anything else
  is refused.
"""

from __future__ import annotations

import argparse

GROUP = "model"


def register(subparsers: argparse._SubParsersAction) -> None:
    from dyn3d.models.tiny import TINY_ARCHS  # no torch: the module imports it inside its builders

    p = subparsers.add_parser("tiny", help="write the offline tiny VLM (random init, no download) to a folder")
    p.add_argument("--out", required=True, help="folder to write (new, empty, or already holding this tiny VLM)")
    p.add_argument("--arch", default="qwen2_5_vl", choices=TINY_ARCHS, help="architecture (qwen2_5_vl)")
    p.add_argument("--seed", type=int, default=0, help="seeds the tokenizer and the weights (0)")
    p.set_defaults(func=run_tiny)


def run_tiny(args: argparse.Namespace) -> int:
    from dyn3d.models.tiny import ensure_tiny_vlm

    path = ensure_tiny_vlm(args.out, args.arch, args.seed)
    print(f"tiny {args.arch} (seed {args.seed}) in {path}")
    return 0
