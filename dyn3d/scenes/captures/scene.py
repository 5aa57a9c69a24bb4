"""A Gaussian-splatting capture as a metric scene: scale, up, floor, support, rotation centre, checks.

:func:`load_capture` reads any of the three layouts (:func:`read_raw_capture`), puts it into a
metric, z-up world and returns a :class:`CaptureScene` with the attributes the benchmark build
reads from a ScanNet++ :class:`~dyn3d.scenes.Scene` (``scene_id``, ``capture_c2w``, ``intrinsics``,
``bounds``, ``objects`` — none —, ``load_gaussians``) plus what a capture adds: the splat's support
points (the translation depth and the clearance checks use them instead of a mesh), a rotation
centre in known free space, the question types it cannot answer and the ``world`` record that goes
into every video's metadata. Every choice is listed in docs/scenes.md §5.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dyn3d.scenes.captures.gsplat_ckpt import gsplat_input_files, is_gsplat, read_gsplat
from dyn3d.scenes.captures.inria import inria_input_files, is_inria, read_inria
from dyn3d.scenes.captures.nerfstudio import is_nerfstudio, nerfstudio_input_files, read_nerfstudio
from dyn3d.scenes.captures.raw import RawCapture
from dyn3d.scenes.captures.similarity import apply_to_points, apply_to_poses, rotation_between
from dyn3d.scenes.scannetpp.capture import CaptureIntrinsics
from dyn3d.scenes.scannetpp.files import SceneFormatError
from dyn3d.spec import NUM_KEYFRAMES

if TYPE_CHECKING:  # pragma: no cover
    from dyn3d.render import GaussianScene

__all__ = [
    "CAPTURE_SKIPPED_TYPES",
    "MIN_OPACITY",
    "CaptureOptions",
    "CaptureScene",
    "MissingScaleError",
    "capture_input_files",
    "detect_layout",
    "load_capture",
    "read_raw_capture",
]

#: Gaussians at least this opaque make up the splat's support (surfaces, not haze).
MIN_OPACITY = 0.5
#: The support keeps Gaussians within this many times the cameras' largest distance from their
#: centroid (far background and floaters at "infinity" would otherwise set the extent).
SUPPORT_RADIUS_FACTOR = 3.0
#: At most this many support points are kept (seeded subsample): the clearance KD-tree and the
#: translation depth need the shape, not every Gaussian of a multi-million splat.
MAX_SUPPORT_POINTS = 200_000
#: A capture camera "looks at the splat" when this fraction of the support points (or 50 of them,
#: whichever is fewer) projects into its image; at least half the cameras must.
MIN_VIEW_FRACTION = 0.01
#: The rotation centre must be this far (m) from every support point (counterfactual_trajectories'
#: default clearance).
MIN_CLEARANCE_M = 0.2
#: A trajectory leaves the splat's support when, in its median SE(3)-FPS keyframe, more than this
#: fraction of a COVERAGE_GRID of image cells receives no support point.
MAX_BACKGROUND_FRACTION = 0.5
COVERAGE_GRID = (8, 6)

_NEEDS_BOXES = "needs annotated object boxes; a capture has none"
#: The types a capture cannot answer and why (every other type is decided by the poses alone).
CAPTURE_SKIPPED_TYPES: dict[str, str] = {
    "B7": f"object direction in the first keyframe: {_NEEDS_BOXES}",
    "B8": f"object direction in the last keyframe: {_NEEDS_BOXES}",
    "B9": f"distance trend to an object: {_NEEDS_BOXES}",
    "B10": f"object nearest to the camera: {_NEEDS_BOXES}",
    "B11": f"re-anchored object direction: {_NEEDS_BOXES}",
    "B12": f"object nearest to an object: {_NEEDS_BOXES}",
    "B13": "object count: needs instance annotations; a capture has none",
    "B14": f"largest object: {_NEEDS_BOXES}",
    "B15": f"causal object direction: {_NEEDS_BOXES}",
    "B16": f"unoccluded object: {_NEEDS_BOXES} (and depth at their centroids)",
    "AO": f"appearance order: {_NEEDS_BOXES}",
    "D4": f"4-way relative direction: {_NEEDS_BOXES}",
    "D3": f"3-way relative direction: {_NEEDS_BOXES}",
    "D2": f"2-way relative direction: {_NEEDS_BOXES}",
    "RT": f"route turn between objects: {_NEEDS_BOXES}",
}


class MissingScaleError(SceneFormatError):
    """A capture without a metric scale: its kinematic answers (metres) would be meaningless."""


@dataclass(frozen=True)
class CaptureOptions:
    """What the capture's files cannot say: its metric scale and, optionally, up and floor.

    Attributes:
        metres_per_unit: metres per capture unit (``--metres-per-unit``).
        known_distance: ``(camera_a, camera_b, metres)``: the true distance between two capture
            cameras, named by image name (or its stem) (``--known-distance``).
        up: the up direction in capture coordinates (``--up``); default the cameras' mean up.
        floor: the floor's height along ``up`` in capture units (``--floor``); default the 1st
            percentile of the support points' heights.
    """

    metres_per_unit: float | None = None
    known_distance: tuple[str, str, float] | None = None
    up: tuple[float, float, float] | None = None
    floor: float | None = None

    def __post_init__(self) -> None:
        if self.metres_per_unit is not None and self.known_distance is not None:
            raise ValueError("give one metric scale: --metres-per-unit or --known-distance, not both")
        if self.metres_per_unit is not None and not (math.isfinite(self.metres_per_unit) and self.metres_per_unit > 0):
            raise ValueError(f"--metres-per-unit must be a positive number, got {self.metres_per_unit!r}")
        if self.known_distance is not None:
            a, b, d = self.known_distance
            if not (isinstance(d, int | float) and math.isfinite(d) and d > 0) or a == b:
                raise ValueError(f"--known-distance needs two different cameras and metres > 0, got {a} {b} {d}")
        if self.up is not None:
            u = np.asarray(self.up, np.float64)
            if u.shape != (3,) or not np.isfinite(u).all() or np.linalg.norm(u) == 0:
                raise ValueError(f"--up must be three finite numbers, not all zero, got {self.up!r}")
        if self.floor is not None and not math.isfinite(self.floor):
            raise ValueError(f"--floor must be finite, got {self.floor!r}")

    def as_dict(self) -> dict[str, Any]:
        """JSON form (``capture.json``).

        Example:
            >>> CaptureOptions(metres_per_unit=0.5).as_dict()
            {'metres_per_unit': 0.5, 'known_distance': None, 'up': None, 'floor': None}
        """
        return {"metres_per_unit": self.metres_per_unit,
                "known_distance": None if self.known_distance is None else list(self.known_distance),
                "up": None if self.up is None else list(self.up), "floor": self.floor}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CaptureOptions:
        kd, up = d.get("known_distance"), d.get("up")
        return cls(d.get("metres_per_unit"), None if kd is None else (str(kd[0]), str(kd[1]), float(kd[2])),
                   None if up is None else tuple(float(x) for x in up), d.get("floor"))  # type: ignore[arg-type]

    @property
    def has_scale(self) -> bool:
        return self.metres_per_unit is not None or self.known_distance is not None


def detect_layout(root: str | Path) -> str | None:
    """``"inria"``, ``"nerfstudio"``, ``"gsplat"`` or None (not a capture folder).

    Raises:
        SceneFormatError: the folder has the markers of more than one layout.
    """
    root = Path(root)
    found = [name for name, test in (("inria", is_inria), ("nerfstudio", is_nerfstudio), ("gsplat", is_gsplat))
             if test(root)]
    if len(found) > 1:
        raise SceneFormatError(f"{root}: holds files of several capture layouts ({', '.join(found)}); keep one per folder")
    return found[0] if found else None


def capture_input_files(root: str | Path) -> list[Path]:
    """The files a capture's reader reads (for the rebuild digest), found without reading them.

    Raises:
        SceneFormatError: the folder is not a capture, or has the markers of several layouts.
    """
    root = Path(root)
    layout = detect_layout(root)
    if layout is None:
        raise SceneFormatError(f"{root}: not a capture")
    return {"inria": inria_input_files, "nerfstudio": nerfstudio_input_files, "gsplat": gsplat_input_files}[layout](root)


def read_raw_capture(root: str | Path) -> RawCapture:
    """The capture's cameras and Gaussians in its own frames (no scale, up or checks yet)."""
    root = Path(root)
    if not root.is_dir():
        raise SceneFormatError(f"{root}: capture directory not found")
    layout = detect_layout(root)
    if layout is None:
        raise SceneFormatError(
            f"{root}: not a capture (INRIA: cameras.json + point_cloud/iteration_N/point_cloud.ply; nerfstudio: "
            "splat.ply + transforms.json + dataparser_transforms.json; gsplat: ckpts/ckpt_*.pt + sparse/0)")
    return {"inria": read_inria, "nerfstudio": read_nerfstudio, "gsplat": read_gsplat}[layout](root)


@dataclass(eq=False)
class CaptureScene:
    """A capture in the metric world (metres, z up, OpenCV camera axes), built by :func:`load_capture`.

    Attributes (those shared with :class:`~dyn3d.scenes.Scene` mean the same):
        scene_id, root, objects (always empty), capture_c2w ``[M, 4, 4]``, capture_names, intrinsics,
        bounds ``[2, 3]`` (support points and camera centres), skipped, skipped_details.
        layout: the capture's layout. raw: what the reader returned.
        capture_to_world: ``[4, 4]`` similarity, capture units -> metres.
        world_to_splat: ``[4, 4]`` similarity, metres -> the splat's frame (the renderer's
            ``world_to_normalized``).
        support_points: ``[P, 3]`` world positions of the splat's support (see docs/scenes.md §5).
        center: the rotation centre ``[3]``, a capture camera's position (known free space).
        world: the record written into every video's metadata (scale, its source, up, floor, layout).
        skipped_types: question type -> why this capture cannot answer it.
    """

    scene_id: str
    root: Path
    capture_c2w: np.ndarray
    capture_names: list[str]
    intrinsics: CaptureIntrinsics
    bounds: np.ndarray
    layout: str
    raw: RawCapture = field(repr=False)
    capture_to_world: np.ndarray = field(repr=False)
    world_to_splat: np.ndarray = field(repr=False)
    support_points: np.ndarray = field(repr=False)
    center: np.ndarray = field(repr=False)
    world: dict[str, Any] = field(default_factory=dict)
    objects: list = field(default_factory=list)
    skipped: Counter = field(default_factory=Counter)
    skipped_details: list[str] = field(default_factory=list)
    skipped_types: dict[str, str] = field(default_factory=lambda: dict(CAPTURE_SKIPPED_TYPES))
    splat_run: Path | None = None
    #: no annotation file: QC reads no boxes, and the build's mesh registration check does not apply
    annotations_path: Path | None = None
    mesh_path: Path | None = None

    @property
    def mesh(self) -> Any:
        raise SceneFormatError(f"{self.root}: a capture has no mesh (its geometry is support_points)")

    def load_gaussians(self, *, device: Any = None, dtype: Any = None, rasterizer: Any = None) -> GaussianScene:
        """The splat as a :class:`~dyn3d.render.GaussianScene` that renders metric world cameras."""
        import torch

        from dyn3d.render import GaussianScene

        dtype = dtype or torch.float32
        g = self.raw.gaussians

        def t(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(a)).to(dtype=dtype, device=device)

        bg = None if self.raw.background is None else torch.tensor(self.raw.background, dtype=dtype)
        return GaussianScene(t(g.means), t(g.quats), t(g.log_scales), t(g.logit_opacities), t(g.sh_coeffs),
                             world_to_normalized=torch.from_numpy(self.world_to_splat).to(dtype),
                             rasterize_mode=self.raw.rasterize_mode, background=bg, rasterizer=rasterizer)

    def render_size(self, long_side: int) -> tuple[int, int]:
        """``(W, H)``: the capture's aspect ratio, the long side ``long_side`` or the capture's own
        when that is smaller (never upsampled), sizes rounded to even.

        Example:
            >>> from types import SimpleNamespace
            >>> CaptureScene.render_size(SimpleNamespace(intrinsics=CaptureIntrinsics(1, 1, 1, 1, 1920, 1080)), 1752)
            (1752, 986)
        """
        w, h = self.intrinsics.width, self.intrinsics.height
        s = min(1.0, long_side / max(w, h))
        return max(8, 2 * round(w * s / 2)), max(8, 2 * round(h * s / 2))

    def trajectory_defaults(self) -> dict[str, Any]:
        """Keyword arguments of :func:`~dyn3d.geometry.counterfactual_trajectories` for this capture:
        the rotation centre and the support points (translation depth and clearance checks)."""
        return {"center": self.center, "vertices": self.support_points}

    def trajectory_problems(self, trajectories: dict[str, Any], *, k: int = NUM_KEYFRAMES) -> dict[str, str]:
        """``{name: reason}`` for every trajectory that leaves the splat's support: in its median
        SE(3)-FPS keyframe more than :data:`MAX_BACKGROUND_FRACTION` of the image shows no support."""
        import torch

        from dyn3d.geometry import se3_fps

        out = {}
        for name, c2w in trajectories.items():
            poses = torch.as_tensor(np.asarray(c2w.detach().cpu() if hasattr(c2w, "detach") else c2w, np.float64))
            idx = se3_fps(poses, k=min(k, len(poses))).tolist()
            bg = [1.0 - view_coverage(poses[i].numpy(), self.intrinsics, self.support_points) for i in idx]
            med = float(np.median(bg))
            if med > MAX_BACKGROUND_FRACTION:
                out[name] = (f"leaves the splat's support: {100 * med:.0f} % of the median keyframe shows no splat "
                             f"(more than {100 * MAX_BACKGROUND_FRACTION:.0f} %)")
        return out


def view_coverage(c2w: np.ndarray, intr: CaptureIntrinsics, points: np.ndarray, grid: tuple[int, int] = COVERAGE_GRID,
                  min_depth: float = 0.05) -> float:
    """Fraction of a ``grid`` of image cells into which at least one of ``points`` projects.

    Occlusion is ignored (a point behind a wall still covers its cell): the test is whether the view
    meets the splat at all, not what it shows.

    Example:
        >>> intr = CaptureIntrinsics(50, 50, 50, 50, 100, 100)
        >>> wall = np.stack(np.meshgrid(np.linspace(-6, 6, 60), np.linspace(-6, 6, 60), [4.0]), -1).reshape(-1, 3)
        >>> view_coverage(np.eye(4), intr, wall), view_coverage(np.diag([1.0, -1, -1, 1]), intr, wall)
        (1.0, 0.0)
    """
    R, t = c2w[:3, :3], c2w[:3, 3]
    cam = (points - t) @ R
    z = cam[:, 2]
    keep = z > min_depth
    u = intr.fx * cam[keep, 0] / z[keep] + intr.cx
    v = intr.fy * cam[keep, 1] / z[keep] + intr.cy
    inside = (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
    gx, gy = grid
    cells = set(zip((u[inside] * gx / intr.width).astype(int).tolist(), (v[inside] * gy / intr.height).astype(int).tolist()))
    return len(cells) / (gx * gy)


def _camera_by_name(raw: RawCapture, name: str) -> int:
    if name in raw.names:
        return raw.names.index(name)
    stem = [i for i, n in enumerate(raw.names) if Path(n).stem == Path(name).stem or Path(n).name == name]
    if len(stem) == 1:
        return stem[0]
    shown = ", ".join(raw.names[:4]) + (", ..." if len(raw.names) > 4 else "")
    why = "matches several cameras" if stem else "is not a camera of this capture"
    raise SceneFormatError(f"{raw.root}: --known-distance: {name!r} {why} (cameras: {shown})")


def _metric_scale(raw: RawCapture, opts: CaptureOptions) -> tuple[float, str]:
    if opts.metres_per_unit is not None:
        return float(opts.metres_per_unit), f"--metres-per-unit {opts.metres_per_unit:g}"
    if opts.known_distance is not None:
        a, b, metres = opts.known_distance
        ia, ib = _camera_by_name(raw, a), _camera_by_name(raw, b)
        units = float(np.linalg.norm(raw.c2w[ia, :3, 3] - raw.c2w[ib, :3, 3]))
        if not units > 0:
            raise SceneFormatError(f"{raw.root}: --known-distance: cameras {a!r} and {b!r} are at the same position")
        return metres / units, f"--known-distance {a} {b} {metres:g} ({units:.6g} capture units apart)"
    raise MissingScaleError(
        f"{raw.root}: no metric scale for this {raw.layout} capture: give --metres-per-unit X or "
        "--known-distance CAMERA_A CAMERA_B METRES (kinematic answers are in metres)")


def _up(raw: RawCapture, opts: CaptureOptions) -> tuple[np.ndarray, str]:
    if opts.up is not None:
        u = np.asarray(opts.up, np.float64)
        return u / np.linalg.norm(u), "--up"
    ups = -raw.c2w[:, :3, 1]  # camera up (−y, OpenCV) in capture coordinates
    mean = ups.mean(0)
    if np.linalg.norm(mean) < 0.5:
        raise SceneFormatError(f"{raw.root}: the cameras' up vectors disagree (mean length {np.linalg.norm(mean):.2f} < 0.5): "
                               "give --up X,Y,Z")
    return mean / np.linalg.norm(mean), "the cameras' mean up vector"


def _support(raw: RawCapture) -> np.ndarray:
    """Support points in capture coordinates: opaque Gaussians near the cameras, subsampled."""
    g = raw.gaussians
    to_cap = np.linalg.inv(raw.capture_to_splat)
    means = apply_to_points(to_cap, g.means.astype(np.float64))
    opaque = 1.0 / (1.0 + np.exp(-g.logit_opacities.astype(np.float64))) >= MIN_OPACITY
    centres = raw.c2w[:, :3, 3]
    centroid = centres.mean(0)
    spread = float(np.linalg.norm(centres - centroid, axis=1).max())
    keep = opaque
    if spread > 0:
        keep = keep & (np.linalg.norm(means - centroid, axis=1) <= SUPPORT_RADIUS_FACTOR * spread)
    pts = means[keep]
    if len(pts) < 10:
        raise SceneFormatError(
            f"{raw.root}: only {len(pts)} Gaussians with opacity >= {MIN_OPACITY} lie within {SUPPORT_RADIUS_FACTOR:g}x "
            "the cameras' spread: the cameras look outside the splat (or the splat is empty)")
    if len(pts) > MAX_SUPPORT_POINTS:
        pts = pts[np.sort(np.random.Generator(np.random.PCG64(0)).choice(len(pts), MAX_SUPPORT_POINTS, replace=False))]
    return pts


def _check_cameras_see_splat(scene_root: Path, c2w: np.ndarray, names: list[str], intr: CaptureIntrinsics,
                             pts: np.ndarray) -> None:
    sub = pts if len(pts) <= 20_000 else pts[:: math.ceil(len(pts) / 20_000)]
    need = max(1, min(50, math.ceil(MIN_VIEW_FRACTION * len(sub))))
    blind = []
    for i, pose in enumerate(c2w):
        cam = (sub - pose[:3, 3]) @ pose[:3, :3]
        z = cam[:, 2]
        ok = z > 0.05
        u = intr.fx * cam[ok, 0] / z[ok] + intr.cx
        v = intr.fy * cam[ok, 1] / z[ok] + intr.cy
        if int(((u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)).sum()) < need:
            blind.append(names[i])
    if 2 * len(blind) > len(c2w):
        raise SceneFormatError(
            f"{scene_root}: {len(blind)} of {len(c2w)} cameras look outside the splat (fewer than {need} support points "
            f"in view, e.g. {blind[0]!r}): wrong camera convention, or cameras and splat from different runs")


def _rotation_centre(c2w: np.ndarray, support: np.ndarray) -> tuple[np.ndarray, float, int]:
    """The capture camera closest to the cameras' centroid whose point 0.1 m above (where the spin
    happens) clears the support by MIN_CLEARANCE_M; else the one with the most clearance."""
    from scipy.spatial import cKDTree

    centres = c2w[:, :3, 3]
    order = np.argsort(np.linalg.norm(centres - centres.mean(0), axis=1), kind="stable")
    clear = cKDTree(support).query(centres[order] + np.array([0.0, 0.0, 0.1]))[0]
    ok = np.nonzero(clear >= MIN_CLEARANCE_M)[0]
    j = int(ok[0]) if len(ok) else int(np.argmax(clear))
    return centres[order[j]].copy(), float(clear[j]), int(order[j])


def load_capture(root: str | Path, options: CaptureOptions | None = None, *, scene_id: str | None = None) -> CaptureScene:
    """Read a capture folder (any layout) into the metric, z-up world.

    Args:
        root: the capture folder (its name is the scene id unless ``scene_id`` is given).
        options: scale (required), up and floor (:class:`CaptureOptions`).

    Raises:
        MissingScaleError: neither ``metres_per_unit`` nor ``known_distance`` is given.
        SceneFormatError: a missing or malformed file, non-finite values, an SH degree mismatch,
            cameras that look outside the splat; one line naming the file and the value.
    """
    import torch

    from dyn3d.geometry import validate_poses

    opts = options or CaptureOptions()
    raw = read_raw_capture(root)
    root = Path(root)
    try:
        validate_poses(torch.from_numpy(raw.c2w), name="camera poses")
    except ValueError as exc:
        raise SceneFormatError(f"{root}: {exc}") from None
    scale, scale_src = _metric_scale(raw, opts)
    up, up_src = _up(raw, opts)
    support_cap = _support(raw)
    heights = support_cap @ up
    floor = float(opts.floor) if opts.floor is not None else float(np.percentile(heights, 1))
    centroid = raw.c2w[:, :3, 3].mean(0)
    origin = centroid - (centroid @ up - floor) * up
    R = rotation_between(up, np.array([0.0, 0.0, 1.0]))
    cap_to_world = np.eye(4)
    cap_to_world[:3, :3], cap_to_world[:3, 3] = scale * R, -scale * R @ origin
    c2w = apply_to_poses(cap_to_world, raw.c2w)
    support = apply_to_points(cap_to_world, support_cap)
    for arr, what in ((c2w, "camera poses"), (support, "Gaussian means")):
        if not np.isfinite(arr).all():
            raise SceneFormatError(f"{root}: non-finite {what} after scaling by {scale:g}")
    _check_cameras_see_splat(root, c2w, raw.names, raw.intrinsics, support)
    centre, clearance, cam_i = _rotation_centre(c2w, support)
    pts = np.concatenate([support, c2w[:, :3, 3]])
    bounds = np.stack([pts.min(0), pts.max(0)])
    world = {
        "units": "metres", "metres_per_unit": round(scale, 9), "scale_source": scale_src, "layout": raw.layout,
        "up_capture": [round(float(x), 6) for x in up], "up_source": up_src,
        "floor_capture": round(floor, 6), "floor_source": "--floor" if opts.floor is not None else "1st percentile of support heights",
        "rotation_centre": [round(float(x), 6) for x in centre], "rotation_centre_camera": raw.names[cam_i],
        "rotation_centre_clearance_m": round(clearance, 6), "capture_to_world": np.round(cap_to_world, 9).tolist(),
    }
    w2s = raw.capture_to_splat @ np.linalg.inv(cap_to_world)
    return CaptureScene(scene_id or root.name, root, c2w, list(raw.names), raw.intrinsics, bounds, raw.layout, raw,
                        cap_to_world, w2s, support, centre, world, skipped_details=list(raw.notes))
