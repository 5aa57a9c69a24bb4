"""dyn3d.bench: per-video metadata, questions, QC, statistics, exports and the benchmark build.

Layer L4 (``docs/architecture.md``): it reads scenes (:mod:`dyn3d.scenes`) and never imports
models, evaluation or training. Evaluation lives in :mod:`dyn3d.eval`.

The public names below are imported on first use, so that ``import dyn3d.bench`` stays cheap
and a user who only reads ScanNet++ scenes never imports transformers or the rasterizer.

* scenes -- :func:`load_scene`, :func:`load_scenes`, :func:`make_room` (embedded rooms), re-exported
  from :mod:`dyn3d.scenes`
* metadata -- :func:`build_metadata`, :func:`save_metadata`, :func:`load_metadata`
* questions -- :func:`generate_questions` (B1--B19), :func:`verify_questions` (independent QC)
* pipeline -- :func:`build`, :func:`merge`, :class:`BuildConfig`, :func:`export_instruct`,
  :func:`compute_stats`
"""

from __future__ import annotations

import importlib
from typing import Any

# ``build`` is both a submodule and a function; importing the function here, at package import,
# makes ``dyn3d.bench.build(...)`` the function however the submodule is imported later (Python
# binds a submodule to its parent's attribute only when it is first loaded).
from dyn3d.bench.build import BuildConfig as BuildConfig
from dyn3d.bench.build import build as build
from dyn3d.bench.build import merge as merge

_EXPORTS: dict[str, str] = {
    "Scene": "dyn3d.scenes",
    "SceneObject": "dyn3d.scenes",
    "SceneFormatError": "dyn3d.scenes",
    "DEFAULT_BACKGROUND_LABELS": "dyn3d.scenes",
    "load_scene": "dyn3d.scenes",
    "load_scenes": "dyn3d.scenes",
    "make_room": "dyn3d.scenes",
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
}

__all__ = sorted([*_EXPORTS, "BuildConfig", "build", "merge"])


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'dyn3d.bench' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
