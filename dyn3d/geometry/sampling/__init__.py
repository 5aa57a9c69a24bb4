"""Keyframe samplers: SE(3)-FPS (the paper's), uniform, and the optical-flow proxy.

Every sampler keeps the first and the last frame. The functions (:func:`se3_fps`,
:func:`uniform_frames`, :func:`flow_fps`) return ascending frame indices as a ``LongTensor``; the
sampler objects implement :class:`FrameSampler` (``sampler(c2w, k, *, frames=None) -> list[int]``,
``sampler.candidates(n)``), the interface the build takes, so users plug in their own.

* :mod:`.protocol` -- :class:`FrameSampler`;
* :mod:`.percentile` -- exact, memory-bounded percentile of pairwise distances (SE(3)-FPS's D_max);
* :mod:`.se3fps` -- :func:`se3_fps`, :class:`SE3FPSSampler`;
* :mod:`.uniform` -- :func:`uniform_frames`, :class:`UniformSampler`;
* :mod:`.flow` -- :func:`flow_fps`, :func:`flow_candidates`, :class:`FlowSampler`.

Example:
    >>> sorted(BUILTIN_SAMPLERS)
    ['flow', 'se3fps', 'uniform']
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from dyn3d.spec import FRAME_SETS

from .flow import FlowFPSConfig, FlowSampler, flow_candidates, flow_fps
from .percentile import DENSE_BLOCK_ELEMENTS, pairwise_distance_percentile
from .protocol import FrameSampler
from .se3fps import SE3FPSSampler, se3_fps
from .uniform import UniformSampler, uniform_frames

__all__ = [
    "FrameSampler",
    "SE3FPSSampler",
    "UniformSampler",
    "FlowSampler",
    "BUILTIN_SAMPLERS",
    "se3_fps",
    "pairwise_distance_percentile",
    "uniform_frames",
    "flow_fps",
    "flow_candidates",
    "FlowFPSConfig",
    "DENSE_BLOCK_ELEMENTS",
]

#: The built-in frame sets, keyed by :data:`dyn3d.spec.FRAME_SETS` (read-only; the samplers are
#: frozen dataclasses, so sharing one instance is safe).
_BUILTIN_CLASSES = {"se3fps": SE3FPSSampler, "uniform": UniformSampler, "flow": FlowSampler}
BUILTIN_SAMPLERS: Mapping[str, FrameSampler] = MappingProxyType({n: _BUILTIN_CLASSES[n]() for n in FRAME_SETS})
