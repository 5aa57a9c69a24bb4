"""Training the tiny VLM of the embedded setting: answer-only SFT and Kinematic-GSPO, resumable.

The paper's pipeline at toy scale: SFT → merge → GSPO (λ = 0, Base GSPO) or Kinematic-GSPO
(λ = 0.1), through the library trainers :class:`dyn3d.rl.AnswerOnlySFT` and
:class:`dyn3d.rl.KinematicGSPO`.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from dyn3d.spec import KINEMATIC_REWARD_WEIGHT

__all__ = ["train_tiny_gspo", "train_tiny_sft"]


def _done_marker(d: Path) -> Path:
    """The final adapter's weights: present once a run has finished (a rerun then returns at once)."""
    return d / "adapter" / "adapter_model.safetensors"


def train_tiny_gspo(
    bench: str | Path,
    model_dir: str | Path,
    out: str | Path,
    *,
    steps: int = 4,
    kinematic_weight: float = KINEMATIC_REWARD_WEIGHT,
    progress: bool = True,
    seed: int = 1,
) -> Path:
    """A short Kinematic-GSPO run of a (tiny) VLM on the benchmark's training rows
    (``instruct/rl_train.jsonl``); resumes from the newest checkpoint; returns the adapter dir.

    Paper settings except the scale: 2 prompts × G = 4 per rollout, 16 new tokens, constant lr 1e-3
    (no warmup), float32, 56×56 pixels per frame; ``kinematic_weight`` = λ (0 = Base GSPO).
    """
    from dyn3d.rl import GSPOConfig, KinematicGSPO, RLDataset
    from dyn3d.rl.checkpoint import find_latest_checkpoint

    out = Path(out)
    if _done_marker(out).is_file():
        return out / "adapter"
    bench = Path(bench)
    cfg = GSPOConfig(
        model_name_or_path=str(model_dir), train_file=str(bench / "instruct" / "rl_train.jsonl"),
        project_root=str(bench), output_dir=str(out), dtype="float32", max_pixels=56 * 56,
        num_prompts_per_rollout=2, num_generations=4, max_new_tokens=16, max_steps=steps,
        warmup_steps=0, learning_rate=1e-3, lr_scheduler="constant", micro_batch_size=4,
        save_steps=max(1, steps // 2), kinematic_weight=kinematic_weight, seed=seed,
        log_with=[], progress_bar=progress,
        resume_from="latest" if find_latest_checkpoint(out) is not None else None,
    )
    ds = RLDataset(cfg.train_file, project_root=bench)
    KinematicGSPO(cfg, train_dataset=ds).train()
    return out / "adapter"


def train_tiny_sft(
    bench: str | Path, model_dir: str | Path, out: str | Path, *, steps: int = 4, progress: bool = True
) -> Path:
    """Answer-only SFT of a (tiny) VLM on ``instruct/sft_train.jsonl`` for ``steps`` optimiser steps,
    then :func:`~dyn3d.rl.merge_adapter` into ``out/merged``; returns the merged checkpoint dir
    (the starting point of both GSPO variants, as in the paper's SFT → merge → RL pipeline)."""
    from dyn3d.rl import AnswerOnlySFT, SFTConfig, merge_adapter

    out = Path(out)
    merged = out / "merged"
    if (merged / "config.json").is_file():
        return merged
    bench = Path(bench)
    if not _done_marker(out).is_file():
        cfg = SFTConfig(
            model_name_or_path=str(model_dir), train_file=str(bench / "instruct" / "sft_train.jsonl"),
            project_root=str(bench), output_dir=str(out), dtype="float32", max_pixels=56 * 56,
            max_steps=steps, gradient_accumulation_steps=2, learning_rate=1e-3, eval_fraction=0.0,
            save_steps=max(1, steps), logging_steps=1, progress_bar=progress,
        )
        AnswerOnlySFT(cfg).train()
    tmp = out / ".merged.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    merge_adapter(model_dir, out / "adapter", tmp, dtype="float32")
    os.replace(tmp, merged)
    return merged
