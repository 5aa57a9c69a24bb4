"""The text prior: the blind baseline that knows only what a model is shown.

A model sees the prompt (the question stem and its options) and the frames. ``text-prior`` ignores
the frames and answers from answer-text frequencies of a training split, keyed on the stem:

1. the normalised stem (lower-case, whitespace collapsed);
2. the stem with every number masked (``#``), so "between frame 1 and 8" and "… 2 and 7" share counts;
3. the option texts' frequency as answers over the whole training split;
4. a fixed letter (``A``).

At each level the options tied at the highest count (> 0) stay candidates for the next level. It never
reads ``type_id``, ``trajectory_name``, ``is_trap`` or any other field of the question row: at test
time it reads only :attr:`Query.prompt` and :attr:`Query.options`, and in training only the question
text and the gold answer. B1, B4 and B5 share one stem and one option set, so it answers them alike:
it cannot be right on both the rotation trap B4 and the translation trap B5 of a scene.

A prior fitted on the questions it is scored on reads its answers back (78.9 % against 35.0 %
held out, issue 22). :meth:`TextPriorBaseline.check_held_out`, which ``evaluate`` calls before
asking, refuses a fit file that holds any scored question (same id and text) and warns on stderr
when it shares only ids or only question texts. The held-out way::

    dyn3d bench export --out B            # writes B/questions_train.jsonl, B/questions_eval.jsonl
    dyn3d bench eval --data B --questions-file questions_eval.jsonl \
        --model text-prior:B/questions_train.jsonl --out results/text-prior
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from dyn3d.bench.stem_prior import StemPrior, mask_numbers
from dyn3d.bench.stem_prior import normalize_text as normalize_stem
from dyn3d.eval.answer_parser import question_options, split_question
from dyn3d.eval.prompt import INSTRUCTION
from dyn3d.io.jsonl import iter_jsonl
from dyn3d.models.base import Query
from dyn3d.spec import OPTION_LETTERS

__all__ = ["FitSet", "TextPriorBaseline", "normalize_stem", "mask_numbers", "prompt_stem", "gold_text"]

FALLBACK_LETTER = OPTION_LETTERS[0]


def prompt_stem(prompt: str) -> str:
    """The question stem of a prompt as posed (the instruction and the option lines removed).

    Example:
        >>> prompt_stem("How far?\\nA. 1 m\\nB. 2 m\\n\\nPlease answer with the option letter.")
        'How far?'
    """
    text = str(prompt).rstrip()
    if text.endswith(INSTRUCTION):
        text = text[: -len(INSTRUCTION)]
    return split_question(text.rstrip())[0]


def gold_text(row: dict) -> str | None:
    """The gold answer's text of a training row: ``answer_text``, else the ``correct_answer`` option.

    Example:
        >>> gold_text({"question": "Q?\\nA. x\\nB. y", "correct_answer": "B"})
        'y'
    """
    if row.get("answer_text") is not None:
        return str(row["answer_text"])
    gold = str(row.get("correct_answer", "")).strip().upper()
    opts = question_options(row)
    i = ord(gold) - ord("A") if len(gold) == 1 else -1
    return opts[i] if 0 <= i < len(opts) else None


class FitSet:
    """The questions a baseline was fitted on, to refuse scoring it on them (one home for every
    fitted baseline: ``text-prior``, ``type-prior``, ``visual-change``).

    Args:
        source: the fit file.
        rows: its question rows (only ``id`` and ``question`` are kept).
        who: the baseline's name in messages.
        allow_overlap: warn instead of refusing (a deliberate measurement on the fit set).

    Example:
        >>> fit = FitSet("train.jsonl", [{"id": 1, "question": "Q?"}], who="text-prior")
        >>> fit.check([{"id": 2, "question": "R?"}], "eval.jsonl")  # held out: nothing said
        >>> fit.check([{"id": 1, "question": "Q?"}], "eval.jsonl")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: text-prior: fitted on train.jsonl, which holds 1 of the 1 questions scored from eval.jsonl (same id and text, e.g. id 1)...
    """

    def __init__(self, source: str | Path, rows: Iterable[Mapping[str, Any]], *, who: str,
                 allow_overlap: bool = False) -> None:  # fmt: skip
        self.source, self.who, self.allow_overlap = Path(source), who, bool(allow_overlap)
        self.pairs = {(str(r.get("id")), str(r.get("question", ""))) for r in rows}
        self.ids = {i for i, _ in self.pairs}
        self.questions = {q for _, q in self.pairs}

    def check(self, rows: Sequence[Mapping[str, Any]], source: str) -> None:
        """Refuse when a scored row is a fitted one (same id and text); warn on a partial overlap.

        Raises:
            ValueError: naming the fit file, the count and an example id, and the held-out way.
        """
        same = [r for r in rows if (str(r.get("id")), str(r.get("question", ""))) in self.pairs]
        if same and not self.allow_overlap:
            raise ValueError(
                f"{self.who}: fitted on {self.source}, which holds {len(same)} of the {len(rows)} "
                f"questions scored from {source} (same id and text, e.g. id {same[0].get('id')!r}): "
                "a baseline fitted on its test set reads its answers back; fit it on a held-out "
                "split (`dyn3d bench export` writes questions_train.jsonl and questions_eval.jsonl; "
                "evaluate with --questions-file questions_eval.jsonl; --model-arg allow_overlap=true "
                "measures the fit set on purpose)"
            )
        ids = sum(str(r.get("id")) in self.ids for r in rows)
        texts = sum(str(r.get("question", "")) in self.questions for r in rows)
        if ids or texts:
            print(
                f"dyn3d: warning: {self.who}: its fit file {self.source} shares {ids} ids and "
                f"{texts} question texts with the {len(rows)} questions scored from {source}; "
                "a held-out split shares none",
                file=sys.stderr,
            )


class TextPriorBaseline:
    """Most frequent answer text per question stem (back-off: masked stem, overall, letter A).

    Args:
        training: ``(question stem, answer text)`` pairs of a training split.

    Example:
        >>> prior = TextPriorBaseline([("How far?", "1 m"), ("How far?", "1 m"), ("How far?", "2 m")])
        >>> q = Query("q", (), "How far?\\nA. 2 m\\nB. 1 m\\n\\nPlease answer with the option letter.",
        ...           options=("2 m", "1 m"))
        >>> prior.answer([q])
        ['B']
    """

    name = "text-prior"

    def __init__(self, training: Iterable[tuple[str, str]]) -> None:
        # The counting and back-off are the build statistics' stem prior (one home); this class adds
        # only the evaluation side: reading a posed prompt and answering with a letter.
        self.prior = StemPrior(training)
        self.fit: FitSet | None = None  # set by from_jsonl

    @classmethod
    def from_jsonl(cls, path: str | Path, *, allow_overlap: bool = False) -> TextPriorBaseline:
        """Fit on a questions file (benchmark.md §9.1): only ``question`` and the gold answer are read.

        ``allow_overlap`` (``--model-arg allow_overlap=true``) turns :meth:`check_held_out`'s refusal
        into its warning, for a deliberate measurement on the fit set itself.

        Raises:
            ValueError: the file is missing or empty, a line is not JSON, or no row gives an answer.
        """
        path = Path(path)
        pairs, seen = [], []
        for _, row in iter_jsonl(path, what="text-prior: training split"):
            text = gold_text(row)
            seen.append(row)
            if text is not None:
                pairs.append((split_question(str(row.get("question", "")))[0], text))
        if not pairs:
            raise ValueError(f"text-prior: {path} has no training question with an answer (empty file?)")
        prior = cls(pairs)
        prior.fit = FitSet(path, seen, who="text-prior", allow_overlap=allow_overlap)
        return prior

    def check_held_out(self, rows: Sequence[Mapping[str, Any]], source: str) -> None:
        """:meth:`FitSet.check` of the fit file (nothing when fitted from pairs); ``evaluate``
        calls it before asking.

        Example:
            >>> import tempfile, pathlib, json
            >>> p = pathlib.Path(tempfile.mkdtemp()) / "train.jsonl"
            >>> row = {"id": 1, "question": "Q?\\nA. x\\nB. y", "correct_answer": "B"}
            >>> _ = p.write_text(json.dumps(row) + "\\n")
            >>> TextPriorBaseline.from_jsonl(p).check_held_out([row], "eval.jsonl")  # doctest: +ELLIPSIS
            Traceback (most recent call last):
            ...
            ValueError: text-prior: fitted on .../train.jsonl, which holds 1 of the 1 questions scored from eval.jsonl (same id and text, e.g. id 1)...
        """
        if self.fit is not None:
            self.fit.check(rows, source)

    def choose(self, prompt: str, options: Sequence[str]) -> int:
        """Index of the option the prior picks for ``prompt`` (0 = ``A`` when nothing is known)."""
        return self.prior.choose(prompt_stem(prompt), options)

    def answer(self, queries: Sequence[Query]) -> list[str]:
        out = []
        for q in queries:
            if not q.options:
                out.append(FALLBACK_LETTER)
                continue
            out.append(OPTION_LETTERS[self.choose(q.prompt, q.options)])
        return out
