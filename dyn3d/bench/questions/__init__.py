"""Deterministic multiple-choice question generators B1–B19 (+ appearance order).

One module per family: :mod:`~dyn3d.bench.questions.kinematic` (B1–B6, B19),
:mod:`~dyn3d.bench.questions.object_direction` (B7, B8, B11, B15),
:mod:`~dyn3d.bench.questions.object_distance` (B9, B10, B12),
:mod:`~dyn3d.bench.questions.object_properties` (B13, B14, B16),
:mod:`~dyn3d.bench.questions.trajectory` (B17, B18) and
:mod:`~dyn3d.bench.questions.appearance` (AO, a training-only task). Each generator maps the
per-video metadata dict of benchmark.md §3.2 to zero or more questions;
:func:`generate_scene_questions` assembles rows with balanced answer letters.
"""

from dyn3d.bench.questions.base import (
    BENCHMARK_TYPES,
    DIMENSIONS,
    EXTRA_TYPES,
    TRAP_TYPES,
    Draft,
    GenerationConfig,
    MetadataError,
    VideoContext,
    seeded_rng,
)
from dyn3d.bench.questions.bins import BINS, bin_index
from dyn3d.bench.questions.generate import (
    GENERATORS,
    QUESTIONS_VERSION,
    generate_questions,
    generate_scene_questions,
    generate_video_drafts,
    question_id,
)

__all__ = [
    "BENCHMARK_TYPES",
    "BINS",
    "DIMENSIONS",
    "EXTRA_TYPES",
    "GENERATORS",
    "QUESTIONS_VERSION",
    "TRAP_TYPES",
    "Draft",
    "GenerationConfig",
    "MetadataError",
    "VideoContext",
    "bin_index",
    "generate_questions",
    "generate_scene_questions",
    "generate_video_drafts",
    "question_id",
    "seeded_rng",
]
