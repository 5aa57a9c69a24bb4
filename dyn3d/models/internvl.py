"""InternVL 3.5 through its remote-code chat helper (evaluation.md §2.2).

Each frame: RGB → 448×448 bicubic (aspect ratio not kept) → ImageNet mean/std → one tile
(``num_patches_list`` all 1). Text: ``Frame {i}: <image>`` lines (i = 1..k), then the prompt. The
model's own conversation template applies (no system prompt). Greedy decoding; ``max_new_tokens``
256 by decision D3 (the authors' script used 32; pass ``max_new_tokens=32`` to reproduce it).

A question whose prompt (frames included) and ``max_new_tokens`` do not fit the language model's
context is never sent to ``chat``: it comes back as a :class:`~dyn3d.models.base.FailedResponse`
with the reason, as with ``hf:`` (the chat helper would answer it silently, past the positions the
model was trained for). The count is the one the chat helper tokenizes
(:meth:`InternVLChat.prompt_tokens`).

No InternVL checkpoint exists offline, so tests drive :class:`InternVLChat` with models of their own
that implement ``chat(tokenizer, pixel_values, question, generation_config, num_patches_list=…)``.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dyn3d.models.base import ContextLengthError, FailedResponse, context_overflow
from dyn3d.models.images import load_images

__all__ = [
    "InternVLChat", "internvl_question", "internvl_pixel_values", "internvl_context_length", "IMAGENET_MEAN",
    "IMAGENET_STD", "IMG_START", "IMG_END", "IMG_CONTEXT",
]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
TILE = 448
#: The tokens InternVL's chat helper puts in place of each ``<image>``: start, ``num_image_token``
#: context tokens per tile, end.
IMG_START, IMG_END, IMG_CONTEXT = "<img>", "</img>", "<IMG_CONTEXT>"
#: transformers' ``model_max_length`` of a tokenizer that states none (about 1e30): no bound.
_NO_BOUND = 10**12


def internvl_question(num_frames: int, prompt: str) -> str:
    """``Frame i: <image>`` lines then the prompt.

    Example:
        >>> internvl_question(2, "Q?\\n\\nPlease answer with the option letter.")
        'Frame 1: <image>\\nFrame 2: <image>\\nQ?\\n\\nPlease answer with the option letter.'
    """
    return "".join(f"Frame {i}: <image>\n" for i in range(1, num_frames + 1)) + prompt


def internvl_context_length(config: Any, tokenizer: Any = None) -> int | None:
    """Positions InternVL's language model was built for, or ``None`` if nothing says.

    ``max_position_embeddings`` of the remote code's ``llm_config`` (or of transformers' own
    ``text_config``, or of the config itself); else the tokenizer's ``model_max_length`` when it is
    a real bound (transformers sets about 1e30 where a tokenizer states none).

    Example:
        >>> from types import SimpleNamespace as NS
        >>> internvl_context_length(NS(llm_config=NS(max_position_embeddings=40960)))
        40960
        >>> internvl_context_length(NS(), NS(model_max_length=8192)), internvl_context_length(NS())
        (8192, None)
    """
    for c in (getattr(config, "llm_config", None), getattr(config, "text_config", None), config):
        n = c.get("max_position_embeddings") if isinstance(c, dict) else getattr(c, "max_position_embeddings", None)
        if isinstance(n, int) and not isinstance(n, bool) and n > 0:
            return n
    n = getattr(tokenizer, "model_max_length", None)
    return n if isinstance(n, int) and 0 < n < _NO_BOUND else None


def internvl_pixel_values(frames: Sequence[str | Path], size: int = TILE) -> Any:
    """Frames → ``pixel_values`` [k, 3, size, size] float32 (one tile per frame, ImageNet norm)."""
    import torch
    from PIL import Image

    mean = np.array(IMAGENET_MEAN, np.float32)
    std = np.array(IMAGENET_STD, np.float32)
    tiles = []
    for im in load_images(frames):
        arr = np.asarray(im.resize((size, size), Image.BICUBIC), np.float32) / 255.0
        tiles.append(torch.from_numpy(((arr - mean) / std).transpose(2, 0, 1).copy()))
    if not tiles:
        return torch.zeros((0, 3, size, size))
    return torch.stack(tiles)


class InternVLChat:
    """InternVL 3.5 as a :class:`~dyn3d.models.base.VLM` (one ``chat`` call per question).

    Args:
        model: the InternVL model (its remote-code ``chat`` helper; loading such a checkpoint needs
            ``trust_remote_code=True``, which is never the default).
        tokenizer: its slow tokenizer.
        max_new_tokens: 256 (D3); the authors used 32.
        dtype: dtype of ``pixel_values`` (the model's dtype by default).
    """

    name = "internvl"

    def __init__(self, model: Any, tokenizer: Any, *, max_new_tokens: int = 256, dtype: Any = None) -> None:
        self.model = model
        self.tokenizer = tokenizer
        self.max_new_tokens = int(max_new_tokens)
        self.dtype = dtype if dtype is not None else getattr(model, "dtype", None)

    @classmethod
    def from_pretrained(
        cls,
        name_or_path: str | Path,
        *,
        dtype: Any = "bfloat16",
        device: Any = None,
        max_new_tokens: int = 256,
        trust_remote_code: bool = False,
    ) -> InternVLChat:
        """Load the model (bf16) and slow tokenizer (needs the weights locally).

        InternVL's chat helper is the checkpoint's own code: it runs only with
        ``trust_remote_code=True`` (``--trust-remote-code``); otherwise a checkpoint that declares
        an ``auto_map`` is refused by :func:`~dyn3d.models.loading.check_checkpoint`.
        """
        from dyn3d.models.loading import check_checkpoint

        # before transformers is even imported: a refusal costs nothing
        check_checkpoint(name_or_path, trust_remote_code=trust_remote_code, who="internvl")
        import torch
        from transformers import AutoModel, AutoTokenizer

        if isinstance(dtype, str):
            dtype = getattr(torch, dtype)
        model = AutoModel.from_pretrained(str(name_or_path), dtype=dtype, trust_remote_code=trust_remote_code)
        if device is None:
            device = "cuda" if torch.cuda.is_available() else "cpu"
        model = model.to(device).eval()
        tok = AutoTokenizer.from_pretrained(
            str(name_or_path), trust_remote_code=trust_remote_code, use_fast=False
        )
        out = cls(model, tok, max_new_tokens=max_new_tokens, dtype=dtype)
        out.name = f"internvl:{name_or_path}"
        return out

    def context_length(self) -> int | None:
        """Positions the language model was built for (:func:`internvl_context_length`), if it says."""
        return internvl_context_length(getattr(self.model, "config", None), self.tokenizer)

    def chat_query(self, num_frames: int, prompt: str) -> str:
        """The text InternVL's chat helper tokenizes for one question.

        The question (:func:`internvl_question`) as the user turn of the model's conversation
        template (``conv_template`` with its ``system_message``), then an open assistant turn; each
        ``<image>`` (one tile per frame) as ``<img>``, ``num_image_token`` ``<IMG_CONTEXT>``,
        ``</img>``. A model without ``conv_template`` gets the bare question, and one without
        ``num_image_token`` no context tokens: the count is then a lower bound.
        """
        question = internvl_question(num_frames, prompt)
        conv = getattr(self.model, "conv_template", None)
        if all(hasattr(conv, a) for a in ("roles", "append_message", "get_prompt")):
            conv = copy.deepcopy(conv)  # the helper starts from a fresh template each call
            if hasattr(self.model, "system_message"):
                conv.system_message = self.model.system_message
            conv.append_message(conv.roles[0], question)
            conv.append_message(conv.roles[1], None)
            question = conv.get_prompt()
        tile = IMG_START + IMG_CONTEXT * int(getattr(self.model, "num_image_token", 0) or 0) + IMG_END
        for _ in range(num_frames):
            question = question.replace("<image>", tile, 1)
        return question

    def prompt_tokens(self, num_frames: int, prompt: str) -> int:
        """Tokens the language model reads for one question, frames included (:meth:`chat_query`)."""
        return len(self.tokenizer(self.chat_query(num_frames, prompt))["input_ids"])

    def check_context(self, num_frames: int, prompt: str) -> None:
        """Raise :class:`~dyn3d.models.base.ContextLengthError` if the question and
        ``max_new_tokens`` do not fit the context (nothing is checked where the model states none)."""
        limit = self.context_length()
        if limit is None:
            return
        reason = context_overflow(self.prompt_tokens(num_frames, prompt), self.max_new_tokens, limit)
        if reason is not None:
            raise ContextLengthError(reason)

    def generate(self, batch: Sequence[tuple[Sequence[str | Path], str]]) -> list[str]:
        """One ``chat`` call per question; a question that does not fit the context is a
        :class:`~dyn3d.models.base.FailedResponse` with the reason (:meth:`check_context`)."""
        out: list[str] = []
        config = {"max_new_tokens": self.max_new_tokens, "do_sample": False}
        device = getattr(self.model, "device", "cpu")
        for frames, prompt in batch:
            try:
                self.check_context(len(frames), prompt)
            except ContextLengthError as err:  # answered, it would score as a real answer
                out.append(FailedResponse(str(err)))
                continue
            pv = internvl_pixel_values(frames)
            if self.dtype is not None:
                pv = pv.to(self.dtype)
            pv = pv.to(device)
            question = internvl_question(len(frames), prompt)
            resp = self.model.chat(
                self.tokenizer,
                pv if len(frames) else None,
                question,
                dict(config),
                num_patches_list=[1] * len(frames),
            )
            out.append(resp if isinstance(resp, str) else str(resp[0]))
        return out
