"""Captures as scene folders of a build: the ``capture.json`` a build reads, its digest, the dispatch.

``dyn3d bench build --captures DIR... --metres-per-unit X`` writes, per capture, a small folder
``OUT/captures/<scene_id>/capture.json`` naming the capture folder and the options (scale, up,
floor): the user's inputs, not derived values. The build treats that folder like a scene folder, so
resume, shards, rebuild detection and ``--scenes OUT/captures`` work as for ScanNet++ scenes; the
capture itself is read where it is (nothing is copied) and its files' content is part of the
rebuild digest (:func:`capture_inputs_digest`).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from dyn3d.io.atomic import atomic_write_text
from dyn3d.io.paths import safe_component
from dyn3d.scenes.captures.scene import (
    CaptureOptions,
    CaptureScene,
    capture_input_files,
    detect_layout,
    load_capture,
)
from dyn3d.scenes.scannetpp.files import SceneFormatError, read_json

__all__ = [
    "CAPTURE_SPEC",
    "capture_inputs_digest",
    "discover_captures",
    "is_capture_spec",
    "load_any_scene",
    "load_capture_spec",
    "write_capture_spec",
]

#: The file that makes a folder a capture scene of a build.
CAPTURE_SPEC = "capture.json"
_FORMAT = "dyn3d-capture"


def is_capture_spec(folder: str | Path) -> bool:
    return (Path(folder) / CAPTURE_SPEC).is_file()


def _looks_like_capture(p: Path) -> bool:
    """A capture folder, or one with the markers of several layouts (kept, so that it fails alone
    with the reader's message instead of stopping the whole command)."""
    try:
        return detect_layout(p) is not None
    except SceneFormatError:
        return True


def discover_captures(paths: Iterable[str | Path]) -> list[Path]:
    """Capture folders from paths that are captures or folders of captures (sorted by name).

    Raises:
        ValueError: a path is missing, holds no capture, or two captures share a folder name.
    """
    found: dict[str, Path] = {}
    for raw in paths:
        p = Path(raw)
        if not p.is_dir():
            raise ValueError(f"--captures: {p} is not a directory")
        cands = [p] if _looks_like_capture(p) else sorted(c for c in p.iterdir() if c.is_dir() and _looks_like_capture(c))
        if not cands:
            raise ValueError(f"--captures: {p} is neither a capture (INRIA, nerfstudio or gsplat output) nor a folder of captures")
        for c in cands:
            safe_component(c.name, source=f"--captures {p}", field="scene id")
            if c.name in found and found[c.name].resolve() != c.resolve():
                raise ValueError(f"--captures: scene id {c.name!r} appears twice ({found[c.name]} and {c})")
            found[c.name] = c
    return [found[k] for k in sorted(found)]


def write_capture_spec(capture: str | Path, parent: str | Path, options: CaptureOptions) -> Path:
    """Write ``parent/<capture name>/capture.json`` and return that folder (a scene folder of a build)."""
    capture = Path(capture).resolve()
    folder = Path(parent) / capture.name
    try:
        layout = detect_layout(capture)
    except SceneFormatError:
        layout = None  # several layouts' markers: the build reports the reader's one-line error
    spec = {"format": _FORMAT, "version": 1, "source": str(capture), "layout": layout,
            "options": options.as_dict()}
    atomic_write_text(folder / CAPTURE_SPEC, json.dumps(spec, indent=1) + "\n")
    return folder


def _spec(folder: Path) -> tuple[Path, CaptureOptions]:
    path = folder / CAPTURE_SPEC
    d = read_json(path)
    if not isinstance(d, dict) or d.get("format") != _FORMAT or not isinstance(d.get("source"), str):
        raise SceneFormatError(f"{path}: not a dyn3d capture spec (format {d.get('format') if isinstance(d, dict) else d!r})")
    try:
        opts = CaptureOptions.from_dict(d.get("options") or {})
    except (ValueError, TypeError, IndexError) as exc:
        raise SceneFormatError(f"{path}: field 'options': {exc}") from None
    return Path(d["source"]), opts


def load_capture_spec(folder: str | Path) -> CaptureScene:
    """The :class:`CaptureScene` a ``capture.json`` folder names (scene id = the folder's name)."""
    folder = Path(folder)
    source, opts = _spec(folder)
    return load_capture(source, opts, scene_id=folder.name)


def load_any_scene(folder: str | Path, **kwargs: Any) -> Any:
    """A capture spec folder -> :func:`load_capture_spec`; anything else -> :func:`dyn3d.scenes.load_scene`."""
    if is_capture_spec(folder):
        return load_capture_spec(folder)
    from dyn3d.scenes.scannetpp import load_scene

    return load_scene(folder, **kwargs)


def capture_inputs_digest(folder: str | Path) -> str:
    """SHA-256 (16 hex digits) of ``capture.json`` and the content of every file the capture reads.

    A capture that no longer reads yields the digest of the spec alone, so the build rebuilds it and
    reports the reader's error.
    """
    folder = Path(folder)
    h = hashlib.sha256((folder / CAPTURE_SPEC).read_bytes())
    source, _ = _spec(folder)
    try:
        files = capture_input_files(source)
    except (ValueError, OSError):
        return h.hexdigest()[:16]
    for f in sorted(files):
        h.update(str(f.relative_to(source) if f.is_relative_to(source) else f).encode() + b"\0")
        with f.open("rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()[:16]
