"""What ``dyn3d scene inspect`` prints for a capture: its files' facts, then (with a scale) its metric world."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dyn3d.scenes.captures.scene import CaptureOptions, load_capture, read_raw_capture
from dyn3d.scenes.captures.source import _spec, is_capture_spec

__all__ = ["describe_capture", "is_capture_dir"]


def is_capture_dir(path: str | Path) -> bool:
    """A capture folder (any layout) or a build's ``capture.json`` folder."""
    from dyn3d.scenes.captures.scene import detect_layout

    p = Path(path)
    return p.is_dir() and (is_capture_spec(p) or detect_layout(p) is not None)


def describe_capture(path: str | Path, options: CaptureOptions | None = None) -> list[str]:
    """Lines describing a capture; without a scale the metric part is replaced by how to give one.

    Raises:
        SceneFormatError: the capture does not read (the CLI reports it as a failure).
    """
    path = Path(path)
    if is_capture_spec(path):
        source, spec_opts = _spec(path)
        options = options if options is not None and options.has_scale else spec_opts
        name = path.name
    else:
        source, name = path, path.name
        options = options or CaptureOptions()
    raw = read_raw_capture(source)
    g = raw.gaussians
    c = raw.intrinsics
    lines = [f"{name} ({source}): {raw.layout} capture",
             f"  cameras: {len(raw.names)} ({', '.join(raw.names[:3])}{', ...' if len(raw.names) > 3 else ''}), "
             f"{c.width}x{c.height} fx={c.fx:.1f} fy={c.fy:.1f}",
             f"  splat: {len(g.means)} Gaussians, SH degree {g.sh_degree}, {raw.rasterize_mode}"]
    lines += [f"  note: {n}" for n in raw.notes]
    if not options.has_scale:
        lines.append("  metric scale: not given (bench build needs --metres-per-unit X or --known-distance "
                     "CAMERA_A CAMERA_B METRES)")
        return lines
    sc = load_capture(source, options, scene_id=name)
    w = sc.world
    lo, hi = sc.bounds
    lines += [f"  metric scale: {w['metres_per_unit']:.6g} m per unit ({w['scale_source']})",
              f"  up (capture): {w['up_capture']} ({w['up_source']}); floor {w['floor_capture']:.4g} ({w['floor_source']})",
              f"  bounds: {lo.round(3).tolist()} .. {hi.round(3).tolist()} m; support points {len(sc.support_points)}",
              f"  rotation centre: {np.round(sc.center, 3).tolist()} m (camera {w['rotation_centre_camera']!r}, "
              f"clearance {w['rotation_centre_clearance_m']:.2f} m)",
              f"  question types skipped (no annotations): {', '.join(sc.skipped_types)}"]
    return lines
