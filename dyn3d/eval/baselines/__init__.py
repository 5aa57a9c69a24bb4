"""dyn3d.eval.baselines: the reference answerers VLMs are measured against.

* :class:`RandomBaseline` (chance), :class:`PriorBaseline` (``type-prior``: answer prior per question
  type, which *uses metadata*), :class:`OracleBaseline` (answers from metadata; must score 100 %) --
  :mod:`.reference`;
* :class:`TextPriorBaseline` (``text-prior``: answer prior per question stem, the blind baseline) --
  :mod:`.text_prior`;
* :class:`VisualChangeBaseline` (``visual-change``: kinematic/trajectory answers from image change
  alone, the Kinematic-Collapse shortcut) -- :mod:`.visual_change`;
* :class:`GeometryBaseline` -- classical monocular visual odometry on the keyframes
  (:func:`monocular_vo`, :func:`relative_motion`; :mod:`.visual_odometry`, :mod:`.geometry`).

They implement :class:`~dyn3d.models.base.QueryModel` (``answer(queries) -> list[str]``). Imported
on first use: the geometry baseline pulls in OpenCV and numpy.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS: dict[str, str] = {
    "RandomBaseline": "dyn3d.eval.baselines.reference",
    "PriorBaseline": "dyn3d.eval.baselines.reference",
    "OracleBaseline": "dyn3d.eval.baselines.reference",
    "normalize_option_text": "dyn3d.eval.baselines.reference",
    "GeometryBaseline": "dyn3d.eval.baselines.geometry",
    "TextPriorBaseline": "dyn3d.eval.baselines.text_prior",
    "VisualChangeBaseline": "dyn3d.eval.baselines.visual_change",
    "change_features": "dyn3d.eval.baselines.visual_change",
    "PairMotion": "dyn3d.eval.baselines.visual_odometry",
    "VOResult": "dyn3d.eval.baselines.visual_odometry",
    "monocular_vo": "dyn3d.eval.baselines.visual_odometry",
    "relative_motion": "dyn3d.eval.baselines.visual_odometry",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'dyn3d.eval.baselines' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
