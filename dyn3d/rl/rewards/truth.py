"""The reward batch and its ground truth: :func:`reward_batch`, :class:`MotionTruth`, the truth columns.

**A reward batch is one list per column** (TRL's shape: ``batch["motion_truth"][i]`` belongs to
response ``i``). The trainer passes every column of the dataset rows this way, and so do
:class:`~dyn3d.rl.rewards.CompositeReward` and :func:`~dyn3d.rl.rewards.score_responses` to every
term, built-in or the user's. :func:`reward_batch` turns what a caller may hand in (a list of
per-sample truths: dicts, the RL row's ``answer`` JSON, bare letters) into that shape once, at the
entry, so a term never sees another one.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from dyn3d.spec import MOTION_FIELDS, SCALAR_FIELDS, VECTOR_FIELD

__all__ = ["MotionTruth", "load_truth", "reward_batch", "truth_columns"]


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


def reward_batch(batch: Any, n: int) -> dict[str, list[Any]]:
    """The reward batch of ``n`` responses as columns (one list of length ``n`` per column).

    ``batch`` is already columns (checked: every column has ``n`` entries), ``None`` (no truth),
    or a sequence of ``n`` per-sample truths (dicts with any columns, the RL row's ``answer`` JSON
    string, bare letters), turned into columns; ``ground_truth_answer`` and ``motion_truth`` are
    filled from each sample's truth (:func:`load_truth`) where the sample does not give them.

    Raises:
        ValueError: a column or the sequence does not have ``n`` entries (the message names it).

    Example:
        >>> reward_batch(["B", {"ground_truth_answer": "C", "scene": "s1"}], 2)["ground_truth_answer"]
        ['B', 'C']
        >>> reward_batch({"ground_truth_answer": ["A"], "motion_truth": [None]}, 1)["motion_truth"]
        [None]
    """
    if batch is None:
        return {"ground_truth_answer": [None] * n, "motion_truth": [None] * n}
    if isinstance(batch, Mapping):
        if "truths" in batch and len(batch) == 1:  # the older single-column spelling
            return reward_batch(batch["truths"], n)
        cols: dict[str, list[Any]] = {}
        for key, col in batch.items():
            if isinstance(col, str | bytes) or not isinstance(col, Sequence):
                raise ValueError(
                    f"reward batch: column {key!r} must be a list of {n} entries (one per response), "
                    f"got {type(col).__name__}"
                )
            if len(col) != n:
                raise ValueError(f"reward batch: column {key!r} has {len(col)} entries for {n} responses")
            cols[str(key)] = list(col)
        return cols
    if isinstance(batch, str | bytes) or not isinstance(batch, Sequence):
        raise ValueError(f"reward batch: expected columns or a list of {n} truths, got {type(batch).__name__}")
    rows = list(batch)
    if len(rows) != n:
        raise ValueError(f"reward batch: {n} responses but {len(rows)} ground truths")
    dicts = [dict(r) if isinstance(r, Mapping) else {} for r in rows]
    truths = [load_truth(r) for r in rows]
    keys = list(dict.fromkeys(["ground_truth_answer", "motion_truth", *(k for d in dicts for k in d)]))
    cols = {k: [d.get(k) for d in dicts] for k in keys}
    for i, t in enumerate(truths):
        if cols["ground_truth_answer"][i] is None:
            cols["ground_truth_answer"][i] = t["ground_truth_answer"]
        if cols["motion_truth"][i] is None and t["motion_truth"]:
            cols["motion_truth"][i] = t["motion_truth"]
    return cols


def truth_columns(batch: Any, n: int) -> dict[str, list[Any]]:
    """Truth columns ``ground_truth_answer`` and ``motion_truth`` (length n) of a reward batch.

    Per response: ``ground_truth_answer`` / ``motion_truth`` where given, else what the ``answer``
    column (the RL row's JSON, or a letter) holds. ``batch`` is anything :func:`reward_batch` takes.

    Example:
        >>> truth_columns({"ground_truth_answer": [None], "answer": ['{"ground_truth_answer": "D"}']}, 1)
        {'ground_truth_answer': ['D'], 'motion_truth': [{}]}
    """
    cols = reward_batch(batch, n)
    if not ({"ground_truth_answer", "motion_truth", "answer"} & set(cols)):
        raise ValueError(
            "reward batch: expected columns 'ground_truth_answer'/'motion_truth' or 'answer', "
            f"got {sorted(cols)}"
        )
    gold: list[Any] = []
    mts: list[Any] = []
    for i in range(n):
        fallback = load_truth(cols["answer"][i]) if "answer" in cols else {"ground_truth_answer": None,
                                                                            "motion_truth": {}}
        g = cols.get("ground_truth_answer", [None] * n)[i]
        m = cols.get("motion_truth", [None] * n)[i]
        gold.append(g if g is not None else fallback["ground_truth_answer"])
        mts.append(m if isinstance(m, Mapping) else fallback["motion_truth"])
    return {"ground_truth_answer": gold, "motion_truth": mts}
