"""Shared pieces of the question generators: config, per-video view of the metadata, drafts, RNG.

(A little over 500 lines: the per-video context every generator reads.)

A generator is a small function ``(ctx: VideoContext, cfg: GenerationConfig) -> list[Draft]``. A
:class:`Draft` carries the stem, the correct option text, three distractor texts and the supporting
facts; :mod:`dyn3d.bench.questions.generate` turns drafts into the final rows (option order, answer
letter, ids). Generators read only the per-video metadata dict of benchmark.md §3.2.

Randomness: every choice a generator makes for its ``ordinal``-th question comes from
:meth:`VideoContext.rng`, a numpy PCG64 generator seeded from SHA-256 of
``"{seed}|{scene_id}|{trajectory_name}|{type}|{ordinal}"`` (never Python's salted ``hash``), so the
same metadata and seed give the same questions on every machine.
"""

from __future__ import annotations

import hashlib
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dyn3d.spec import (
    DEFAULT_FRAME_SET,
    DIRECTIONS_4,
    DIRECTIONS_8,
    SCALAR_FIELDS,
    SECTOR_WIDTH_DEG,
)

__all__ = [
    "BENCHMARK_TYPES",
    "DIMENSIONS",
    "EXTRA_TYPES",
    "TRAP_TYPES",
    "Draft",
    "GenerationConfig",
    "MetadataError",
    "ObjectView",
    "VideoContext",
    "azimuth_deg",
    "direction_label",
    "direction_margin_deg",
    "make_facts",
    "seeded_rng",
]

#: The 19 benchmark types, in generation order.
BENCHMARK_TYPES: tuple[str, ...] = tuple(f"B{i}" for i in range(1, 20))
#: Extra training task types (Dyn-3D-Instruct, not part of the benchmark's 19): appearance order,
#: 4-, 3- and 2-way object-relative direction, route turn.
EXTRA_TYPES: tuple[str, ...] = ("AO", "D4", "D3", "D2", "RT")
#: Dimension of each type (benchmark.md §5).
DIMENSIONS: dict[str, str] = {
    **{t: "kinematic" for t in ("B1", "B2", "B3", "B4", "B5", "B6", "B19")},
    **{f"B{i}": "spatial" for i in range(7, 17)},
    "B17": "trajectory",
    "B18": "trajectory",
    "AO": "spatial",
    "D4": "spatial",
    "D3": "spatial",
    "D2": "spatial",
    "RT": "spatial",
}
TRAP_TYPES: frozenset[str] = frozenset({"B4", "B5"})

#: Per-video caps of the default configuration (about 19 benchmark questions per video, close to
#: the paper's 16,063 / 835).
DEFAULT_MAX_PER_VIDEO: dict[str, int] = {
    "B1": 1, "B2": 1, "B3": 1, "B4": 1, "B5": 1, "B6": 1, "B19": 1,
    "B7": 2, "B8": 2, "B9": 2, "B10": 2, "B11": 2, "B12": 1, "B13": 1, "B14": 1, "B15": 1,
    "B16": 2, "B17": 1, "B18": 1, "AO": 2, "D4": 2, "D3": 2, "D2": 2, "RT": 2,
}


class MetadataError(ValueError):
    """The metadata dict lacks a field or holds a bad value; the message names both."""


@dataclass(frozen=True)
class GenerationConfig:
    """Thresholds and caps of question generation (benchmark.md §4.3, §5, §11.2).

    Every margin is an ambiguity filter: a candidate closer than the margin to a decision boundary
    produces no question. All values are written into each row's ``generator`` field.

    Attributes:
        seed: global seed of the SHA-256-seeded RNG. Default 0.
        types: types to generate, in order. Default: B1–B19 and the appearance-order task.
        max_per_video: most questions of each type per video (``DEFAULT_MAX_PER_VIDEO``).
        distance_margin_m: winner must beat the runner-up by this much (B10, B12). Default 0.3 m.
        angle_margin_deg: no direction question within this angle of a sector or quadrant
            boundary (B2, B7, B8, B11, B15). Default 5°.
        min_horizontal_m: no direction question when the horizontal distance (or B2's horizontal
            displacement) is below this. Default 0.3 m.
        trend_tau_m: B9's τ. Default 0.3 m.
        size_ratio: B14 winner's longest side must be at least this times the runner-up's. 1.15.
        occlusion_tolerance_m: B16 rule: unoccluded iff rendered depth ≥ camera-z − this. 0.3 m.
        occlusion_margin_m: B16 ambiguity band around that rule. Default 0.1 m.
        ratio_margin: B18 skips straightness ratios within this of 0.9 and 0.25. Default 0.03.
        length_margin: B17/B18 skip path lengths within this relative band of 0.5 m and 2 m, and
            rotations within it of 15°. Default 0.05.
        max_path_m, max_speed_mps, max_rotation_deg: sane-motion limits (benchmark.md §11.2); a
            video outside them yields no question. Defaults 100 m, 10 m/s, 3,600°. (The speed limit
            was 5 m/s, which dropped every fast video of the paper's 5 m Δd bucket: Δd ≥ 3.16 m over
            7 keyframe gaps is ≥ 22 m in the fast video's 5 s, and Δd = 5 m is 35 m, 7 m/s.)
        keep_rate: probability that a generated question of a type is kept, drawn per question from
            ``seeded_rng(seed, scene, trajectory, type, ordinal, "keep")`` (a build profile's rates,
            :mod:`dyn3d.bench.profiles`); missing types are always kept. Default: none.
    """

    seed: int = 0
    types: tuple[str, ...] = BENCHMARK_TYPES + EXTRA_TYPES
    max_per_video: Mapping[str, int] = field(default_factory=lambda: dict(DEFAULT_MAX_PER_VIDEO))
    distance_margin_m: float = 0.3
    angle_margin_deg: float = 5.0
    min_horizontal_m: float = 0.3
    trend_tau_m: float = 0.3
    size_ratio: float = 1.15
    occlusion_tolerance_m: float = 0.3
    occlusion_margin_m: float = 0.1
    ratio_margin: float = 0.03
    length_margin: float = 0.05
    max_path_m: float = 100.0
    max_speed_mps: float = 10.0
    max_rotation_deg: float = 3600.0
    keep_rate: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        unknown = [t for t in self.types if t not in DIMENSIONS]
        if unknown:
            raise ValueError(f"GenerationConfig.types: unknown type(s) {unknown}")

    def cap(self, type_id: str) -> int:
        return int(self.max_per_video.get(type_id, 0))

    def as_dict(self) -> dict[str, Any]:
        return {
            "seed": self.seed,
            "types": list(self.types),
            "max_per_video": {k: int(self.max_per_video[k]) for k in sorted(self.max_per_video)},
            "distance_margin_m": self.distance_margin_m,
            "angle_margin_deg": self.angle_margin_deg,
            "min_horizontal_m": self.min_horizontal_m,
            "trend_tau_m": self.trend_tau_m,
            "size_ratio": self.size_ratio,
            "occlusion_tolerance_m": self.occlusion_tolerance_m,
            "occlusion_margin_m": self.occlusion_margin_m,
            "ratio_margin": self.ratio_margin,
            "length_margin": self.length_margin,
            "max_path_m": self.max_path_m,
            "max_speed_mps": self.max_speed_mps,
            "max_rotation_deg": self.max_rotation_deg,
            # only when set: a config without rates keeps the digest of earlier builds
            **({"keep_rate": {k: float(self.keep_rate[k]) for k in sorted(self.keep_rate)}} if self.keep_rate else {}),
        }


# --------------------------------------------------------------------------------------------
# directions (generator side; dyn3d.bench.qc has its own independent implementation)


def azimuth_deg(x: float, z: float) -> float:
    """Azimuth φ = atan2(x, z) in degrees, in (−180, 180]; 0 = ahead, +90 = right (D7).

    Example:
        >>> azimuth_deg(1.0, 1.0)
        45.0
    """
    phi = math.degrees(math.atan2(x, z))
    return 180.0 if phi <= -180.0 else phi


def direction_label(phi: float, mode: str) -> str:
    """Sector (``mode="8"``) or quadrant (``mode="4"``) name of azimuth ``phi`` (degrees).

    Example:
        >>> direction_label(22.5, "8"), direction_label(-90.0, "4"), direction_label(180.0, "4")
        ('Front-Right', 'Front-Left', 'Rear-Right')
    """
    if mode == "8":
        return DIRECTIONS_8[int(math.floor((phi + SECTOR_WIDTH_DEG / 2) / SECTOR_WIDTH_DEG)) % 8]
    if mode == "4":
        # DIRECTIONS_4 order: FR [0, 90), RR [90, 180], RL (-180, -90), FL [-90, 0)
        if 0.0 <= phi < 90.0:
            return DIRECTIONS_4[0]
        if phi >= 90.0:
            return DIRECTIONS_4[1]
        if phi < -90.0:
            return DIRECTIONS_4[2]
        return DIRECTIONS_4[3]
    raise ValueError(f"direction mode must be '8' or '4', got {mode!r}")


def direction_margin_deg(phi: float, mode: str) -> float:
    """Angular distance from ``phi`` to the nearest sector (``"8"``) or quadrant (``"4"``) edge."""
    if mode == "8":
        r = (phi - SECTOR_WIDTH_DEG / 2) % SECTOR_WIDTH_DEG
        return min(r, SECTOR_WIDTH_DEG - r)
    r = phi % 90.0
    return min(r, 90.0 - r)


def seeded_rng(*parts: object) -> np.random.Generator:
    """numpy PCG64 generator seeded from SHA-256 of ``"|".join(parts)``.

    Example:
        >>> int(seeded_rng(0, "s", "fast", "B1", 0).integers(1000)) == int(seeded_rng(0, "s", "fast", "B1", 0).integers(1000))
        True
    """
    digest = hashlib.sha256("|".join(str(p) for p in parts).encode("utf-8")).digest()
    return np.random.Generator(np.random.PCG64(int.from_bytes(digest[:16], "little")))


# --------------------------------------------------------------------------------------------
# drafts


_FACT_DEFAULTS: dict[str, Any] = {
    "quantity": None,
    "value": None,
    "object_ids": [],
    "object_labels": [],
    "object_values": [],
    "reference_object_ids": [],
    "keyframe_index": None,
    "direction_mode": None,
    "azimuth_deg": None,
}


def make_facts(**kw: Any) -> dict[str, Any]:
    """Supporting facts of a question with a fixed key set (a stable schema for Arrow/``datasets``).

    Keys: ``quantity`` (what was measured), ``value`` (its value), ``object_ids`` /
    ``object_labels`` / ``object_values`` (the objects the question is about and one measured value
    each), ``reference_object_ids``, ``keyframe_index`` (original frame index), ``direction_mode``
    ("8" sectors or "4" quadrants), ``azimuth_deg``.
    """
    unknown = set(kw) - set(_FACT_DEFAULTS)
    if unknown:
        raise KeyError(f"unknown fact keys {sorted(unknown)}")
    out = {k: (list(v) if isinstance(v, list) else v) for k, v in _FACT_DEFAULTS.items()}
    for k, v in kw.items():
        if isinstance(v, float):
            v = round(v, 6)
        elif k == "object_values":
            v = [round(float(x), 6) for x in v]
        out[k] = v
    return out


@dataclass(frozen=True)
class Draft:
    """A question before option ordering: stem, correct text, one to three distractors, facts.

    Attributes:
        type_id: "B1"…"B19" or an extra type ("AO", "D4", "D3", "D2", "RT").
        ordinal: index of this question among its type's questions in the video.
        stem: question text without the options.
        correct: text of the correct option.
        distractors: distinct texts, all different from ``correct``: three for the benchmark's
            four-option questions, two or one for the 3- and 2-way direction tasks.
        answer_value: the underlying value (a distance, an angle, a count) or None.
        facts: supporting facts (:func:`make_facts`).
    """

    type_id: str
    ordinal: int
    stem: str
    correct: str
    distractors: tuple[str, ...]
    answer_value: float | None
    facts: dict[str, Any]

    def __post_init__(self) -> None:
        opts = (self.correct, *self.distractors)
        if not 1 <= len(self.distractors) <= 3 or len(set(opts)) != len(opts):
            raise ValueError(f"{self.type_id}: options must be 2-4 distinct texts, got {opts}")


# --------------------------------------------------------------------------------------------
# per-video view of the metadata


def _req(d: Mapping[str, Any], key: str, where: str) -> Any:
    try:
        return d[key]
    except (KeyError, TypeError, IndexError):
        raise MetadataError(f"{where}: missing field {key!r}") from None


def _vec3(v: Any, where: str) -> np.ndarray:
    try:
        x, y, z = (float(c) for c in v)
    except (TypeError, ValueError):
        raise MetadataError(f"{where}: expected 3 finite numbers, got {v!r}") from None
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise MetadataError(f"{where}: expected 3 finite numbers, got {v!r}")
    return np.array((x, y, z))


@dataclass(frozen=True)
class KeyframeObs:
    """One object at one keyframe (metadata ``per_keyframe`` entry)."""

    frame_index: int
    visible: bool
    cam_xyz: np.ndarray
    distance_centroid_m: float
    distance_closest_m: float
    rendered_depth_m: float | None


@dataclass(frozen=True)
class ObjectView:
    """An object of the metadata with its observations indexed by keyframe frame index."""

    object_id: Any
    label: str
    centroid: np.ndarray
    axes_lengths: np.ndarray
    visible_frames: tuple[tuple[int, int], ...]
    obs: dict[int, KeyframeObs]

    @property
    def name(self) -> str:
        """The label as questions print it (stripped)."""
        return self.label

    def visible_at(self, frame: int) -> bool:
        o = self.obs.get(frame)
        return bool(o is not None and o.visible)


class VideoContext:
    """Validated, indexed view of one video's metadata dict (benchmark.md §3.2).

    Args:
        meta: the metadata dict.
        source: file name used in error messages.
    """

    def __init__(self, meta: Mapping[str, Any], source: str = "<metadata>") -> None:
        self.meta = meta
        self.source = source
        w = source
        self.scene_id = str(_req(meta, "scene_id", w))
        self.trajectory_name = str(_req(meta, "trajectory_name", w))
        self.trajectory_type = str(meta.get("trajectory_type", self.trajectory_name))
        self.num_frames = int(_req(meta, "num_frames", w))
        self.fps = float(_req(meta, "fps", w))
        self.duration_s = float(meta.get("duration_s", self.num_frames / self.fps if self.fps else 0.0))
        self.width = int(_req(meta, "width", w))
        self.height = int(_req(meta, "height", w))
        intr = _req(meta, "intrinsics", w)
        self.fx, self.fy, self.cx, self.cy = (float(_req(intr, k, f"{w}: intrinsics")) for k in ("fx", "fy", "cx", "cy"))
        cm = _req(meta, "camera_motion", w)
        self.camera_motion = cm
        for k in SCALAR_FIELDS:
            v = _req(cm, k, f"{w}: camera_motion")
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise MetadataError(f"{w}: camera_motion.{k} must be a finite non-negative number, got {v!r}")
        self.displacement_vector = _vec3(_req(cm, "displacement_vector", f"{w}: camera_motion"), f"{w}: camera_motion.displacement_vector")
        kf = _req(meta, "keyframes", w)
        self.keyframes: list[int] = [int(i) for i in _req(kf, "indices", f"{w}: keyframes")]
        if not self.keyframes or sorted(set(self.keyframes)) != self.keyframes:
            raise MetadataError(f"{w}: keyframes.indices must be non-empty, ascending and unique, got {self.keyframes!r}")
        if self.keyframes[-1] >= self.num_frames or self.keyframes[0] < 0:
            raise MetadataError(f"{w}: keyframes.indices {self.keyframes!r} out of range for num_frames={self.num_frames}")
        self.sampler = str(kf.get("sampler", DEFAULT_FRAME_SET))
        self.delta_d_m = float(kf.get("delta_d_m", 0.0))
        self.delta_d_bucket = kf.get("delta_d_bucket")
        objs = _req(meta, "objects", w)
        self.objects: list[ObjectView] = []
        for n, o in enumerate(objs):
            ow = f"{w}: objects[{n}]"
            obb = _req(o, "obb", ow)
            obs: dict[int, KeyframeObs] = {}
            for m, p in enumerate(_req(o, "per_keyframe", ow)):
                pw = f"{ow}.per_keyframe[{m}]"
                fi = int(_req(p, "frame_index", pw))
                rd = p.get("rendered_depth_m")
                obs[fi] = KeyframeObs(
                    frame_index=fi,
                    visible=bool(_req(p, "visible", pw)),
                    cam_xyz=_vec3(_req(p, "cam_xyz", pw), f"{pw}.cam_xyz"),
                    distance_centroid_m=float(_req(p, "distance_centroid_m", pw)),
                    distance_closest_m=float(_req(p, "distance_closest_m", pw)),
                    rendered_depth_m=None if rd is None else float(rd),
                )
            vf = tuple((int(a), int(b)) for a, b in o.get("visible_frames", []))
            self.objects.append(
                ObjectView(
                    object_id=_req(o, "object_id", ow),
                    label=str(_req(o, "label", ow)).strip(),
                    centroid=_vec3(_req(o, "centroid", ow), f"{ow}.centroid"),
                    axes_lengths=_vec3(_req(obb, "axes_lengths", f"{ow}.obb"), f"{ow}.obb.axes_lengths"),
                    visible_frames=vf,
                    obs=obs,
                )
            )
        self.label_counts = Counter(o.name.lower() for o in self.objects)
        self._nameable: list[ObjectView] | None = None

    # ---- motion
    def motion(self, key: str) -> float:
        return float(self.camera_motion[key])

    def motion_in_range(self, cfg: GenerationConfig) -> bool:
        """Sane-motion filter of benchmark.md §11.2."""
        return (
            self.motion("total_distance") < cfg.max_path_m
            and self.motion("average_speed") < cfg.max_speed_mps
            and self.motion("rotation_angle") < cfg.max_rotation_deg
        )

    def motion_truth(self) -> dict[str, Any]:
        """The five-field ``motion_truth`` (rl.md §1.1; displacement vector per D8)."""
        return {
            "total_distance": self.motion("total_distance"),
            "displacement_distance": self.motion("displacement_distance"),
            "displacement_vector": [float(x) for x in self.displacement_vector],
            "rotation_angle": self.motion("rotation_angle"),
            "average_speed": self.motion("average_speed"),
        }

    # ---- objects
    def nameable(self) -> list[ObjectView]:
        """Objects with a scene-unique label that are visible in at least one keyframe (a new list)."""
        if self._nameable is None:
            self._nameable = [
                o for o in self.objects
                if self.label_counts[o.name.lower()] == 1 and any(o.visible_at(f) for f in self.keyframes)
            ]
        return list(self._nameable)

    def rng(self, cfg: GenerationConfig, type_id: str, ordinal: int) -> np.random.Generator:
        return seeded_rng(cfg.seed, self.scene_id, self.trajectory_name, type_id, ordinal)

    def project(self, cam_xyz: Sequence[float]) -> tuple[float, float] | None:
        """Pixel of a camera-frame point, or None when it is behind z = 0.05 m or outside the image."""
        x, y, z = (float(c) for c in cam_xyz)
        if z <= 0.05:
            return None
        u = self.fx * x / z + self.cx
        v = self.fy * y / z + self.cy
        if 0.0 <= u < self.width and 0.0 <= v < self.height:
            return (u, v)
        return None


def pick_distinct(rng: np.random.Generator, pool: Sequence[Any], n: int) -> list[Any]:
    """``n`` distinct items of ``pool`` in a seeded order (pool order must itself be deterministic)."""
    idx = rng.permutation(len(pool))[:n]
    return [pool[int(i)] for i in idx]


def sequential(
    ctx: VideoContext,
    cfg: GenerationConfig,
    type_id: str,
    pool: Sequence[Any],
    build: Any,
) -> list[Draft]:
    """Draw up to ``cfg.cap(type_id)`` questions from a candidate pool without replacement.

    For the ``ordinal``-th question the candidates are tried in the order of a permutation drawn
    from that ordinal's seeded RNG; the first for which ``build(candidate, ordinal, rng)`` returns a
    :class:`Draft` is used and removed from the pool. Candidates rejected by every filter yield no
    question. ``pool`` must be in a deterministic order (metadata order).
    """
    out: list[Draft] = []
    pool = list(pool)
    cap = cfg.cap(type_id)
    while pool and len(out) < cap:
        ordinal = len(out)
        rng = ctx.rng(cfg, type_id, ordinal)
        for i in rng.permutation(len(pool)):
            d = build(pool[int(i)], ordinal, rng)
            if d is not None:
                out.append(d)
                pool.pop(int(i))
                break
        else:
            break
    return out


def direction_options(
    phi: float, ordinal: int, rng: np.random.Generator, cfg: GenerationConfig
) -> tuple[str, str, tuple[str, str, str]] | None:
    """(mode, correct, distractors) of a direction question at azimuth ``phi``, or None.

    Even ordinals prefer 8 sectors, odd ordinals quadrants; the other mode is tried when the
    preferred one fails the boundary margin. 8-way distractors are 3 seeded picks of the other 7
    sectors; 4-way distractors are the other 3 quadrants.
    """
    pref = ("8", "4") if ordinal % 2 == 0 else ("4", "8")
    for mode in pref:
        if direction_margin_deg(phi, mode) >= cfg.angle_margin_deg:
            correct = direction_label(phi, mode)
            if mode == "8":
                others = pick_distinct(rng, [s for s in DIRECTIONS_8 if s != correct], 3)
            else:
                others = [q for q in DIRECTIONS_4 if q != correct]
            return mode, correct, tuple(others)  # type: ignore[return-value]
    return None
