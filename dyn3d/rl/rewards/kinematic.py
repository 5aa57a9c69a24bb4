"""R_kin, the kinematic reward (``rl.md`` §2.3, decision D1): functional and as a module."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import Tensor, nn

from dyn3d.rl.parse import ParsedBatch, as_parsed
from dyn3d.rl.rewards.binning import (
    COS_THRESHOLDS,
    KINEMATIC_BINS,
    NEAR_ZERO_NORM,
    NEAR_ZERO_RADIUS,
    bin_index,
    bin_score,
    vector_score,
)
from dyn3d.rl.rewards.truth import MotionTruth, truth_columns
from dyn3d.spec import MOTION_FIELDS, SCALAR_FIELDS, VECTOR_FIELD

__all__ = ["kinematic_reward", "KinematicReward"]


def kinematic_reward(
    parsed: ParsedBatch,
    truth: MotionTruth,
    *,
    bins: Mapping[str, Sequence[float]] = KINEMATIC_BINS,
    field_weights: Mapping[str, float] | None = None,
    cos_thresholds: tuple[float, float] = COS_THRESHOLDS,
    near_zero: float = NEAR_ZERO_NORM,
    near_zero_radius: float = NEAR_ZERO_RADIUS,
) -> tuple[Tensor, dict[str, Tensor]]:
    """R_kin per sample and the per-field scores (``rl.md`` §2.3, decision D1).

    No reasoning block → −1. Otherwise every field with ground truth is scored (missing prediction
    → −1) and R_kin is their weighted mean (weights default 1; a weight ≤ 0 drops the field); no
    scored field → 0.

    Returns:
        ``(reward [B] float64, {field: score [B] float64, NaN where not scored})``.
    """
    if len(parsed) != len(truth):
        raise ValueError(
            f"kinematic_reward: {len(parsed)} parsed responses but {len(truth)} ground truths"
        )
    weights = dict.fromkeys(MOTION_FIELDS, 1.0)
    for k, w in (field_weights or {}).items():
        if k not in weights:
            raise ValueError(f"kinematic_reward: unknown field {k!r} in field_weights")
        weights[k] = float(w)
    dev = truth.scalars.device
    parsed = parsed.to(dev)
    b = len(truth)
    nan = torch.full((b,), float("nan"), dtype=torch.float64, device=dev)
    scores: dict[str, Tensor] = {}
    for j, f in enumerate(SCALAR_FIELDS):
        gt_bin = bin_index(truth.scalars[:, j], bins[f])
        pred_bin = bin_index(parsed.scalars[:, j], bins[f])
        s = torch.where(parsed.scalar_present[:, j], bin_score(gt_bin, pred_bin), -1.0)
        scores[f] = torch.where(truth.scalar_present[:, j], s, nan)
    v = vector_score(
        truth.vector,
        parsed.vector,
        thresholds=bins[VECTOR_FIELD],
        cos_thresholds=cos_thresholds,
        near_zero=near_zero,
        near_zero_radius=near_zero_radius,
    )
    v = torch.where(parsed.vector_present, v, -1.0)
    scores[VECTOR_FIELD] = torch.where(truth.vector_present, v, nan)

    total = torch.zeros(b, dtype=torch.float64, device=dev)
    wsum = torch.zeros(b, dtype=torch.float64, device=dev)
    for f in (*SCALAR_FIELDS, VECTOR_FIELD):  # authors' summation order
        w = weights[f]
        if w <= 0:
            continue
        scored = ~torch.isnan(scores[f])
        total = total + torch.where(scored, scores[f] * w, 0.0)
        wsum = wsum + scored.to(torch.float64) * w
    reward = torch.where(wsum > 0, total / wsum.clamp_min(1e-300), 0.0)
    reward = torch.where(parsed.has_reasoning, reward, -1.0)
    scores = {
        f: torch.where(parsed.has_reasoning, scores[f], nan) for f in MOTION_FIELDS
    }  # layout order
    return reward, scores


class KinematicReward(nn.Module):
    """R_kin (``rl.md`` §2.3) with configurable bins, field weights and vector rules.

    ``forward(parsed, truth)`` takes a :class:`~dyn3d.rl.parse.ParsedBatch` (or the raw texts) and
    a :class:`MotionTruth` (or a reward batch of columns / truth dicts) and returns
    ``(reward [B], {field: score [B]})``; per-field scores are NaN where not scored.

    Args:
        bins: thresholds per field (the five :data:`~dyn3d.rl.parse.MOTION_FIELDS`; the vector's are
            its magnitude bins). Missing fields take the defaults of :data:`KINEMATIC_BINS`.
        field_weights: per-field weights (default 1; ≤ 0 drops a field).
        cos_thresholds: ``(hi, lo)`` cosine cut-offs of the direction score.
        near_zero: norm below which a vector has no direction.
        near_zero_radius: near-zero rule radius (both norms below → +1).

    Example:
        >>> import torch
        >>> from dyn3d.rl import KinematicReward
        >>> r = KinematicReward()
        >>> text = ("<reasoning>\\ntruth: total_distance: 2 m; displacement_distance: 1 m; "
        ...         "displacement_vector: [0, 0, 1] m; rotation_angle: 30 deg; average_speed: 0.2 m/s"
        ...         "\\n</reasoning>")
        >>> truth = {"motion_truth": {"total_distance": 3.0, "rotation_angle": 700.0}}
        >>> reward, fields = r([text], [truth])
        >>> reward.tolist(), fields["total_distance"].tolist(), fields["rotation_angle"].tolist()
        ([0.0], [1.0], [-1.0])
    """

    def __init__(
        self,
        bins: Mapping[str, Sequence[float]] | None = None,
        field_weights: Mapping[str, float] | None = None,
        cos_thresholds: tuple[float, float] = COS_THRESHOLDS,
        near_zero: float = NEAR_ZERO_NORM,
        near_zero_radius: float = NEAR_ZERO_RADIUS,
    ) -> None:
        super().__init__()
        merged = dict(KINEMATIC_BINS)
        for k, v in (bins or {}).items():
            if k not in merged:
                raise ValueError(f"KinematicReward: unknown field {k!r} in bins")
            t = [float(x) for x in v]
            if any(b <= a for a, b in zip(t, t[1:])):
                raise ValueError(
                    f"KinematicReward: bins[{k!r}] must be strictly ascending, got {t}"
                )
            merged[k] = tuple(t)
        for k in field_weights or {}:
            if k not in merged:
                raise ValueError(f"KinematicReward: unknown field {k!r} in field_weights")
        hi, lo = cos_thresholds
        if not lo <= hi:
            raise ValueError(
                f"KinematicReward: cos_thresholds must be (hi, lo) with lo <= hi, got {cos_thresholds}"
            )
        for k, v in merged.items():
            self.register_buffer(
                f"bins_{k}", torch.tensor(v, dtype=torch.float64), persistent=False
            )
        self.field_weights = dict(field_weights or {})
        self.cos_thresholds = (float(hi), float(lo))
        self.near_zero = float(near_zero)
        self.near_zero_radius = float(near_zero_radius)

    @property
    def bins(self) -> dict[str, Tensor]:
        return {f: getattr(self, f"bins_{f}") for f in MOTION_FIELDS}

    def forward(self, parsed: Any, truth: Any) -> tuple[Tensor, dict[str, Tensor]]:
        parsed = as_parsed(parsed)
        if not isinstance(truth, MotionTruth):
            truth = MotionTruth.from_dicts(truth_columns(truth, len(parsed))["motion_truth"])
        dev = self.bins_total_distance.device
        return kinematic_reward(
            parsed,
            truth.to(dev),
            bins=self.bins,
            field_weights=self.field_weights,
            cos_thresholds=self.cos_thresholds,
            near_zero=self.near_zero,
            near_zero_radius=self.near_zero_radius,
        )
