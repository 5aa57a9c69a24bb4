"""Answer-letter parser of the Dyn-3D evaluation protocol (evaluation.md §3, §6.3).

The rules are tried in a fixed order and the first one that yields a letter wins:

1. the first ``<answer> X </answer>`` tag with X in A–D (case-insensitive);
2. the first ``answer`` / ``option`` keyword, an optional ``:`` or full-width ``：``, then a letter
   A–D that ends at a word boundary (case-insensitive);
3. the whole stripped response is exactly ``A``, ``B``, ``C`` or ``D``;
4. the last standalone upper-case letter A–D;
5. (VSI-Bench only, when ``options`` are given) the free-form text → option mapping with the
   separator fix of decision D4;
6. otherwise no letter.

Known quirks are part of the protocol and kept on purpose: rule 2 fires on "option a ..." and rule 4
can pick the article "A" at the end of a sentence.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import NamedTuple

from dyn3d.spec import ANSWER_LETTERS

__all__ = [
    "ParsedAnswer",
    "parse_answer",
    "normalize_free_form",
    "option_letters",
    "map_free_form",
    "three_line_valid",
    "question_options",
    "split_question",
    "RULE_TAG",
    "RULE_KEYWORD",
    "RULE_SOLE_LETTER",
    "RULE_LAST_LETTER",
    "RULE_FREE_FORM",
    "RULE_NONE",
]

RULE_TAG = 1
RULE_KEYWORD = 2
RULE_SOLE_LETTER = 3
RULE_LAST_LETTER = 4
RULE_FREE_FORM = 5
RULE_NONE = 6

# The answer letters as regex classes: [ABCD], [abcd].
_UP = f"[{ANSWER_LETTERS}]"
_LOW = f"[{ANSWER_LETTERS.lower()}]"
_TAG = re.compile(rf"<answer>\s*({_UP})\s*</answer>", re.IGNORECASE)
_KEYWORD = re.compile(rf"(answer|option)\s*[:：]?\s*({_UP})\b", re.IGNORECASE)
_STANDALONE = re.compile(rf"\b({_UP})\b")
# D4: a leading option letter is a prefix only when a separator follows it.
_PREFIX = re.compile(rf"^\(?({_LOW})[.):：、-]\s*")
_OPTION_LINE = re.compile(rf"^\s*({_UP})[.):]\s+(.*?)\s*$")
_OPTION_PREFIX = re.compile(rf"^\s*\(?([{ANSWER_LETTERS}{ANSWER_LETTERS.lower()}])[.):：]\s*")
_XML_TAG = re.compile(r"<[^>]*>")
_NON_TOKEN = re.compile(r"[^a-z0-9.+-]+")
_THREE_LINE = re.compile(
    rf"^\s*<reasoning>\s*truth:[^\n]*\n\s*cot:[^\n]*\n\s*answer:\s*({_UP})\s*\n?\s*</reasoning>"
    rf"\s*<answer>\s*({_UP})\s*</answer>\s*$",
    re.IGNORECASE | re.DOTALL,
)


class ParsedAnswer(NamedTuple):
    """A parsed response: ``letter`` in ``"A"``–``"D"`` or ``None``, and the 1-based ``rule`` that
    produced it (6 = nothing found)."""

    letter: str | None
    rule: int

    @property
    def parsed(self) -> bool:
        return self.letter is not None


def parse_answer(response: str | None, options: Sequence[str] | None = None) -> ParsedAnswer:
    """Extract the option letter from a model response.

    Args:
        response: decoded model output (new tokens only). ``None`` is treated as empty.
        options: option strings; when given, the free-form mapping (rule 5) is tried after rules 1–4.
            Only the VSI-Bench evaluation passes them.

    Returns:
        :class:`ParsedAnswer` ``(letter, rule)``.

    Example:
        >>> parse_answer("<answer> b </answer> so A")
        ParsedAnswer(letter='B', rule=1)
        >>> parse_answer("Answer：c")
        ParsedAnswer(letter='C', rule=2)
        >>> parse_answer("I think it is D, not A")
        ParsedAnswer(letter='A', rule=4)
        >>> parse_answer("bed", options=["A. chair", "B. bed"])
        ParsedAnswer(letter='B', rule=5)
        >>> parse_answer("no idea")
        ParsedAnswer(letter=None, rule=6)
    """
    text = "" if response is None else str(response)
    m = _TAG.search(text)
    if m:
        return ParsedAnswer(m.group(1).upper(), RULE_TAG)
    m = _KEYWORD.search(text)
    if m:
        return ParsedAnswer(m.group(2).upper(), RULE_KEYWORD)
    stripped = text.strip()
    if stripped in tuple(ANSWER_LETTERS):
        return ParsedAnswer(stripped, RULE_SOLE_LETTER)
    letters = _STANDALONE.findall(text)
    if letters:
        return ParsedAnswer(letters[-1], RULE_LAST_LETTER)
    if options:
        letter = map_free_form(text, options)
        if letter is not None:
            return ParsedAnswer(letter, RULE_FREE_FORM)
    return ParsedAnswer(None, RULE_NONE)


def normalize_free_form(text: str) -> str:
    """Normalise a response or option text for the free-form mapping (evaluation.md §6.3, D4).

    Lower-case, strip, drop a leading option prefix only when the letter a–d is followed by a
    separator (``.`` ``)`` ``:`` ``：`` ``、`` ``-``, optionally preceded by ``(``), remove ``<…>``
    tags, replace every run of characters outside ``[a-z0-9.+-]`` by one space.

    Example:
        >>> normalize_free_form("B. Coffee Table")
        'coffee table'
        >>> normalize_free_form("bed")  # no separator after the 'b': not a prefix (D4)
        'bed'
        >>> normalize_free_form("(c) the <b>Sofa</b>!")
        'the sofa'
    """
    s = text.lower().strip()
    s = _PREFIX.sub("", s, count=1)
    s = _XML_TAG.sub(" ", s)
    s = _NON_TOKEN.sub(" ", s)
    return " ".join(s.split())


def option_letters(options: Sequence[str]) -> list[str]:
    """The letter of each option: its own prefix letter when it has one (with a separator, D4),
    otherwise A, B, C, … by position.

    Example:
        >>> option_letters(["A. bed", "B. chair"])
        ['A', 'B']
        >>> option_letters(["chair", "desk"])  # 'chair' keeps its positional letter (D4)
        ['A', 'B']
    """
    out = []
    for i, opt in enumerate(options):
        m = _PREFIX.match(str(opt).lower().strip())
        out.append(m.group(1).upper() if m else chr(ord("A") + i))
    return out


def map_free_form(response: str, options: Sequence[str]) -> str | None:
    """Map a free-form response onto an option letter (parser rule 5).

    A unique exact match of the normalised texts wins; otherwise a unique option whose normalised
    text contains the response or is contained in it; otherwise ``None``.

    Example:
        >>> map_free_form("the bed", ["A. bed", "B. chair"])
        'A'
        >>> map_free_form("table", ["A. table lamp", "B. side table"]) is None
        True
    """
    resp = normalize_free_form(response)
    if not resp:
        return None
    norm = [normalize_free_form(str(o)) for o in options]
    letters = option_letters(options)
    exact = [letters[i] for i, o in enumerate(norm) if o == resp]
    if len(exact) == 1:
        return exact[0]
    if len(exact) > 1:
        return None
    contained = [letters[i] for i, o in enumerate(norm) if o and (o in resp or resp in o)]
    if len(contained) == 1:
        return contained[0]
    return None


def three_line_valid(response: str | None) -> bool:
    """Whether a response follows the RL layout exactly (rl.md §1.1): a ``<reasoning>`` block with
    ``truth:``, ``cot:`` and ``answer: X`` lines, then ``<answer>X</answer>`` with the same letter.

    Example:
        >>> three_line_valid("<reasoning>\\ntruth: t\\ncot: c\\nanswer: B\\n</reasoning>\\n<answer>b</answer>")
        True
        >>> three_line_valid("<answer>B</answer>")
        False
    """
    if not response:
        return False
    m = _THREE_LINE.match(response)
    return bool(m) and m.group(1).upper() == m.group(2).upper()


def split_question(question: str) -> tuple[str, list[str]]:
    """Split a question text into its stem and option texts (lines ``A. …`` … ``D. …``).

    Option lines are the trailing lines matching ``^[A-D][.):]\\s+``; their letter prefixes are
    removed. A text without option lines gives ``(question, [])``.

    Example:
        >>> split_question("How did the camera move?\\nA. pure rotation\\nB. pure translation")
        ('How did the camera move?', ['pure rotation', 'pure translation'])
    """
    lines = question.rstrip().split("\n")
    opts: list[str] = []
    while lines:
        m = _OPTION_LINE.match(lines[-1])
        if not m:
            break
        opts.append(m.group(2))
        lines.pop()
    opts.reverse()
    return "\n".join(lines).rstrip(), opts


def question_options(row: dict) -> list[str]:
    """Option texts (letter order, prefixes removed) of a question row: its ``options`` field when
    present (strings like ``"A. …"``), else parsed from ``question`` (evaluation.md §5).

    Example:
        >>> question_options({"options": ["A. left", "B. right"]})
        ['left', 'right']
        >>> question_options({"question": "Where?\\nA. left\\nB. right"})
        ['left', 'right']
    """
    opts = row.get("options")
    if isinstance(opts, list) and opts:
        return [_OPTION_PREFIX.sub("", str(o), count=1).strip() for o in opts]
    return split_question(str(row.get("question", "")))[1]
