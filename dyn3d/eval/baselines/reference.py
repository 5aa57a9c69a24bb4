"""Reference baselines: chance, answer prior, and the metadata oracle.

* :class:`RandomBaseline` — a uniformly random option letter, seeded per question id (so results do
  not depend on batch size, order, sharding or resuming).
* :class:`PriorBaseline` (``type-prior``; alias ``prior``) — for each question type, the option whose
  answer text was most frequent in a training split (letters are balanced by construction,
  benchmark.md §6, so a letter prior alone would be chance). It **uses metadata** (``type_id``), which
  no model is shown: B1, B4 and B5 share one stem, so it knows which questions are traps. The blind
  baseline a model can be compared with is :class:`~dyn3d.eval.baselines.text_prior.TextPriorBaseline`.
* :class:`OracleBaseline` — answers from the question's metadata (``answer_text``, else the gold
  letter's option) by locating that text among the options of the prompt actually posed. Must score
  100 %: it checks options → letters → prompt → parser → scoring end to end, including option
  shuffles.
"""

from __future__ import annotations

import random
from collections import Counter, defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from dyn3d.eval.answer_parser import question_options
from dyn3d.io.jsonl import iter_jsonl
from dyn3d.models.base import Query, stable_seed
from dyn3d.spec import OPTION_LETTERS

__all__ = ["RandomBaseline", "PriorBaseline", "OracleBaseline", "normalize_option_text"]


def normalize_option_text(text: str) -> str:
    """Case- and space-insensitive key for comparing option texts.

    Example:
        >>> normalize_option_text("  Pure  Rotation ")
        'pure rotation'
    """
    return " ".join(str(text).lower().split())


class RandomBaseline:
    """Uniform random letter over the question's options, seeded by ``(seed, id)``.

    Example:
        >>> from dyn3d.models.base import Query
        >>> q = Query("q1", (), "Which?", options=("a", "b", "c", "d"))
        >>> RandomBaseline(seed=0).answer([q]) == RandomBaseline(seed=0).answer([q])
        True
    """

    name = "random"

    def __init__(self, seed: int = 0) -> None:
        self.seed = int(seed)

    def answer(self, queries: Sequence[Query]) -> list[str]:
        out = []
        for q in queries:
            n = len(q.options) or 4
            rng = random.Random(stable_seed("random", self.seed, q.id))
            out.append(OPTION_LETTERS[rng.randrange(n)])
        return out


class PriorBaseline:
    """Most frequent answer text per question type, learnt from a training split.

    Args:
        training: ``(type_id, answer_text)`` pairs from the training split.

    Ties and options never seen in training fall back to the most frequent answer letter of that
    type, then to ``"A"``.

    Example:
        >>> from dyn3d.models.base import Query
        >>> prior = PriorBaseline([("B17", "pure rotation"), ("B17", "pure rotation"),
        ...                        ("B17", "pure translation")])
        >>> q = Query("q", (), "", options=("pure translation", "pure rotation", "x", "y"),
        ...           row={"type_id": "B17"})
        >>> prior.answer([q])
        ['B']
    """

    name = "type-prior"

    def __init__(
        self,
        training: Iterable[tuple[str, str]],
        letters: Iterable[tuple[str, str]] = (),
    ) -> None:
        self.text_counts: dict[str, Counter[str]] = defaultdict(Counter)
        self.letter_counts: dict[str, Counter[str]] = defaultdict(Counter)
        for type_id, text in training:
            self.text_counts[str(type_id)][normalize_option_text(text)] += 1
        for type_id, letter in letters:
            self.letter_counts[str(type_id)][str(letter).strip().upper()] += 1

    @classmethod
    def from_jsonl(cls, path: str | Path, *, allow_overlap: bool = False) -> PriorBaseline:
        """Fit on a questions file in the benchmark format (benchmark.md §9.1).

        ``allow_overlap`` (``--model-arg allow_overlap=true``) turns :meth:`check_held_out`'s refusal
        to score a fitted question into a warning (a deliberate measurement on the fit set).

        Raises:
            ValueError: the file is missing, a line is not JSON, or no row gives an answer text.
        """
        from dyn3d.eval.baselines.text_prior import FitSet

        path = Path(path)
        pairs: list[tuple[str, str]] = []
        letters: list[tuple[str, str]] = []
        seen: list[dict[str, Any]] = []
        for _, row in iter_jsonl(path, what="PriorBaseline: training split"):
            seen.append(row)
            type_id = str(row.get("type_id") or row.get("type_name") or "")
            gold = str(row.get("correct_answer", "")).strip().upper()
            text = row.get("answer_text")
            if text is None:
                opts = question_options(row)
                idx = ord(gold) - ord("A") if len(gold) == 1 else -1
                text = opts[idx] if 0 <= idx < len(opts) else None
            if text is not None:
                pairs.append((type_id, str(text)))
            if gold:
                letters.append((type_id, gold))
        if not pairs:
            raise ValueError(f"PriorBaseline: {path} has no row with an answer text")
        prior = cls(pairs, letters)
        prior.fit = FitSet(path, seen, who="type-prior", allow_overlap=allow_overlap)
        return prior

    def check_held_out(self, rows: Sequence[Mapping[str, Any]], source: str) -> None:
        """Refuse to score questions this prior was fitted on (:class:`~dyn3d.eval.baselines.text_prior.FitSet`);
        ``evaluate`` calls it before asking. Nothing when fitted from pairs."""
        if getattr(self, "fit", None) is not None:
            self.fit.check(rows, source)

    def answer(self, queries: Sequence[Query]) -> list[str]:
        out = []
        for q in queries:
            counts = self.text_counts.get(q.type_id, Counter())
            scores = [counts.get(normalize_option_text(o), 0) for o in q.options]
            if scores and max(scores) > 0 and scores.count(max(scores)) == 1:
                out.append(OPTION_LETTERS[scores.index(max(scores))])
                continue
            letter_counts = self.letter_counts.get(q.type_id)
            out.append(letter_counts.most_common(1)[0][0] if letter_counts else "A")
        return out


class OracleBaseline:
    """Answers from metadata by finding the answer text among the posed options.

    The answer text is the row's ``answer_text`` (benchmark.md §9.1), else the text of the
    ``correct_answer`` option of the *original* option list (``row["options_original"]`` for
    shuffled variants, else the row's options).

    Raises:
        ValueError: the answer text is not among the options exactly once — a broken chain, which is
            precisely what the oracle exists to catch.
    """

    name = "oracle"

    def answer(self, queries: Sequence[Query]) -> list[str]:
        out = []
        for q in queries:
            text = q.row.get("answer_text")
            if text is None:
                gold = str(q.row.get("correct_answer_original", q.row.get("correct_answer", "")))
                original = q.row.get("options_original") or q.options
                idx = ord(gold.strip().upper()[:1] or "?") - ord("A")
                if not 0 <= idx < len(original):
                    raise ValueError(f"oracle: question {q.id}: gold letter {gold!r} not in options")
                text = _strip_letter(str(original[idx]))
            # VSI-Bench rows carry their letters inside the option strings ("A. chair"), so both
            # sides are compared without a leading letter prefix.
            key = normalize_option_text(_strip_letter(str(text)))
            hits = [
                i
                for i, o in enumerate(q.options)
                if normalize_option_text(_strip_letter(str(o))) == key
            ]
            if len(hits) != 1:
                raise ValueError(
                    f"oracle: question {q.id}: answer text {text!r} appears {len(hits)} times "
                    f"among options {list(q.options)}"
                )
            out.append(f"<answer>{OPTION_LETTERS[hits[0]]}</answer>")
        return out


def _strip_letter(option: str) -> str:
    s = option.strip()
    if len(s) >= 2 and s[0] in OPTION_LETTERS and s[1] in ".):":
        return s[2:].strip()
    return s
