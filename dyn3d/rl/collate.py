"""Encode prompts with a VLM processor, collate them, and compute completion log-probabilities.

Every sample is encoded on its own (so its vision tensors can be sliced by image count, never
assuming one image per prompt) and collated on demand:

* sequence tensors (``input_ids``, ``attention_mask``, ``mm_token_type_ids``, ``token_type_ids``)
  are **left**-padded to the longest prompt;
* every other tensor (``pixel_values``, ``image_grid_thw``, …: one row per image or patch) is
  concatenated along dim 0 in sample order.

Training sequences are ``[left pad][prompt][completion][right pad]`` so that the completion occupies
the same last ``T`` columns of every row and ``logits_to_keep = T + 1`` suffices.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from dyn3d.models.policy import chat_text, processor_inputs

__all__ = [
    "SEQUENCE_KEYS",
    "encode_prompt",
    "collate_prompts",
    "pad_completions",
    "training_inputs",
    "completion_logits",
    "completion_logps",
]

SEQUENCE_KEYS = ("input_ids", "attention_mask", "mm_token_type_ids", "token_type_ids")


def encode_prompt(
    processor: Any, messages: list[dict[str, Any]], images: list[Any]
) -> dict[str, Tensor]:
    """Chat-template and process one prompt, as :meth:`dyn3d.models.policy.HFPolicy.encode` does.

    Args:
        processor: the policy's processor (``policy.processor``).
        messages: from :meth:`~dyn3d.models.policy.HFPolicy.build_messages` (or
            :func:`~dyn3d.models.policy.chat_messages`).
        images: the prompt's RGB PIL images (:func:`dyn3d.models.images.load_images`).

    Returns:
        the processor's tensors with batch dim 1 (``input_ids`` [1, L], vision tensors one row per
        patch or image), and ``"_text"``: the chat-templated prompt.
    """
    text = chat_text(processor, messages, add_generation_prompt=True)
    out = processor_inputs(processor, [text], images)
    enc = {k: v for k, v in out.items() if isinstance(v, Tensor)}
    enc["_text"] = text  # type: ignore[assignment]
    return enc


def collate_prompts(
    samples: Sequence[dict[str, Tensor]],
    pad_token_id: int,
    device: torch.device | str | None = None,
) -> dict[str, Tensor]:
    """Left-pad the sequence tensors of encoded prompts and concatenate the vision tensors."""
    if not samples:
        raise ValueError("collate_prompts: no samples")
    length = max(int(s["input_ids"].shape[1]) for s in samples)
    out: dict[str, Tensor] = {}
    keys = [k for k in samples[0] if not k.startswith("_")]
    for key in keys:
        if key in SEQUENCE_KEYS:
            fill = pad_token_id if key == "input_ids" else 0
            rows = []
            for s in samples:
                v = s[key]
                pad = length - v.shape[1]
                rows.append(torch.cat([v.new_full((1, pad), fill), v], dim=1) if pad else v)
            out[key] = torch.cat(rows, dim=0)
        else:
            parts = [s[key] for s in samples if key in s and s[key].numel()]
            if parts:
                out[key] = torch.cat(parts, dim=0)
    if device is not None:
        out = {k: v.to(device) for k, v in out.items()}
    return out


def pad_completions(
    completions: Sequence[Sequence[int]],
    pad_token_id: int,
    device: torch.device | str | None = None,
) -> tuple[Tensor, Tensor]:
    """Right-pad completion token ids → ``(ids [N, T] long, mask [N, T] bool)`` (T ≥ 1)."""
    t = max([len(c) for c in completions] + [1])
    ids = torch.full((len(completions), t), pad_token_id, dtype=torch.long)
    mask = torch.zeros((len(completions), t), dtype=torch.bool)
    for i, c in enumerate(completions):
        if len(c):
            ids[i, : len(c)] = torch.as_tensor(list(c), dtype=torch.long)
            mask[i, : len(c)] = True
    if device is not None:
        ids, mask = ids.to(device), mask.to(device)
    return ids, mask


def training_inputs(
    prompt_inputs: dict[str, Tensor], completion_ids: Tensor, completion_mask: Tensor
) -> dict[str, Tensor]:
    """Append right-padded completions to left-padded prompts (all sequence tensors extended)."""
    out = dict(prompt_inputs)
    out["input_ids"] = torch.cat([prompt_inputs["input_ids"], completion_ids], dim=1)
    out["attention_mask"] = torch.cat(
        [
            prompt_inputs["attention_mask"],
            completion_mask.to(prompt_inputs["attention_mask"].dtype),
        ],
        dim=1,
    )
    for key in ("mm_token_type_ids", "token_type_ids"):
        if key in prompt_inputs:
            v = prompt_inputs[key]
            out[key] = torch.cat([v, v.new_zeros(completion_ids.shape)], dim=1)
    return out


def completion_logits(model: Any, inputs: dict[str, Tensor], num_completion_tokens: int) -> Tensor:
    """Logits [N, T, V] (float32) that predict the last ``T`` tokens of ``inputs["input_ids"]``."""
    t = num_completion_tokens
    out = model(**inputs, logits_to_keep=t + 1, use_cache=False)
    return out.logits[:, -(t + 1) : -1, :].float()


def completion_logps(
    model: Any,
    inputs: dict[str, Tensor],
    completion_ids: Tensor,
    *,
    temperature: float = 1.0,
    with_entropy: bool = False,
) -> tuple[Tensor, Tensor | None]:
    """Per-token log π(completion token | prefix) of a training batch.

    Args:
        model: any causal VLM taking the processor's keys (and ``logits_to_keep``).
        inputs: :func:`training_inputs` output, [N, L + T] sequences.
        completion_ids: [N, T] the completion part (last T columns).
        temperature: logits are divided by it (the distribution that was sampled from).
        with_entropy: also return the per-token entropy [N, T] (no gradient).

    Returns:
        ``(logps [N, T] float32, entropy [N, T] or None)``.
    """
    logits = completion_logits(model, inputs, completion_ids.shape[1])
    if temperature != 1.0:
        logits = logits / temperature
    lse = torch.logsumexp(logits, dim=-1)
    picked = logits.gather(-1, completion_ids.unsqueeze(-1)).squeeze(-1)
    logps = picked - lse
    entropy = None
    if with_entropy:
        with torch.no_grad():
            p = torch.softmax(logits, dim=-1)
            entropy = lse - (p * logits).sum(-1)
    return logps, entropy
