"""The INRIA 3DGS output folder: ``point_cloud/iteration_N/point_cloud.ply``, ``cameras.json``, ``cfg_args``.

* ``cameras.json``: a list of ``{id, img_name, width, height, position [3], rotation [3][3], fx, fy}``;
  ``position`` is the camera centre and ``rotation`` the camera-to-world rotation (OpenCV axes),
  both in COLMAP's world; the principal point is the image centre (the INRIA code assumes it).
* ``cfg_args``: the training ``argparse.Namespace`` repr; ``sh_degree`` and ``white_background`` are
  read from it with :func:`ast.literal_eval` (no code runs).
* The PLY lives in the same (COLMAP) frame as the cameras; the highest ``iteration_N`` is used.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path
from typing import Any

import numpy as np

from dyn3d.io.ply import read_gaussian_ply
from dyn3d.scenes.captures.raw import (
    RawCapture,
    check_sh_degree,
    finite_or_raise,
    ply_property_names,
    positive_number,
    sorted_by_name,
)
from dyn3d.scenes.scannetpp.capture import CaptureIntrinsics
from dyn3d.scenes.scannetpp.files import SceneFormatError, float_array, read_json

__all__ = ["inria_input_files", "is_inria", "latest_iteration_ply", "read_cfg_args", "read_inria"]


def is_inria(root: Path) -> bool:
    """True when ``root`` looks like an INRIA output (any of its three markers)."""
    return (root / "cameras.json").is_file() or (root / "cfg_args").is_file() or (root / "point_cloud").is_dir()


def latest_iteration_ply(root: Path) -> Path:
    """``point_cloud/iteration_N/point_cloud.ply`` with the largest N (numerically)."""
    found = []
    for p in (root / "point_cloud").glob("iteration_*/point_cloud.ply"):
        m = re.fullmatch(r"iteration_(\d+)", p.parent.name)
        if m:
            found.append((int(m.group(1)), p))
    if not found:
        raise SceneFormatError(f"{root / 'point_cloud'}: no iteration_N/point_cloud.ply (INRIA layout)")
    return max(found)[1]


def inria_input_files(root: Path) -> list[Path]:
    """The files an INRIA capture is read from (those that exist), without reading them."""
    files = [p for p in (root / "cameras.json", root / "cfg_args") if p.is_file()]
    try:
        files.append(latest_iteration_ply(root))
    except SceneFormatError:
        pass
    return files


def read_cfg_args(path: Path) -> dict[str, Any]:
    """The keyword arguments of the ``Namespace(...)`` in ``cfg_args`` (literals only).

    Example:
        >>> import tempfile, os
        >>> p = Path(tempfile.mkdtemp()) / "cfg_args"
        >>> _ = p.write_text("Namespace(sh_degree=3, source_path='/d', white_background=False, eval=True)")
        >>> read_cfg_args(p)["sh_degree"], read_cfg_args(p)["white_background"]
        (3, False)
    """
    text = path.read_text(encoding="utf-8", errors="replace").strip()
    try:
        node = ast.parse(text, mode="eval").body
    except SyntaxError as exc:
        raise SceneFormatError(f"{path}: not a Namespace(...) repr ({exc.msg})") from None
    if not isinstance(node, ast.Call):
        raise SceneFormatError(f"{path}: expected Namespace(...), got {text[:40]!r}")
    out: dict[str, Any] = {}
    for kw in node.keywords:
        try:
            out[str(kw.arg)] = ast.literal_eval(kw.value)
        except ValueError:
            continue  # a non-literal value (never written by the INRIA code) is not needed
    return out


def _camera(path: Path, i: int, cam: Any) -> tuple[str, np.ndarray, tuple[float, float, int, int]]:
    where = f"[{i}]"
    if not isinstance(cam, dict):
        raise SceneFormatError(f"{path}: {where} must be an object, got {type(cam).__name__}")
    pos, rot = float_array(cam.get("position"), 3), float_array(cam.get("rotation"), 9)
    if pos is None or rot is None:
        raise SceneFormatError(f"{path}: {where} needs 'position' [3] and 'rotation' [3][3] numbers, got "
                               f"{cam.get('position')!r}, {cam.get('rotation')!r}")
    finite_or_raise(np.r_[pos, rot], path, f"{where}.position/rotation")
    c2w = np.eye(4)
    c2w[:3, :3], c2w[:3, 3] = rot.reshape(3, 3), pos
    fx, fy = (positive_number(cam.get(k), path, f"{where}.{k}") for k in ("fx", "fy"))
    w, h = (positive_number(cam.get(k), path, f"{where}.{k}") for k in ("width", "height"))
    name = str(cam.get("img_name", cam.get("id", i)))
    return name, c2w, (fx, fy, int(w), int(h))


def read_inria(root: Path) -> RawCapture:
    """Read an INRIA 3DGS output folder.

    Raises:
        SceneFormatError: no ``cameras.json`` or PLY, a malformed camera, non-finite values, or a PLY
            whose SH degree differs from ``cfg_args``' ``sh_degree``.
    """
    cams_path = root / "cameras.json"
    if not cams_path.is_file():
        raise SceneFormatError(f"{cams_path}: file not found (the INRIA layout's cameras)")
    data = read_json(cams_path)
    if not isinstance(data, list) or not data:
        raise SceneFormatError(f"{cams_path}: expected a non-empty list of cameras, got {type(data).__name__}")
    parsed = [_camera(cams_path, i, c) for i, c in enumerate(data)]
    c2w, names = sorted_by_name(np.stack([p[1] for p in parsed]), [p[0] for p in parsed])
    first = next(p for p in parsed if p[0] == names[0])
    fx, fy, w, h = first[2]
    notes = []
    if len({p[2] for p in parsed}) > 1:
        notes.append(f"{cams_path}: cameras differ in size or focal length; {names[0]}'s are used")
    intr = CaptureIntrinsics(fx, fy, w / 2.0, h / 2.0, w, h, "PINHOLE", str(cams_path))
    ply_path = latest_iteration_ply(root)
    cfg_path = root / "cfg_args"
    cfg = read_cfg_args(cfg_path) if cfg_path.is_file() else {}
    declared = cfg.get("sh_degree")
    if declared is not None and (isinstance(declared, bool) or not isinstance(declared, int) or not 0 <= declared <= 3):
        raise SceneFormatError(f"{cfg_path}: field 'sh_degree' must be 0..3, got {declared!r}")
    try:
        ply = read_gaussian_ply(ply_path)
    except ValueError as exc:
        raise SceneFormatError(str(exc)) from None
    rgb = "f_dc_0" not in ply_property_names(ply_path)
    check_sh_degree(ply_path, ply.sh_degree, declared, "cfg_args", rgb=rgb)
    if not cfg_path.is_file():
        notes.append(f"{cfg_path}: not found; SH degree not checked, black background")
    files = inria_input_files(root)
    notes.append(f"splat: {ply_path.relative_to(root)}")
    bg = (1.0, 1.0, 1.0) if cfg.get("white_background") is True else None
    return RawCapture("inria", root, c2w, names, intr, ply, np.eye(4), "classic", bg, declared, files, notes)
