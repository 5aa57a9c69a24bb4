"""Rollout samplers: the :class:`Sampler` protocol and the default Hugging Face ``generate`` sampler.

A sampler turns a :class:`RolloutRequest` (P prompts, G generations each) into P·G completion
token-id lists, prompt-major (the G completions of prompt p are entries p·G … p·G + G − 1), each
ending at (and including) the first end-of-sequence token or cut at ``max_new_tokens``. Plug in
vLLM or a server by implementing ``__call__(model, processor, request)``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import torch
from torch import Tensor

__all__ = [
    "RolloutRequest",
    "Sampler",
    "HFGenerateSampler",
    "multimodal_token_ids",
    "eos_token_ids",
]


@dataclass
class RolloutRequest:
    """What a sampler receives.

    Attributes:
        prompts: P chat-formatted prompt texts (with the model's image placeholders).
        images: P lists of PIL images.
        num_generations: G.
        inputs: collated processor outputs of the P·G repeated prompts (left-padded, on the model's
            device), ready for ``model.generate(**inputs)``.
        max_new_tokens, temperature, top_p, top_k: sampling settings (``top_k`` None/0 = off).
        suppress_token_ids: token ids that must never be sampled.
        eos_token_ids: ids that end a completion.
        pad_token_id: padding id.
        do_sample: ``False`` asks for greedy decoding (the validation probe's pass@1); the
            sampling settings are then ignored.
    """

    prompts: list[str]
    images: list[list[Any]]
    num_generations: int
    inputs: dict[str, Tensor]
    max_new_tokens: int
    temperature: float = 1.0
    top_p: float = 1.0
    top_k: int | None = None
    suppress_token_ids: tuple[int, ...] = ()
    eos_token_ids: tuple[int, ...] = ()
    pad_token_id: int = 0
    do_sample: bool = True


@runtime_checkable
class Sampler(Protocol):
    """``sampler(model, processor, request) -> list[list[int]]`` (P·G completions, prompt-major)."""

    def __call__(self, model: Any, processor: Any, request: RolloutRequest) -> list[list[int]]: ...


def multimodal_token_ids(model: Any, processor: Any) -> tuple[int, ...]:
    """Image/video placeholder and vision-start/end token ids the policy must never emit."""
    ids: set[int] = set()
    cfg = getattr(model, "config", None)
    for name in (
        "image_token_id",
        "video_token_id",
        "vision_start_token_id",
        "vision_end_token_id",
        "image_token_index",
    ):
        v = getattr(cfg, name, None)
        if isinstance(v, int) and v >= 0:
            ids.add(v)
    tok = getattr(processor, "tokenizer", processor)
    for name in ("image_token", "video_token", "vision_start_token", "vision_end_token"):
        t = getattr(processor, name, None)
        if isinstance(t, str):
            i = tok.convert_tokens_to_ids(t)
            if isinstance(i, int) and i >= 0 and i != tok.unk_token_id:
                ids.add(i)
    return tuple(sorted(ids))


def eos_token_ids(model: Any, processor: Any) -> tuple[int, ...]:
    """End-of-sequence ids from the generation config and the tokenizer."""
    ids: set[int] = set()
    gen = getattr(model, "generation_config", None)
    e = getattr(gen, "eos_token_id", None)
    if isinstance(e, int):
        ids.add(e)
    elif isinstance(e, list | tuple):
        ids.update(int(x) for x in e)
    tok = getattr(processor, "tokenizer", processor)
    if getattr(tok, "eos_token_id", None) is not None:
        ids.add(int(tok.eos_token_id))
    return tuple(sorted(ids))


def _unwrap(model: Any) -> Any:
    while not hasattr(model, "generate") and hasattr(model, "module"):
        model = model.module
    return model


@contextlib.contextmanager
def _gathered_for_generation(model: Any) -> Iterator[Any]:
    """Yield a module with ``generate``; under FSDP / ZeRO-3 the full parameters are gathered."""
    try:
        from torch.distributed.fsdp import FullyShardedDataParallel as FSDP
    except ImportError:  # pragma: no cover
        FSDP = None  # type: ignore[assignment]
    if FSDP is not None and isinstance(model, FSDP):
        with FSDP.summon_full_params(model, writeback=False, recurse=True):
            yield model.module
        return
    if _is_fsdp2(model):
        # FSDP2 gathers a module's shards in its own forward hooks only; generate runs the vision
        # tower (held in the root's shard group) outside the root's forward, so gather the root's
        # parameters for the whole call (the decoder layers still gather theirs per forward).
        # The root must be initialised first, or the vision blocks, run before any root forward,
        # would each make themselves a root; FSDP2 has no public call for it (idempotent).
        model._get_fsdp_state()._lazy_init()
        model.unshard()
        try:
            yield _unwrap(model)
        finally:
            model.reshard()
        return
    if type(model).__name__ == "DeepSpeedEngine":
        import deepspeed  # type: ignore[import-not-found]

        params = list(model.module.parameters())
        with deepspeed.zero.GatheredParameters(params, enabled=True):
            yield model.module
        return
    yield _unwrap(model)


def _is_fsdp2(model: Any) -> bool:
    """Whether ``model`` is sharded with FSDP2 (``fully_shard``) over more than one process."""
    import torch.distributed as dist

    try:
        from torch.distributed.fsdp import FSDPModule
    except ImportError:  # pragma: no cover
        return False
    return isinstance(model, FSDPModule) and dist.is_initialized() and dist.get_world_size() > 1


def truncate_at_eos(ids: list[int], eos: set[int], pad: int) -> list[int]:
    """Cut after the first eos (kept). ``generate`` pads only after an eos, so a row without one
    ran to ``max_new_tokens`` and is returned whole."""
    for i, t in enumerate(ids):
        if t in eos:
            return ids[: i + 1]
    return ids


class HFGenerateSampler:
    """Sample with ``model.generate`` (do_sample), suppressing multimodal placeholder tokens.

    A fresh ``GenerationConfig`` is built from the request, so a checkpoint's own
    ``generation_config.json`` (e.g. Qwen's top-k 20, temperature 0.7) never leaks into RL sampling.
    Each completion is cut after its first eos (``generate`` pads finished rows); one cut at
    ``max_new_tokens`` keeps all its tokens.

    Example:
        >>> from dyn3d.rl.sampler import HFGenerateSampler, Sampler
        >>> isinstance(HFGenerateSampler(), Sampler)
        True
    """

    def __init__(self, **generate_kwargs: Any) -> None:
        self.generate_kwargs = generate_kwargs

    def __call__(self, model: Any, processor: Any, request: RolloutRequest) -> list[list[int]]:
        from transformers import GenerationConfig

        sampling = (
            {"do_sample": True, "temperature": request.temperature, "top_p": request.top_p,
             "top_k": request.top_k or 0}
            if request.do_sample
            else {"do_sample": False}
        )
        gen = GenerationConfig(
            **sampling,
            max_new_tokens=request.max_new_tokens,
            min_new_tokens=0,
            eos_token_id=list(request.eos_token_ids) or None,
            pad_token_id=request.pad_token_id,
            suppress_tokens=list(request.suppress_token_ids) or None,
            repetition_penalty=1.0,
            num_return_sequences=1,
            use_cache=True,
        )
        prompt_len = request.inputs["input_ids"].shape[1]
        was_training = getattr(model, "training", False)
        with _gathered_for_generation(model) as m, torch.no_grad():
            m.eval()
            kwargs = dict(self.generate_kwargs)
            if _is_fsdp2(m):
                # every rank must run as many forwards as the slowest one (each all-gathers the
                # shards); transformers detects only its own FSDP2 wrapping, not accelerate's
                kwargs.setdefault("synced_gpus", True)
            out = m.generate(**request.inputs, generation_config=gen, **kwargs)
            if was_training:
                m.train()
        seqs = out if isinstance(out, Tensor) else out.sequences
        eos = set(request.eos_token_ids)
        # a sequence that stopped early is padded with pad_token_id after its eos
        completions = []
        for row in seqs[:, prompt_len:].tolist():
            completions.append(truncate_at_eos(row, eos, request.pad_token_id) if eos else row)
        return completions
