"""The question rows an evaluation asks: read and validate, select a sample, take a shard.

* :func:`load_questions` -- ``questions.jsonl`` (benchmark.md §9.1), every row checked;
* :func:`select_rows` -- the authors' row sample (``sample_size``/``seed``) or an id list;
* :func:`shard_rows` -- ``rows[rank::world_size]``.
"""

from __future__ import annotations

import hashlib
import json
import random
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dyn3d.io.jsonl import iter_jsonl
from dyn3d.io.paths import safe_component
from dyn3d.spec import ANSWER_LETTERS

__all__ = ["REQUIRED_FIELDS", "load_questions", "question_digest", "select_rows", "shard_rows"]

#: Fields every question row must carry (benchmark.md §9.1).
REQUIRED_FIELDS = ("id", "scene_id", "trajectory_name", "type_name", "question", "correct_answer")

# a lettered option: "A. 2 m", "B) left", "C: ..." (the letter forms dyn3d's parser reads)
_LETTERED = re.compile(r"^\s*\(?([A-Za-z])[.):：]\s+")
_TEXT_OPTION = re.compile(r"^\s*([A-D])[.):]\s+")


def question_digest(row: dict[str, Any]) -> str:
    """A digest of what a question asks and expects: its text, options and gold letter.

    Stored with each result row, so that a resume after the questions changed under the same ids
    re-asks the changed ones instead of scoring stale rows.

    Example:
        >>> a = {"question": "Q?\\nA. x\\nB. y", "correct_answer": "B"}
        >>> question_digest(a) == question_digest(dict(a, type_id="B1"))
        True
        >>> question_digest(a) == question_digest(dict(a, correct_answer="A"))
        False
    """
    asked = {
        "question": row.get("question"),
        "options": row.get("options"),
        "correct_answer": str(row.get("correct_answer", "")).strip().upper(),
    }
    text = json.dumps(asked, sort_keys=True, ensure_ascii=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _option_letters(row: dict[str, Any]) -> tuple[str, list[str]]:
    """``(field, letters)`` of the options as lettered in the row (``options``, else ``question``).

    ``letters`` is empty when the options carry no letters (plain texts: their letters are their
    positions A, B, …).
    """
    opts = row.get("options")
    if isinstance(opts, list) and opts:
        found = [_LETTERED.match(o) for o in opts]
        return "options", [m.group(1).upper() for m in found if m] if all(found) else []
    lines = str(row["question"]).rstrip().split("\n")
    letters = []
    while lines and (m := _TEXT_OPTION.match(lines[-1])):
        letters.append(m.group(1))
        lines.pop()
    return "question", letters[::-1]


def _check_options(row: dict[str, Any], gold: str, where: str) -> None:
    """Refuse a question no answer can be right on: duplicate letters, a gold letter not offered."""
    field, letters = _option_letters(row)
    dup = sorted({x for x in letters if letters.count(x) > 1})
    if dup:
        raise ValueError(
            f"{where}: field {field!r}: option letter {dup[0]!r} appears "
            f"{letters.count(dup[0])} times (letters {''.join(letters)})"
        )
    if not letters:
        if field != "options":
            return  # no option lines: the options cannot be told, nor checked
        letters = [chr(ord("A") + i) for i in range(len(row["options"]))]
    if gold not in letters:
        raise ValueError(
            f"{where}: field 'correct_answer' = {gold!r}: not among the options "
            f"({', '.join(letters)}, from field {field!r})"
        )


def load_questions(path: str | Path) -> list[dict[str, Any]]:
    """Read and validate a questions file (JSON Lines, benchmark.md §9.1).

    Raises:
        ValueError: missing file, a line that is not a JSON object, a missing required field
            (``id``, ``scene_id``, ``trajectory_name``, ``type_name``, ``question``,
            ``correct_answer``), a gold letter outside A–D, a duplicate id, a ``scene_id`` or
            ``trajectory_name`` that is not one safe path component
            (:class:`~dyn3d.io.paths.UnsafePathError`), a ``question`` that is not a string, or
            ``options`` that are not a non-empty list of strings, an option letter given twice, or a
            gold letter that is not among the options — naming the file, line, field and value.
    """
    path = Path(path)
    rows: list[dict[str, Any]] = []
    seen: dict[str, int] = {}
    for n, row in iter_jsonl(path, what="questions file"):
        for key in REQUIRED_FIELDS:
            if key not in row or row[key] is None:
                raise ValueError(f"{path}:{n}: missing field {key!r}")
        # scene_id and trajectory_name become path components of the frames read (and sent to a
        # remote endpoint): a crafted row must not reach outside the frames root.
        for key in ("scene_id", "trajectory_name"):
            safe_component(row[key], source=str(path), field=key, line=n)
        if not isinstance(row["question"], str):
            raise ValueError(
                f"{path}: line {n}: field 'question' = {row['question']!r}: expected a string"
            )
        if "options" in row:
            opts = row["options"]
            if not isinstance(opts, list) or not opts or not all(isinstance(o, str) for o in opts):
                raise ValueError(
                    f"{path}: line {n}: field 'options' = {opts!r}: expected a non-empty list of "
                    "strings (or no 'options' field: the options are then read from 'question')"
                )
        gold = str(row["correct_answer"]).strip().upper()
        if gold not in tuple(ANSWER_LETTERS):
            raise ValueError(
                f"{path}:{n}: field 'correct_answer' must be a letter A-D, got "
                f"{row['correct_answer']!r}"
            )
        _check_options(row, gold, f"{path}:{n}")
        key = str(row["id"])
        if key in seen:
            raise ValueError(f"{path}:{n}: duplicate id {row['id']!r} (first on line {seen[key]})")
        seen[key] = n
        rows.append(row)
    return rows


def select_rows(
    rows: Sequence[dict[str, Any]],
    sample_size: int | None = None,
    seed: int = 42,
    sample_file: str | Path | None = None,
) -> list[dict[str, Any]]:
    """Row selection kept from the authors (evaluation.md §4.1).

    ``sample_size`` N < len(rows) gives ``random.Random(seed).sample(range(len(rows)), N)`` in that
    (random) order; ``sample_file`` lists ids (one per line or a JSON list).

    Example:
        >>> rows = [{"id": i} for i in range(10)]
        >>> [r["id"] for r in select_rows(rows, 3, seed=42)]
        [1, 0, 4]
    """
    rows = list(rows)
    if sample_file is not None:
        p = Path(sample_file)
        if not p.is_file():
            raise ValueError(f"sample file {p} does not exist")
        text = p.read_text(encoding="utf-8").strip()
        ids = [str(x) for x in json.loads(text)] if text.startswith("[") else text.split()
        by_id = {str(r["id"]): r for r in rows}
        missing = [i for i in ids if i not in by_id]
        if missing:
            raise ValueError(f"sample file {p}: ids not in the questions: {missing[:5]}")
        return [by_id[i] for i in ids]
    if sample_size is not None and sample_size < len(rows):
        if sample_size < 0:
            raise ValueError(f"sample_size must be >= 0, got {sample_size}")
        return [rows[i] for i in random.Random(seed).sample(range(len(rows)), sample_size)]
    return rows


def shard_rows(rows: Sequence[Any], rank: int, world_size: int) -> list[Any]:
    """``rows[rank::world_size]`` with argument checks.

    Example:
        >>> shard_rows(list(range(7)), 1, 3)
        [1, 4]
    """
    if world_size < 1 or not 0 <= rank < world_size:
        raise ValueError(f"shard_rows: need 0 <= rank < world_size, got rank={rank}, world={world_size}")
    return list(rows[rank::world_size])
