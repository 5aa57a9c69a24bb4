"""InternVL 3.5 through its remote-code chat helper (evaluation.md §2.2).

Each frame: RGB → 448×448 bicubic (aspect ratio not kept) → ImageNet mean/std → one tile
(``num_patches_list`` all 1). Text: ``Frame {i}: <image>`` lines (i = 1..k), then the prompt. The
model's own conversation template applies (no system prompt). Greedy decoding; ``max_new_tokens``
256 by decision D3 (the authors' script used 32; pass ``max_new_tokens=32`` to reproduce it).

No tiny InternVL exists offline, so tests drive :class:`InternVLChat` with a mock that implements
``chat(tokenizer, pixel_values, question, generation_config, num_patches_list=…)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dyn3d.models.images import load_images

__all__ = ["InternVLChat", "internvl_question", "internvl_pixel_values", "IMAGENET_MEAN", "IMAGENET_STD"]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
TILE = 448


def internvl_question(num_frames: int, prompt: str) -> str:
    """``Frame i: <image>`` lines then the prompt.

    Example:
        >>> internvl_question(2, "Q?\\n\\nPlease answer with the option letter.")
        'Frame 1: <image>\\nFrame 2: <image>\\nQ?\\n\\nPlease answer with the option letter.'
    """
    return "".join(f"Frame {i}: <image>\n" for i in range(1, num_frames + 1)) + prompt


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

    def generate(self, batch: Sequence[tuple[Sequence[str | Path], str]]) -> list[str]:
        out = []
        config = {"max_new_tokens": self.max_new_tokens, "do_sample": False}
        device = getattr(self.model, "device", "cpu")
        for frames, prompt in batch:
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
