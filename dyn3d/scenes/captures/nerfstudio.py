"""A nerfstudio splatfacto export: ``splat.ply`` beside ``transforms.json`` and ``dataparser_transforms.json``.

* ``transforms.json``: nerfstudio's camera file (OpenGL camera-to-world ``frames[].transform_matrix``,
  top-level ``fl_x, fl_y, cx, cy, w, h``), read with the ScanNet++ reader's functions. When it has an
  ``applied_transform`` (``ns-process-data`` records the axis swap it applied to COLMAP's poses),
  the frames are moved back by its inverse (and ``applied_scale``, when present, divided out), so the
  capture units are those of the frame ``dataparser_transforms.json`` maps from.
* ``dataparser_transforms.json``: ``p_ns = scale · (transform · p)``, the capture-to-splat map.
* ``splat.ply``: the exported Gaussians in the normalised frame (or the single ``*.ply``);
  ``config.yml``, when present, gives ``sh_degree``, ``rasterize_mode`` and the background.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from dyn3d.io.ply import read_gaussian_ply
from dyn3d.scenes.captures.raw import (
    RawCapture,
    check_sh_degree,
    ply_property_names,
    sorted_by_name,
)
from dyn3d.scenes.captures.similarity import apply_to_poses
from dyn3d.scenes.scannetpp.capture import parse_frames, parse_intrinsics
from dyn3d.scenes.scannetpp.files import SceneFormatError, float_array, read_json

__all__ = ["is_nerfstudio", "nerfstudio_input_files", "read_nerfstudio"]


def is_nerfstudio(root: Path) -> bool:
    """True when ``root`` holds a splatfacto export (``dataparser_transforms.json`` or ``splat.ply``)."""
    return (root / "dataparser_transforms.json").is_file() or (root / "splat.ply").is_file()


def _splat_path(root: Path) -> Path:
    if (root / "splat.ply").is_file():
        return root / "splat.ply"
    plys = sorted(root.glob("*.ply"))
    if len(plys) != 1:
        raise SceneFormatError(f"{root}: expected splat.ply or exactly one *.ply, found {[p.name for p in plys]}")
    return plys[0]


def nerfstudio_input_files(root: Path) -> list[Path]:
    """The files a splatfacto export is read from (those that exist), without reading them."""
    files = [p for p in (root / "transforms.json", root / "dataparser_transforms.json") if p.is_file()]
    try:
        files.append(_splat_path(root))
    except SceneFormatError:
        pass
    return files + ([root / "config.yml"] if (root / "config.yml").is_file() else [])


def _frames_to_orig(path: Path, data: dict) -> np.ndarray | None:
    """The similarity from the frames' world back to the dataparser's input frame, or None."""
    if "applied_transform" not in data and "applied_scale" not in data:
        return None
    M = np.eye(4)
    if "applied_transform" in data:
        a = float_array(data["applied_transform"], 12)
        if a is None or not np.isfinite(a).all():
            raise SceneFormatError(f"{path}: field 'applied_transform' must be 3x4 numbers, got {data['applied_transform']!r}")
        M[:3, :] = a.reshape(3, 4)
    scale = data.get("applied_scale", 1.0)
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not np.isfinite(scale) or scale <= 0:
        raise SceneFormatError(f"{path}: field 'applied_scale' must be a positive number, got {scale!r}")
    M[:3, :] *= float(scale)
    return np.linalg.inv(M)


def read_nerfstudio(root: Path) -> RawCapture:
    """Read a splatfacto export folder.

    Raises:
        SceneFormatError: a missing ``transforms.json`` / ``dataparser_transforms.json`` / PLY, malformed
            frames or intrinsics, non-finite values, or a PLY whose SH degree differs from config.yml's.
    """
    from dyn3d.render.nerfstudio import read_dataparser_transforms, read_splatfacto_settings

    tf_path, dp_path = root / "transforms.json", root / "dataparser_transforms.json"
    for p, what in ((tf_path, "the cameras"), (dp_path, "the capture-to-splat transform")):
        if not p.is_file():
            raise SceneFormatError(f"{p}: file not found (a nerfstudio export needs {what})")
    data = read_json(tf_path)
    intr = parse_intrinsics(tf_path, data)
    skipped: Counter = Counter()
    details: list[str] = []
    c2w, names = parse_frames(tf_path, data, skipped=skipped, details=details, include_test_frames=False)
    back = _frames_to_orig(tf_path, data)
    if back is not None:
        c2w = apply_to_poses(back, c2w)
    c2w, names = sorted_by_name(c2w, names)
    try:
        w2n = read_dataparser_transforms(dp_path)
    except ValueError as exc:
        raise SceneFormatError(str(exc)) from None
    ply_path = _splat_path(root)
    try:
        ply = read_gaussian_ply(ply_path)
    except ValueError as exc:
        raise SceneFormatError(str(exc)) from None
    cfg_path = root / "config.yml"
    mode, bg, declared = "classic", None, None
    notes = [f"{tf_path}: {n} frame(s) skipped ({dict(skipped)})" for n in [sum(skipped.values())] if n]
    if cfg_path.is_file():
        try:
            st = read_splatfacto_settings(cfg_path)
        except ValueError as exc:
            raise SceneFormatError(str(exc)) from None
        mode, bg, declared = st.rasterize_mode, st.background_rgb, st.sh_degree
    else:
        notes.append(f"{cfg_path}: not found; SH degree not checked, classic rasterisation, black background")
    check_sh_degree(ply_path, ply.sh_degree, declared, "config.yml (pipeline.model.sh_degree)",
                    rgb="f_dc_0" not in ply_property_names(ply_path))
    if back is not None:
        notes.append(f"{tf_path}: frames moved back by applied_transform / applied_scale")
    files = nerfstudio_input_files(root)
    return RawCapture("nerfstudio", root, c2w, names, intr, ply, w2n, mode, bg, declared, files, notes)
