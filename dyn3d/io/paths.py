"""Names that become paths: one component each, and every resolved path inside its root.

dyn3d's inputs come from other people: a questions file shared with a benchmark names the scene and
the video of every question, a build names its scenes after their folders, a review sheet is named
after a question type. Every such name passes :func:`safe_component` before it is joined to a
path, and every path built from them passes :func:`resolve_inside`, so that a crafted row
(``scene_id: ../../secret``) can neither read nor write outside the roots it was given.

Files are checked like names: a frame, a metadata file or a result file that dyn3d opens from a
data root or an output folder goes through :func:`resolve_inside` (a symbolic link may point
elsewhere *inside* the root, never outside it) or :func:`open_inside`; a file dyn3d creates or
truncates in place (the lock) is opened with :func:`open_no_follow`, which refuses any link.

Example:
    >>> safe_component("0a5c013435", source="questions.jsonl", field="scene_id", line=3)
    '0a5c013435'
    >>> safe_component("../../secret", source="questions.jsonl", field="scene_id", line=3)
    Traceback (most recent call last):
    ...
    dyn3d.io.paths.UnsafePathError: questions.jsonl: line 3: field 'scene_id' = '../../secret': not a safe path component (letters, digits, '.', '_', '-'; not starting with '.' or '-'; no '/', '\\', '..', NUL)
"""

from __future__ import annotations

import errno
import os
import re
from pathlib import Path
from typing import IO, Any

__all__ = [
    "UnsafePathError",
    "SAFE_COMPONENT",
    "safe_component",
    "resolve_inside",
    "open_inside",
    "open_no_follow",
]

#: One path component: letters, digits, ``.``, ``_``, ``-``; not starting with ``.`` (no ``..``,
#: no hidden files) or ``-`` (never read as an option). ScanNet++ ids (``0a5c013435``), embedded
#: rooms (``synth_00003``), trajectories (``fast``, ``rig_0``), frame sets and type ids fit.
SAFE_COMPONENT = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]{0,254}")

_RULE = "letters, digits, '.', '_', '-'; not starting with '.' or '-'; no '/', '\\', '..', NUL"


class UnsafePathError(ValueError):
    """A name read from a file or the command line would leave its root as a path."""


def _where(source: str, field: str | None, line: int | None) -> str:
    at = f"{source}: line {line}" if line is not None else source
    return f"{at}: field {field!r}" if field is not None else at


def safe_component(name: object, *, source: str, field: str, line: int | None = None) -> str:
    """``name`` as a string when it is one safe path component, else :class:`UnsafePathError`.

    Args:
        name: the value read (a string; an int id such as ``42`` is accepted as ``"42"``).
        source: the file (or ``--option``) it came from, named in the error.
        field: the field it came from, named in the error.
        line: the line of ``source``, when it has lines.

    Example:
        >>> safe_component("rig_0", source="cli", field="trajectory")
        'rig_0'
    """
    if isinstance(name, bool) or not isinstance(name, str | int):
        raise UnsafePathError(f"{_where(source, field, line)} = {name!r}: expected a string")
    text = str(name)
    if not SAFE_COMPONENT.fullmatch(text) or text in (".", ".."):
        raise UnsafePathError(f"{_where(source, field, line)} = {text!r}: not a safe path component ({_RULE})")
    return text


def resolve_inside(
    root: str | os.PathLike[str],
    *parts: str | os.PathLike[str],
    source: str,
    field: str | None = None,
    line: int | None = None,
) -> Path:
    """``root / parts...`` after checking, with symbolic links resolved, that it stays in ``root``.

    The returned path is the joined (unresolved) one, so messages and rows keep the user's spelling;
    only the check uses the resolved paths. A symbolic link inside ``root`` that points outside it
    is refused like ``..``.

    Example:
        >>> import tempfile
        >>> root = tempfile.mkdtemp()
        >>> resolve_inside(root, "scene", "video_fast", source="q.jsonl", field="scene_id").name
        'video_fast'
        >>> resolve_inside(root, "..", "x", source="q.jsonl", field="scene_id")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        dyn3d.io.paths.UnsafePathError: q.jsonl: field 'scene_id': path ... leaves its root ...
    """
    base = Path(root)
    joined = base.joinpath(*parts)
    real_root = base.resolve()
    real = joined.resolve()
    if real != real_root and not real.is_relative_to(real_root):
        raise UnsafePathError(
            f"{_where(source, field, line)}: path {joined} leaves its root {base} (resolves to {real})"
        )
    return joined


def open_inside(
    root: str | os.PathLike[str],
    path: str | os.PathLike[str],
    mode: str = "rb",
    *,
    source: str,
    field: str | None = None,
) -> IO[Any]:
    """Open ``path`` for reading after :func:`resolve_inside` checked it against ``root``.

    The file opened is the resolved one, with ``O_NOFOLLOW``: a link swapped in between the check
    and the open is refused rather than followed.

    Args:
        root: the data root or output folder the file must stay in.
        path: the file (absolute, or relative to ``root``).
        mode: ``"rb"`` or ``"r"`` (UTF-8 text).
        source: where the path came from (named in the error).

    Raises:
        UnsafePathError: ``path`` resolves outside ``root``.

    Example:
        >>> import tempfile, pathlib
        >>> root = pathlib.Path(tempfile.mkdtemp())
        >>> _ = (root / "a.txt").write_text("hi")
        >>> with open_inside(root, "a.txt", "r", source="test") as f:
        ...     f.read()
        'hi'
    """
    if mode not in ("rb", "r"):
        raise ValueError(f"open_inside: mode must be 'rb' or 'r', got {mode!r}")
    checked = resolve_inside(root, path, source=source, field=field)
    fd = open_no_follow(checked.resolve(), os.O_RDONLY, source=source)
    return os.fdopen(fd, mode, **({"encoding": "utf-8"} if mode == "r" else {}))


def open_no_follow(
    path: str | os.PathLike[str], flags: int, mode: int = 0o644, *, source: str
) -> int:
    """``os.open(path, flags | O_NOFOLLOW)``: a descriptor, never one through a symbolic link.

    For files dyn3d creates or rewrites in place (the lock of an output folder): a planted link
    there would make dyn3d truncate whatever it points to.

    Raises:
        UnsafePathError: ``path`` is a symbolic link (naming it and its target).

    Example:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> (d / "link").symlink_to(d / "target")
        >>> open_no_follow(d / "link", os.O_RDWR | os.O_CREAT, source="lock")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        dyn3d.io.paths.UnsafePathError: lock: .../link is a symbolic link (to .../target); dyn3d never opens a file through one here: remove it
    """
    try:
        return os.open(path, flags | getattr(os, "O_NOFOLLOW", 0), mode)
    except OSError as err:
        if err.errno != errno.ELOOP and not (err.errno == errno.EEXIST and os.path.islink(path)):
            raise
        raise UnsafePathError(
            f"{source}: {path} is a symbolic link (to {os.readlink(path)}); dyn3d never opens a "
            "file through one here: remove it"
        ) from None
