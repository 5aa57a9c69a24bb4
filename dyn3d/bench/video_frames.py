"""One video of a build: its frame sets, the renders they need, and its frame files.

:func:`render_video_frames` is the per-video work of :func:`dyn3d.bench.scene_build.build_scene`, run
for several videos at once (:mod:`dyn3d.bench.workers`):

1. every frame set's sampler picks its frames; an image-based sampler (the flow proxy) reads
   frames of a low-resolution pass, rendered only at its ``candidates(n)``
   (:class:`~dyn3d.bench.frame_sets.LowResFrames`);
2. the **union** of the sets is rendered once at full resolution, with expected depth (every set
   reuses these renders: its files are hard links to the union's);
3. the render QC (:func:`~dyn3d.bench.qc.render_problems`) runs on those frames; a passing video's
   JPEGs are written to ``frames/`` and linked into ``frames_<set>/``.

What each of these costs is measured per scene in ``DONE.json`` (``timings_s``) and in
docs/benchmarks.md.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dyn3d.bench.frame_sets import LowResFrames, checked_indices
from dyn3d.spec import DEFAULT_FRAME_SET

if TYPE_CHECKING:
    from dyn3d.geometry import FrameSampler

__all__ = ["RenderSetup", "VideoFrames", "drop_video_outputs", "render_frames", "render_video_frames",
           "write_jpeg"]

#: Cameras per rasterizer call.
RENDER_BATCH = 8


@dataclass(frozen=True)
class RenderSetup:
    """What every video of one scene is rendered with.

    Attributes:
        gaussians: the scene's :class:`~dyn3d.render.GaussianScene`.
        width, height, K: full-resolution size and ``[3, 3]`` intrinsics (pixels).
        low_width, low_height, low_K: the low-resolution pass of image-based samplers.
        samplers: ``{set name: FrameSampler}`` with the build's options applied.
        k: frames per set.
        out, scene_id: output root and scene id (frame files go to ``out/frames*/scene_id/``).
        jpeg_quality: JPEG quality of the frame files.
        low_tile_size: rasterizer tile size of the low-resolution pass (None: the scene's default).
    """

    gaussians: Any
    width: int
    height: int
    K: np.ndarray
    low_width: int
    low_height: int
    low_K: np.ndarray
    samplers: Mapping[str, FrameSampler]
    k: int
    out: Path
    scene_id: str
    jpeg_quality: int
    low_tile_size: int | None = None


@dataclass
class VideoFrames:
    """The renders of one video.

    Attributes:
        name: trajectory name.
        sets: ``{set name: frame indices}``.
        union: sorted union of the sets (the frames rendered at full resolution).
        depth: ``{frame: [H, W] float64}`` expected depth (metres) of every union frame.
        keyframes_rgb: ``[(frame, [H, W, 3] uint8)]`` of the SE(3)-FPS set (the contact sheet).
        failure: why the frames failed the render QC (None: passed, files written).
        rendered_low_res: frames of the low-resolution pass.
        seconds: ``{"flow_proxy", "render", "write_frames"}`` time of each step in the worker.
    """

    name: str
    sets: dict[str, list[int]]
    union: list[int]
    depth: dict[int, np.ndarray]
    keyframes_rgb: list[tuple[int, np.ndarray]]
    failure: str | None
    rendered_low_res: int
    seconds: dict[str, float] = field(default_factory=dict)


def render_frames(
    gaussians: Any, c2w: np.ndarray, idx: list[int], width: int, height: int, K: np.ndarray, *, depth: bool,
    tile_size: int | None = None,
) -> tuple[np.ndarray, np.ndarray | None, list[float], list[bool]]:
    """Render frames ``idx`` of a trajectory in batches of :data:`RENDER_BATCH` cameras.

    Args:
        gaussians: a :class:`~dyn3d.render.GaussianScene`.
        c2w: ``[N, 4, 4]`` camera-to-world poses (float64, OpenCV axes, metres).
        idx: the frames to render.
        K: ``[3, 3]`` intrinsics of the ``width`` × ``height`` image.
        depth: also return the expected depth.
        tile_size: rasterizer tile size (None: :meth:`~dyn3d.render.GaussianScene.render`'s rule).

    Returns:
        ``rgb [F, H, W, 3]`` uint8, ``depth [F, H, W]`` float64 (or None), and per frame its
        largest alpha and whether colour (and depth) are finite — read before the uint8 clamp hides
        background-only and NaN / Inf frames (QC).
    """
    import torch

    dtype = gaussians.means.dtype
    vm = torch.linalg.inv(torch.as_tensor(c2w[idx], dtype=torch.float64)).to(dtype)
    Ks = torch.as_tensor(K, dtype=dtype)
    rgbs, deps, alpha_max, finite = [], [], [], []
    # the dense layout: the build reads no meta, and packing it costs a search per render
    opts: dict[str, Any] = {"packed": False} if tile_size is None else {"packed": False, "tile_size": int(tile_size)}
    with torch.no_grad():
        for s in range(0, len(idx), RENDER_BATCH):
            col, acc, _ = gaussians.render(vm[s:s + RENDER_BATCH], Ks, width, height,
                                           render_mode="RGB+ED" if depth else "RGB", **opts)
            alpha_max += acc.flatten(1).amax(1).tolist()
            finite += torch.isfinite(col).flatten(1).all(1).tolist()
            rgbs.append((col[..., :3].clamp(0, 1) * 255.0 + 0.5).to(torch.uint8).cpu().numpy())
            if depth:
                deps.append(col[..., 3].to(torch.float64).cpu().numpy())
    return np.concatenate(rgbs), (np.concatenate(deps) if depth else None), alpha_max, finite


def select_frames(setup: RenderSetup, c2w: np.ndarray) -> tuple[dict[str, list[int]], int]:
    """Every frame set's frames of one trajectory, and how many low-resolution frames the
    image-based samplers read (each rendered once, shared by all such samplers)."""
    import torch

    n = len(c2w)
    poses = torch.as_tensor(c2w)
    lazy = LowResFrames(lambda idx: render_frames(setup.gaussians, c2w, idx, setup.low_width, setup.low_height,
                                                  setup.low_K, depth=False, tile_size=setup.low_tile_size)[0], n)
    sets: dict[str, list[int]] = {}
    for set_name, sampler in setup.samplers.items():
        lazy.expect(sampler.candidates(n))
        sets[set_name] = checked_indices(sampler(poses, setup.k, frames=lazy), n, set_name)
    return sets, len(lazy.rendered)


def render_video_frames(setup: RenderSetup, name: str, c2w: np.ndarray) -> VideoFrames:
    """Frame sets, full-resolution renders, render QC and frame files of one video (module
    docstring). Thread-safe: it writes only this video's folders."""
    from dyn3d.bench.qc import render_failure, render_problems

    t0 = time.perf_counter()
    sets, n_low = select_frames(setup, c2w)
    t1 = time.perf_counter()
    union = sorted(set().union(*sets.values()))
    rgb, dep, alpha_max, finite = render_frames(setup.gaussians, c2w, union, setup.width, setup.height, setup.K,
                                                depth=True)
    assert dep is not None
    problems = render_problems(union, alpha_max, finite)
    t2 = time.perf_counter()
    pos = {i: j for j, i in enumerate(union)}
    seconds = {"flow_proxy": t1 - t0, "render": t2 - t1}
    if problems:  # no files: the caller removes what an earlier build left of this video
        return VideoFrames(name, sets, union, {}, [], render_failure(problems), n_low, seconds)
    write_frames(setup.out, setup.scene_id, name, union, rgb, sets, setup.jpeg_quality)
    seconds["write_frames"] = time.perf_counter() - t2
    # views into ``dep``: no copy; the generator and QC of every set read these same arrays
    return VideoFrames(name, sets, union, {i: dep[pos[i]] for i in union},
                       [(i, rgb[pos[i]]) for i in sets[DEFAULT_FRAME_SET]], None, n_low, seconds)


def write_jpeg(path: Path, rgb: np.ndarray, quality: int) -> None:
    """Write an ``[H, W, 3]`` RGB uint8 image as JPEG (OpenCV's encoder, as the authors' extractor)."""
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError(f"{path}: JPEG encoding failed")
    path.write_bytes(buf.tobytes())


def _link_or_copy(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.exists():
        dst.unlink()
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def write_frames(out: Path, sid: str, name: str, union: list[int], rgb: np.ndarray,
                 sets: Mapping[str, list[int]], quality: int) -> None:
    """``frames/<sid>/video_<name>/`` (the union, ``rgb [F, H, W, 3]`` in ``union`` order) and one
    ``frames_<set>/`` folder of hard links per set; folders of an earlier build are replaced."""
    folder = out / "frames" / sid / f"video_{name}"
    if folder.exists():
        shutil.rmtree(folder)
    for i, img in zip(union, rgb):
        write_jpeg(folder / f"frame_{i:04d}.jpg", img, quality)
    for set_name, idx in sets.items():
        sub = out / f"frames_{set_name}" / sid / f"video_{name}"
        if sub.exists():
            shutil.rmtree(sub)
        for i in idx:
            _link_or_copy(folder / f"frame_{i:04d}.jpg", sub / f"frame_{i:04d}.jpg")


def drop_video_outputs(out: Path, sid: str, name: str, frame_sets: Iterable[str]) -> None:
    """Remove what an earlier build wrote for video ``name`` of scene ``sid`` (frames, poses,
    metadata, contact sheet), for a video that this build leaves out."""
    from dyn3d.bench.metadata import metadata_path

    for folder in [out / "frames" / sid / f"video_{name}"] + [out / f"frames_{s}" / sid / f"video_{name}" for s in frame_sets]:
        if folder.exists():
            shutil.rmtree(folder)
    for f in (out / "videos" / f"{sid}_hq" / f"video_{name}.json", metadata_path(out / "metadata", sid, name),
              out / "contact_sheets" / sid / f"video_{name}.png"):
        f.unlink(missing_ok=True)
