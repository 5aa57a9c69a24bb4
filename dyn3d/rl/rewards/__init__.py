"""Kinematic-GSPO rewards: answer, format and kinematic terms, batched (``rl.md`` §2).

Functional API (tensors in, tensors out) and thin :class:`torch.nn.Module` wrappers, one module
each:

* :mod:`~dyn3d.rl.rewards.binning` — :func:`bin_index`, :func:`bin_score`, :func:`vector_score`,
  the binning and scoring rules (thresholds from :mod:`dyn3d.spec`);
* :mod:`~dyn3d.rl.rewards.truth` — :class:`MotionTruth` tensors and :func:`load_truth`;
* :mod:`~dyn3d.rl.rewards.kinematic` — :class:`KinematicReward`, R_kin from parsed predictions and
  ground-truth motion tensors;
* :mod:`~dyn3d.rl.rewards.terms` — :class:`FormatReward`, :class:`AnswerReward` (R_fmt, R_ans);
* :mod:`~dyn3d.rl.rewards.composite` — :class:`CompositeReward`, R = Σ_k w_k·R_k, by default
  R_ans + 0.1·R_fmt + 0.1·R_kin, with a breakdown of every term; any callable
  ``(texts, batch) -> Tensor[B]`` can be a term; :func:`score_responses` for plain use on strings
  and the authors' truth dicts;
* :mod:`~dyn3d.rl.rewards.trl` — :func:`as_trl_reward`, the same reward as a TRL reward function.

Rewards are float64 tensors of shape [B]. A per-field kinematic score is NaN where the field was not
scored (ground truth absent, or no reasoning block). Needs torch only (no transformers).
"""

from dyn3d.rl.rewards.binning import (
    AVERAGE_SPEED_BINS,
    COS_THRESHOLDS,
    DISPLACEMENT_DISTANCE_BINS,
    DISPLACEMENT_VECTOR_BINS,
    KINEMATIC_BINS,
    NEAR_ZERO_NORM,
    NEAR_ZERO_RADIUS,
    ROTATION_ANGLE_BINS,
    TOTAL_DISTANCE_BINS,
    bin_index,
    bin_score,
    vector_score,
)
from dyn3d.rl.rewards.composite import (
    DEFAULT_REWARD_WEIGHTS,
    CompositeReward,
    RewardTerm,
    score_responses,
)
from dyn3d.rl.rewards.kinematic import KinematicReward, kinematic_reward
from dyn3d.rl.rewards.terms import (
    AnswerReward,
    FormatReward,
    answer_reward,
    format_reward,
    strict_format_reward,
)
from dyn3d.rl.rewards.trl import as_trl_reward
from dyn3d.rl.rewards.truth import MotionTruth, load_truth

__all__ = [
    "TOTAL_DISTANCE_BINS",
    "DISPLACEMENT_DISTANCE_BINS",
    "ROTATION_ANGLE_BINS",
    "AVERAGE_SPEED_BINS",
    "DISPLACEMENT_VECTOR_BINS",
    "KINEMATIC_BINS",
    "COS_THRESHOLDS",
    "NEAR_ZERO_NORM",
    "NEAR_ZERO_RADIUS",
    "DEFAULT_REWARD_WEIGHTS",
    "MotionTruth",
    "RewardTerm",
    "bin_index",
    "bin_score",
    "vector_score",
    "kinematic_reward",
    "format_reward",
    "strict_format_reward",
    "answer_reward",
    "KinematicReward",
    "FormatReward",
    "AnswerReward",
    "CompositeReward",
    "load_truth",
    "score_responses",
    "as_trl_reward",
]
