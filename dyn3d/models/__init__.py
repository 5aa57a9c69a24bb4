"""dyn3d.models: the VLM contract and its adapters (layer L5, ``docs/architecture.md``).

* :class:`VLM` — the evaluation protocol: ``generate(batch of (frames, prompt)) -> list[str]``.
* :class:`TrainablePolicy` — the one contract of a model that is evaluated *and* trained:
  ``generate`` plus ``model``, ``processor`` and ``build_messages`` (:func:`check_policy`).
* :class:`HFPolicy` — a transformers VLM that is both evaluated (``generate``) and trained
  (``encode``): one message builder, one image loader (:func:`load_images`).
* :class:`InternVLChat`, :class:`OpenAIChat` — evaluation-only adapters (remote-code InternVL, any
  OpenAI-compatible server such as vLLM).
* :func:`load_vlm`, :func:`build_tiny_vlm` — transformers loading and the offline tiny Qwen-VLs.

Heavy dependencies (torch, transformers) are imported only when a model is built.
"""

from dyn3d.models.base import VLM, Query, QueryModel, TrainablePolicy, check_policy, respond
from dyn3d.models.images import load_images
from dyn3d.models.internvl import InternVLChat, internvl_pixel_values, internvl_question
from dyn3d.models.loading import load_vlm
from dyn3d.models.openai_compat import OpenAIChat
from dyn3d.models.policy import HFPolicy, chat_messages
from dyn3d.models.tiny import build_tiny_vlm

__all__ = [
    "VLM",
    "TrainablePolicy",
    "check_policy",
    "Query",
    "QueryModel",
    "respond",
    "HFPolicy",
    "chat_messages",
    "load_images",
    "InternVLChat",
    "internvl_question",
    "internvl_pixel_values",
    "OpenAIChat",
    "load_vlm",
    "build_tiny_vlm",
]
