"""dyn3d.bench: scenes, per-video metadata, questions, the benchmark build and its evaluation.

The public names below are imported on first use, so that ``import dyn3d.bench`` stays cheap
and a user who only reads ScanNet++ scenes never imports transformers or the rasterizer.

* scenes -- :func:`load_scene`, :func:`load_scenes`, :func:`make_room` (embedded rooms)
* metadata -- :func:`build_metadata`, :func:`save_metadata`, :func:`load_metadata`
* questions -- :func:`generate_questions` (B1--B19), :func:`verify_questions` (independent QC)
* pipeline -- :func:`build`, :func:`merge`, :class:`BuildConfig`, :func:`export_instruct`
* evaluation -- :func:`evaluate`, :class:`EvalConfig`, :func:`merge_results`,
  :func:`parse_answer`, :func:`build_prompt`, :func:`summarize`, :func:`evaluate_vsi`
"""

from __future__ import annotations

import importlib
from typing import Any

# ``build`` and ``evaluate`` are both submodules and functions; importing the functions here, at
# package import, makes ``dyn3d.bench.build(...)`` the function however the submodule is imported
# later (Python binds a submodule to its parent's attribute only when it is first loaded).
from dyn3d.bench.build import BuildConfig as BuildConfig
from dyn3d.bench.build import build as build
from dyn3d.bench.build import merge as merge
from dyn3d.bench.evaluate import EvalConfig as EvalConfig
from dyn3d.bench.evaluate import evaluate as evaluate
from dyn3d.bench.evaluate import merge_results as merge_results

_EXPORTS: dict[str, str] = {
    "Scene": "dyn3d.bench.scannetpp",
    "SceneObject": "dyn3d.bench.scannetpp",
    "SceneFormatError": "dyn3d.bench.scannetpp",
    "DEFAULT_BACKGROUND_LABELS": "dyn3d.bench.scannetpp",
    "load_scene": "dyn3d.bench.scannetpp",
    "load_scenes": "dyn3d.bench.scannetpp",
    "make_room": "dyn3d.bench.synthetic",
    "build_metadata": "dyn3d.bench.metadata",
    "save_metadata": "dyn3d.bench.metadata",
    "load_metadata": "dyn3d.bench.metadata",
    "MetadataFormatError": "dyn3d.bench.metadata",
    "generate_questions": "dyn3d.bench.questions",
    "GenerationConfig": "dyn3d.bench.questions",
    "verify_questions": "dyn3d.bench.qc",
    "QCError": "dyn3d.bench.qc",
    "export_instruct": "dyn3d.bench.export",
    "compute_stats": "dyn3d.bench.stats",
    "build_prompt": "dyn3d.bench.evaluate",
    "parse_answer": "dyn3d.bench.parse",
    "summarize": "dyn3d.bench.report",
    "evaluate_vsi": "dyn3d.bench.vsi",
}

__all__ = sorted([*_EXPORTS, "BuildConfig", "build", "merge", "EvalConfig", "evaluate", "merge_results"])


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'dyn3d.bench' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
