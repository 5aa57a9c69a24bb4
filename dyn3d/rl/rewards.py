"""Kinematic-GSPO rewards: answer, format and kinematic terms, batched (``rl.md`` §2).

Functional API (tensors in, tensors out) and thin :class:`torch.nn.Module` wrappers:

* :func:`bin_index`, :func:`bin_score`, :func:`vector_score` — the binning and scoring rules;
* :class:`KinematicReward` — R_kin from parsed predictions and ground-truth motion tensors;
* :class:`FormatReward`, :class:`AnswerReward` — R_fmt and R_ans;
* :class:`CompositeReward` — R = Σ_k w_k·R_k, by default R_ans + 0.1·R_fmt + 0.1·R_kin, with a
  breakdown of every term; any callable ``(texts, batch) -> Tensor[B]`` can be a term;
* :func:`score_responses` — plain use on strings and the authors' truth dicts;
* :func:`as_trl_reward` — the same reward as a TRL reward function.

Rewards are float64 tensors of shape [B]. A per-field kinematic score is NaN where the field was not
scored (ground truth absent, or no reasoning block).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from dyn3d.rl.parse import (
    MOTION_FIELDS,
    NUMBER_PATTERN,
    SCALAR_FIELDS,
    VECTOR_FIELD,
    ParsedBatch,
    parse_response,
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

#: Strict-``<`` thresholds (bin = number of thresholds t with |value| ≥ t), metres.
TOTAL_DISTANCE_BINS: tuple[float, ...] = (0.5, 4.0, 9.0)
#: metres
DISPLACEMENT_DISTANCE_BINS: tuple[float, ...] = (0.5, 1.5, 3.0)
#: degrees
ROTATION_ANGLE_BINS: tuple[float, ...] = (15.0, 360.0, 600.0)
#: metres per second
AVERAGE_SPEED_BINS: tuple[float, ...] = (0.15, 0.4, 0.8)
#: magnitude bins of the displacement vector (= the displacement-distance bins), metres
DISPLACEMENT_VECTOR_BINS: tuple[float, ...] = DISPLACEMENT_DISTANCE_BINS
KINEMATIC_BINS: dict[str, tuple[float, ...]] = {
    "total_distance": TOTAL_DISTANCE_BINS,
    "displacement_distance": DISPLACEMENT_DISTANCE_BINS,
    "displacement_vector": DISPLACEMENT_VECTOR_BINS,
    "rotation_angle": ROTATION_ANGLE_BINS,
    "average_speed": AVERAGE_SPEED_BINS,
}
#: direction score: cos ≥ 0.866 → +1, 0.5 ≤ cos < 0.866 → 0, cos < 0.5 → −1
COS_THRESHOLDS: tuple[float, float] = (0.866, 0.5)
#: a vector norm below this is "near zero" (direction undefined)
NEAR_ZERO_NORM = 1e-6
#: near-zero rule: direction +1 iff both norms are below this radius (metres)
NEAR_ZERO_RADIUS = 0.5
#: R = 1.0·R_ans + 0.1·R_fmt + 0.1·R_kin (γ = λ = 0.1; λ = 0 is Base GSPO)
DEFAULT_REWARD_WEIGHTS: dict[str, float] = {"answer": 1.0, "format": 0.1, "kinematic": 0.1}

#: A reward term: ``(texts, batch) -> Tensor[B]`` or ``(Tensor[B], {name: Tensor[B]})``.
RewardTerm = Callable[..., Any]


# ----------------------------------------------------------------------------- functional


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


@dataclass
class MotionTruth:
    """Ground-truth motion of ``B`` samples.

    * ``scalars`` [B, 4] float64 in :data:`~dyn3d.rl.parse.SCALAR_FIELDS` order;
    * ``scalar_present`` [B, 4] bool (False where the field is absent or null);
    * ``vector`` [B, 3] float64 displacement vectors (first keyframe's OpenCV camera frame, D8);
    * ``vector_present`` [B] bool (True only for a list of 3 finite-or-infinite numbers).
    """

    scalars: Tensor
    scalar_present: Tensor
    vector: Tensor
    vector_present: Tensor

    def __post_init__(self) -> None:
        b = self.scalars.shape[0]
        shapes = {
            "scalars": (tuple(self.scalars.shape), (b, 4)),
            "scalar_present": (tuple(self.scalar_present.shape), (b, 4)),
            "vector": (tuple(self.vector.shape), (b, 3)),
            "vector_present": (tuple(self.vector_present.shape), (b,)),
        }
        for name, (got, want) in shapes.items():
            if got != want:
                raise ValueError(f"MotionTruth: {name} must have shape {want}, got {got}")

    def __len__(self) -> int:
        return int(self.scalars.shape[0])

    def to(self, device: torch.device | str) -> MotionTruth:
        return MotionTruth(
            self.scalars.to(device),
            self.scalar_present.to(device),
            self.vector.to(device),
            self.vector_present.to(device),
        )

    @classmethod
    def from_fields(
        cls, fields: Mapping[str, Tensor], present: Mapping[str, Tensor] | None = None
    ) -> MotionTruth:
        """Build from per-field tensors: scalars [B], ``displacement_vector`` [B, 3].

        A field left out is absent for every sample; NaN entries (any NaN component of a vector) are
        absent; ``present`` optionally gives explicit [B] bool masks per field.

        Example:
            >>> import torch
            >>> from dyn3d.rl import MotionTruth
            >>> t = MotionTruth.from_fields({"total_distance": torch.tensor([2.0, float("nan")]),
            ...                              "displacement_vector": torch.zeros(2, 3)})
            >>> t.scalar_present[:, 0].tolist(), t.vector_present.tolist()
            ([True, False], [True, True])
        """
        unknown = sorted(set(fields) - set(MOTION_FIELDS))
        if unknown:
            raise ValueError(f"MotionTruth.from_fields: unknown field(s) {unknown}")
        if not fields:
            raise ValueError("MotionTruth.from_fields: no field given")
        first = next(iter(fields.values()))
        b, dev = int(first.shape[0]), first.device
        present = present or {}
        sc = torch.zeros(b, 4, dtype=torch.float64, device=dev)
        sp = torch.zeros(b, 4, dtype=torch.bool, device=dev)
        for j, f in enumerate(SCALAR_FIELDS):
            if f in fields:
                v = fields[f].to(device=dev, dtype=torch.float64).reshape(-1)
                if v.shape != (b,):
                    raise ValueError(
                        f"MotionTruth.from_fields: {f} must be [{b}], got {tuple(v.shape)}"
                    )
                ok = ~torch.isnan(v)
                if f in present:
                    ok = ok & present[f].to(dev, torch.bool)
                sc[:, j] = torch.where(ok, v, 0.0)
                sp[:, j] = ok
        vec = torch.zeros(b, 3, dtype=torch.float64, device=dev)
        vp = torch.zeros(b, dtype=torch.bool, device=dev)
        if VECTOR_FIELD in fields:
            v = fields[VECTOR_FIELD].to(device=dev, dtype=torch.float64)
            if v.shape != (b, 3):
                raise ValueError(
                    f"MotionTruth.from_fields: {VECTOR_FIELD} must be [{b}, 3], got {tuple(v.shape)}"
                )
            vp = ~torch.isnan(v).any(-1)
            if VECTOR_FIELD in present:
                vp = vp & present[VECTOR_FIELD].to(dev, torch.bool)
            vec = torch.where(vp[:, None], v, 0.0)
        return cls(sc, sp, vec, vp)

    @classmethod
    def from_dicts(cls, motion_truths: Sequence[Mapping[str, Any] | None]) -> MotionTruth:
        """Build from ``motion_truth`` dicts (authors' field names; missing/null fields absent).

        A value that is not a number (or a vector that is not 3 numbers) is treated as absent.
        """
        b = len(motion_truths)
        sc = [[0.0] * 4 for _ in range(b)]
        sp = [[False] * 4 for _ in range(b)]
        vec = [[0.0] * 3 for _ in range(b)]
        vp = [False] * b
        for i, mt in enumerate(motion_truths):
            if not isinstance(mt, Mapping):
                continue
            for j, f in enumerate(SCALAR_FIELDS):
                v = _as_float(mt.get(f))
                if v is not None:
                    sc[i][j], sp[i][j] = v, True
            raw = mt.get(VECTOR_FIELD)
            if isinstance(raw, list | tuple) and len(raw) == 3:
                xyz = [_as_float(x) for x in raw]
                if all(x is not None for x in xyz):
                    vec[i], vp[i] = xyz, True  # type: ignore[assignment]
        return cls(
            torch.tensor(sc, dtype=torch.float64).reshape(b, 4),
            torch.tensor(sp, dtype=torch.bool).reshape(b, 4),
            torch.tensor(vec, dtype=torch.float64).reshape(b, 3),
            torch.tensor(vp, dtype=torch.bool),
        )


def _as_float(v: Any) -> float | None:
    if isinstance(v, bool) or v is None:
        return None
    if isinstance(v, int | float):
        return None if math.isnan(float(v)) else float(v)
    if isinstance(v, str):
        try:
            f = float(v)
        except ValueError:
            return None
        return None if math.isnan(f) else f
    return None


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


def format_reward(parsed: ParsedBatch) -> Tensor:
    """R_fmt: +1 reasoning and tag, 0 tag only, −0.5 ``answer:`` line only, −1 no answer. [B]"""
    has_answer = parsed.answer_index >= 0
    r = torch.where(parsed.has_answer_tag, 0.0, -0.5).to(torch.float64)
    r = torch.where(parsed.has_answer_tag & parsed.has_reasoning, 1.0, r)
    return torch.where(has_answer, r, -1.0)


def _ordered(truth: str) -> bool:
    import re

    pos = 0
    for f in MOTION_FIELDS:
        m = re.compile(rf"{f}\s*:", re.IGNORECASE).search(truth, pos)
        if m is None:
            return False
        pos = m.end()
    return True


def strict_format_reward(parsed: ParsedBatch) -> Tensor:
    """Strict-format R_fmt = 0.5·dense + 0.5·exact (``rl.md`` §2.5; off by default). [B]

    dense = fraction of 12 checks: reasoning present; outer tag present; the five fields in order on
    the truth line; the five unit checks; the truth line is exactly the five-field pattern; a
    non-empty ``cot:`` line; an inner ``answer:`` line; inner letter = outer letter.
    exact = the whole response is the layout of §1.1 with inner letter = outer letter.
    """
    import re

    n = NUMBER_PATTERN
    unit_res = {
        "total_distance": re.compile(rf"total_distance\s*:\s*{n}\s*m(?:\s*;|\s*$)", re.I),
        "displacement_distance": re.compile(
            rf"displacement_distance\s*:\s*{n}\s*m(?:\s*;|\s*$)", re.I
        ),
        "displacement_vector": re.compile(
            r"displacement_vector\s*:\s*\[[^\]\n]+\]\s*m(?:\s*;|\s*$)", re.I
        ),
        "rotation_angle": re.compile(rf"rotation_angle\s*:\s*{n}\s*deg(?:\s*;|\s*$)", re.I),
        "average_speed": re.compile(rf"average_speed\s*:\s*{n}\s*m/s(?:\s*;|\s*$)", re.I),
    }
    body = (
        rf"total_distance\s*:\s*{n}\s*m\s*;\s*displacement_distance\s*:\s*{n}\s*m\s*;\s*"
        rf"displacement_vector\s*:\s*\[\s*{n}\s*,\s*{n}\s*,\s*{n}\s*\]\s*m\s*;\s*"
        rf"rotation_angle\s*:\s*{n}\s*deg\s*;\s*average_speed\s*:\s*{n}\s*m/s"
    )
    truth_re = re.compile(rf"\s*{body}\s*", re.I)
    layout_re = re.compile(
        rf"\s*<reasoning>\s*\ntruth\s*:\s*{body}\s*\ncot\s*:\s*\S[^\n]*\n"
        rf"answer\s*:\s*([A-D])\s*\n</reasoning>\s*\n<answer>\s*\1\s*</answer>\s*",
        re.I,
    )
    out = []
    for text, r in zip(parsed.texts, parsed.responses):
        truth = r.truth_line or ""
        checks = [
            r.reasoning is not None,
            r.outer_answer is not None,
            _ordered(truth),
            *(rx.search(truth) is not None for rx in unit_res.values()),
            truth_re.fullmatch(truth) is not None,
            r.cot is not None,
            r.inner_answer is not None,
            r.outer_answer is not None and r.outer_answer == r.inner_answer,
        ]
        dense = sum(map(float, checks)) / len(checks)
        exact = layout_re.fullmatch(text) is not None
        out.append(0.5 * dense + 0.5 * float(exact))
    return torch.tensor(out, dtype=torch.float64)


def answer_reward(parsed: ParsedBatch, gold: Sequence[str | None]) -> Tensor:
    """R_ans: 1 where the parsed letter equals the upper-cased, non-empty gold letter, else 0. [B]"""
    if len(gold) != len(parsed):
        raise ValueError(f"answer_reward: {len(parsed)} responses but {len(gold)} gold answers")
    out = [
        1.0 if a is not None and g is not None and str(g).strip().upper() == a else 0.0
        for a, g in zip(parsed.answers, gold)
    ]
    return torch.tensor(out, dtype=torch.float64)


# ----------------------------------------------------------------------------- batch columns


def load_truth(raw: Any) -> dict[str, Any]:
    """Normalise one ground truth: a dict, a JSON string (the RL row's ``answer``) or a bare letter.

    Returns a dict with ``ground_truth_answer`` and ``motion_truth`` (possibly empty).
    """
    if isinstance(raw, bytes | bytearray):
        raw = bytes(raw).decode("utf-8", errors="replace")
    if isinstance(raw, str):
        try:
            obj = json.loads(raw)
        except ValueError:
            obj = None
        raw = obj if isinstance(obj, dict) else {"ground_truth_answer": raw}
    if not isinstance(raw, Mapping):
        return {"ground_truth_answer": None, "motion_truth": {}}
    mt = raw.get("motion_truth")
    if mt is None and isinstance(raw.get("reward_metadata"), Mapping):
        mt = raw["reward_metadata"].get("motion_truth")
    gold = raw.get("ground_truth_answer", raw.get("correct_answer"))
    return {"ground_truth_answer": gold, "motion_truth": mt if isinstance(mt, Mapping) else {}}


def _columns(batch: Any, n: int) -> dict[str, list[Any]]:
    """Truth columns ``ground_truth_answer`` and ``motion_truth`` (length n) from a reward batch.

    ``batch`` is a mapping of columns (``ground_truth_answer`` + ``motion_truth``, or ``answer`` as
    in the RL rows, or ``truths``), or a list of per-sample truths (dicts, JSON strings, letters).
    """
    if batch is None:
        return {"ground_truth_answer": [None] * n, "motion_truth": [{}] * n}
    if isinstance(batch, Mapping):
        if "truths" in batch:
            return _columns(batch["truths"], n)
        if "ground_truth_answer" in batch or "motion_truth" in batch:
            gold = list(batch.get("ground_truth_answer") or [None] * n)
            mts = list(batch.get("motion_truth") or [{}] * n)
            rows = [{"ground_truth_answer": g, "motion_truth": m} for g, m in zip(gold, mts)]
        elif "answer" in batch:
            rows = list(batch["answer"])
        else:
            raise ValueError(
                "reward batch: expected columns 'ground_truth_answer'/'motion_truth', 'answer' "
                f"or 'truths', got {sorted(map(str, batch))}"
            )
    else:
        rows = list(batch)
    if len(rows) != n:
        raise ValueError(f"reward batch: {n} responses but {len(rows)} ground truths")
    truths = [load_truth(r) for r in rows]
    return {
        "ground_truth_answer": [t["ground_truth_answer"] for t in truths],
        "motion_truth": [t["motion_truth"] for t in truths],
    }


def _parsed(texts: Any) -> ParsedBatch:
    return texts if isinstance(texts, ParsedBatch) else parse_response(texts)


# ----------------------------------------------------------------------------- modules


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
        parsed = _parsed(parsed)
        if not isinstance(truth, MotionTruth):
            truth = MotionTruth.from_dicts(_columns(truth, len(parsed))["motion_truth"])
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


class FormatReward(nn.Module):
    """R_fmt (``rl.md`` §2.2); ``strict=True`` selects the strict variant of §2.5.

    ``forward(texts, batch=None) -> Tensor[B]`` (texts may be a parsed batch).

    Example:
        >>> from dyn3d.rl import FormatReward
        >>> FormatReward()(["<reasoning>x</reasoning><answer>A</answer>", "<answer>A</answer>",
        ...                 "answer: A", "nothing"]).tolist()
        [1.0, 0.0, -0.5, -1.0]
    """

    def __init__(self, strict: bool = False) -> None:
        super().__init__()
        self.strict = bool(strict)

    def forward(self, texts: Any, batch: Any = None) -> Tensor:
        p = _parsed(texts)
        return strict_format_reward(p) if self.strict else format_reward(p)


class AnswerReward(nn.Module):
    """R_ans (``rl.md`` §2.1): ``forward(texts, batch) -> Tensor[B]`` of 0/1.

    Example:
        >>> from dyn3d.rl import AnswerReward
        >>> AnswerReward()(["<answer>B</answer>", "answer: c", "B"], ["B", "C", "B"]).tolist()
        [1.0, 1.0, 0.0]
    """

    def forward(self, texts: Any, batch: Any) -> Tensor:
        p = _parsed(texts)
        return answer_reward(p, _columns(batch, len(p))["ground_truth_answer"])


class CompositeReward(nn.Module):
    """R = Σ_k w_k·R_k with a breakdown of every term (``rl.md`` §2.4).

    Args:
        terms: ``{name: term}``; a term is a callable ``(texts, batch) -> Tensor[B]`` (or returning
            ``(Tensor[B], {sub: Tensor[B]})``, whose sub-scores are logged as ``<name>_<sub>``).
            Built-in terms receive the parsed batch instead of the texts (parsed once); user terms
            receive the list of strings. Default: answer, format, kinematic.
        weights: ``{name: weight}``; default :data:`DEFAULT_REWARD_WEIGHTS` (1, 0.1, 0.1), other
            terms 1.0.

    ``forward(texts, batch) -> (overall [B], breakdown)`` where breakdown holds ``overall`` and every
    term's raw (unweighted) [B] tensor.

    Example:
        >>> from dyn3d.rl import CompositeReward
        >>> reward = CompositeReward()
        >>> overall, parts = reward(["<answer>B</answer>"], [{"ground_truth_answer": "B"}])
        >>> round(overall.item(), 6), parts["kinematic"].item()
        (0.9, -1.0)
        >>> def brevity(texts, batch):
        ...     import torch
        ...     return torch.tensor([-len(t) / 100 for t in texts], dtype=torch.float64)
        >>> CompositeReward(weights={"brevity": 0.5}, extra_terms={"brevity": brevity})(
        ...     ["<answer>B</answer>"], [{"ground_truth_answer": "B"}])[1]["brevity"].tolist()
        [-0.18]
    """

    def __init__(
        self,
        terms: Mapping[str, RewardTerm] | None = None,
        weights: Mapping[str, float] | None = None,
        *,
        extra_terms: Mapping[str, RewardTerm] | None = None,
    ) -> None:
        super().__init__()
        if terms is None:
            terms = {
                "answer": AnswerReward(),
                "format": FormatReward(),
                "kinematic": KinematicReward(),
            }
        terms = dict(terms)
        for k, v in (extra_terms or {}).items():
            if k in terms:
                raise ValueError(f"CompositeReward: duplicate term name {k!r}")
            terms[k] = v
        if not terms:
            raise ValueError("CompositeReward: at least one term is required")
        for k, v in terms.items():
            if k == "overall" or not callable(v):
                raise ValueError(
                    f"CompositeReward: term {k!r} must be a callable not named 'overall'"
                )
        w = {k: DEFAULT_REWARD_WEIGHTS.get(k, 1.0) for k in terms}
        for k, v in (weights or {}).items():
            if k not in terms:
                raise ValueError(
                    f"CompositeReward: weight for unknown term {k!r} (terms: {sorted(terms)})"
                )
            w[k] = float(v)
        self.weights = w
        self.terms = nn.ModuleDict({k: v for k, v in terms.items() if isinstance(v, nn.Module)})
        self._plain = {k: v for k, v in terms.items() if not isinstance(v, nn.Module)}
        self._order = list(terms)

    def _term(self, name: str) -> RewardTerm:
        return self.terms[name] if name in self.terms else self._plain[name]

    def forward(self, texts: Any, batch: Any = None) -> tuple[Tensor, dict[str, Tensor]]:
        parsed = _parsed(texts)
        b = len(parsed)
        builtin = (AnswerReward, FormatReward, KinematicReward)
        overall = torch.zeros(b, dtype=torch.float64)
        breakdown: dict[str, Tensor] = {}
        for name in self._order:
            term = self._term(name)
            out = term(parsed if isinstance(term, builtin) else parsed.texts, batch)
            subs: Mapping[str, Tensor] = {}
            if isinstance(out, tuple):
                out, subs = out
            r = torch.as_tensor(out, dtype=torch.float64).reshape(-1).cpu()
            if r.shape != (b,):
                raise ValueError(
                    f"CompositeReward: term {name!r} returned shape {tuple(r.shape)}, expected ({b},)"
                )
            breakdown[name] = r
            for sub, v in subs.items():
                breakdown[f"{name}_{sub}"] = (
                    torch.as_tensor(v, dtype=torch.float64).reshape(-1).cpu()
                )
            if self.weights[name] != 0.0:
                overall = overall + self.weights[name] * r
        breakdown = {"overall": overall, **breakdown}
        return overall, breakdown

    def as_trl_reward(self, name: str = "kinematic_gspo") -> Callable[..., list[float]]:
        """This reward as a TRL reward function; see :func:`as_trl_reward`."""
        return as_trl_reward(self, name=name)


def score_responses(
    responses: Sequence[str], truths: Sequence[Any], *, reward: CompositeReward | None = None
) -> dict[str, Tensor]:
    """Score responses against the authors' truths; ``{name: Tensor[B] float64}``.

    A truth is ``{"ground_truth_answer": "B", "motion_truth": {...}}``, the RL row's ``answer`` JSON
    string, or a bare letter. Keys: ``overall``, ``answer``, ``format``, ``kinematic`` and
    ``kinematic_<field>`` for the five fields (NaN where a field was not scored).

    Example:
        >>> from dyn3d.rl import score_responses
        >>> s = score_responses(["nothing parsable"], [{"ground_truth_answer": "A"}])
        >>> [round(s[k].item(), 6) for k in ("overall", "answer", "format", "kinematic")]
        [-0.2, 0.0, -1.0, -1.0]
    """
    reward = reward if reward is not None else CompositeReward()
    if len(responses) != len(truths):
        raise ValueError(f"score_responses: {len(responses)} responses but {len(truths)} truths")
    _, breakdown = reward(list(responses), list(truths))
    return breakdown


def _completion_text(c: Any) -> str:
    if isinstance(c, str):
        return c
    if isinstance(c, Mapping):
        content = c.get("content", "")
        if isinstance(content, list):
            return "".join(p.get("text", "") for p in content if isinstance(p, Mapping))
        return str(content)
    if isinstance(c, list):  # conversational: [{"role": "assistant", "content": ...}]
        return "".join(
            _completion_text(m)
            for m in c
            if not isinstance(m, Mapping) or m.get("role", "assistant") == "assistant"
        )
    return "" if c is None else str(c)


def as_trl_reward(
    reward: CompositeReward | None = None, *, name: str = "kinematic_gspo"
) -> Callable[..., list[float]]:
    """Wrap a reward as a TRL reward function ``fn(prompts, completions, completion_ids, **columns)``.

    The ground truth comes from the dataset columns TRL forwards: ``answer`` (the RL row's JSON
    string or a letter) or ``ground_truth_answer`` + ``motion_truth``. Completions may be plain or
    conversational. Returns one float (the overall reward) per completion; the per-term means are
    reported through TRL's ``log_metric`` when it is passed.

    Example:
        >>> from dyn3d.rl import as_trl_reward
        >>> fn = as_trl_reward()
        >>> fn(prompts=["q"], completions=[[{"role": "assistant", "content": "<answer>B</answer>"}]],
        ...    completion_ids=[[1]], answer=['{"ground_truth_answer": "B"}'])
        [0.9]
    """
    reward = reward if reward is not None else CompositeReward()

    def reward_fn(
        prompts: Any = None, completions: Any = None, completion_ids: Any = None, **kwargs: Any
    ) -> list[float]:
        texts = [_completion_text(c) for c in (completions or [])]
        if "ground_truth_answer" in kwargs or "motion_truth" in kwargs:
            batch: Any = {
                "ground_truth_answer": kwargs.get("ground_truth_answer") or [None] * len(texts),
                "motion_truth": kwargs.get("motion_truth") or [{}] * len(texts),
            }
        elif "answer" in kwargs:
            batch = {"answer": kwargs["answer"]}
        else:
            raise ValueError(
                f"{name}: the dataset needs an 'answer' column (or 'ground_truth_answer' and "
                "'motion_truth') to compute the kinematic reward"
            )
        overall, parts = reward(texts, batch)
        log_metric = kwargs.get("log_metric")
        if callable(log_metric):
            for k, v in parts.items():
                if k != "overall" and v.numel() and not torch.isnan(v).all():
                    log_metric(f"{name}/{k}", float(torch.nanmean(v)))
        return [float(x) for x in overall]

    reward_fn.__name__ = name
    return reward_fn
