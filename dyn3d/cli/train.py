"""``dyn3d train``: Kinematic-GSPO, answer-only SFT, and adapter merging.

* ``dyn3d train gspo --config FILE.yaml [--set key=value ...] [--resume latest|DIR]``
* ``dyn3d train sft --config FILE.yaml [--set key=value ...] [--resume latest|DIR]``
* ``dyn3d train merge-adapter --base DIR --adapter DIR --out DIR [--dtype bfloat16]``

Multi-GPU / multi-node: ``accelerate launch --config_file ACCEL.yaml -m dyn3d.cli train gspo ...``;
two CPU processes: ``torchrun --nproc_per_node 2 -m dyn3d.cli train gspo ...``.
"""

from __future__ import annotations

import argparse
from typing import Any

GROUP = "train"


def _parse_sets(items: list[str] | None) -> dict[str, Any]:
    """``key=value`` overrides; values are parsed as YAML scalars/lists (``lr=1e-5``, ``x=[1,2]``)."""
    import yaml

    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected key=value")
        key, value = item.split("=", 1)
        try:
            out[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError as err:  # the parser's message spans lines: name the key in one
            why = getattr(err, "problem", None) or type(err).__name__
            raise ValueError(f"--set {key.strip()}: value {value!r} is not YAML ({why})") from None
    return out


def register(subparsers: argparse._SubParsersAction) -> None:
    for name, help_text in (
        ("gspo", "Kinematic-GSPO reinforcement learning"),
        ("sft", "answer-only LoRA SFT"),
    ):
        p = subparsers.add_parser(name, help=help_text)
        p.add_argument("--config", required=True, help="YAML file of config fields")
        p.add_argument(
            "--set", action="append", metavar="KEY=VALUE", help="override a config field"
        )
        p.add_argument("--resume", default=None, help="'latest' or a checkpoint directory")
        p.add_argument("--trust-remote-code", action="store_true",
                       help="run the checkpoint's own Python code (auto_map); same as "
                            "trust_remote_code: true in the config (off by default)")
        p.set_defaults(func=run_gspo if name == "gspo" else run_sft)
    m = subparsers.add_parser("merge-adapter", help="merge a LoRA adapter into its base model")
    m.add_argument("--base", required=True, help="base model directory or hub id")
    m.add_argument("--adapter", required=True, help="PEFT adapter directory")
    m.add_argument("--out", required=True, help="output directory (must be empty)")
    m.add_argument("--dtype", default="bfloat16", help="load/save dtype (default bfloat16)")
    m.add_argument("--max-shard-size", default="5GB")
    m.add_argument("--trust-remote-code", action="store_true",
                   help="run the checkpoint's own Python code (auto_map); off by default")
    m.set_defaults(func=run_merge)


def run_gspo(args: argparse.Namespace) -> int:
    from dyn3d.rl import GSPOConfig, KinematicGSPO

    overrides = _parse_sets(args.set)
    if args.resume:
        overrides["resume_from"] = args.resume
    if args.trust_remote_code:
        overrides["trust_remote_code"] = True
    cfg = GSPOConfig.from_yaml(args.config, overrides)
    result = KinematicGSPO(cfg).train()
    print(f"finished at step {result['step']}; adapter in {cfg.output_dir}/adapter")
    return 0


def run_sft(args: argparse.Namespace) -> int:
    from dyn3d.rl import AnswerOnlySFT, SFTConfig

    overrides = _parse_sets(args.set)
    if args.resume:
        overrides["resume_from"] = args.resume
    if args.trust_remote_code:
        overrides["trust_remote_code"] = True
    cfg = SFTConfig.from_yaml(args.config, overrides)
    result = AnswerOnlySFT(cfg).train()
    print(f"finished at step {result['step']}; adapter in {cfg.output_dir}/adapter")
    return 0


def run_merge(args: argparse.Namespace) -> int:
    from dyn3d.rl import merge_adapter

    out = merge_adapter(
        args.base,
        args.adapter,
        args.out,
        dtype=args.dtype,
        max_shard_size=args.max_shard_size,
        trust_remote_code=args.trust_remote_code,
    )
    print(f"merged model written to {out}")
    return 0
