"""The result log of an evaluation: one JSON line per question, resumable, mergeable over shards.

* :func:`default_row` -- the result row of one Dyn-3D question (evaluation.md §4.1, D9);
* :func:`read_results`, :func:`result_files`, :func:`done_ids` -- reading back, for resuming (a
  row records the digest of the question it answers, :func:`~dyn3d.eval.questions.question_digest`,
  so a question changed under its id is asked again rather than scored from a stale row);
* :func:`read_summary` -- an existing ``summary.json``, checked;
* :func:`repair_tail` -- drop the partial last line a killed writer left;
* :func:`merge_results` -- ``out/results.jsonl`` + ``out/shard_<i>/results.jsonl`` → one sorted file;
* :func:`write_summary` -- ``summary.json`` and ``tables.md``, each written atomically.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from dyn3d.eval.answer_parser import parse_answer
from dyn3d.eval.config import PROTOCOL_VERSION
from dyn3d.eval.questions import question_digest
from dyn3d.io.atomic import atomic_write_text, json_text
from dyn3d.io.jsonl import write_jsonl
from dyn3d.io.paths import UnsafePathError
from dyn3d.models.base import Query

__all__ = [
    "RESULTS_NAME",
    "default_row",
    "repair_tail",
    "read_results",
    "read_summary",
    "result_files",
    "done_ids",
    "latest_rows",
    "merge_results",
    "write_summary",
]

RESULTS_NAME = "results.jsonl"
_SHARD = re.compile(r"shard_(\d+)")


def _refuse_link(path: Path) -> None:
    # a planted link at a result file would make a run append to (or truncate) what it points to
    if path.is_symlink():
        raise UnsafePathError(
            f"{path} is a symbolic link (to {os.readlink(path)}); dyn3d never writes results "
            "through one: remove it or use another output folder"
        )


def _gold(q: Query) -> str:
    return str(q.row.get("correct_answer", "")).strip().upper()


def _text_of(q: Query, letter: str | None) -> str | None:
    if letter is None:
        return None
    i = ord(letter) - ord("A")
    return q.options[i] if 0 <= i < len(q.options) else None


def default_row(q: Query, response: str, model_name: str, time_s: float) -> dict[str, Any]:
    """The result row of one Dyn-3D question (evaluation.md §4.1; dyn3d's fields added, D9).

    Example:
        >>> q = Query("q1", (), "Which?", options=("1 m", "2 m"), row={"id": 1, "correct_answer": "B"})
        >>> r = default_row(q, "<answer>B</answer>", "m", 0.5)
        >>> r["predicted_answer"], r["is_correct"], r["predicted_text"], r["parse_rule"]
        ('B', True, '2 m', 1)
    """
    parsed = parse_answer(response)
    gold = _gold(q)
    row = q.row
    out = {
        "id": row.get("id", q.id),
        "type_name": row.get("type_name"),
        "question": row.get("question"),
        "correct_answer": gold,
        "predicted_answer": parsed.letter,
        "is_correct": parsed.letter is not None and parsed.letter == gold,
        "raw_response": response,
        "frame_paths": [str(p) for p in q.frames],
        "scene_id": row.get("scene_id"),
        "trajectory_name": row.get("trajectory_name"),
        "type_id": row.get("type_id", row.get("type_name")),
        "dimension": row.get("dimension"),
        "delta_d_bucket": row.get("delta_d_bucket"),
        "is_trap": row.get("is_trap", row.get("trap")),
        "parse_rule": parsed.rule,
        "answer_text": _text_of(q, gold if len(gold) == 1 else None),
        "predicted_text": _text_of(q, parsed.letter),
        "model": model_name,
        "protocol_version": PROTOCOL_VERSION,
        "time_s": round(time_s, 6),
        "question_sha256": question_digest(row),
    }
    for key in ("base_id", "shuffle_rotation"):
        if key in row:
            out[key] = row[key]
    return out


def repair_tail(path: str | Path) -> None:
    """Make ``path`` end in a newline so appends stay valid JSON Lines.

    A last line without its newline is either a row cut short by a killed writer (not valid JSON:
    dropped, it is asked again) or a complete row whose newline alone is missing (an editor, another
    tool): that row is kept and the newline added, as :func:`read_results` already counts it.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "r.jsonl"
        >>> _ = p.write_text('{"id": 1}\\n{"id": 2}'); repair_tail(p); p.read_text()
        '{"id": 1}\\n{"id": 2}\\n'
        >>> _ = p.write_text('{"id": 1}\\n{"id": '); repair_tail(p); p.read_text()
        '{"id": 1}\\n'
    """
    path = Path(path)
    _refuse_link(path)
    if not path.is_file() or path.stat().st_size == 0:
        return
    with path.open("rb+") as f:
        f.seek(-1, os.SEEK_END)
        if f.read(1) == b"\n":
            return
        f.seek(0)
        data = f.read()
        cut = data.rfind(b"\n") + 1
        try:
            whole = isinstance(json.loads(data[cut:].decode("utf-8")), dict)
        except (UnicodeDecodeError, json.JSONDecodeError):
            whole = False
        if not whole:
            f.truncate(cut)
        else:
            f.seek(0, os.SEEK_END)
            f.write(b"\n")
        f.flush()
        os.fsync(f.fileno())


def read_results(path: str | Path) -> list[dict[str, Any]]:
    """Rows of a ``results.jsonl``; a partial last line (killed writer) is ignored.

    Raises:
        ValueError: a line that is not JSON, not an object, or has no ``id`` (naming file:line).

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "results.jsonl"
        >>> _ = p.write_text('{"id": 1}\\n[1, 2]\\n'); read_results(p)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: ...results.jsonl:2: a result row must be a JSON object with an 'id', got a list
    """
    path = Path(path)
    if not path.is_file():
        return []
    rows = []
    with path.open(encoding="utf-8", errors="replace") as f:
        lines = f.read().split("\n")
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except (json.JSONDecodeError, RecursionError) as err:
            if n == len(lines):  # unterminated last line: the batch in flight
                break
            why = err.msg if isinstance(err, json.JSONDecodeError) else "nested too deeply"
            raise ValueError(f"{path}:{n}: not valid JSON ({why})") from None
        if not isinstance(row, dict) or row.get("id") is None:
            got = f"a {type(row).__name__}" if not isinstance(row, dict) else "no 'id'"
            raise ValueError(f"{path}:{n}: a result row must be a JSON object with an 'id', got {got}")
        rows.append(row)
    return rows


def read_summary(path: str | Path) -> dict[str, Any] | None:
    """An existing ``summary.json`` (None when absent); one line naming the file when it is bad.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "summary.json"
        >>> _ = p.write_text('"total"'); read_summary(p)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: ...summary.json: expected a JSON object, got a str; delete it to rebuild it
    """
    path = Path(path)
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
        why = err.msg if isinstance(err, json.JSONDecodeError) else type(err).__name__
        raise ValueError(f"{path}: not valid JSON ({why}); delete it to rebuild it") from None
    if not isinstance(data, dict):
        raise ValueError(
            f"{path}: expected a JSON object, got a {type(data).__name__}; delete it to rebuild it"
        )
    return data


def result_files(out: str | Path, name: str = RESULTS_NAME) -> list[Path]:
    """``out/<name>`` and every ``out/shard_<i>/<name>`` that exists."""
    out = Path(out)
    return [p for p in [out / name, *_shard_files(out, name)] if p.is_file()]


def _shard_files(out: Path, name: str) -> list[Path]:
    """``out/shard_<i>/<name>`` in rank order (a ``shard_x`` folder is no shard)."""
    shards = [p for p in out.glob(f"shard_*/{name}") if _SHARD.fullmatch(p.parent.name)]
    return sorted(shards, key=lambda p: int(p.parent.name.split("_")[1]))


def done_ids(
    out: str | Path,
    name: str = RESULTS_NAME,
    expect: dict[str, Any] | None = None,
    defaults: dict[str, Any] | None = None,
    digests: Mapping[str, str] | None = None,
) -> set[str]:
    """Ids already answered in any result file under ``out`` (for resuming).

    Args:
        expect: fields every existing row must match (e.g. ``{"model": …, "frame_set": …}``), so that
            a resumed run never mixes two models, frame sets, frames modes or protocols in one
            results folder.
        defaults: the value a row without a key of ``expect`` is taken to have (rows written before
            the field existed); without a default such a row is not checked on that key.
        digests: ``{str(id): question_digest(row)}`` of the questions asked now: a row whose
            recorded ``question_sha256`` differs answered another question under that id (the
            questions file changed) and is not done; it is asked again, and the new row wins.

    Raises:
        ValueError: an existing row disagrees with ``expect``.
    """
    ids = set()
    for p in result_files(out, name):
        for r in read_results(p):
            for key, val in (expect or {}).items():
                have = r.get(key, (defaults or {}).get(key, val))
                if have != val:
                    raise ValueError(
                        f"{p} holds results with {key}={have!r}, but this run has {key}={val!r}; "
                        "use another output folder, or pass --force-new to start over in a fresh one"
                    )
            if r.get("error"):  # a failed row (the model never answered) is asked again
                continue
            asked = r.get("question_sha256")  # None: written before rows recorded it
            if digests is not None and asked is not None and digests.get(str(r["id"])) != asked:
                ids.discard(str(r["id"]))  # stale: the question changed under its id
                continue
            ids.add(str(r["id"]))
    return ids


def latest_rows(rows: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per ``str(id)``, the last one written winning (a retried failed row replaces it).

    Keeps the order of each id's first appearance.

    Example:
        >>> latest_rows([{"id": 1, "error": "HTTP 503"}, {"id": 2}, {"id": 1}])
        [{'id': 1}, {'id': 2}]
    """
    out: dict[str, dict[str, Any]] = {}
    for r in rows:
        out[str(r["id"])] = dict(r)
    return list(out.values())


def merge_results(out: str | Path, name: str = RESULTS_NAME) -> list[dict[str, Any]]:
    """Merge ``out/<name>`` and ``out/shard_<i>/<name>`` into ``out/<name>``.

    De-duplicates by ``str(id)`` (a later shard wins, evaluation.md §4.1) and sorts by ``str(id)``.
    The merged file is written atomically (:func:`dyn3d.io.atomic.atomic_write_text`).

    Returns:
        the merged rows.
    """
    out = Path(out)
    files = [out / name, *_shard_files(out, name)]
    _refuse_link(out / name)
    merged: dict[str, dict[str, Any]] = {}
    for p in files:
        for r in read_results(p):
            merged[str(r["id"])] = r
    rows = [merged[k] for k in sorted(merged)]
    write_jsonl(out / name, rows, allow_nan=True)  # rows as run_queries appended them
    return rows


def write_summary(summary: Mapping[str, Any], out: str | Path, tables: str) -> list[Path]:
    """Write ``out/summary.json`` (indent 2) and ``out/tables.md`` atomically; returns both paths.

    Example:
        >>> import tempfile
        >>> paths = write_summary({"total": 0}, tempfile.mkdtemp(), "# empty\\n")
        >>> [p.name for p in paths], paths[0].read_text()
        (['summary.json', 'tables.md'], '{\\n  "total": 0\\n}\\n')
    """
    out = Path(out)
    # allow_nan: a summary with a NaN protocol value is written as before rather than refused
    return [
        atomic_write_text(out / "summary.json", json_text(summary, indent=2, allow_nan=True)),
        atomic_write_text(out / "tables.md", tables),
    ]
