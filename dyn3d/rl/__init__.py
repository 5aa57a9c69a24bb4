"""dyn3d.rl: Kinematic-GSPO rewards, the GSPO loss, and the RL / SFT trainers.

Rewards and the loss need only torch; the trainers (accelerate, peft, transformers) are imported on
first use, so ``from dyn3d.rl import KinematicReward`` stays light.

Example:
    >>> from dyn3d.rl import score_responses
    >>> round(score_responses(["<answer>B</answer>"], ["B"])["overall"].item(), 6)
    0.9
"""

from __future__ import annotations

import importlib
from typing import Any

from dyn3d.rl.gspo import group_advantages, gspo_loss, k3_kl, masked_mean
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
    "GSPOConfig": "dyn3d.rl.config",
    "KinematicGSPO": "dyn3d.rl.trainer",
    "RLDataset": "dyn3d.rl.data",
    "SFTDataset": "dyn3d.rl.data",
    "Sampler": "dyn3d.rl.sampler",
    "RolloutRequest": "dyn3d.rl.sampler",
    "HFGenerateSampler": "dyn3d.rl.sampler",
    "SFTConfig": "dyn3d.rl.sft",
    "AnswerOnlySFT": "dyn3d.rl.sft",
    "merge_adapter": "dyn3d.rl.sft",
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
