"""HFPolicy: one transformers VLM object that ``bench eval`` evaluates and the GSPO/SFT trainers train.

Qwen2-VL, Qwen2.5-VL and Qwen3-VL (and every image-text-to-text checkpoint whose chat template takes
the same content list) go through one message builder, :func:`~dyn3d.models.chat.chat_messages`, one
image loader, :func:`dyn3d.models.images.load_images`, and one processor call,
:func:`~dyn3d.models.chat.processor_inputs` (the message helpers live in :mod:`dyn3d.models.chat` and
are re-exported here):

* evaluation (evaluation.md §2.1): one user turn whose content is one image entry per frame (in
  order) followed by one text entry; ``apply_chat_template(add_generation_prompt=True)``; processor
  ``max_pixels`` 200,704 (= 256·28²); greedy decoding, 256 new tokens; only the new tokens are
  decoded, special tokens skipped;
* training rows (benchmark.md §9.3, §9.4): the prompt text carries one ``<image>`` marker per image
  and the images go where the markers are; an optional system message comes first.

A prompt without markers is the evaluation layout, so ``"<image><image>Q?"`` and ``"Q?"`` with two
frames give the same messages. Loading goes through :func:`dyn3d.models.loading.load_vlm`
(AutoModelForImageTextToText + AutoProcessor, optional PEFT adapter).
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dyn3d.models.base import ContextLengthError, FailedResponse, context_overflow
from dyn3d.models.chat import (
    EVAL_MAX_PIXELS,
    IMAGE_MARKER,
    MESSAGE_BUILDERS,
    assistant_turn_ids,
    chat_messages,
    chat_text,
    processor_inputs,
)
from dyn3d.models.images import load_images

__all__ = [
    "HFPolicy",
    "IMAGE_MARKER",
    "EVAL_MAX_PIXELS",
    "MESSAGE_BUILDERS",
    "chat_messages",
    "chat_text",
    "assistant_turn_ids",
    "processor_inputs",
    "default_device",
]

Frames = Sequence[Any]  # paths or PIL images of one video, in temporal order
Item = tuple[Any, ...]
  # (frames, prompt) or (frames, prompt, response)


def default_device() -> str:
    """``cuda:$LOCAL_RANK`` when CUDA is present, else ``"cpu"`` (one GPU per rank)."""
    import torch

    if torch.cuda.is_available():
        return f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}"
    return "cpu"


def _model_device(model: Any) -> Any:
    dev = getattr(model, "device", None)
    if dev is None:
        dev = next(model.parameters()).device
    return dev


class HFPolicy:
    """A transformers VLM with its processor: evaluated through :meth:`generate`, trained through
    :meth:`encode` (the same object, so evaluation after a training step sees the new weights).

    Args:
        model: an image-text-to-text model (a trainer may replace it by its PEFT-wrapped version).
        processor: its multimodal processor.
        family: message layout, a key of :data:`MESSAGE_BUILDERS` (``"qwen"``).
        max_pixels: image processor pixel budget, set on ``processor``; ``None`` keeps the
            processor's own.
        max_new_tokens: generation budget (256, D3).
        system_prompt: default system message of :meth:`build_messages` (none in the paper).
        suppress_vision_tokens: forbid generating image/video/vision-start tokens (they carry no
            text and would desynchronise the multimodal position ids of models run from random
            init; real checkpoints never emit them).
        device: the label reported as ``device`` while the model is there (default: the model's).
        name: the model name evaluation records.

    Example:
        >>> import tempfile
        >>> from dyn3d.models.tiny import build_tiny_vlm
        >>> policy = HFPolicy.from_pretrained(build_tiny_vlm(tempfile.mkdtemp()), max_new_tokens=2)
        >>> policy.build_messages(["f1.jpg", "f2.jpg"], "Q?")[0]["content"][1:]
        [{'type': 'image'}, {'type': 'text', 'text': 'Q?'}]
        >>> len(policy.generate([([], "Q?")]))
        1
    """

    name = "hf"

    def __init__(
        self,
        model: Any,
        processor: Any,
        *,
        family: str = "qwen",
        max_pixels: int | None = None,
        max_new_tokens: int = 256,
        system_prompt: str | None = None,
        suppress_vision_tokens: bool = True,
        device: Any = None,
        name: str = "hf",
    ) -> None:
        if family not in MESSAGE_BUILDERS:
            raise ValueError(
                f"HFPolicy: family must be one of {sorted(MESSAGE_BUILDERS)}, got {family!r}"
            )
        if max_pixels is not None:
            from dyn3d.models.loading import set_max_pixels

            set_max_pixels(processor, max_pixels)
        self.model, self.processor = model, processor
        self.family = family
        self.max_pixels = max_pixels
        self.max_new_tokens = int(max_new_tokens)
        self.system_prompt = system_prompt
        self.suppress_vision_tokens = bool(suppress_vision_tokens)
        self._device_label = None if device is None else str(device)
        self.name = name

    @classmethod
    def from_pretrained(
        cls,
        name_or_path: str | Path,
        *,
        dtype: Any = None,
        device: Any = None,
        trust_remote_code: bool = False,
        adapter: str | Path | None = None,
        max_pixels: int | None = EVAL_MAX_PIXELS,
        image_processor_kwargs: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> HFPolicy:
        """Load model and processor with :func:`~dyn3d.models.loading.load_vlm`.

        Args:
            name_or_path: hub id or local directory of the (merged) checkpoint.
            dtype: ``"bfloat16"`` (paper), ``"float32"``, a torch dtype, or ``None`` (checkpoint
                default).
            device: where to move the model; ``None`` leaves it on CPU (trainers move it, after
                LoRA is added there); ``"auto"`` = :func:`default_device`.
            trust_remote_code: forwarded to transformers.
            adapter: optional PEFT adapter directory (e.g. the Kinematic-GSPO LoRA).
            max_pixels: image processor pixel budget (200,704); ``None`` keeps the checkpoint's.
            image_processor_kwargs: attributes set on the image processor (InternVL-HF: single tile).
            **kwargs: :class:`HFPolicy` options (``max_new_tokens``, ``system_prompt``, …).
        """
        from dyn3d.models.loading import load_vlm

        allowed = set(inspect.signature(cls.__init__).parameters) - {"self", "model", "processor"}
        for key in kwargs:
            if key not in allowed:  # fail before loading weights
                raise TypeError(f"HFPolicy.from_pretrained() got an unexpected keyword argument {key!r}")
        if device == "auto":
            device = default_device()
        model, processor = load_vlm(
            name_or_path,
            dtype=dtype,
            device=device,
            adapter_path=adapter,
            max_pixels=max_pixels,
            trust_remote_code=trust_remote_code,
            image_processor_kwargs=image_processor_kwargs,
        )
        kwargs.setdefault("name", f"hf:{name_or_path}")
        return cls(model, processor, max_pixels=max_pixels, device=device, **kwargs)

    # ------------------------------------------------------------------ reported settings

    @property
    def tokenizer(self) -> Any:
        return getattr(self.processor, "tokenizer", self.processor)

    @property
    def dtype(self) -> str:
        return str(getattr(self.model, "dtype", None))

    @property
    def device(self) -> str:
        """Where the model is (the ``device`` label it was loaded with while it is still there)."""
        import torch

        actual = torch.device(_model_device(self.model))
        if self._device_label is not None:
            want = torch.device(self._device_label)
            if want.type == actual.type and want.index in (None, actual.index):
                return self._device_label
        return str(actual)

    # ------------------------------------------------------------------ messages and inputs

    def build_messages(
        self,
        frames: Frames | int,
        prompt: str,
        *,
        system_prompt: str | None = None,
        where: str = "row",
    ) -> list[dict[str, Any]]:
        """Chat messages of one question: ``frames`` (or their count) and the user ``prompt``.

        ``system_prompt`` defaults to the policy's; see :func:`chat_messages` for the layout.
        """
        n = frames if isinstance(frames, int) else len(frames)
        builder = MESSAGE_BUILDERS[self.family]
        system = system_prompt if system_prompt is not None else self.system_prompt
        return builder(prompt, n, system_prompt=system, where=where)

    def prompt_text(
        self,
        frames: Frames | int,
        prompt: str,
        *,
        response: str | None = None,
        add_generation_prompt: bool = True,
        system_prompt: str | None = None,
        where: str = "row",
    ) -> str:
        """The chat-templated text of one question; with ``response``, the whole exchange (the
        assistant turn as the template renders it, no generation prompt)."""
        messages = self.build_messages(frames, prompt, system_prompt=system_prompt, where=where)
        if response is not None:
            messages.append({"role": "assistant", "content": [{"type": "text", "text": response}]})
            add_generation_prompt = False
        return chat_text(self.processor, messages, add_generation_prompt=add_generation_prompt)

    def encode(
        self,
        items: Sequence[Item],
        *,
        add_generation_prompt: bool = True,
        system_prompt: str | None = None,
        where: str | None = None,
    ) -> Any:
        """Processor inputs of a batch of ``(frames, prompt)`` or ``(frames, prompt, response)`` items.

        Frames are paths or PIL images (read with :func:`~dyn3d.models.images.load_images`);
        ``where`` prefixes error messages (missing image, marker count).

        Returns:
            a ``BatchFeature``: ``input_ids``/``attention_mask`` [N, L] left-padded, and the vision
            tensors of all images in item order (:func:`processor_inputs`).
        """
        texts: list[str] = []
        images: list[Any] = []
        for frames, prompt, *rest in items:
            imgs = load_images(frames, where=where)
            texts.append(
                self.prompt_text(
                    imgs,
                    prompt,
                    response=rest[0] if rest else None,
                    add_generation_prompt=add_generation_prompt,
                    system_prompt=system_prompt,
                    where=where or "row",
                )
            )
            images.extend(imgs)
        return processor_inputs(self.processor, texts, images)

    # ------------------------------------------------------------------ evaluation half (VLM)

    def _suppress_ids(self) -> list[int] | None:
        if not self.suppress_vision_tokens:
            return None
        cfg = getattr(self.model, "config", None)
        keys = ("image_token_id", "video_token_id", "vision_start_token_id")
        ids = [getattr(cfg, k, None) for k in keys]
        return [int(i) for i in ids if i is not None] or None

    def context_length(self) -> int | None:
        """Positions the language model was built for (``max_position_embeddings``), if it says."""
        cfg = getattr(self.model, "config", None)
        for c in (getattr(cfg, "text_config", None), cfg):
            n = getattr(c, "max_position_embeddings", None)
            if isinstance(n, int) and n > 0:
                return n
        return None

    def _over_context(self, inputs: Any, max_new_tokens: int) -> dict[int, str]:
        """``{item: reason}`` of the encoded prompts that leave no room for the answer."""
        limit = self.context_length()
        mask = inputs.get("attention_mask")
        if limit is None or mask is None:
            return {}
        reasons = [context_overflow(int(n), max_new_tokens, limit) for n in mask.sum(dim=1).tolist()]
        return {i: r for i, r in enumerate(reasons) if r is not None}

    def _run(self, items: Sequence[tuple[Frames, str]], gen: dict[str, Any]) -> list[str]:
        import torch

        inputs = self.encode(items)
        over = self._over_context(inputs, int(gen.get("max_new_tokens", self.max_new_tokens)))
        if over:  # answered silently, a truncated or garbled prompt would score as a real answer
            keep = [i for i in range(len(items)) if i not in over]
            done = iter(self._run([items[i] for i in keep], gen) if keep else [])
            return [FailedResponse(over[i]) if i in over else next(done) for i in range(len(items))]
        dev = _model_device(self.model)
        inputs = {k: (v.to(dev) if hasattr(v, "to") else v) for k, v in inputs.items()}
        kwargs: dict[str, Any] = {
            "max_new_tokens": self.max_new_tokens,
            "do_sample": False,
            "pad_token_id": self.tokenizer.pad_token_id,
        }
        suppress = self._suppress_ids()
        if suppress:
            kwargs["suppress_tokens"] = suppress
        kwargs.update(gen)
        training = bool(getattr(self.model, "training", False))
        self.model.eval()  # a trainer may hand the model over in train mode (dropout)
        try:
            with torch.no_grad():
                out = self.model.generate(**inputs, **kwargs)
        finally:
            if training:
                self.model.train()
        new = out[:, inputs["input_ids"].shape[1] :]
        return list(self.tokenizer.batch_decode(new, skip_special_tokens=True))

    # ------------------------------------------------------------------ likelihood scoring

    def response_ids(self, messages: list[dict[str, Any]], response: str) -> list[int]:
        """Token ids of ``response`` as the assistant turn the chat template renders after the
        generation prompt (the text and the end-of-turn tokens; what answer-only SFT trains on;
        :func:`assistant_turn_ids`)."""
        return assistant_turn_ids(self.processor, messages, response)

    def option_loglikelihood_stats(
        self, frames: Frames, prompt: str, options: Sequence[str]
    ) -> list[tuple[float, int]]:
        """``(summed log-likelihood, token count)`` of each option text as the response to ``prompt``.

        lmms-eval's ``multiple_choice`` output type: the context is the evaluation prompt (frames,
        then the prompt text, then the generation prompt); the continuation is the option text as
        the start of the assistant turn (:func:`assistant_turn_ids` with ``end_of_turn=False``: a
        model may go on after the answer text, as one trained on the reasoning layout does, so the
        end-of-turn token is not scored). The context runs once (frames included) and its key/value
        cache is shared by the options, which run together in one batch.

        Raises:
            ValueError: no options.
            ContextLengthError: the prompt and the longest option do not fit the model's context.
        """
        import torch

        if not options:
            raise ValueError("option_loglikelihood_stats: no options to score")
        imgs = load_images(frames)
        messages = self.build_messages(imgs, prompt)
        text = chat_text(self.processor, messages, add_generation_prompt=True)
        conts = [assistant_turn_ids(self.processor, messages, str(o), end_of_turn=False) for o in options]
        n, t = len(conts), max(len(c) for c in conts)
        pad = self.tokenizer.pad_token_id if self.tokenizer.pad_token_id is not None else 0
        ids = torch.full((n, t), int(pad), dtype=torch.long)
        mask = torch.zeros((n, t), dtype=torch.float32)
        for i, c in enumerate(conts):
            ids[i, : len(c)] = torch.as_tensor(c, dtype=torch.long)
            mask[i, : len(c)] = 1.0
        dev = _model_device(self.model)
        feed = {k: v.to(dev) for k, v in processor_inputs(self.processor, [text], list(imgs)).items()
                if hasattr(v, "to")}
        over = self._over_context(feed, t)
        if over:  # scored past its context, the model's numbers would look like a real answer
            raise ContextLengthError(over[0].replace("max_new_tokens", "the longest option's tokens"))
        ids, mask = ids.to(dev), mask.to(dev)
        training = bool(getattr(self.model, "training", False))
        self.model.eval()
        try:
            with torch.no_grad():
                ctx = self.model(**feed, use_cache=True, logits_to_keep=1)
                cache = getattr(ctx, "cache", None) or getattr(ctx, "past_key_values", None)
                cache.batch_repeat_interleave(n)
                # Continuations are right-padded and need no mask: padding only follows real tokens,
                # and causal attention keeps it from reaching them. Positions continue from the
                # context's (the model's stored rope deltas give multimodal RoPE its offset).
                rest = self.model(input_ids=ids[:, :-1], cache=cache, use_cache=True).logits if t > 1 else None
        finally:
            if training:
                self.model.train()
        first = ctx.logits[:, -1:, :].float().expand(n, 1, -1)
        logits = first if rest is None else torch.cat([first, rest.float()], dim=1)
        logps = logits.log_softmax(-1).gather(-1, ids.unsqueeze(-1)).squeeze(-1) * mask
        return [(float(logps[i].sum()), len(c)) for i, c in enumerate(conts)]

    def option_loglikelihoods(self, frames: Frames, prompt: str, options: Sequence[str]) -> list[float]:
        """Summed token log-likelihood of each option text as the response to ``prompt``
        (:meth:`option_loglikelihood_stats`; ``bench eval --protocol likelihood`` takes the argmax).

        Example:
            >>> import tempfile
            >>> from dyn3d.models.tiny import build_tiny_vlm
            >>> policy = HFPolicy.from_pretrained(build_tiny_vlm(tempfile.mkdtemp()))
            >>> scores = policy.option_loglikelihoods([], "Q?", ["yes", "no"])
            >>> len(scores), all(s < 0 for s in scores)
            (2, True)
        """
        return [s for s, _ in self.option_loglikelihood_stats(frames, prompt, options)]

    def generate(self, queries: Sequence[tuple[Frames, str]], **gen: Any) -> list[str]:
        """Greedy responses to ``(frames, prompt)`` pairs (the :class:`~dyn3d.models.base.VLM`
        protocol), batched; items without frames go in their own (text-only) batch.

        ``gen`` overrides the generation settings (``max_new_tokens``, ``do_sample``, …).
        """
        out: list[str | None] = [None] * len(queries)
        with_frames = [i for i, (f, _) in enumerate(queries) if len(f)]
        without = [i for i, (f, _) in enumerate(queries) if not len(f)]
        for group in (with_frames, without):
            if group:
                for i, r in zip(group, self._run([queries[i] for i in group], gen), strict=True):
                    out[i] = r
        return ["" if r is None else r for r in out]  # a FailedResponse is falsy: keep it
