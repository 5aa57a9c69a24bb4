"""Atomic writes: a file is either its old content or its complete new content, never half of one.

Every writer in dyn3d that replaces a file (metadata, questions, summaries, poses, reports) goes
through :func:`atomic_write_bytes`: the bytes go to a temporary file in the same folder, are
flushed and fsync'ed, and the temporary file is renamed over the target with :func:`os.replace`
(atomic on POSIX and Windows for paths on one file system). A crash leaves at worst a stray
``.NAME.*.tmp`` file beside the target, never a truncated target.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["atomic_write_bytes", "atomic_write_text", "atomic_write_json", "json_text"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically, creating parent folders; returns the path.

    Example:
        >>> import tempfile, pathlib
        >>> p = atomic_write_bytes(pathlib.Path(tempfile.mkdtemp()) / "a" / "x.bin", b"hi")
        >>> p.read_bytes()
        b'hi'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp creates 0600; give the file the mode a plain open() would (0666 less the umask),
        # so outputs stay readable by a cluster group as before.
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def json_text(obj: Any, *, indent: int | None = 1, allow_nan: bool = False) -> str:
    """The JSON text dyn3d writes: insertion-ordered keys, ``indent`` (1 by default), a final newline.

    Same object, same bytes. NaN and infinities are refused by default (they are not JSON).

    Example:
        >>> json_text({"a": [1, 2]}, indent=None)
        '{"a": [1, 2]}\\n'
    """
    return json.dumps(obj, indent=indent, allow_nan=allow_nan, ensure_ascii=False) + "\n"


def atomic_write_json(
    path: str | os.PathLike, obj: Any, *, indent: int | None = 1, allow_nan: bool = False
) -> Path:
    """Write ``obj`` as JSON (:func:`json_text`) to ``path`` atomically; returns the path."""
    return atomic_write_text(path, json_text(obj, indent=indent, allow_nan=allow_nan))
