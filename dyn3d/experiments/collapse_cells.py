"""The numbers of the Kinematic Collapse report: result rows -> accuracy cells and paired differences.

A result row is one question's answer (``id``, ``type_id``, ``is_correct``: a bool, or the mean over a
model's replicates after :func:`merge_replicates`). ``runs[set][model][frames]`` holds a run's rows
per held-out set, model and frame mode; ``replicates[set][model][frames][i]`` replicate ``i``'s rows.
Accuracies are in %, differences in points; CIs come from :mod:`dyn3d.eval.intervals` (95 %
bootstrap over questions, Student-t over replicates). Used by :mod:`dyn3d.experiments.collapse`
(merging replicates) and :mod:`dyn3d.experiments.collapse_findings` (the tables and sentences).

Example:
    >>> a = [{"id": "q1", "is_correct": True}, {"id": "q2", "is_correct": True}]
    >>> b = [{"id": "q2", "is_correct": False}, {"id": "q1", "is_correct": True}]
    >>> paired_diff(a, b)[0], paired_diff(a, b)[3]  # aligned by id, not by position
    (50.0, 2)
"""

from __future__ import annotations

import statistics
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["scores", "of_type", "accuracy_ci", "accuracy_cell", "paired_diff", "diff_cell", "verdict",
           "replicate_t_cell", "mean_sd", "merge_replicates", "pooled_rows", "replicate_accuracy"]


def scores(rows: Sequence[Mapping[str, Any]]) -> list[float]:
    """Each row's score in [0, 1]: ``is_correct`` as 0/1, or the float a merged row carries.

    Example:
        >>> scores([{"is_correct": True}, {"is_correct": None}, {"is_correct": 0.5}])
        [1.0, 0.0, 0.5]
    """
    # a merged row of replicates carries the mean of their scores
    return [float(r["is_correct"]) if isinstance(r.get("is_correct"), float) else 1.0 if r.get("is_correct") else 0.0
            for r in rows]


def of_type(rows: Sequence[Mapping[str, Any]], ty: str | None) -> list[Mapping[str, Any]]:
    """The rows of type ``ty`` (``None``: every row).

    Example:
        >>> len(of_type([{"type_id": "B4"}, {"type_id": "B1"}], "B4")), len(of_type([{}], None))
        (1, 1)
    """
    return [r for r in rows if ty is None or str(r.get("type_id")) == ty]


def accuracy_ci(rows: Sequence[Mapping[str, Any]]) -> tuple[float, float, float, int] | None:
    """``(acc %, lo %, hi %, n)`` with a 95 % bootstrap CI over questions; None without questions."""
    from dyn3d.eval.intervals import bootstrap_ci

    xs = scores(rows)
    if not xs:
        return None
    lo, hi = bootstrap_ci(xs)
    return 100 * statistics.fmean(xs), 100 * lo, 100 * hi, len(xs)


def accuracy_cell(rows: Sequence[Mapping[str, Any]]) -> str:
    """``acc [lo, hi] (n)``, or "–" without questions.

    Example:
        >>> accuracy_cell([{"is_correct": True}, {"is_correct": False}])
        '50.0 [0, 100] (n = 2)'
    """
    c = accuracy_ci(rows)
    return "–" if c is None else f"{c[0]:.1f} [{c[1]:.0f}, {c[2]:.0f}] (n = {c[3]})"


def paired_diff(a: Sequence[Mapping[str, Any]], b: Sequence[Mapping[str, Any]]) -> tuple[float, float, float, int] | None:
    """``(mean a − b, lo, hi, n)`` in points over the questions both answered (paired bootstrap)."""
    from dyn3d.eval.intervals import paired_bootstrap_diff

    bi = {str(r["id"]): r for r in b}
    pairs = [(r, bi[str(r["id"])]) for r in a if str(r["id"]) in bi]
    if not pairs:
        return None
    d, lo, hi = paired_bootstrap_diff(scores([p for p, _ in pairs]), scores([q for _, q in pairs]))
    return 100 * d, 100 * lo, 100 * hi, len(pairs)


def diff_cell(d: tuple[float, float, float, int] | None) -> str:
    """A :func:`paired_diff` as ``+d [+lo, +hi] (n)``, or "–".

    Example:
        >>> diff_cell((5.0, -1.0, 9.0, 40))
        '+5.0 [-1, +9] (n = 40)'
    """
    return "–" if d is None else f"{d[0]:+.1f} [{d[1]:+.0f}, {d[2]:+.0f}] (n = {d[3]})"


def verdict(d: tuple[float, float, float, int] | None) -> str:
    """What a paired CI says, in words (only its sign is read).

    Example:
        >>> verdict((5.0, 1.0, 9.0, 40))
        'the 95 % CI is above 0'
    """
    if d is None:
        return "not measurable (no question)"
    if d[1] > 0:
        return "the 95 % CI is above 0"
    if d[2] < 0:
        return "the 95 % CI is below 0"
    return "the 95 % CI contains 0, so this is no evidence of a difference"


def replicate_t_cell(values: Sequence[float]) -> str:
    """``mean [lo, hi] (k replicates)`` with a Student-t 95 % CI, or "–" under two replicates.

    Example:
        >>> replicate_t_cell([1.0, 2.0, 3.0])
        '+2.0 [-0.5, +4.5] (3 replicates)'
    """
    from dyn3d.eval.intervals import replicate_t_interval

    if len(values) < 2:
        return "–"
    m, lo, hi = replicate_t_interval(values)
    return f"{m:+.1f} [{lo:+.1f}, {hi:+.1f}] ({len(values)} replicates)"


def mean_sd(values: Sequence[float]) -> str:
    """``mean ± sd (k sets)`` of per-set accuracies, or "–" without any.

    Example:
        >>> mean_sd([40.0, 60.0])
        '50.0 ± 14.1 (2 sets)'
    """
    if not values:
        return "–"
    m = statistics.fmean(values)
    return f"{m:.1f} ± {statistics.stdev(values):.1f} ({len(values)} sets)" if len(values) > 1 else f"{m:.1f} (1 set)"


def merge_replicates(replicates: Sequence[Sequence[Mapping[str, Any]]]) -> list[dict[str, Any]]:
    """One row per question answered by every replicate, its ``is_correct`` the replicates' mean.

    Example:
        >>> merge_replicates([[{"id": "q", "type_id": "B4", "is_correct": True}],
        ...                   [{"id": "q", "type_id": "B4", "is_correct": False}]])[0]["is_correct"]
        0.5
    """
    if not replicates:
        return []
    by_id = [{str(r["id"]): r for r in rows} for rows in replicates]
    common = sorted(set(by_id[0]).intersection(*by_id[1:]))
    return [{"id": q, "type_id": by_id[0][q].get("type_id"),
             "is_correct": statistics.fmean(1.0 if d[q].get("is_correct") else 0.0 for d in by_id)} for q in common]


def pooled_rows(runs: Mapping[str, Any], model: str, frames: str) -> list[dict[str, Any]]:
    """``model``'s result rows with ``frames`` over every held-out set of ``runs[set][model][frames]``.

    Example:
        >>> pooled_rows({"a": {"m": {"real": [{"id": 1}]}}, "b": {"m": {"real": [{"id": 2}]}}}, "m", "real")
        [{'id': 1}, {'id': 2}]
    """
    return [r for s in runs.values() for r in s[model][frames]]


def replicate_accuracy(replicates: Mapping[str, Any], sets: Sequence[str], model: str, i: int, ty: str | None,
                       ) -> float | None:
    """Accuracy % of replicate ``i`` of ``model`` on type ``ty`` (None: all), real frames, over all sets."""
    xs = scores(of_type([r for s in sets for r in replicates[s][model]["real"][i]], ty))
    return 100 * statistics.fmean(xs) if xs else None
