"""The stem-keyed text prior: how much of a question set a blind model can answer from the text.

A model that never looks at the frames can still learn, from other scenes, which answer text is most
frequent for each question stem. :class:`StemPrior` is that model's core, in one home for the build
statistics (``stats.md``, :func:`prior_report`) and the ``text-prior`` evaluation baseline
(:mod:`dyn3d.eval.baselines.text_prior`):

1. the normalised stem (lower-case, whitespace collapsed: :func:`normalize_text`);
2. the stem with every number masked (``#``, :func:`mask_numbers`), so stems that differ only in a
   stated duration or count share their counts;
3. the answer texts' frequency over the whole training split;
4. the first option.

At each level the options tied at the highest count (> 0) stay candidates for the next. The prior
reads only the stem, the option texts and (when fitting) the gold answer text — never ``type_id``,
the trajectory or any other field.

:func:`prior_report` fits it on half of the scenes (the scenes ordered by SHA-256 of
``"{seed}|{scene_id}"``, the first half) and scores it on the other half, per type and per
dimension, beside chance (the mean of 1 / number of options).
"""

from __future__ import annotations

import hashlib
import re
from collections import Counter, defaultdict
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

__all__ = ["StemPrior", "mask_numbers", "normalize_text", "prior_report", "row_options", "row_stem", "split_scenes"]

_NUMBER = re.compile(r"\d+(?:[.,]\d+)*")


def normalize_text(text: str) -> str:
    """Lower-case, whitespace collapsed (stems and option texts alike).

    Example:
        >>> normalize_text("  How far is\\nthe  Camera? ")
        'how far is the camera?'
    """
    return " ".join(str(text).lower().split())


def mask_numbers(text: str) -> str:
    """Every number replaced by ``#``.

    Example:
        >>> mask_numbers("the video lasts 10.5 seconds, 3 chairs")
        'the video lasts # seconds, # chairs'
    """
    return _NUMBER.sub("#", text)


def row_options(row: Mapping[str, Any]) -> list[str]:
    """Option texts of a benchmark row (its ``options`` field, ``"A. …"`` prefixes removed).

    Example:
        >>> row_options({"options": ["A. 1 m", "B. 2 m"]})
        ['1 m', '2 m']
    """
    return [str(o)[3:] if str(o)[1:3] == ". " else str(o) for o in row.get("options") or []]


def row_stem(row: Mapping[str, Any]) -> str:
    """The stem of a benchmark row: its ``question`` without the trailing option lines.

    Example:
        >>> row_stem({"question": "How far?\\nA. 1 m\\nB. 2 m", "options": ["A. 1 m", "B. 2 m"]})
        'How far?'
    """
    lines = str(row.get("question", "")).split("\n")
    n = len(row.get("options") or [])
    return "\n".join(lines[: len(lines) - n] if n else lines).rstrip()


class StemPrior:
    """Most frequent answer text per stem (back-off: masked stem, overall, first option).

    Args:
        training: ``(stem, answer text)`` pairs.

    Example:
        >>> prior = StemPrior([("How far?", "1 m"), ("How far?", "1 m"), ("How far?", "2 m")])
        >>> prior.choose("How far?", ["2 m", "1 m"])
        1
    """

    def __init__(self, training: Iterable[tuple[str, str]]) -> None:
        self.by_stem: dict[str, Counter[str]] = defaultdict(Counter)
        self.by_masked: dict[str, Counter[str]] = defaultdict(Counter)
        self.overall: Counter[str] = Counter()
        for stem, text in training:
            key, ans = normalize_text(stem), normalize_text(text)
            self.by_stem[key][ans] += 1
            self.by_masked[mask_numbers(key)][ans] += 1
            self.overall[ans] += 1

    @classmethod
    def from_rows(cls, rows: Iterable[Mapping[str, Any]]) -> StemPrior:
        """Fit on benchmark rows (reads ``question``, ``options`` and ``answer_text`` only)."""
        return cls((row_stem(r), str(r["answer_text"])) for r in rows if r.get("answer_text") is not None)

    def choose(self, stem: str, options: Sequence[str]) -> int:
        """Index of the option the prior picks (0 when nothing is known)."""
        key = normalize_text(stem)
        texts = [normalize_text(o) for o in options]
        candidates = list(range(len(texts)))
        for counts in (self.by_stem.get(key), self.by_masked.get(mask_numbers(key)), self.overall):
            if not counts or not candidates:
                continue
            scores = [counts.get(texts[i], 0) for i in candidates]
            best = max(scores)
            if best > 0:
                candidates = [i for i, s in zip(candidates, scores) if s == best]
                if len(candidates) == 1:
                    return candidates[0]
        return candidates[0] if candidates else 0


def split_scenes(scene_ids: Iterable[str], seed: int = 0) -> tuple[list[str], list[str]]:
    """(fit, test) halves of the scenes, ordered by SHA-256 of ``"{seed}|{scene_id}"``; the fit half
    gets the extra scene of an odd count.

    Example:
        >>> fit, test = split_scenes(["a", "b", "c"])
        >>> len(fit), len(test), sorted(fit + test)
        (2, 1, ['a', 'b', 'c'])
    """
    ids = sorted(set(map(str, scene_ids)), key=lambda s: hashlib.sha256(f"{seed}|{s}".encode()).hexdigest())
    k = (len(ids) + 1) // 2
    return sorted(ids[:k]), sorted(ids[k:])


def prior_report(rows: Sequence[Mapping[str, Any]], seed: int = 0) -> dict[str, Any]:
    """The text prior's accuracy per type and per dimension on held-out scenes, beside chance.

    Returns:
        ``{"fit_scenes", "test_scenes", "by_type": {type: {n, accuracy, chance}}, "by_dimension": …,
        "overall": …}`` (accuracy and chance in %; None without test questions).

    Example:
        >>> mk = lambda s, a: {"scene_id": s, "type_id": "B6", "dimension": "kinematic",
        ...     "question": "Speed?\\nA. slow\\nB. fast", "options": ["A. slow", "B. fast"], "answer_text": a,
        ...     "correct_answer": "A" if a == "slow" else "B"}
        >>> r = prior_report([mk("s1", "slow"), mk("s2", "slow"), mk("s3", "fast")])
        >>> r["by_type"]["B6"]["chance"]
        50.0
    """
    fit_ids, test_ids = split_scenes((str(r["scene_id"]) for r in rows), seed)
    fit_set = set(fit_ids)
    prior = StemPrior.from_rows(r for r in rows if str(r["scene_id"]) in fit_set)
    test_set = set(test_ids)
    hits: dict[tuple[str, str], list[float]] = defaultdict(list)
    chance: dict[tuple[str, str], list[float]] = defaultdict(list)
    for r in rows:
        if str(r["scene_id"]) not in test_set:
            continue
        opts = row_options(r)
        if not opts:
            continue
        pick = prior.choose(row_stem(r), opts)
        ok = float(normalize_text(opts[pick]) == normalize_text(str(r.get("answer_text"))))
        for key in (("type", str(r["type_id"])), ("dimension", str(r.get("dimension"))), ("overall", "all")):
            hits[key].append(ok)
            chance[key].append(1.0 / len(opts))

    def cell(key: tuple[str, str]) -> dict[str, Any]:
        h = hits.get(key, [])
        return {"n": len(h), "accuracy": round(100.0 * sum(h) / len(h), 1) if h else None,
                "chance": round(100.0 * sum(chance[key]) / len(h), 1) if h else None}

    types = sorted({k for g, k in hits if g == "type"}, key=lambda t: (int(t[1:]) if t[1:].isdigit() else 99, t))
    dims = sorted({k for g, k in hits if g == "dimension"})
    return {"fit_scenes": len(fit_ids), "test_scenes": len(test_ids), "seed": seed,
            "by_type": {t: cell(("type", t)) for t in types},
            "by_dimension": {d: cell(("dimension", d)) for d in dims},
            "overall": cell(("overall", "all"))}
