"""JSON Lines files: the row format of questions, results, training rows and VSI-Bench data.

Every reader in dyn3d goes through :func:`iter_jsonl`, so a bad file fails the same way wherever it
is read: a ``ValueError`` naming the file and the line. Every writer goes through
:func:`jsonl_text`, one encoding for all: one object per line, UTF-8 text kept (no ASCII escapes),
NaN and infinities refused unless the caller allows them (they are not JSON, and ``datasets`` /
pandas readers reject them). :func:`write_jsonl` replaces a whole file atomically (results, exports:
a reader never sees half a file); :func:`append_jsonl` adds rows to a log and makes them durable
(an evaluation's results as they come, a training log).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import IO, Any

__all__ = ["append_jsonl", "iter_jsonl", "jsonl_text", "read_jsonl", "write_jsonl"]


def iter_jsonl(path: str | Path, *, what: str = "file") -> Iterator[tuple[int, dict[str, Any]]]:
    """Yield ``(line_number, row)`` for each non-blank line of a JSON Lines file.

    Args:
        path: the file.
        what: how the file is named in the missing-file error (``"questions file"``, ...).

    Raises:
        ValueError: the file does not exist, a line is not valid JSON, or a line is not an object.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "rows.jsonl"
        >>> _ = p.write_text('{"id": 1}\\n\\n{"id": 2}\\n')
        >>> list(iter_jsonl(p))
        [(1, {'id': 1}), (3, {'id': 2})]
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{what} {path} does not exist")
    with path.open(encoding="utf-8") as fh:
        for n, line in enumerate(fh, 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError as err:
                raise ValueError(f"{path}:{n}: not valid JSON ({err.msg})") from err
            if not isinstance(row, dict):
                raise ValueError(f"{path}:{n}: expected a JSON object, got {type(row).__name__}")
            yield n, row


def read_jsonl(path: str | Path, *, what: str = "file") -> list[dict[str, Any]]:
    """All rows of a JSON Lines file (blank lines skipped); errors as :func:`iter_jsonl`.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "rows.jsonl"
        >>> _ = p.write_text('{"id": 1}\\n')
        >>> read_jsonl(p)
        [{'id': 1}]
    """
    return [row for _, row in iter_jsonl(path, what=what)]


def jsonl_text(rows: Iterable[Mapping[str, Any]], *, allow_nan: bool = False) -> str:
    """``rows`` as JSON Lines text: one object per line, each ending in ``\\n``, UTF-8 kept.

    Raises:
        ValueError: a NaN or infinite float while ``allow_nan`` is False, or a row that is no mapping.

    Example:
        >>> jsonl_text([{"id": "a", "q": "é"}, {"id": 2}])
        '{"id": "a", "q": "é"}\\n{"id": 2}\\n'
        >>> jsonl_text([{"x": float("nan")}])
        Traceback (most recent call last):
        ...
        ValueError: jsonl row 0: Out of range float values are not JSON compliant...
    """
    lines = []
    for i, row in enumerate(rows):
        if not isinstance(row, Mapping):
            raise ValueError(f"jsonl row {i}: expected a mapping, got {type(row).__name__}")
        try:
            lines.append(json.dumps(row, ensure_ascii=False, allow_nan=allow_nan) + "\n")
        except ValueError as err:
            raise ValueError(f"jsonl row {i}: {err}") from None
    return "".join(lines)


def write_jsonl(path: str | Path, rows: Iterable[Mapping[str, Any]], *, allow_nan: bool = False) -> Path:
    """Replace ``path`` with ``rows`` atomically (:func:`dyn3d.io.atomic.atomic_write_text`): a crash
    leaves the old file or the new one, never a mix. Parent folders are created.

    Example:
        >>> import tempfile, pathlib
        >>> p = write_jsonl(pathlib.Path(tempfile.mkdtemp()) / "out" / "rows.jsonl", [{"id": 1}])
        >>> read_jsonl(p)
        [{'id': 1}]
    """
    from dyn3d.io.atomic import atomic_write_text

    return atomic_write_text(path, jsonl_text(rows, allow_nan=allow_nan))


def append_jsonl(
    file: str | Path | IO[str], rows: Iterable[Mapping[str, Any]], *, allow_nan: bool = False, sync: bool = True
) -> int:
    """Append ``rows`` to a JSON Lines log and return how many were written.

    ``file`` is a path (opened in append mode for this call) or a text file the caller keeps open
    (a loop that appends batch after batch). The rows are encoded first, so a bad row writes nothing;
    with ``sync`` they are flushed and ``fsync``-ed, so a killed process loses no row this call
    returned for.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "log.jsonl"
        >>> append_jsonl(p, [{"step": 1}]), append_jsonl(p, [{"step": 2}])
        (1, 1)
        >>> [r["step"] for r in read_jsonl(p)]
        [1, 2]
    """
    rows = list(rows)
    text = jsonl_text(rows, allow_nan=allow_nan)
    if isinstance(file, str | os.PathLike):
        with open(file, "a", encoding="utf-8") as fh:
            return append_jsonl(fh, rows, allow_nan=allow_nan, sync=sync)
    file.write(text)
    if sync:
        file.flush()
        os.fsync(file.fileno())
    return len(rows)
