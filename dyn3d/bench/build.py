"""The benchmark build: counterfactual videos, frame sets, metadata, questions and QC, per scene.

(About 900 lines, over the house limit: one scene's pipeline and the many-scene driver — resume,
shards, merge, rebuild detection, per-frame-set question files, profiles — share the config and the
output layout. The frame-set machinery is already :mod:`dyn3d.bench.frame_sets`; the driver and merge
are the next split, noted as open.)

For every scene directory (ScanNet++ layout + splatfacto run, or an embedded room of
:func:`dyn3d.scenes.make_room`):

1. load it (:func:`dyn3d.scenes.load_scene`) and its Gaussians;
2. make the five counterfactual trajectories (:func:`dyn3d.geometry.counterfactual_trajectories`):
   fast / smooth / slow on one path, rotation, translation;
3. per video choose the frame sets, one per :class:`~dyn3d.geometry.FrameSampler` of
   ``BuildConfig.frame_sets`` — by default SE(3)-FPS keyframes (k = 8, the benchmark's frames),
   uniform frames and the optical-flow proxy; an image-based sampler reads frames rendered in a
   low-resolution pass, only at its ``candidates(n)`` — and render **only** the union of the
   selected frames at full resolution, with the expected depth of the SE(3)-FPS keyframes for the
   occlusion questions (B16);
4. write frames and poses in the authors' layout, the metadata (:func:`dyn3d.bench.metadata.build_metadata`),
   then the questions (:mod:`dyn3d.bench.questions`) and check every answer with the independent
   recomputation of :mod:`dyn3d.bench.qc` — a disagreement fails the scene with the question ids;
5. mark the scene done. :func:`merge` collects all finished scenes into ``questions.jsonl`` and the
   statistics.

Output layout under ``out``::

    frames/<scene_id>/video_<traj>/frame_%04d.jpg      union of all frame sets (original frame index)
    frames_<set>/<scene_id>/video_<traj>/frame_%04d.jpg   one frame set per folder (hard links), for
                                                          tools that feed a whole folder (authors')
    videos/<scene_id>_hq/video_<traj>.json              poses of every frame (geometry.md §5.6)
    metadata/<scene_id>/video_<traj>.meta.json          per-video metadata (benchmark.md §3.2)
    contact_sheets/<scene_id>/video_<traj>.png          keyframes of each video
    scenes/<scene_id>/questions.jsonl                   this scene's benchmark questions (B1–B19)
    scenes/<scene_id>/extra_questions.jsonl             training-only types (appearance order, 4/3/2-way
                                                        relative direction, route turn)
    scenes/<scene_id>/questions_<set>.jsonl             the questions asked with another frame set's
                                                        frames (and extra_questions_<set>.jsonl)
    scenes/<scene_id>/DONE.json                         written last (counts, frame sets, stage timings);
                                                        a build skips scenes that have it
    scenes/<scene_id>/FAILED.json                       error of a failed scene (retried next time)
    questions.jsonl, extra_questions.jsonl, stats.md, stats.json, build_report.json   (merge)
    questions_<set>.jsonl, extra_questions_<set>.jsonl  one pair per built frame set (merge; the
                                                        se3fps pair repeats questions.jsonl)

Per-frame-set files (:mod:`dyn3d.bench.questions.per_frame_set`): the keyframe-dependent types
(B7, B8, B9, B10, B13, B15, B16, appearance order) are generated from the frames that set shows
and QC-checked against them; every other type keeps its SE(3)-FPS id and answer.

Scenes are independent: ``shard=(i, n)`` builds the scenes whose position in the sorted scene list is
``≡ i (mod n)``; shards can write into the same ``out`` (different scenes touch different files) and
:func:`merge` (``dyn3d bench merge``) combines them. An interrupted build resumes where it stopped.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import math
import os
import shutil
import time
import traceback
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dyn3d.bench.frame_sets import (
    LowResFrames,
    builtin_samplers,
    checked_indices,
    custom_samplers,
    frame_set_mapping,
    parse_frame_sets,
    scene_samplers,
)
from dyn3d.bench.profiles import (
    DEFAULT_PROFILE,
    balance_rows,
    get_profile,
    scene_frames,
    scene_translation_view,
)
from dyn3d.bench.questions import EXTRA_TYPES, GenerationConfig, generate_scene_questions
from dyn3d.bench.questions.base import DEFAULT_MAX_PER_VIDEO
from dyn3d.io.atomic import atomic_write_text
from dyn3d.io.jsonl import read_jsonl
from dyn3d.io.lock import LOCK_NAME, exclusive_lock
from dyn3d.io.paths import safe_component
from dyn3d.spec import DEFAULT_FRAME_SET, FRAME_SETS, TRAJECTORY_NAMES

if TYPE_CHECKING:  # geometry imports torch: the build imports it when it runs, not at import
    from dyn3d.geometry import FrameSampler

__all__ = [
    "EMBEDDED_FLOW_MAX_CANDIDATES",
    "EMBEDDED_FLOW_MAX_SIDE",
    "FLOW_MAX_CANDIDATES",
    "EMBEDDED_RESOLUTION",
    "FLOW_MAX_SIDE",
    "PAPER_RESOLUTION",
    "BuildConfig",
    "BuildReport",
    "build",
    "build_scene",
    "discover_scenes",
    "merge",
    "parse_frame_sets",
    "parse_shard",
]

logger = logging.getLogger(__name__)

BUILD_VERSION = "1"
#: The paper's render resolution (real ScanNet++ scenes).
PAPER_RESOLUTION = (1752, 1168)
#: Default for the embedded rooms: the paper's 3:2 aspect ratio at 240×160 (the rooms' Gaussian
#: density suits 160–320 px renders), so the whole demo (3 rooms × 5 videos, all frame sets) renders
#: in minutes on 2 CPU cores.
EMBEDDED_RESOLUTION = (240, 160)
#: Long side of the flow proxy's low-resolution pass: the proxy's own resize limit (224 px) for real
#: scenes; 112 px for the embedded rooms (their renders are small already, and DIS flow on 112 px
#: images still tracks the room textures).
FLOW_MAX_SIDE = 224
EMBEDDED_FLOW_MAX_SIDE = 112
#: Candidate cap of the flow proxy: the authors' 96 for real scenes; 32 for the embedded rooms, because
#: every candidate is one render and rendering dominates an embedded build (3 rooms, measured on the
#: shared 2 cores: 30 s with 112 px / 32 candidates, 590 s with 224 px / 96 candidates; see
#: docs/benchmarks.md). The proxy's algorithm is otherwise unchanged.
FLOW_MAX_CANDIDATES = 96
EMBEDDED_FLOW_MAX_CANDIDATES = 32
_SYNTHETIC_MARKER = "synthetic_room.json"


@dataclass(frozen=True)
class BuildConfig:
    """Options of a benchmark build. Defaults are the paper's unless noted.

    Attributes:
        width, height: render size; None = :data:`PAPER_RESOLUTION` (1752×1168) for real scenes and
            :data:`EMBEDDED_RESOLUTION` (324×216, dyn3d's) for embedded rooms.
        fps: video frame rate (30).
        k: keyframes per frame set (8).
        alpha: SE(3)-FPS translation weight (0.7), used by every
            :class:`~dyn3d.geometry.SE3FPSSampler` frame set (and recorded in the metadata).
        frame_sets: the frame sets to make, ``{name: sampler}`` with any
            :class:`~dyn3d.geometry.FrameSampler`; default the built-in three
            (:data:`dyn3d.geometry.BUILTIN_SAMPLERS`: "se3fps", "uniform", "flow"). "se3fps" is
            required: its frames are the benchmark's keyframes. A sequence of built-in names is
            accepted too. Names are folder names (letters, digits, ``_``, ``-``); the sets are kept
            in the order of :data:`dyn3d.spec.FRAME_SETS`, then the user's names as given.
        flow_max_side: long side of the low-resolution render that image-based samplers read; None =
            :data:`FLOW_MAX_SIDE` (224, the flow proxy's own resize limit, so the low-res pass loses
            nothing) for real scenes and :data:`EMBEDDED_FLOW_MAX_SIDE` (112) for embedded rooms.
        flow_max_candidates: candidate cap of every :class:`~dyn3d.geometry.FlowSampler` frame set;
            None = :data:`FLOW_MAX_CANDIDATES` (96, the authors') for real scenes and
            :data:`EMBEDDED_FLOW_MAX_CANDIDATES` (32) for embedded rooms.
        trajectories: names to build (the five of the paper); None = all returned.
        trajectory_kwargs: extra keyword arguments of
            :func:`~dyn3d.geometry.counterfactual_trajectories` (e.g. ``frames={"fast": 150, ...}``
            to change frame counts, ``num_clusters``).
        rig_trajectories: number of extra embodied robot-rig videos ``rig_0``, ``rig_1``, … per scene
            (:func:`dyn3d.geometry.embodied_trajectory`: a mobile base with a pan-tilt camera, seeds
            ``seed + i``; trajectory type "rig"). Default 0 (the paper's five videos only).
        rig_frames: frames of each rig video (300 = 10 s at 30 fps).
        seed: seed of trajectories and questions (0).
        jpeg_quality: JPEG quality (95, OpenCV's default, as the authors' extractor).
        questions: :class:`~dyn3d.bench.questions.GenerationConfig` (its seed is replaced by ``seed``).
        contact_sheets: write a PNG contact sheet per video.
        check_registration: fail a scene whose Gaussians do not sit on its mesh
            (:func:`dyn3d.scenes.registration_error` above
            ``REGISTRATION_TOLERANCE_M``; rasterizer.md §12.2, benchmark.md §11.2). Default on.
        device: torch device for rendering ("cpu").
        profile: build profile (:mod:`dyn3d.bench.profiles`): "paper" (default; the paper's
            proportions), "balanced" (no answer text above 40 % of a stem's questions of one type,
            varied durations and translation views) or "all" (every question that passes the filters).
    """

    width: int | None = None
    height: int | None = None
    fps: float = 30.0
    k: int = 8
    alpha: float = 0.7
    frame_sets: Mapping[str, FrameSampler] = field(default_factory=lambda: builtin_samplers(FRAME_SETS))
    flow_max_side: int | None = None
    flow_max_candidates: int | None = None
    trajectories: tuple[str, ...] | None = TRAJECTORY_NAMES
    trajectory_kwargs: Mapping[str, Any] = field(default_factory=dict)
    rig_trajectories: int = 0
    rig_frames: int = 300
    seed: int = 0
    jpeg_quality: int = 95
    questions: GenerationConfig = field(default_factory=GenerationConfig)
    contact_sheets: bool = True
    check_registration: bool = True
    device: str = "cpu"
    profile: str = DEFAULT_PROFILE

    def __post_init__(self) -> None:
        object.__setattr__(self, "frame_sets", frame_set_mapping(self.frame_sets))
        get_profile(self.profile)  # one-line error for an unknown name
        if (self.width is None) != (self.height is None):
            raise ValueError("BuildConfig: give both width and height, or neither")
        if self.width is not None and (self.width < 8 or self.height < 8):  # type: ignore[operator]
            raise ValueError(f"BuildConfig: resolution {self.width}x{self.height} too small")
        if self.k < 2:
            raise ValueError(f"BuildConfig.k must be >= 2, got {self.k}")
        if not (isinstance(self.fps, int | float) and math.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"BuildConfig.fps must be a number > 0, got {self.fps!r}")  # --fps 0: speeds = inf
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"BuildConfig.jpeg_quality must be in [1, 100], got {self.jpeg_quality}")

    def resolution(self, embedded: bool) -> tuple[int, int]:
        if self.width is not None:
            return int(self.width), int(self.height)  # type: ignore[arg-type]
        return EMBEDDED_RESOLUTION if embedded else PAPER_RESOLUTION

    def question_config(self) -> GenerationConfig:
        """``questions`` with the build's seed and the profile's caps and keep rates (where
        ``questions`` keeps the defaults)."""
        prof = get_profile(self.profile)
        kw: dict[str, Any] = {"seed": self.seed}
        if not self.questions.keep_rate:
            kw["keep_rate"] = dict(prof.keep_rate)
        if dict(self.questions.max_per_video) == DEFAULT_MAX_PER_VIDEO:
            kw["max_per_video"] = dict(prof.max_per_video)
        return dataclasses.replace(self.questions, **kw)

    def digest(self) -> str:
        """SHA-256 of the options that change the outputs (resume refuses a different digest)."""
        d = {
            "version": BUILD_VERSION, "width": self.width, "height": self.height, "fps": self.fps, "k": self.k,
            "alpha": self.alpha, "frame_sets": list(self.frame_sets), "flow_max_side": self.flow_max_side,
            "flow_max_candidates": self.flow_max_candidates,
            "trajectories": None if self.trajectories is None else list(self.trajectories),
            "rig_trajectories": self.rig_trajectories, "rig_frames": self.rig_frames,
            "trajectory_kwargs": {k: repr(v) for k, v in sorted(self.trajectory_kwargs.items())},
            "seed": self.seed, "jpeg_quality": self.jpeg_quality, "questions": self.question_config().as_dict(),
        }
        prof = get_profile(self.profile)
        if prof.frames or prof.max_answer_share is not None:  # what the caps and rates do not say
            d["profile"] = prof.as_dict()
        custom = custom_samplers(self.frame_sets)
        if custom:  # only then: the built-in three leave the digest of earlier builds unchanged
            d["frame_set_samplers"] = custom
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


@dataclass
class BuildReport:
    """What a :func:`build` call did, and what the whole output holds after it.

    Attributes:
        built: scenes built by this call.
        rebuilt: ``{scene: why}`` for the scenes of ``built`` that were done before but whose inputs
            changed (mesh, annotations, splat run, transforms; content hashes, not mtimes).
        skipped: scenes of this call left as they were (done before, same options, same inputs).
        built_before: every finished scene in the output not built by this call (``skipped`` plus
            the scenes of other shards or earlier calls).
        failed: ``{scene: error}`` of this call.
        skipped_trajectories: ``{scene: {trajectory: reason}}``: trajectory types a scene cannot
            hold (no clearance for the translation, say) and videos whose rendered frames failed QC
            (entirely background or non-finite); the scene's other videos were built.
        num_questions_built: benchmark questions of the scenes built by this call.
        num_questions: benchmark questions of every finished scene in the output.
        num_scenes: finished scenes in the output.
    """

    built: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    num_questions: int = 0
    seconds: float = 0.0
    rebuilt: dict[str, str] = field(default_factory=dict)
    built_before: list[str] = field(default_factory=list)
    skipped_trajectories: dict[str, dict[str, str]] = field(default_factory=dict)
    num_questions_built: int = 0
    num_scenes: int = 0

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# --------------------------------------------------------------------------------------------
# small helpers


def parse_shard(text: str) -> tuple[int, int]:
    """``"i/n"`` → ``(i, n)`` with ``0 <= i < n``.

    Example:
        >>> parse_shard("1/4")
        (1, 4)
    """
    try:
        i, n = (int(x) for x in str(text).split("/"))
    except ValueError:
        raise ValueError(f"--shard must look like i/n (e.g. 0/4), got {text!r}") from None
    if n < 1 or not 0 <= i < n:
        raise ValueError(f"--shard {text!r}: need 0 <= i < n")
    return i, n


def _is_scene_dir(p: Path) -> bool:
    return (p / "scans" / "segments_anno.json").is_file()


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
        cands = [p] if _is_scene_dir(p) else sorted(c for c in p.iterdir() if c.is_dir() and _is_scene_dir(c))
        if not cands:
            raise ValueError(f"--scenes: {p} is neither a scene (scans/segments_anno.json) nor a folder of scenes")
        for c in cands:
            # the folder name is the scene id, a path component of every output
            safe_component(c.name, source=f"--scenes {p}", field="scene id")
            if c.name in found and found[c.name].resolve() != c.resolve():
                raise ValueError(f"--scenes: scene id {c.name!r} appears twice ({found[c.name]} and {c})")
            found[c.name] = c
    return [found[k] for k in sorted(found)]


def _jsonl(rows: Iterable[Mapping[str, Any]]) -> str:
    return "".join(json.dumps(r, ensure_ascii=False, allow_nan=False) + "\n" for r in rows)


def _write_jpeg(path: Path, rgb: np.ndarray, quality: int) -> None:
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


# --------------------------------------------------------------------------------------------
# one scene


def _default_trajectories(
    scene: Any, cfg: BuildConfig, infeasible: dict[str, str] | None = None
) -> dict[str, np.ndarray]:
    """The paper's five videos (+ rig videos); types without clearance are left out and their reasons
    put into ``infeasible`` (the build reports them per scene and type)."""
    from dyn3d.geometry import counterfactual_trajectories

    kw = dict(cfg.trajectory_kwargs)
    varied = scene_frames(get_profile(cfg.profile), scene.scene_id, cfg.seed)
    if varied and "frames" not in kw:  # the balanced profile: durations that do not name the type
        kw["frames"] = varied
    if "translation_view_offset" not in kw:
        kw["translation_view_offset"] = scene_translation_view(get_profile(cfg.profile), scene.scene_id, cfg.seed)
    if "vertices" not in kw:
        try:  # exact scene depth along the translation direction (geometry.md §5.5)
            kw["vertices"] = np.asarray(scene.mesh.vertices, dtype=np.float64)
        except Exception:  # noqa: BLE001 - without a readable mesh the bounds' corners are used
            logger.warning("scene %s: mesh not readable, translation depth from the bounds", scene.scene_id)
    info: dict[str, Any] = {}
    out = counterfactual_trajectories(
        scene.capture_c2w, scene.bounds[0], scene.bounds[1], fps=cfg.fps, seed=cfg.seed, info=info, **kw
    )
    for name, why in info.get("infeasible", {}).items():
        out.pop(name, None)
        if infeasible is not None:
            infeasible[name] = why
    if cfg.rig_trajectories:
        from dyn3d.geometry import embodied_trajectory

        for i in range(cfg.rig_trajectories):
            out[f"rig_{i}"], _ = embodied_trajectory(scene.bounds[0], scene.bounds[1], num_frames=cfg.rig_frames,
                                                     fps=cfg.fps, seed=cfg.seed + i)
    return {str(k): np.asarray(v.detach().cpu() if hasattr(v, "detach") else v, dtype=np.float64) for k, v in out.items()}


def build_scene(
    scene_dir: str | Path,
    out: str | Path,
    config: BuildConfig | None = None,
    *,
    frame_sets: Mapping[str, FrameSampler] | None = None,
    trajectory_fn: Callable[[Any, BuildConfig], Mapping[str, Any]] | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Build one scene into ``out`` (see the module docstring) and return its question rows.

    Args:
        scene_dir: a scene directory (ScanNet++ layout with a splatfacto run, or an embedded room).
        out: output root.
        config: :class:`BuildConfig`.
        frame_sets: ``{name: sampler}``, replacing ``config.frame_sets`` (see :class:`BuildConfig`).
        trajectory_fn: ``fn(scene, config) -> {name: c2w [N, 4, 4]}``; default the paper's five
            counterfactual trajectories (:func:`dyn3d.geometry.counterfactual_trajectories`). Use it
            for custom or robot-rig trajectories.
        progress: tqdm bars.

    Raises:
        dyn3d.bench.qc.QCError: an answer disagrees with the independent recomputation, or every
            video has a rendered frame that is entirely background or non-finite
            (:func:`~dyn3d.bench.qc.render_problems`). One such video alone is left out: its reason
            goes to ``DONE.json``'s ``skipped_trajectories`` and the scene's other videos are built.
    """
    import torch
    from tqdm.auto import tqdm

    from dyn3d.bench.metadata import build_metadata, metadata_path, save_metadata
    from dyn3d.bench.qc import (
        QCError,
        VideoEvidence,
        check_questions,
        render_failure,
        render_problems,
    )
    from dyn3d.geometry import save_poses_json
    from dyn3d.scenes import load_scene

    cfg = config or BuildConfig()
    if frame_sets is not None:
        cfg = dataclasses.replace(cfg, frame_sets=frame_sets)
    out = Path(out)
    scene_dir = Path(scene_dir)
    scene = load_scene(scene_dir)
    sid = scene.scene_id
    embedded = (scene_dir / _SYNTHETIC_MARKER).is_file()
    W, H = cfg.resolution(embedded)
    intr = scene.intrinsics.scaled(W, H)
    K = np.asarray(intr.K, dtype=np.float64)
    gaussians = scene.load_gaussians(device=cfg.device)
    reg_err = None
    if cfg.check_registration:
        from dyn3d.scenes import REGISTRATION_TOLERANCE_M, registration_error

        reg_err = registration_error(scene, gaussians)
        if not reg_err <= REGISTRATION_TOLERANCE_M:
            raise ValueError(
                f"{scene_dir}: Gaussians and mesh disagree (median distance {reg_err:.3f} m > "
                f"{REGISTRATION_TOLERANCE_M} m): wrong dataparser_transforms.json or axis convention?"
            )
    dtype = gaussians.means.dtype
    samplers = scene_samplers(cfg.frame_sets, alpha=cfg.alpha, flow_max_candidates=cfg.flow_max_candidates or (
        EMBEDDED_FLOW_MAX_CANDIDATES if embedded else FLOW_MAX_CANDIDATES))
    side = cfg.flow_max_side or (EMBEDDED_FLOW_MAX_SIDE if embedded else FLOW_MAX_SIDE)
    shrink = min(1.0, side / max(W, H))
    wl, hl = max(8, round(W * shrink)), max(8, round(H * shrink))
    Kl = np.asarray(scene.intrinsics.scaled(wl, hl).K, dtype=np.float64)
    infeasible: dict[str, str] = {}
    trajs = dict(trajectory_fn(scene, cfg) if trajectory_fn else _default_trajectories(scene, cfg, infeasible))
    infeasible = {k: v for k, v in infeasible.items() if k in (cfg.trajectories or tuple(infeasible))}
    for name, why in infeasible.items():
        logger.warning("scene %s: no %s video: %s", sid, name, why)
    names = [n for n in (cfg.trajectories or tuple(trajs)) if n in trajs]
    names += [f"rig_{i}" for i in range(cfg.rig_trajectories) if f"rig_{i}" in trajs and f"rig_{i}" not in names]
    missing = [n for n in (cfg.trajectories or ()) if n not in trajs and n not in infeasible]
    if missing:
        raise ValueError(f"{scene_dir}: trajectory function returned no {missing} (got {sorted(trajs)})")
    if not names:
        raise ValueError(f"{scene_dir}: no trajectory type fits this scene: "
                         + "; ".join(f"{k}: {v}" for k, v in infeasible.items()))
    gen = {"name": "dyn3d.bench.build", "version": BUILD_VERSION, "seed": cfg.seed, "config_sha256": cfg.digest()}

    health: dict[str, list[Any]] = {}  # per frame of the last render: max alpha, all finite

    def render(c2w: np.ndarray, idx: list[int], w: int, h: int, Kr: np.ndarray, depth: bool) -> tuple[np.ndarray, np.ndarray | None]:
        vm = torch.linalg.inv(torch.as_tensor(c2w[idx], dtype=torch.float64)).to(dtype)
        Ks = torch.as_tensor(Kr, dtype=dtype)
        rgbs, deps = [], []
        health["alpha_max"], health["finite"] = [], []
        with torch.no_grad():
            for s in range(0, len(idx), 8):
                col, acc, _ = gaussians.render(vm[s:s + 8], Ks, w, h, render_mode="RGB+ED" if depth else "RGB")
                # before the uint8 clamp hides them: background-only and NaN / Inf frames (QC)
                health["alpha_max"] += acc.flatten(1).amax(1).tolist()
                health["finite"] += torch.isfinite(col).flatten(1).all(1).tolist()
                rgbs.append((col[..., :3].clamp(0, 1) * 255.0 + 0.5).to(torch.uint8).cpu().numpy())
                if depth:
                    deps.append(col[..., 3].to(torch.float64).cpu().numpy())
        return np.concatenate(rgbs), (np.concatenate(deps) if depth else None)

    metas, depth_by_video, sets_by_video, sheets = [], {}, {}, {}
    set_metas: dict[str, dict[str, dict[str, Any]]] = {}  # frame set -> trajectory -> metadata
    dep_all: dict[str, dict[int, np.ndarray]] = {}  # trajectory -> rendered depth of every frame shown
    clock: dict[str, float] = {"flow_proxy": 0.0, "render": 0.0, "write_frames": 0.0, "metadata": 0.0}
    counts = {"rendered_full": 0, "rendered_low_res": 0}
    tick = time.perf_counter()

    def lap(stage: str) -> None:
        nonlocal tick
        now = time.perf_counter()
        clock[stage] = clock.get(stage, 0.0) + now - tick
        tick = now
    bar = tqdm(names, desc=f"{sid}", leave=False, disable=not progress)
    render_failed: dict[str, str] = {}  # trajectory -> why its frames failed the render QC
    for name in bar:
        c2w = trajs[name]
        n = len(c2w)
        poses = torch.as_tensor(c2w)
        lazy = LowResFrames(lambda idx, _c=c2w: render(_c, idx, wl, hl, Kl, False)[0], n)
        sets: dict[str, list[int]] = {}
        for set_name, sampler in samplers.items():
            lazy.expect(sampler.candidates(n))
            sets[set_name] = checked_indices(sampler(poses, cfg.k, frames=lazy), n, set_name)
        counts["rendered_low_res"] += len(lazy.rendered)
        lap("flow_proxy")
        union = sorted(set().union(*sets.values()))
        rgb, dep = render(c2w, union, W, H, K, True)
        counts["rendered_full"] += len(union)
        problems = render_problems(union, health["alpha_max"], health["finite"])
        if problems:  # no questions about frames that show nothing; the other videos still count
            render_failed[name] = render_failure(problems)
            logger.warning("scene %s: no %s video: QC failed: %s", sid, name, render_failed[name])
            _drop_video_outputs(out, sid, name, samplers)  # a rebuild leaves no stale frames of it
            lap("render")
            continue
        sets_by_video[name] = sets  # only passing videos: every later step (and row) sees these
        lap("render")
        folder = out / "frames" / sid / f"video_{name}"
        if folder.exists():
            shutil.rmtree(folder)
        for i, img in zip(union, rgb):
            _write_jpeg(folder / f"frame_{i:04d}.jpg", img, cfg.jpeg_quality)
        for set_name, idx in sets.items():
            sub = out / f"frames_{set_name}" / sid / f"video_{name}"
            if sub.exists():
                shutil.rmtree(sub)
            for i in idx:
                _link_or_copy(folder / f"frame_{i:04d}.jpg", sub / f"frame_{i:04d}.jpg")
        lap("write_frames")
        pos = {i: j for j, i in enumerate(union)}
        depths = {i: dep[pos[i]] for i in sets["se3fps"]}
        # views into ``dep``, which the SE(3)-FPS depths keep alive anyway: no copy; the generator and
        # QC of every set read these same arrays
        dep_all[name] = {i: dep[pos[i]] for i in union}
        depth_by_video[name] = depths
        sheets[name] = [(i, rgb[pos[i]]) for i in sets["se3fps"]]
        pose_rel = f"{sid}_hq/video_{name}.json"
        ttype = name if name in TRAJECTORY_NAMES else ("rig" if name.startswith("rig_") else name)
        save_poses_json(out / "videos" / pose_rel, c2w, fps=cfg.fps, width=W, height=H,
                        intrinsics={"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]},
                        trajectory_type=ttype, generator=gen)
        meta = build_metadata(
            scene, name, torch.as_tensor(c2w), fps=cfg.fps, width=W, height=H, K=K, trajectory_type=ttype,
            keyframe_indices=sets["se3fps"], sampler="se3fps", alpha=cfg.alpha, poses_file=pose_rel,
            generator={**gen, "parameters": {"frame_sets": sets}}, keyframe_depths=depths,
        )
        save_metadata(metadata_path(out / "metadata", sid, name), meta)
        metas.append(meta)
        for set_name, idx in sets.items():  # the other sets' view: their frames, visibility, depth
            if set_name != DEFAULT_FRAME_SET:
                set_metas.setdefault(set_name, {})[name] = build_metadata(
                    scene, name, torch.as_tensor(c2w), fps=cfg.fps, width=W, height=H, K=K, trajectory_type=ttype,
                    keyframe_indices=idx, sampler=set_name, alpha=None, poses_file=pose_rel,
                    generator={**gen, "parameters": {"frame_sets": sets}},
                    keyframe_depths={i: dep_all[name][i] for i in idx})
        lap("metadata")

    if render_failed:
        if not metas:
            raise QCError(f"QC failed for every video of {sid}: "
                          + "; ".join(f"{k}: {v}" for k, v in render_failed.items()))
        # the skip record of a type that does not fit (DONE.json, build_report.json): one mechanism
        infeasible.update({k: f"QC failed: {v}" for k, v in render_failed.items()})
        names = [n for n in names if n not in render_failed]
    rows = generate_scene_questions(metas, cfg.question_config(),
                                    sources=[str(metadata_path(out / "metadata", sid, m["trajectory_name"])) for m in metas])
    anno = scene_dir / "scans" / "segments_anno.json"
    for name in names:
        vrows = [r for r in rows if r["trajectory_name"] == name]
        for r in vrows:
            r["frame_sets"] = {k: list(v) for k, v in sets_by_video[name].items()}
        ev = VideoEvidence.from_files(out / "videos" / f"{sid}_hq" / f"video_{name}.json", anno, depth_by_video[name])
        check_questions(vrows, ev, cfg.question_config())
    per_set = _frame_set_questions(rows, set_metas, sets_by_video, out, sid, anno, dep_all, cfg)
    lap("questions_and_qc")

    if cfg.contact_sheets:
        from dyn3d.bench.stats import contact_sheet

        for name in names:
            contact_sheet(sheets[name], out / "contact_sheets" / sid / f"video_{name}.png", title=f"{sid} / {name}")
        lap("contact_sheets")

    sdir = out / "scenes" / sid
    bench_rows = [r for r in rows if r["type_id"] not in EXTRA_TYPES]
    extra_rows = [r for r in rows if r["type_id"] in EXTRA_TYPES]
    atomic_write_text(sdir / "questions.jsonl", _jsonl(bench_rows))
    atomic_write_text(sdir / "extra_questions.jsonl", _jsonl(extra_rows))
    for set_name, srows in per_set.items():
        atomic_write_text(sdir / f"questions_{set_name}.jsonl", _jsonl(r for r in srows if r["type_id"] not in EXTRA_TYPES))
        atomic_write_text(sdir / f"extra_questions_{set_name}.jsonl", _jsonl(r for r in srows if r["type_id"] in EXTRA_TYPES))
    (sdir / "FAILED.json").unlink(missing_ok=True)
    done = {"scene_id": sid, "scene_dir": str(scene_dir), "config_sha256": cfg.digest(),
            "inputs_sha256": scene_inputs_digest(scene_dir), "skipped_trajectories": infeasible, "trajectories": names,
            "resolution": [W, H], "num_questions": len(bench_rows), "num_extra_questions": len(extra_rows),
            "frame_sets": sets_by_video, "rendered_frames": counts, "profile": cfg.profile,
            "registration_error_m": None if reg_err is None else round(float(reg_err), 6),
            "timings_s": {k: round(v, 3) for k, v in clock.items()}}
    atomic_write_text(sdir / "DONE.json", json.dumps(done, indent=1) + "\n")
    return rows


def _drop_video_outputs(out: Path, sid: str, name: str, frame_sets: Iterable[str]) -> None:
    """Remove what an earlier build wrote for video ``name`` of scene ``sid`` (frames, poses,
    metadata, contact sheet), for a video that this build leaves out."""
    from dyn3d.bench.metadata import metadata_path

    for folder in [out / "frames" / sid / f"video_{name}"] + [out / f"frames_{s}" / sid / f"video_{name}" for s in frame_sets]:
        if folder.exists():
            shutil.rmtree(folder)
    for f in (out / "videos" / f"{sid}_hq" / f"video_{name}.json", metadata_path(out / "metadata", sid, name),
              out / "contact_sheets" / sid / f"video_{name}.png"):
        f.unlink(missing_ok=True)


def _frame_set_questions(
    rows: list[dict[str, Any]], set_metas: Mapping[str, Mapping[str, dict[str, Any]]],
    sets_by_video: Mapping[str, Mapping[str, list[int]]], out: Path, sid: str, anno: Path,
    depths: Mapping[str, Mapping[int, np.ndarray]], cfg: BuildConfig,
) -> dict[str, list[dict[str, Any]]]:
    """Every non-SE(3)-FPS set's rows (:mod:`dyn3d.bench.questions.per_frame_set`), each checked by QC
    against the set's own frames and depth maps."""
    from dyn3d.bench.qc import VideoEvidence, check_questions
    from dyn3d.bench.questions.per_frame_set import frame_set_rows

    first = {name: int(s[DEFAULT_FRAME_SET][0]) for name, s in sets_by_video.items()}
    result: dict[str, list[dict[str, Any]]] = {}
    for set_name, by_traj in set_metas.items():
        names = list(by_traj)
        gen_rows = generate_scene_questions(
            [by_traj[n] for n in names], cfg.question_config(), sources=[f"{sid}/video_{n} ({set_name})" for n in names])
        srows = frame_set_rows(rows, gen_rows, by_traj, first)
        for name in names:
            vrows = [r for r in srows if r["trajectory_name"] == name]
            for r in vrows:
                r["frame_sets"] = {k: list(v) for k, v in sets_by_video[name].items()}
                r["qc"] = {"recomputed": False, "validation_passed": False}
            ev = VideoEvidence.from_files(out / "videos" / f"{sid}_hq" / f"video_{name}.json", anno, depths[name])
            check_questions(vrows, ev, cfg.question_config())
        result[set_name] = srows
    return result


# --------------------------------------------------------------------------------------------
# many scenes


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
    from dyn3d.scenes.scannetpp.files import find_splatfacto_run

    root = Path(scene_dir)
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


def _done(out: Path, sid: str, digest: str, scene_dir: Path | None = None) -> bool | str:
    """True when the scene is done and current; False when not done; a reason string when it was
    done but its inputs changed since (it is then rebuilt)."""
    p = out / "scenes" / sid / "DONE.json"
    if not p.is_file():
        return False
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except json.JSONDecodeError:
        return False
    if d.get("config_sha256") != digest:
        raise ValueError(
            f"{p}: scene {sid!r} was built with other options (config {d.get('config_sha256')} vs {digest}); "
            "use a new --out or delete that scene's folder to rebuild it"
        )
    if scene_dir is not None:
        now = scene_inputs_digest(scene_dir)
        if d.get("inputs_sha256") != now:
            return (f"inputs changed (inputs_sha256 {d.get('inputs_sha256')} -> {now}: mesh, annotations, "
                    "splat run or transforms)")
    return True


def _output_summary(out: Path, report: BuildReport) -> None:
    """Fill the whole-output fields of ``report`` from every ``scenes/*/DONE.json`` under ``out``."""
    report.num_questions = 0
    report.num_scenes = 0
    report.built_before = []
    for p in sorted((out / "scenes").glob("*/DONE.json")):
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except json.JSONDecodeError:
            continue
        sid = p.parent.name
        report.num_scenes += 1
        report.num_questions += int(d.get("num_questions", 0))
        if sid not in report.built:
            report.built_before.append(sid)
        if d.get("skipped_trajectories"):
            report.skipped_trajectories[sid] = dict(d["skipped_trajectories"])


def build_lock_name(shard: tuple[int, int] = (0, 1)) -> str:
    """The lock file of one build process in OUT: one per shard, so the shards of one build run
    side by side while two runs of the same shard cannot.

    Example:
        >>> build_lock_name(), build_lock_name((1, 4))
        ('.dyn3d.lock', '.dyn3d-shard-1of4.lock')
    """
    i, n = shard
    return LOCK_NAME if n == 1 else f".dyn3d-shard-{i}of{n}.lock"


def _exclusive_build(func: Callable[..., BuildReport]) -> Callable[..., BuildReport]:
    """Hold OUT's lock for this shard (:func:`build_lock_name`) while ``func`` runs."""

    @functools.wraps(func)
    def run(scenes: Any, out: Any, config: Any = None, **kw: Any) -> BuildReport:
        with exclusive_lock(out, build_lock_name(tuple(kw.get("shard", (0, 1))))):
            return func(scenes, out, config, **kw)

    return run


@_exclusive_build
def build(
    scenes: Iterable[str | Path],
    out: str | Path,
    config: BuildConfig | None = None,
    *,
    shard: tuple[int, int] = (0, 1),
    frame_sets: Mapping[str, FrameSampler] | None = None,
    trajectory_fn: Callable[[Any, BuildConfig], Mapping[str, Any]] | None = None,
    progress: bool = True,
    merge_outputs: bool | None = None,
) -> BuildReport:
    """Build the benchmark for many scenes (resumable, shardable, one failure never stops the rest).

    Args:
        scenes: scene directories or folders of scene directories.
        out: output root (layout in the module docstring).
        config: :class:`BuildConfig`.
        shard: ``(i, n)``: build only the scenes at positions ≡ i (mod n) of the sorted list.
        frame_sets: ``{name: sampler}``, replacing ``config.frame_sets`` (see :class:`BuildConfig`).
        trajectory_fn: see :func:`build_scene`.
        progress: tqdm bars.
        merge_outputs: run :func:`merge` at the end; default only when ``n == 1``.

    Returns:
        A :class:`BuildReport` (also written to ``out/build_report.json``).
    """
    from tqdm.auto import tqdm

    cfg = config or BuildConfig()
    if frame_sets is not None:
        cfg = dataclasses.replace(cfg, frame_sets=frame_sets)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    dirs = discover_scenes(scenes)
    i, n = shard
    mine = [d for j, d in enumerate(dirs) if j % n == i]
    report = BuildReport()
    digest = cfg.digest()
    for d in tqdm(mine, desc="bench build", disable=not progress):
        sid = d.name
        state = _done(out, sid, digest, d)
        if state is True:
            report.skipped.append(sid)
            continue
        if isinstance(state, str):
            logger.info("scene %s: %s; rebuilding", sid, state)
            report.rebuilt[sid] = state
            # not done any more: a failing rebuild must not leave the old outputs marked current
            (out / "scenes" / sid / "DONE.json").unlink()
        try:
            rows = build_scene(d, out, cfg, trajectory_fn=trajectory_fn, progress=progress)
        except Exception as exc:  # noqa: BLE001 - one failing scene must not stop the others
            msg = f"{type(exc).__name__}: {exc}"
            logger.error("scene %s failed: %s", sid, msg)
            report.failed[sid] = msg
            atomic_write_text(out / "scenes" / sid / "FAILED.json",
                          json.dumps({"scene_id": sid, "error": msg, "traceback": traceback.format_exc()}, indent=1))
            continue
        report.built.append(sid)
        report.num_questions_built += sum(1 for r in rows if r["type_id"] not in EXTRA_TYPES)
    report.seconds = round(time.perf_counter() - t0, 3)
    _output_summary(out, report)
    if merge_outputs if merge_outputs is not None else n == 1:
        merge(out)
    name = "build_report.json" if n == 1 else f"build_report_{i}of{n}.json"
    atomic_write_text(out / name, json.dumps(report.as_dict(), indent=1) + "\n")
    return report


def _merged_profile(done: list[Path]) -> str:
    """The profile the finished scenes were built with (one for all; "paper" for older builds)."""
    names = set()
    for sdir in done:
        try:
            names.add(str(json.loads((sdir / "DONE.json").read_text(encoding="utf-8")).get("profile", DEFAULT_PROFILE)))
        except (OSError, json.JSONDecodeError):
            names.add(DEFAULT_PROFILE)
    if len(names) > 1:
        raise ValueError(f"scenes built with different --profile values {sorted(names)}: rebuild them with one")
    return names.pop() if names else DEFAULT_PROFILE


def _profile_balance(done: list[Path]) -> Callable[[list[dict[str, Any]]], tuple[list[dict[str, Any]], dict[str, int]]] | None:
    prof = get_profile(_merged_profile(done))
    if prof.max_answer_share is None:
        return None
    share, min_group = prof.max_answer_share, prof.min_group
    return lambda rows: balance_rows(rows, share, min_group=min_group, halves=True)  # type: ignore[return-value]


def _merge_frame_sets(out: Path, done: list[Path], rows: list[dict[str, Any]], extra: list[dict[str, Any]],
                      balance: Callable[[list[dict[str, Any]]], tuple[list[dict[str, Any]], dict[str, int]]] | None = None,
                      ) -> None:
    """``questions_<set>.jsonl`` / ``extra_questions_<set>.jsonl`` for every set that every finished
    scene has (a set missing in one scene would make its file silently smaller)."""
    per_scene = [{p.name[len("questions_"):-len(".jsonl")] for p in sdir.glob("questions_*.jsonl")} for sdir in done]
    common = set.intersection(*per_scene) if per_scene else set()
    partial = set.union(*per_scene) - common if per_scene else set()
    if partial:
        logger.warning("frame sets %s are missing in some scenes (built before per-set files?): not merged",
                       sorted(partial))
    atomic_write_text(out / f"questions_{DEFAULT_FRAME_SET}.jsonl", _jsonl(rows))
    atomic_write_text(out / f"extra_questions_{DEFAULT_FRAME_SET}.jsonl", _jsonl(extra))
    for name in sorted(common - {DEFAULT_FRAME_SET}):
        for stem in ("questions", "extra_questions"):
            got: list[dict[str, Any]] = []
            for sdir in done:
                f = sdir / f"{stem}_{name}.jsonl"
                if f.is_file():
                    got += read_jsonl(f)
            got.sort(key=lambda r: str(r["id"]))
            if balance is not None and stem == "questions":  # each set's own answers, balanced alike
                got = balance(got)[0]
            atomic_write_text(out / f"{stem}_{name}.jsonl", _jsonl(got))


def merge(out: str | Path) -> dict[str, Any]:
    """Collect every finished scene under ``out/scenes`` into ``questions.jsonl`` (sorted by
    ``str(id)``), ``extra_questions.jsonl``, ``stats.md`` and ``stats.json``.

    Returns:
        The statistics dict. Raises ValueError when no scene is finished or ids collide.
    """
    from dyn3d.bench.stats import compute_stats, write_stats

    out = Path(out)
    done = sorted(p.parent for p in (out / "scenes").glob("*/DONE.json"))
    if not done:
        raise ValueError(f"{out}: no finished scene (no scenes/*/DONE.json)")
    rows: list[dict[str, Any]] = []
    extra: list[dict[str, Any]] = []
    for sdir in done:
        rows += read_jsonl(sdir / "questions.jsonl")
        if (sdir / "extra_questions.jsonl").is_file():
            extra += read_jsonl(sdir / "extra_questions.jsonl")
    for group in (rows, extra):
        group.sort(key=lambda r: str(r["id"]))
        ids = [str(r["id"]) for r in group]
        dup = {x for x in ids if ids.count(x) > 1} if len(set(ids)) != len(ids) else set()
        if dup:
            raise ValueError(f"{out}: duplicate question ids across scenes: {sorted(dup)[:5]}")
    balance = _profile_balance(done)
    info = None
    if balance is not None:
        before = len(rows)
        rows, dropped = balance(rows)
        info = {"max_answer_share": get_profile(_merged_profile(done)).max_answer_share, "before": before,
                "dropped": dropped, "dropped_total": before - len(rows)}
    atomic_write_text(out / "questions.jsonl", _jsonl(rows))
    atomic_write_text(out / "extra_questions.jsonl", _jsonl(extra))
    _merge_frame_sets(out, done, rows, extra, balance)
    stats = compute_stats(rows, extra_rows=extra)
    stats["profile"] = _merged_profile(done)
    if info is not None:
        stats["balance"] = info
    write_stats(stats, out)
    return stats


