"""The files of a ScanNet++ scene folder, the error a malformed one raises, and their JSON readers."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "MESH_FILE",
    "SEGMENTS_ANNO_FILE",
    "TRANSFORMS_FILE",
    "TRANSFORMS_UNDISTORTED_FILE",
    "SceneFormatError",
    "find_splatfacto_run",
    "float_array",
    "read_json",
]

MESH_FILE = "scans/mesh_aligned_0.05.ply"
SEGMENTS_ANNO_FILE = "scans/segments_anno.json"
TRANSFORMS_FILE = "dslr/nerfstudio/transforms.json"
TRANSFORMS_UNDISTORTED_FILE = "dslr/nerfstudio/transforms_undistorted.json"


class SceneFormatError(ValueError):
    """A scene file is missing or malformed; the message names the file, field and value."""


def read_json(path: Path) -> Any:
    """The parsed JSON of ``path``; a missing or unparsable file raises :class:`SceneFormatError`."""
    if not path.is_file():
        raise SceneFormatError(f"{path}: file not found")
    try:
        with path.open("r", encoding="utf-8") as fh:
            return json.load(fh)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SceneFormatError(f"{path}: not valid JSON ({exc})") from exc


def float_array(value: Any, n: int) -> np.ndarray | None:
    """``value`` as a float64 ``[n]`` array, or None when it is not ``n`` numbers.

    Example:
        >>> float_array([[1, 2], [3, 4]], 4).tolist(), float_array("x", 4), float_array(["1", 2, 3, 4], 4)
        ([1.0, 2.0, 3.0, 4.0], None, None)
    """
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):  # ragged nesting
        return None
    if raw.dtype.kind not in "iuf":  # strings such as "1.0" or booleans are not numbers here
        return None
    arr = raw.astype(np.float64).reshape(-1)
    return arr if arr.shape == (n,) else None


def find_splatfacto_run(scene_dir: str | Path) -> Path | None:
    """Locate the splatfacto run of a scene: a folder holding ``dataparser_transforms.json``.

    Looked up, first match wins: ``<scene>/splatfacto/``, then the lexicographically last (newest
    timestamp) ``<scene>/outputs/*/splatfacto/*/`` (nerfstudio's layout).
    """
    root = Path(scene_dir)
    direct = root / "splatfacto"
    if (direct / "dataparser_transforms.json").is_file():
        return direct
    runs = sorted(p.parent for p in root.glob("outputs/*/splatfacto/*/dataparser_transforms.json"))
    return runs[-1] if runs else None
