"""The options of a benchmark build (:class:`BuildConfig`), its report (:class:`BuildReport`) and
the resolution and flow-pass defaults that depend on the scene kind.

Imports no torch: the build imports it when it runs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from dyn3d.bench.frame_sets import builtin_samplers, custom_samplers, frame_set_mapping
from dyn3d.bench.profiles import DEFAULT_PROFILE, get_profile
from dyn3d.bench.questions import GenerationConfig
from dyn3d.bench.questions.base import DEFAULT_MAX_PER_VIDEO
from dyn3d.spec import (
    FRAME_SETS,
    NUM_KEYFRAMES,
    SE3FPS_ALPHA,
    TRAJECTORY_NAMES,
    VIDEO_FPS,
    check_fps,
)

if TYPE_CHECKING:  # geometry imports torch
    from dyn3d.geometry import FrameSampler

__all__ = [
    "BUILD_VERSION",
    "EMBEDDED_FLOW_MAX_CANDIDATES",
    "EMBEDDED_FLOW_MAX_SIDE",
    "EMBEDDED_RESOLUTION",
    "FLOW_MAX_CANDIDATES",
    "FLOW_MAX_SIDE",
    "PAPER_RESOLUTION",
    "BuildConfig",
    "BuildReport",
]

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

@dataclass(frozen=True)
class BuildConfig:
    """Options of a benchmark build. Defaults are the paper's unless noted.

    Attributes:
        width, height: render size; None = :data:`PAPER_RESOLUTION` (1752×1168) for real scenes and
            :data:`EMBEDDED_RESOLUTION` (240×160) for embedded rooms.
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
        workers: videos of a scene rendered at once, each in its own thread with one intra-op torch
            thread (:mod:`dyn3d.bench.workers`); 0 (default) = torch's intra-op thread budget
            (``torch.get_num_threads()``, which ``OMP_NUM_THREADS`` sets), so the build never runs
            more threads than that budget. The outputs do not depend on it (not in the digest).
    """

    width: int | None = None
    height: int | None = None
    fps: float = VIDEO_FPS
    k: int = NUM_KEYFRAMES
    alpha: float = SE3FPS_ALPHA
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
    workers: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "frame_sets", frame_set_mapping(self.frame_sets))
        get_profile(self.profile)  # one-line error for an unknown name
        if (self.width is None) != (self.height is None):
            raise ValueError("BuildConfig: give both width and height, or neither")
        if self.width is not None and (self.width < 8 or self.height < 8):  # type: ignore[operator]
            raise ValueError(f"BuildConfig: resolution {self.width}x{self.height} too small")
        if self.k < 2:
            raise ValueError(f"BuildConfig.k must be >= 2, got {self.k}")
        check_fps(self.fps, "BuildConfig.fps")  # --fps 0: speeds = inf
        if not (isinstance(self.workers, int) and self.workers >= 0):
            raise ValueError(f"BuildConfig.workers must be an integer >= 0 (0 = auto), got {self.workers!r}")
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
        skipped_types: ``{scene: {type: reason}}``: question types a scene cannot answer (a capture
            has no annotated objects, :mod:`dyn3d.scenes.captures`).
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
    skipped_types: dict[str, dict[str, str]] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


