"""Parse Kinematic-GSPO responses into batched tensors (``rl.md`` §1.3).

The expected layout (``rl.md`` §1.1)::

    <reasoning>
    truth: total_distance: <n> m; displacement_distance: <n> m; displacement_vector: [<n>, <n>, <n>] m; rotation_angle: <n> deg; average_speed: <n> m/s
    cot: <one non-empty line>
    answer: <A-D>
    </reasoning>
    <answer><the same letter></answer>

Parsing is lenient, with the same matches as the authors' reward code on every string:

* reasoning block: the first ``<reasoning> … </reasoning>`` (case-insensitive, whitespace allowed
  after ``<`` and ``</`` and before ``>``; the content may span lines);
* predicted answer: the first ``<answer> X </answer>`` with X in A–D anywhere (``has_answer_tag``),
  else the first line-initial ``answer: X`` anywhere; upper-cased;
* scalar field ``f``: the first ``f: <n>`` inside the reasoning block, ``<n>`` = ``[+-]?\\d+(\\.\\d+)?``
  (so ``.5`` is not read, ``1e-3`` reads as ``1``, ``1,234`` as ``1``); no word boundary before ``f``;
* vector: the first ``displacement_vector: [<n>, <n>, <n>]`` inside the reasoning block.

:func:`parse_response` never raises: any object is turned into a string first (``None`` → ``""``,
bytes decoded as UTF-8 with replacement). All searches are linear in the length of the text (the
line-initial rules are evaluated without the quadratic backtracking a ``(?:^|\\n)\\s*`` pattern has).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

from dyn3d.spec import ANSWER_LETTERS, FIELD_UNITS, MOTION_FIELDS, SCALAR_FIELDS, VECTOR_FIELD

__all__ = [
    "MOTION_FIELDS",
    "SCALAR_FIELDS",
    "VECTOR_FIELD",
    "FIELD_UNITS",
    "NUMBER_PATTERN",
    "ANSWER_LETTERS",
    "ParsedBatch",
    "ParsedResponse",
    "parse_response",
    "parse_one",
    "as_parsed",
]

#: A number as the authors' reward code reads it (``.5`` and exponents are not numbers).
NUMBER_PATTERN = r"[-+]?\d+(?:\.\d+)?"

_I = re.IGNORECASE
_REASONING_OPEN = re.compile(r"<\s*reasoning\s*>", _I)
_REASONING_CLOSE = re.compile(r"</\s*reasoning\s*>", _I)
_ANSWER_TAG = re.compile(r"<\s*answer\s*>\s*([A-D])\s*</\s*answer\s*>", _I)
_ANSWER_KEY = re.compile(r"answer\s*:\s*([A-D])\b", _I)
_TRUTH_KEY = re.compile(r"truth\s*:([^\n]*)", _I)
_COT_KEY = re.compile(r"cot\s*:\s*(\S[^\n]*)", _I)
_SCALAR_RES = {
    f: re.compile(rf"{re.escape(f)}\s*:\s*({NUMBER_PATTERN})(\s*[A-Za-z/]+)?", _I)
    for f in SCALAR_FIELDS
}
_VECTOR_RE = re.compile(
    rf"displacement_vector\s*:\s*\[\s*({NUMBER_PATTERN})\s*,\s*({NUMBER_PATTERN})\s*,"
    rf"\s*({NUMBER_PATTERN})\s*\](\s*[A-Za-z/]+)?",
    _I,
)


def _as_text(obj: Any) -> str:
    if obj is None:
        return ""
    if isinstance(obj, str):
        return obj
    if isinstance(obj, bytes | bytearray):
        return bytes(obj).decode("utf-8", errors="replace")
    try:
        return str(obj)
    except Exception:  # a hostile __str__ must not break a reward computation
        return ""


def _line_initial(pattern: re.Pattern[str], text: str) -> re.Match[str] | None:
    """First match of ``pattern`` preceded only by whitespace back to a newline or the start.

    Equivalent to searching ``(?:^|\\n)\\s*<pattern>`` (``^`` = start of string), in linear time.
    """
    for m in pattern.finditer(text):
        j = m.start()
        while j > 0 and text[j - 1].isspace():
            j -= 1
            if text[j] == "\n":
                return m
        if j == 0:
            return m
    return None


def _number(s: str) -> float | None:
    try:
        return float(s)
    except (ValueError, OverflowError):
        return None


@dataclass
class ParsedResponse:
    """One parsed response (plain Python values); see :class:`ParsedBatch` for the batched form."""

    reasoning: str | None
    answer: str | None
    has_answer_tag: bool
    outer_answer: str | None
    inner_answer: str | None
    truth_line: str | None
    cot: str | None
    scalars: dict[str, float | None]
    vector: tuple[float, float, float] | None
    units: dict[str, str | None]


def parse_one(text: Any) -> ParsedResponse:
    """Parse a single response (never raises). See the module docstring for the rules."""
    t = _as_text(text)
    reasoning: str | None = None
    o = _REASONING_OPEN.search(t)
    if o is not None:
        c = _REASONING_CLOSE.search(t, o.end())
        if c is not None:
            reasoning = t[o.end() : c.start()]

    tag = _ANSWER_TAG.search(t)
    outer = tag.group(1).upper() if tag else None
    if outer is not None:
        answer, has_tag = outer, True
    else:
        line = _line_initial(_ANSWER_KEY, t)
        answer, has_tag = (line.group(1).upper() if line else None), False

    scalars: dict[str, float | None] = dict.fromkeys(SCALAR_FIELDS)
    units: dict[str, str | None] = dict.fromkeys(MOTION_FIELDS)
    vector: tuple[float, float, float] | None = None
    inner = truth = cot = None
    if reasoning is not None:
        for f, rx in _SCALAR_RES.items():
            m = rx.search(reasoning)
            if m is not None:
                scalars[f] = _number(m.group(1))
                units[f] = m.group(2).strip() if m.group(2) else None
        m = _VECTOR_RE.search(reasoning)
        if m is not None:
            xyz = tuple(_number(m.group(i)) for i in (1, 2, 3))
            if all(v is not None for v in xyz):
                vector = xyz  # type: ignore[assignment]
            units[VECTOR_FIELD] = m.group(4).strip() if m.group(4) else None
        m = _line_initial(_ANSWER_KEY, reasoning)
        inner = m.group(1).upper() if m else None
        m = _line_initial(_TRUTH_KEY, reasoning)
        truth = m.group(1).strip() if m else None
        m = _line_initial(_COT_KEY, reasoning)
        cot = m.group(1).strip() if m else None
    return ParsedResponse(
        reasoning=reasoning,
        answer=answer,
        has_answer_tag=has_tag,
        outer_answer=outer,
        inner_answer=inner,
        truth_line=truth,
        cot=cot,
        scalars=scalars,
        vector=vector,
        units=units,
    )


@dataclass
class ParsedBatch:
    """Batched parse of ``B`` responses.

    Tensors (all on CPU unless moved with :meth:`to`):

    * ``has_reasoning`` [B] bool — a reasoning block was found;
    * ``has_answer_tag`` [B] bool — the answer came from an ``<answer>`` tag;
    * ``answer_index`` [B] long — 0..3 for A..D, −1 when no answer was parsed;
    * ``scalars`` [B, 4] float64 — predicted values in :data:`SCALAR_FIELDS` order (0 where absent);
    * ``scalar_present`` [B, 4] bool;
    * ``vector`` [B, 3] float64 — predicted displacement vector (0 where absent);
    * ``vector_present`` [B] bool.

    Python lists (length B): ``texts``, ``answers`` (letter or ``None``), ``responses``
    (:class:`ParsedResponse` with reasoning text, truth line, cot, inner/outer answers, units).
    """

    texts: list[str]
    responses: list[ParsedResponse]
    has_reasoning: torch.Tensor
    has_answer_tag: torch.Tensor
    answer_index: torch.Tensor
    scalars: torch.Tensor
    scalar_present: torch.Tensor
    vector: torch.Tensor
    vector_present: torch.Tensor
    answers: list[str | None] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.responses)

    def to(self, device: torch.device | str) -> ParsedBatch:
        """Move every tensor to ``device`` (returns a new batch)."""
        kw = {
            k: getattr(self, k).to(device)
            for k in (
                "has_reasoning",
                "has_answer_tag",
                "answer_index",
                "scalars",
                "scalar_present",
                "vector",
                "vector_present",
            )
        }
        return ParsedBatch(texts=self.texts, responses=self.responses, answers=self.answers, **kw)


def parse_response(texts: Sequence[Any] | str) -> ParsedBatch:
    """Parse responses into a :class:`ParsedBatch` (never raises; a single string is a batch of 1).

    Args:
        texts: ``B`` responses (strings; other objects are converted with ``str``).

    Returns:
        :class:`ParsedBatch` with ``B`` rows.

    Example:
        >>> from dyn3d.rl.parse import parse_response
        >>> p = parse_response(["<reasoning>\\ntruth: total_distance: 1.5 m\\n</reasoning>"
        ...                     "<answer>b</answer>", "answer: C", ""])
        >>> p.answers, p.has_answer_tag.tolist(), p.has_reasoning.tolist()
        (['B', 'C', None], [True, False, False], [True, False, False])
        >>> p.scalars[0, 0].item(), p.scalar_present[0].tolist()
        (1.5, [True, False, False, False])
    """
    if isinstance(texts, str | bytes | bytearray) or texts is None:
        texts = [texts]
    try:
        items = list(texts)
    except TypeError:
        items = [texts]
    strs = [_as_text(t) for t in items]
    responses = [parse_one(t) for t in strs]
    b = len(responses)
    scalars = [[0.0] * 4 for _ in range(b)]
    present = [[False] * 4 for _ in range(b)]
    vectors = [[0.0, 0.0, 0.0] for _ in range(b)]
    vpresent = [False] * b
    for i, r in enumerate(responses):
        for j, f in enumerate(SCALAR_FIELDS):
            v = r.scalars[f]
            if v is not None and not math.isnan(v):
                scalars[i][j] = v
                present[i][j] = True
        if r.vector is not None:
            vectors[i] = list(r.vector)
            vpresent[i] = True
    answers = [r.answer for r in responses]
    return ParsedBatch(
        texts=strs,
        responses=responses,
        answers=answers,
        has_reasoning=torch.tensor([r.reasoning is not None for r in responses], dtype=torch.bool),
        has_answer_tag=torch.tensor([r.has_answer_tag for r in responses], dtype=torch.bool),
        answer_index=torch.tensor(
            [ANSWER_LETTERS.index(a) if a is not None else -1 for a in answers], dtype=torch.long
        ),
        scalars=torch.tensor(scalars, dtype=torch.float64).reshape(b, 4),
        scalar_present=torch.tensor(present, dtype=torch.bool).reshape(b, 4),
        vector=torch.tensor(vectors, dtype=torch.float64).reshape(b, 3),
        vector_present=torch.tensor(vpresent, dtype=torch.bool),
    )


def as_parsed(texts: Any) -> ParsedBatch:
    """``texts`` itself when it is already a :class:`ParsedBatch`, else :func:`parse_response` of it.

    Lets every reward term take raw strings or a batch parsed once by
    :class:`~dyn3d.rl.rewards.CompositeReward`.
    """
    return texts if isinstance(texts, ParsedBatch) else parse_response(texts)
