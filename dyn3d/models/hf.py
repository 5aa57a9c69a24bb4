"""transformers image-text-to-text checkpoints (Qwen2-VL, Qwen2.5-VL, Qwen3-VL, …) as a :class:`VLM`.

Follows evaluation.md §2.1: one user turn whose content is one image entry per frame (in order)
followed by one text entry; ``apply_chat_template(add_generation_prompt=True)``; processor
``max_pixels`` 200,704 (= 256·28²); greedy decoding, 256 new tokens; only the new tokens are
decoded, special tokens skipped. Loading goes through :func:`dyn3d.models.loading.load_vlm`
(AutoModelForImageTextToText + AutoProcessor, optional PEFT adapter).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dyn3d.models.base import load_images

__all__ = ["HFVLM", "qwen_messages", "EVAL_MAX_PIXELS"]

EVAL_MAX_PIXELS = 200_704  # 256 * 28 * 28 (evaluation and SFT; RL rollouts use 100,352)


def qwen_messages(num_frames: int, prompt: str) -> list[dict[str, Any]]:
    """The Qwen-VL message layout: ``num_frames`` image entries, then the text.

    Example:
        >>> qwen_messages(2, "Q?")
        [{'role': 'user', 'content': [{'type': 'image'}, {'type': 'image'}, {'type': 'text', 'text': 'Q?'}]}]
    """
    content: list[dict[str, Any]] = [{"type": "image"} for _ in range(num_frames)]
    content.append({"type": "text", "text": prompt})
    return [{"role": "user", "content": content}]


def _default_device() -> str:
    import torch

    if torch.cuda.is_available():
        return f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}"
    return "cpu"


class HFVLM:
    """A transformers VLM answering ``(frames, prompt)`` pairs by batched greedy generation.

    Args:
        name_or_path: hub id or local directory of the (merged) checkpoint.
        dtype: ``"bfloat16"`` (paper), ``"float32"``, a torch dtype, or ``None`` (checkpoint
            default).
        device: ``"cpu"``, ``"cuda:0"``, …; ``None`` = ``cuda:$LOCAL_RANK`` when CUDA is present,
            else CPU (one GPU per rank under ``accelerate launch``/``torchrun``).
        adapter: optional PEFT adapter directory (e.g. the Kinematic-GSPO LoRA).
        max_pixels: image processor pixel budget (200,704).
        max_new_tokens: generation budget (256, D3).
        trust_remote_code: forwarded to transformers.
        suppress_vision_tokens: forbid generating image/video/vision-start tokens (they carry no
            text and would desynchronise the multimodal position ids of models run from random
            init; real checkpoints never emit them).
        model, processor: an already loaded pair (skips loading; for tests and notebooks).
    """

    name = "hf"

    def __init__(
        self,
        name_or_path: str | Path | None = None,
        *,
        dtype: Any = None,
        device: Any = None,
        adapter: str | Path | None = None,
        max_pixels: int | None = EVAL_MAX_PIXELS,
        max_new_tokens: int = 256,
        trust_remote_code: bool = False,
        suppress_vision_tokens: bool = True,
        model: Any = None,
        processor: Any = None,
    ) -> None:
        self.device = device if device is not None else _default_device()
        if model is None or processor is None:
            if name_or_path is None:
                raise ValueError("HFVLM: give name_or_path or both model and processor")
            from dyn3d.models.loading import load_vlm

            model, processor = load_vlm(
                name_or_path,
                dtype=dtype,
                device=self.device,
                adapter_path=adapter,
                max_pixels=max_pixels,
                trust_remote_code=trust_remote_code,
            )
        self.model, self.processor = model, processor
        self.max_new_tokens = int(max_new_tokens)
        self.max_pixels = max_pixels
        self.dtype = str(getattr(model, "dtype", dtype))
        tok = getattr(processor, "tokenizer", processor)
        tok.padding_side = "left"  # batched generation appends to the right end of every row
        self.tokenizer = tok
        self.suppress = None
        if suppress_vision_tokens:
            cfg = getattr(model, "config", None)
            ids = [getattr(cfg, k, None) for k in ("image_token_id", "video_token_id", "vision_start_token_id")]
            self.suppress = [int(i) for i in ids if i is not None] or None
        self.name = f"hf:{name_or_path}" if name_or_path is not None else "hf"

    def prompt_text(self, num_frames: int, prompt: str) -> str:
        """The chat-templated text for one question (what the tokenizer sees)."""
        return self.processor.apply_chat_template(
            qwen_messages(num_frames, prompt), tokenize=False, add_generation_prompt=True
        )

    def _run(self, items: Sequence[tuple[Sequence[str | Path], str]]) -> list[str]:
        import torch

        texts = [self.prompt_text(len(frames), prompt) for frames, prompt in items]
        images = [load_images(frames) for frames, _ in items]
        kwargs: dict[str, Any] = {"text": texts, "return_tensors": "pt", "padding": True}
        if any(images):
            kwargs["images"] = images
        inputs = self.processor(**kwargs)
        inputs = {k: (v.to(self.model.device) if hasattr(v, "to") else v) for k, v in inputs.items()}
        gen: dict[str, Any] = {
            "max_new_tokens": self.max_new_tokens,
            "do_sample": False,
            "pad_token_id": self.tokenizer.pad_token_id,
        }
        if self.suppress:
            gen["suppress_tokens"] = self.suppress
        with torch.no_grad():
            out = self.model.generate(**inputs, **gen)
        new = out[:, inputs["input_ids"].shape[1] :]
        return [s for s in self.tokenizer.batch_decode(new, skip_special_tokens=True)]

    def generate(self, batch: Sequence[tuple[Sequence[str | Path], str]]) -> list[str]:
        """Greedy responses, batched; items without frames go in their own (text-only) batch."""
        out: list[str | None] = [None] * len(batch)
        with_frames = [i for i, (f, _) in enumerate(batch) if len(f)]
        without = [i for i, (f, _) in enumerate(batch) if not len(f)]
        for group in (with_frames, without):
            if group:
                for i, r in zip(group, self._run([batch[i] for i in group])):
                    out[i] = r
        return [r or "" for r in out]
