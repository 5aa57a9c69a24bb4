"""dyn3d.models: VLM adapters and baselines shared by evaluation (:mod:`dyn3d.bench`) and training.

* :class:`VLM` — the protocol your model implements: ``generate(batch of (frames, prompt)) -> list[str]``.
* :func:`load_model` — build a model from a SPEC string (``hf:PATH``, ``internvl:PATH``,
  ``openai:URL@MODEL``, ``random[:SEED]``, ``prior:TRAIN.jsonl``, ``oracle``, ``geometry``,
  ``py:module:factory``).
* :func:`load_vlm`, :func:`build_tiny_vlm` — transformers loading and the offline tiny Qwen-VLs.

Heavy dependencies (torch, transformers, OpenCV) are imported only when a model is built.
"""

from dyn3d.models.base import VLM, Query, QueryModel, respond
from dyn3d.models.baselines import OracleBaseline, PriorBaseline, RandomBaseline
from dyn3d.models.hf import HFVLM, qwen_messages
from dyn3d.models.internvl import InternVLChat, internvl_pixel_values, internvl_question
from dyn3d.models.loading import load_vlm
from dyn3d.models.openai_compat import OpenAIChat
from dyn3d.models.registry import load_model, parse_spec
from dyn3d.models.tiny import build_tiny_vlm
from dyn3d.models.visual_odometry import GeometryBaseline, monocular_vo, relative_motion

__all__ = [
    "VLM",
    "Query",
    "QueryModel",
    "respond",
    "load_model",
    "parse_spec",
    "HFVLM",
    "qwen_messages",
    "InternVLChat",
    "internvl_question",
    "internvl_pixel_values",
    "OpenAIChat",
    "RandomBaseline",
    "PriorBaseline",
    "OracleBaseline",
    "GeometryBaseline",
    "monocular_vo",
    "relative_motion",
    "load_vlm",
    "build_tiny_vlm",
]
