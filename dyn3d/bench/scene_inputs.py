"""The scenes a build reads: finding them, opening one, and the digest of its inputs.

This is the build's one seam for scene sources. :func:`discover_scenes` turns ``--scenes`` paths into
scene directories, :func:`open_scene` loads one (a ScanNet++ layout with a splatfacto run, or an
embedded room of :func:`dyn3d.scenes.make_room`) and says which resolution defaults apply, and
:func:`scene_inputs_digest` hashes the files whose change rebuilds it. A new scene source plugs in
here; the rest of the build sees only the :class:`~dyn3d.scenes.Scene` it returns.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from dyn3d.io.paths import safe_component

__all__ = [
    "SCENE_INPUT_FILES",
    "SYNTHETIC_MARKER",
    "discover_scenes",
    "is_embedded",
    "is_scene_dir",
    "open_scene",
    "scene_inputs_digest",
]

#: The file that marks an embedded room (its resolution and flow-pass defaults are the embedded ones).
SYNTHETIC_MARKER = "synthetic_room.json"


def is_scene_dir(p: Path) -> bool:
    """Whether ``p`` is a scene directory: it holds ``scans/segments_anno.json``, or the
    ``capture.json`` of a Gaussian-splatting capture (:mod:`dyn3d.scenes.captures`)."""
    from dyn3d.scenes.captures.source import is_capture_spec

    return (p / "scans" / "segments_anno.json").is_file() or is_capture_spec(p)


def is_embedded(scene_dir: str | Path) -> bool:
    """Whether ``scene_dir`` is an embedded room (:data:`SYNTHETIC_MARKER`)."""
    return (Path(scene_dir) / SYNTHETIC_MARKER).is_file()


def open_scene(scene_dir: str | Path) -> tuple[Any, bool]:
    """Load one scene: ``(scene, embedded)``, a :class:`~dyn3d.scenes.Scene` and whether the
    embedded defaults (resolution, flow pass) apply."""
    from dyn3d.scenes import load_scene
    from dyn3d.scenes.captures.source import is_capture_spec, load_capture_spec

    if is_capture_spec(scene_dir):  # a capture: read where it lies, at the capture's own resolution defaults
        return load_capture_spec(scene_dir), False
    return load_scene(Path(scene_dir)), is_embedded(scene_dir)


def discover_scenes(paths: Iterable[str | Path]) -> list[Path]:
    """Scene directories from paths that are scenes or folders of scenes, sorted by name.

    Raises:
        ValueError: a path does not exist, holds no scene, or two scenes share a name.
    """
    found: dict[str, Path] = {}
    for raw in paths:
        p = Path(raw)
        if not p.is_dir():
            raise ValueError(f"--scenes: {p} is not a directory")
        cands = [p] if is_scene_dir(p) else sorted(c for c in p.iterdir() if c.is_dir() and is_scene_dir(c))
        if not cands:
            raise ValueError(f"--scenes: {p} is neither a scene (scans/segments_anno.json, or a capture's "
                             "capture.json) nor a folder of scenes")
        for c in cands:
            # the folder name is the scene id, a path component of every output
            safe_component(c.name, source=f"--scenes {p}", field="scene id")
            if c.name in found and found[c.name].resolve() != c.resolve():
                raise ValueError(f"--scenes: scene id {c.name!r} appears twice ({found[c.name]} and {c})")
            found[c.name] = c
    return [found[k] for k in sorted(found)]


#: The files of a scene whose content a build depends on (besides its splatfacto run); a change in
#: any of them rebuilds the scene on the next run.
SCENE_INPUT_FILES: tuple[str, ...] = (
    "scans/mesh_aligned_0.05.ply", "scans/segments.json", "scans/segments_anno.json",
    "dslr/nerfstudio/transforms.json", "dslr/nerfstudio/transforms_undistorted.json", "dslr/train_test_lists.json",
)


def scene_inputs_digest(scene_dir: str | Path) -> str:
    """SHA-256 (16 hex digits) of the content of a scene's inputs: :data:`SCENE_INPUT_FILES` and every
    file of its splatfacto run (splat PLY, ``dataparser_transforms.json``, config, checkpoints).

    Content, not mtimes: copying a scene keeps its digest, and an edit that keeps the size and the
    time stamp still changes it.

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     a = scene_inputs_digest(tmp)
        ...     _ = (Path(tmp) / "scans").mkdir(), (Path(tmp) / "scans" / "segments.json").write_text("{}")
        ...     a != scene_inputs_digest(tmp)
        True
    """
    from dyn3d.scenes.captures.source import capture_inputs_digest, is_capture_spec
    from dyn3d.scenes.scannetpp.files import find_splatfacto_run

    root = Path(scene_dir)
    if is_capture_spec(root):  # capture.json and every file its reader reads
        return capture_inputs_digest(root)
    files = [root / rel for rel in SCENE_INPUT_FILES if (root / rel).is_file()]
    run = find_splatfacto_run(root)
    if run is not None:
        files += sorted(p for p in run.rglob("*") if p.is_file())
    h = hashlib.sha256()
    for f in files:
        h.update(f.relative_to(root).as_posix().encode() + b"\0")
        with f.open("rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
        h.update(b"\0")
    return h.hexdigest()[:16]

