"""The binning and scoring rules of R_kin (``rl.md`` §2.3), batched.

Thresholds and the direction rule's constants come from :mod:`dyn3d.spec` (re-exported here under
the same names), so a question's answer bin and the reward's field score use the same edges.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from dyn3d.spec import (
    AVERAGE_SPEED_BINS,
    COS_THRESHOLDS,
    DISPLACEMENT_DISTANCE_BINS,
    DISPLACEMENT_VECTOR_BINS,
    KINEMATIC_BINS,
    NEAR_ZERO_NORM,
    NEAR_ZERO_RADIUS,
    ROTATION_ANGLE_BINS,
    TOTAL_DISTANCE_BINS,
)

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
    "bin_index",
    "bin_score",
    "vector_score",
]


def bin_index(values: Tensor, thresholds: Tensor | Sequence[float]) -> Tensor:
    """Bin of ``|values|`` with strict ``<`` thresholds: the number of t with ``not |v| < t``.

    A value equal to a threshold goes to the higher bin; ``inf`` goes to the last bin.

    Args:
        values: [...] any float tensor.
        thresholds: [K] ascending.

    Returns:
        [...] long tensor in 0..K.

    Example:
        >>> import torch
        >>> from dyn3d.rl.rewards import bin_index, TOTAL_DISTANCE_BINS
        >>> bin_index(torch.tensor([0.49, 0.5, -4.0, 9.0, 100.0]), TOTAL_DISTANCE_BINS).tolist()
        [0, 1, 2, 3, 3]
    """
    t = torch.as_tensor(thresholds, dtype=values.dtype, device=values.device)
    if t.ndim != 1:
        raise ValueError(f"bin_index: thresholds must be 1-D, got shape {tuple(t.shape)}")
    return (~(values.abs().unsqueeze(-1) < t)).sum(-1)


def bin_score(gt_bin: Tensor, pred_bin: Tensor) -> Tensor:
    """+1 for the same bin, 0 for adjacent bins, −1 for two or more bins apart (float64)."""
    gap = (gt_bin - pred_bin).abs()
    one = torch.ones(gap.shape, dtype=torch.float64, device=gap.device)
    return torch.where(gap == 0, one, torch.where(gap == 1, 0.0 * one, -one))


def _norm3(v: Tensor) -> Tensor:
    # Explicit left-to-right sum: the same rounding as a scalar Python implementation.
    return torch.sqrt(v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2])


def vector_score(
    gt: Tensor,
    pred: Tensor,
    *,
    thresholds: Tensor | Sequence[float] = DISPLACEMENT_VECTOR_BINS,
    cos_thresholds: tuple[float, float] = COS_THRESHOLDS,
    near_zero: float = NEAR_ZERO_NORM,
    near_zero_radius: float = NEAR_ZERO_RADIUS,
) -> Tensor:
    """Displacement-vector score 0.5·magnitude + 0.5·direction (``rl.md`` §2.3).

    magnitude = :func:`bin_score` of the norms' bins; direction = +1 / 0 / −1 by the cosine
    (``cos ≥ hi``, ``lo ≤ cos < hi``, ``cos < lo``), or, when either norm is below ``near_zero``,
    +1 iff both norms are below ``near_zero_radius`` else −1.

    Args:
        gt: [..., 3] ground-truth vectors.
        pred: [..., 3] predicted vectors.

    Returns:
        [...] float64 scores in {−1, −0.5, 0, 0.5, 1}.

    Example:
        >>> import torch
        >>> from dyn3d.rl.rewards import vector_score
        >>> vector_score(torch.tensor([[1.0, 0, 0], [0, 0, 0]]), torch.tensor([[1.2, 0.1, 0], [0.1, 0, 0]]))
        tensor([1., 1.], dtype=torch.float64)
    """
    if gt.shape[-1:] != (3,) or pred.shape[-1:] != (3,):
        raise ValueError(
            f"vector_score: gt and pred must be [..., 3], got {tuple(gt.shape)}, {tuple(pred.shape)}"
        )
    gt = gt.to(torch.float64)
    pred = pred.to(torch.float64)
    gn, pn = _norm3(gt), _norm3(pred)
    mag = bin_score(bin_index(gn, thresholds), bin_index(pn, thresholds))
    dot = gt[..., 0] * pred[..., 0] + gt[..., 1] * pred[..., 1] + gt[..., 2] * pred[..., 2]
    cos = dot / (gn * pn)
    hi, lo = cos_thresholds
    # NaN cosines (inf/inf) fail both comparisons and score −1, as a scalar implementation would.
    direction = torch.where(cos >= hi, 1.0, torch.where(cos >= lo, 0.0, -1.0)).to(torch.float64)
    near = (gn < near_zero) | (pn < near_zero)
    both_small = (gn < near_zero_radius) & (pn < near_zero_radius)
    direction = torch.where(near, torch.where(both_small, 1.0, -1.0).to(torch.float64), direction)
    return 0.5 * mag + 0.5 * direction
