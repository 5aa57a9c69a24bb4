"""dyn3d.eval: evaluating a model on Dyn-3D and VSI-Bench (layer L6, ``docs/architecture.md``).

Above the benchmark (:mod:`dyn3d.bench`) and the model adapters (:mod:`dyn3d.models`), below
training (:mod:`dyn3d.rl`) and the apps. The public names below are imported on first use, so that
``import dyn3d.eval`` stays cheap.

* run -- :func:`evaluate` (resumable, sharded), :class:`EvalConfig`, :func:`merge_results`
  (:mod:`.run`, :mod:`.config`, :mod:`.results`);
* prompt and parser -- :func:`build_prompt` (:mod:`.prompt`), :func:`parse_answer` (:mod:`.answer_parser`);
* reports -- :func:`summarize`, :func:`write_reports` (:mod:`.report`);
* VSI-Bench -- :func:`evaluate_vsi` (:mod:`.vsi`);
* models -- :func:`load_model`, :func:`parse_spec` (SPEC strings, :mod:`.registry`);
* vision ablations -- :data:`FRAMES_MODES`, :func:`apply_frames_mode` (:mod:`.frames_mode`);
  bootstrap CIs -- :func:`bootstrap_ci`, :func:`paired_bootstrap_diff` (:mod:`.intervals`);
* baselines -- :class:`RandomBaseline`, :class:`PriorBaseline` (type-prior), :class:`TextPriorBaseline`,
  :class:`VisualChangeBaseline`, :class:`OracleBaseline`, :class:`GeometryBaseline`, :func:`monocular_vo`, :func:`relative_motion` (:mod:`.baselines`).

Example:
    >>> from dyn3d.eval import parse_answer
    >>> parse_answer("<answer>C</answer>").letter
    'C'
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS: dict[str, str] = {
    "evaluate": "dyn3d.eval.run",
    "run_queries": "dyn3d.eval.run",
    "EvalConfig": "dyn3d.eval.config",
    "merge_results": "dyn3d.eval.results",
    "read_results": "dyn3d.eval.results",
    "load_questions": "dyn3d.eval.questions",
    "build_prompt": "dyn3d.eval.prompt",
    "parse_answer": "dyn3d.eval.answer_parser",
    "summarize": "dyn3d.eval.report",
    "write_reports": "dyn3d.eval.report",
    "evaluate_vsi": "dyn3d.eval.vsi",
    "load_model": "dyn3d.eval.registry",
    "parse_spec": "dyn3d.eval.registry",
    "RandomBaseline": "dyn3d.eval.baselines.reference",
    "PriorBaseline": "dyn3d.eval.baselines.reference",
    "OracleBaseline": "dyn3d.eval.baselines.reference",
    "GeometryBaseline": "dyn3d.eval.baselines.geometry",
    "TextPriorBaseline": "dyn3d.eval.baselines.text_prior",
    "VisualChangeBaseline": "dyn3d.eval.baselines.visual_change",
    "FRAMES_MODES": "dyn3d.eval.frames_mode",
    "apply_frames_mode": "dyn3d.eval.frames_mode",
    "bootstrap_ci": "dyn3d.eval.intervals",
    "paired_bootstrap_diff": "dyn3d.eval.intervals",
    "vision_ablation": "dyn3d.eval.report",
    "monocular_vo": "dyn3d.eval.baselines.visual_odometry",
    "relative_motion": "dyn3d.eval.baselines.visual_odometry",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'dyn3d.eval' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
