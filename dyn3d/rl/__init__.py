"""dyn3d.rl: Kinematic-GSPO rewards, the GSPO loss, and the RL / SFT trainers.

Rewards, the loss and the configs need only torch; the trainers (accelerate, peft, transformers)
are imported on first use, so ``from dyn3d.rl import KinematicReward`` stays light.

* :mod:`~dyn3d.rl.parse`, :mod:`~dyn3d.rl.rewards` — response parsing and the reward terms;
* :mod:`~dyn3d.rl.gspo` — group advantages and the GSPO / GSPO-token / GRPO loss;
* :mod:`~dyn3d.rl.config` — :class:`TrainerConfig` and its :class:`GSPOConfig`, :class:`SFTConfig`;
* :mod:`~dyn3d.rl.engine` — :class:`BaseTrainer`, the shared trainer engine, with
  :mod:`~dyn3d.rl.lora`, :mod:`~dyn3d.rl.optim`, :mod:`~dyn3d.rl.checkpoint`,
  :mod:`~dyn3d.rl.tracking` and :mod:`~dyn3d.rl.callbacks`;
* :mod:`~dyn3d.rl.trainer` — :class:`KinematicGSPO` (its :mod:`~dyn3d.rl.rollout` and
  :mod:`~dyn3d.rl.update` steps, :mod:`~dyn3d.rl.sampler`; vLLM rollouts:
  :mod:`~dyn3d.rl.vllm_sampler`);
* :mod:`~dyn3d.rl.sft` — :class:`AnswerOnlySFT` and :func:`merge_adapter`;
* :mod:`~dyn3d.rl.data`, :mod:`~dyn3d.rl.collate` — training rows and batches;
* :mod:`~dyn3d.rl.trl_dataset` — the rows in TRL's conversational multimodal layout (:func:`to_trl_dataset`).

Example:
    >>> from dyn3d.rl import score_responses
    >>> round(score_responses(["<answer>B</answer>"], ["B"])["overall"].item(), 6)
    0.9
"""

from __future__ import annotations

import importlib
from typing import Any

from dyn3d.rl.config import GSPOConfig, SFTConfig, TrainerConfig
from dyn3d.rl.gspo import PolicyLoss, group_advantages, gspo_loss, k3_kl, masked_mean
from dyn3d.rl.parse import (
    MOTION_FIELDS,
    SCALAR_FIELDS,
    VECTOR_FIELD,
    ParsedBatch,
    ParsedResponse,
    parse_response,
)
from dyn3d.rl.rewards import (
    AVERAGE_SPEED_BINS,
    COS_THRESHOLDS,
    DEFAULT_REWARD_WEIGHTS,
    DISPLACEMENT_DISTANCE_BINS,
    DISPLACEMENT_VECTOR_BINS,
    KINEMATIC_BINS,
    NEAR_ZERO_NORM,
    NEAR_ZERO_RADIUS,
    ROTATION_ANGLE_BINS,
    TOTAL_DISTANCE_BINS,
    AnswerReward,
    CompositeReward,
    FormatReward,
    KinematicReward,
    MotionTruth,
    as_trl_reward,
    bin_index,
    bin_score,
    load_truth,
    score_responses,
    vector_score,
)

# name -> module, imported lazily (they pull in transformers / accelerate / peft)
_LAZY = {
    "BaseTrainer": "dyn3d.rl.engine",
    "TrainerCallback": "dyn3d.rl.callbacks",
    "Rollout": "dyn3d.rl.rollout",
    "KinematicGSPO": "dyn3d.rl.trainer",
    "RLDataset": "dyn3d.rl.data",
    "SFTDataset": "dyn3d.rl.data",
    "Sampler": "dyn3d.rl.sampler",
    "RolloutRequest": "dyn3d.rl.sampler",
    "HFGenerateSampler": "dyn3d.rl.sampler",
    "VLLMSampler": "dyn3d.rl.vllm_sampler",
    "AnswerOnlySFT": "dyn3d.rl.sft",
    "merge_adapter": "dyn3d.rl.sft",
    "to_trl_dataset": "dyn3d.rl.trl_dataset",
    "trl_rows": "dyn3d.rl.trl_dataset",
    "export_trl": "dyn3d.rl.trl_dataset",
}

__all__ = [
    "MOTION_FIELDS",
    "SCALAR_FIELDS",
    "VECTOR_FIELD",
    "TOTAL_DISTANCE_BINS",
    "DISPLACEMENT_DISTANCE_BINS",
    "DISPLACEMENT_VECTOR_BINS",
    "ROTATION_ANGLE_BINS",
    "AVERAGE_SPEED_BINS",
    "KINEMATIC_BINS",
    "COS_THRESHOLDS",
    "NEAR_ZERO_NORM",
    "NEAR_ZERO_RADIUS",
    "DEFAULT_REWARD_WEIGHTS",
    "ParsedBatch",
    "ParsedResponse",
    "parse_response",
    "MotionTruth",
    "bin_index",
    "bin_score",
    "vector_score",
    "KinematicReward",
    "FormatReward",
    "AnswerReward",
    "CompositeReward",
    "load_truth",
    "score_responses",
    "as_trl_reward",
    "TrainerConfig",
    "GSPOConfig",
    "SFTConfig",
    "PolicyLoss",
    "group_advantages",
    "gspo_loss",
    "k3_kl",
    "masked_mean",
    *_LAZY,
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'dyn3d.rl' has no attribute {name!r}")
