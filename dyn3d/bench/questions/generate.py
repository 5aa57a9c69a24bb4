"""From per-video metadata to question rows: the generator registry, option order and answer letters.

Row schema (benchmark.md §9.1, D9 — the authors' fields first, dyn3d's added fields after them):
``id``, ``scene_id``, ``trajectory_name``, ``type_name``, ``question`` (stem, newline, one ``X. …``
line per option), ``correct_answer`` (letter), then ``type_id``, ``dimension``, ``trajectory_type``,
``options``, ``answer_text``, ``answer_value``, ``is_trap`` / ``trap`` (same flag under the spec's and
the issue's name), ``keyframe_indices`` / ``frames`` (same list), ``sampler``, ``delta_d_m``,
``delta_d_bucket``, ``duration_s``, ``motion_truth`` (five fields, rl.md §1.1), ``facts``,
``generator``, ``qc``.

Answer letters: within a scene, questions are visited type by type (in ``cfg.types`` order), video
by video, ordinal by ordinal, and the correct option's position cycles A, B, C, D from a start letter
drawn from SHA-256 of ``"{seed}|{scene_id}|letters"``. So within each type the letters cycle in
generation order, every scene is balanced to within one question per letter, and a sharded build
is balanced without a global pass. The three other options fill the remaining positions in one of
the six orders, chosen by the first byte (mod 6) of SHA-256 of
``"{seed}|{scene}|{trajectory}|{type}|{ordinal}|options"`` (cheaper than a PCG64 per question).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from dyn3d.bench.questions import (
    appearance,
    kinematic,
    object_direction,
    object_distance,
    object_properties,
    relative_direction,
    route,
)
from dyn3d.bench.questions import trajectory as traj_q
from dyn3d.bench.questions.base import (
    DIMENSIONS,
    TRAP_TYPES,
    Draft,
    GenerationConfig,
    MetadataError,
    VideoContext,
    seeded_rng,
)
from dyn3d.spec import ANSWER_LETTERS, delta_d_bucket

__all__ = [
    "GENERATORS",
    "QUESTIONS_VERSION",
    "generate_questions",
    "generate_scene_questions",
    "generate_video_drafts",
    "question_id",
]

QUESTIONS_VERSION = "1.0"
_PERMS_3 = ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0))

Generator = Callable[[VideoContext, GenerationConfig], list[Draft]]

#: One generator per type. Users may add their own types by extending this mapping and
#: :data:`dyn3d.bench.questions.base.DIMENSIONS`.
GENERATORS: dict[str, Generator] = {
    "B1": kinematic.b1_displacement,
    "B2": kinematic.b2_motion_direction,
    "B3": kinematic.b3_rotation,
    "B4": kinematic.b4_rotation_trap,
    "B5": kinematic.b5_translation_trap,
    "B6": kinematic.b6_speed,
    "B7": object_direction.b7_direction_first,
    "B8": object_direction.b8_direction_last,
    "B9": object_distance.b9_distance_trend,
    "B10": object_distance.b10_nearest_to_camera,
    "B11": object_direction.b11_reanchored_direction,
    "B12": object_distance.b12_nearest_to_object,
    "B13": object_properties.b13_count,
    "B14": object_properties.b14_largest,
    "B15": object_direction.b15_causal_direction,
    "B16": object_properties.b16_unoccluded,
    "B17": traj_q.b17_motion_type,
    "B18": traj_q.b18_shape,
    "B19": kinematic.b19_path_length,
    "AO": appearance.ao_appearance_order,
    "D4": relative_direction.d4_direction_4way,
    "D3": relative_direction.d3_direction_3way,
    "D2": relative_direction.d2_direction_2way,
    "RT": route.rt_route_turn,
}


def question_id(scene_id: str, trajectory_name: str, type_id: str, ordinal: int) -> str:
    """``"{scene}:{trajectory}:{type}:{ordinal:02d}"`` — unique per question, stable across builds."""
    return f"{scene_id}:{trajectory_name}:{type_id}:{ordinal:02d}"


def generate_video_drafts(
    meta: Mapping[str, Any], cfg: GenerationConfig | None = None, source: str = "<metadata>"
) -> tuple[VideoContext, list[Draft]]:
    """Validate one video's metadata and run every configured generator on it.

    A video whose motion is outside the sane ranges of ``cfg`` yields no drafts.
    """
    cfg = cfg or GenerationConfig()
    ctx = VideoContext(meta, source)
    if not ctx.motion_in_range(cfg):
        return ctx, []
    drafts: list[Draft] = []
    for t in cfg.types:
        rate = cfg.keep_rate.get(t, 1.0)
        for d in GENERATORS[t](ctx, cfg):
            if rate >= 1.0 or seeded_rng(cfg.seed, ctx.scene_id, ctx.trajectory_name, t, d.ordinal, "keep").random() < rate:
                drafts.append(d)
    return ctx, drafts


def _config_digest(cfg: GenerationConfig) -> str:
    blob = json.dumps(cfg.as_dict(), sort_keys=True).encode("utf-8")
    return hashlib.sha256(blob).hexdigest()[:16]


def _row(ctx: VideoContext, d: Draft, pos: int, cfg: GenerationConfig, digest: str) -> dict[str, Any]:
    key = f"{cfg.seed}|{ctx.scene_id}|{ctx.trajectory_name}|{d.type_id}|{d.ordinal}|options".encode()
    byte = hashlib.sha256(key).digest()[0]
    if len(d.distractors) == 3:
        others = [d.distractors[i] for i in _PERMS_3[byte % 6]]
    else:  # the 3- and 2-way tasks: the two others in one of two orders, or the single other
        others = list(d.distractors) if byte % 2 == 0 else list(reversed(d.distractors))
    texts = others[:pos] + [d.correct] + others[pos:]
    options = [f"{letter}. {t}" for letter, t in zip(ANSWER_LETTERS[: len(texts)], texts, strict=True)]
    bucket = ctx.delta_d_bucket
    bucket = delta_d_bucket(ctx.delta_d_m) if bucket is None else float(bucket)
    return {
        "id": question_id(ctx.scene_id, ctx.trajectory_name, d.type_id, d.ordinal),
        "scene_id": ctx.scene_id,
        "trajectory_name": ctx.trajectory_name,
        "type_name": d.type_id,
        "question": d.stem + "\n" + "\n".join(options),
        "correct_answer": ANSWER_LETTERS[pos],
        "type_id": d.type_id,
        "dimension": DIMENSIONS[d.type_id],
        "trajectory_type": ctx.trajectory_type,
        "options": options,
        "answer_text": d.correct,
        "answer_value": None if d.answer_value is None else round(float(d.answer_value), 6),
        "is_trap": d.type_id in TRAP_TYPES,
        "trap": d.type_id in TRAP_TYPES,
        "keyframe_indices": list(ctx.keyframes),
        "frames": list(ctx.keyframes),
        "sampler": ctx.sampler,
        "delta_d_m": round(ctx.delta_d_m, 6),
        "delta_d_bucket": bucket,
        "duration_s": round(ctx.duration_s, 6),
        "motion_truth": ctx.motion_truth(),
        "facts": d.facts,
        "generator": {"name": "dyn3d.bench.questions", "version": QUESTIONS_VERSION, "seed": cfg.seed,
                      "config_sha256": digest},
        "qc": {"recomputed": False, "validation_passed": False},
    }


def generate_scene_questions(
    metas: Sequence[Mapping[str, Any]],
    cfg: GenerationConfig | None = None,
    sources: Sequence[str] | None = None,
) -> list[dict[str, Any]]:
    """Question rows of all videos of one scene, sorted by ``id``.

    Args:
        metas: the metadata dicts of the scene's videos (benchmark.md §3.2), one per trajectory.
        cfg: generation configuration (default :class:`GenerationConfig`).
        sources: file names for error messages, one per metadata dict.

    Returns:
        Rows in the schema of this module's docstring; ``qc`` is unset until
        :func:`dyn3d.bench.qc.verify_questions` passes them.

    Example:
        >>> rows = generate_scene_questions([])
        >>> rows
        []
    """
    cfg = cfg or GenerationConfig()
    if not metas:
        return []
    sources = list(sources) if sources is not None else [f"<metadata {i}>" for i in range(len(metas))]
    videos = [generate_video_drafts(m, cfg, s) for m, s in zip(metas, sources)]
    scene_ids = {ctx.scene_id for ctx, _ in videos}
    if len(scene_ids) != 1:
        raise MetadataError(f"generate_scene_questions: metadata of several scenes {sorted(scene_ids)}")
    names = [ctx.trajectory_name for ctx, _ in videos]
    if len(set(names)) != len(names):
        raise MetadataError(f"generate_scene_questions: duplicate trajectory_name in {names}")
    scene_id = scene_ids.pop()
    digest = _config_digest(cfg)
    counter = int(seeded_rng(cfg.seed, scene_id, "letters").integers(4))
    rows: list[dict[str, Any]] = []
    for t in cfg.types:
        for ctx, drafts in videos:
            for d in drafts:
                if d.type_id != t:
                    continue
                rows.append(_row(ctx, d, counter % (len(d.distractors) + 1), cfg, digest))
                counter += 1
    rows.sort(key=lambda r: str(r["id"]))
    return rows


def generate_questions(
    meta: Mapping[str, Any] | Sequence[Mapping[str, Any]], cfg: GenerationConfig | None = None
) -> list[dict[str, Any]]:
    """Question rows from one video's metadata dict or a list of one scene's metadata dicts."""
    metas = [meta] if isinstance(meta, Mapping) else list(meta)
    return generate_scene_questions(metas, cfg)
