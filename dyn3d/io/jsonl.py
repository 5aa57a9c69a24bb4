"""JSON Lines files: the row format of questions, results, training rows and VSI-Bench data.

Every reader in dyn3d goes through :func:`iter_jsonl`, so a bad file fails the same way wherever it
is read: a ``ValueError`` naming the file and the line.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["iter_jsonl", "read_jsonl"]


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
