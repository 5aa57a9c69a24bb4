"""What every capture layout reader returns: cameras and Gaussians in the layout's own frames."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dyn3d.io.ply import GaussianPly
from dyn3d.scenes.scannetpp.capture import CaptureIntrinsics
from dyn3d.scenes.scannetpp.files import SceneFormatError

__all__ = [
    "LAYOUTS", "RawCapture", "check_sh_degree", "finite_or_raise", "ply_property_names", "positive_number",
    "sorted_by_name",
]

#: The capture layouts dyn3d reads (docs/scenes.md §5).
LAYOUTS = ("inria", "nerfstudio", "gsplat")


@dataclass
class RawCapture:
    """A capture as its files give it, before any choice of metric world.

    Attributes:
        layout: one of :data:`LAYOUTS`.
        root: the capture folder.
        c2w: ``[M, 4, 4]`` float64 camera-to-world poses, OpenCV axes, in **capture units** (the
            frame the layout's cameras are written in: COLMAP's for INRIA and gsplat, the frame
            ``dataparser_transforms.json`` maps from for nerfstudio), sorted by image name.
        names: image name of each pose.
        intrinsics: the capture camera (pinhole part).
        gaussians: the splat in its own frame, stored activations.
        capture_to_splat: ``[4, 4]`` similarity from capture units into the splat's frame.
        rasterize_mode, background: how the splat was trained (background None = black).
        sh_degree: the SH degree the layout declares (None when no file declares one).
        files: every input file (for the rebuild digest).
        notes: choices the reader made (iteration, normalisation), one line each.
    """

    layout: str
    root: Path
    c2w: np.ndarray
    names: list[str]
    intrinsics: CaptureIntrinsics
    gaussians: GaussianPly
    capture_to_splat: np.ndarray
    rasterize_mode: str = "classic"
    background: tuple[float, float, float] | None = None
    sh_degree: int | None = None
    files: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def sorted_by_name(c2w: np.ndarray, names: list[str]) -> tuple[np.ndarray, list[str]]:
    """Poses and names in image-name order: capture order for frame-numbered captures.

    Example:
        >>> c, n = sorted_by_name(np.arange(3.0)[:, None, None] * np.ones((3, 4, 4)), ["b", "c", "a"])
        >>> n, c[:, 0, 0].tolist()
        (['a', 'b', 'c'], [2.0, 0.0, 1.0])
    """
    order = sorted(range(len(names)), key=lambda i: (names[i], i))
    return np.asarray(c2w)[order], [names[i] for i in order]


def ply_property_names(path: Path) -> list[str]:
    """The ``vertex`` property names of a PLY header (the header only is read)."""
    with path.open("rb") as fh:
        head = fh.read(1 << 16)
    end = head.find(b"end_header")
    if end < 0:
        raise SceneFormatError(f"{path}: not a PLY file (no end_header in the first 64 KiB)")
    names, in_vertex = [], False
    for line in head[:end].decode("ascii", errors="replace").splitlines():
        tok = line.split()
        if tok[:1] == ["element"]:
            in_vertex = len(tok) > 1 and tok[1] == "vertex"
        elif tok[:1] == ["property"] and in_vertex:
            names.append(tok[-1])
    return names


def check_sh_degree(path: Path, got: int, declared: int | None, declared_by: str, *, rgb: bool = False) -> None:
    """Refuse a splat whose SH degree differs from the one its layout declares.

    ``rgb`` (an ``ns-export --ply-color-mode rgb`` file) holds colours only, so any declared degree
    fits it.

    Example:
        >>> check_sh_degree(Path("p.ply"), 3, 3, "cfg_args")
        >>> check_sh_degree(Path("p.ply"), 0, 3, "cfg_args")
        Traceback (most recent call last):
        ...
        dyn3d.scenes.scannetpp.files.SceneFormatError: p.ply: SH degree 0 (1 coefficient(s) per channel), but cfg_args declares sh_degree=3 (45 f_rest properties expected)
    """
    if declared is None or rgb or got == declared:
        return
    raise SceneFormatError(
        f"{path}: SH degree {got} ({(got + 1) ** 2} coefficient(s) per channel), but {declared_by} declares "
        f"sh_degree={declared} ({3 * ((declared + 1) ** 2 - 1)} f_rest properties expected)"
    )


def finite_or_raise(arr: np.ndarray, path: Path, what: str) -> np.ndarray:
    """``arr`` unchanged when finite; else a one-line error naming the file, field and first bad value."""
    arr = np.asarray(arr)
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise SceneFormatError(f"{path}: {what} has {int(bad.sum())} non-finite value(s) (first at {idx}: {arr[idx]})")
    return arr


def positive_number(value: object, path: Path, what: str) -> float:
    """``value`` as a positive finite float, else a one-line error naming the file and field."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
        raise SceneFormatError(f"{path}: field '{what}' must be a positive number, got {value!r}")
    return float(value)
