"""Gaussian-splatting captures as benchmark scenes: INRIA 3DGS, nerfstudio splatfacto and gsplat outputs.

A capture has cameras and a splat but no mesh, no annotations and no metric scale. This package reads
the three layouts (:mod:`~dyn3d.scenes.captures.inria`, :mod:`~dyn3d.scenes.captures.nerfstudio`,
:mod:`~dyn3d.scenes.captures.gsplat_ckpt` with :mod:`~dyn3d.scenes.captures.colmap`), and
:func:`load_capture` puts one into dyn3d's metric, z-up world with a scale the user gives
(:class:`CaptureOptions`), refusing a capture without one (:class:`MissingScaleError`). The
resulting :class:`CaptureScene` is what the benchmark build reads from a ScanNet++ scene, so only
the questions the poses decide are built; the others are skipped with their reasons
(:data:`CAPTURE_SKIPPED_TYPES`). :mod:`~dyn3d.scenes.captures.source` turns captures into scene
folders of a build (``capture.json``). Choices: docs/scenes.md §5.

Example:
    >>> from dyn3d.scenes.captures import CaptureOptions, detect_layout
    >>> CaptureOptions(metres_per_unit=0.25).has_scale, detect_layout(".") is None
    (True, True)
"""

from dyn3d.scenes.captures.colmap import ColmapCamera, ColmapModel, read_colmap_model
from dyn3d.scenes.captures.raw import LAYOUTS, RawCapture
from dyn3d.scenes.captures.scene import (
    CAPTURE_SKIPPED_TYPES,
    CaptureOptions,
    CaptureScene,
    MissingScaleError,
    capture_input_files,
    detect_layout,
    load_capture,
    read_raw_capture,
    view_coverage,
)
from dyn3d.scenes.captures.source import (
    CAPTURE_SPEC,
    capture_inputs_digest,
    discover_captures,
    is_capture_spec,
    load_any_scene,
    load_capture_spec,
    write_capture_spec,
)
from dyn3d.scenes.captures.summary import describe_capture, is_capture_dir

__all__ = [
    "CAPTURE_SKIPPED_TYPES",
    "CAPTURE_SPEC",
    "LAYOUTS",
    "CaptureOptions",
    "CaptureScene",
    "ColmapCamera",
    "ColmapModel",
    "MissingScaleError",
    "RawCapture",
    "capture_input_files",
    "capture_inputs_digest",
    "describe_capture",
    "detect_layout",
    "discover_captures",
    "is_capture_dir",
    "is_capture_spec",
    "load_any_scene",
    "load_capture",
    "load_capture_spec",
    "read_colmap_model",
    "read_raw_capture",
    "view_coverage",
    "write_capture_spec",
]
