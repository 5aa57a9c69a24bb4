"""Names that become paths: one component each, and every resolved path inside its root.

dyn3d's inputs come from other people: a questions file shared with a benchmark names the scene and
the video of every question, a build names its scenes after their folders, a review sheet is named
after a question type. Every such name passes :func:`safe_component` before it is joined to a
path, and every path built from them passes :func:`resolve_inside`, so that a crafted row
(``scene_id: ../../secret``) can neither read nor write outside the roots it was given.

Example:
    >>> safe_component("0a5c013435", source="questions.jsonl", field="scene_id", line=3)
    '0a5c013435'
    >>> safe_component("../../secret", source="questions.jsonl", field="scene_id", line=3)
    Traceback (most recent call last):
    ...
    dyn3d.io.paths.UnsafePathError: questions.jsonl: line 3: field 'scene_id' = '../../secret': not a safe path component (letters, digits, '.', '_', '-'; not starting with '.' or '-'; no '/', '\\', '..', NUL)
"""

from __future__ import annotations

import os
import re
from pathlib import Path

__all__ = ["UnsafePathError", "SAFE_COMPONENT", "safe_component", "resolve_inside"]

#: One path component: letters, digits, ``.``, ``_``, ``-``; not starting with ``.`` (no ``..``,
#: no hidden files) or ``-`` (never read as an option). ScanNet++ ids (``0a5c013435``), embedded
#: rooms (``synth_00003``), trajectories (``fast``, ``rig_0``), frame sets and type ids fit.
SAFE_COMPONENT = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]{0,254}")

_RULE = "letters, digits, '.', '_', '-'; not starting with '.' or '-'; no '/', '\\', '..', NUL"


class UnsafePathError(ValueError):
    """A name read from a file or the command line would leave its root as a path."""


def _where(source: str, field: str, line: int | None) -> str:
    at = f"{source}: line {line}" if line is not None else source
    return f"{at}: field {field!r}"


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
    field: str,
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
