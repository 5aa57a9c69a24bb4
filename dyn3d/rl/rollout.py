"""GSPO rollouts: the pieces that sample G responses per prompt, score them and summarise them.

One rollout = ``num_prompts_per_rollout`` prompts (split over processes in contiguous slices) × G
sampled responses, scored by the reward on each process, **gathered over all processes** before
the group advantages (a group may span ranks), then sliced back (``rl.md`` §3).
:meth:`dyn3d.rl.trainer.KinematicGSPO.collect_rollout` puts these functions together; each takes
what it needs as arguments (no trainer), so a user's own loop can call them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from dyn3d.models.images import load_images
from dyn3d.rl.collate import encode_prompt

__all__ = [
    "TRUTH_COLUMNS",
    "Rollout",
    "encode_rows",
    "reward_columns",
    "score",
    "rollout_metrics",
    "write_rollouts",
]

#: Columns every reward batch has (``None`` where a row lacks them), first and in this order.
TRUTH_COLUMNS: tuple[str, ...] = (
    "ground_truth_answer",
    "motion_truth",
    "answer",
    "sample_id",
    "prompt",
)


@dataclass
class Rollout:
    """One process's share of a rollout: ``P`` prompts × ``G`` responses, prompt-major (N = P·G).

    Attributes:
        step: optimiser steps taken before this rollout.
        rows: the P dataset rows.
        encodings: P processor outputs (batch dim 1, plus ``"_text"``, the chat-templated prompt).
        images: P lists of RGB PIL images.
        completions: N completion token-id lists (each ends at its first eos, or is cut at
            ``max_new_tokens``).
        texts: the N decoded completions.
        batch: the reward batch: every dataset column, one entry per response.
        rewards: [N] float64 rewards of this process.
        parts: reward breakdown, ``{term: [N] float64}`` (NaN where not scored).
        advantages: [N] this process's slice of the global group advantages.
        completion_ids: [N, T] right-padded completions; ``completion_mask`` [N, T] bool.
        metrics: rollout metrics (reward statistics, lengths, timings), over all processes.
    """

    step: int
    rows: list[Mapping[str, Any]]
    encodings: list[dict[str, Tensor]]
    images: list[list[Any]]
    completions: list[list[int]]
    texts: list[str]
    batch: dict[str, list[Any]]
    rewards: Tensor
    parts: dict[str, Tensor]
    advantages: Tensor
    completion_ids: Tensor
    completion_mask: Tensor
    metrics: dict[str, float]


def encode_rows(
    policy: Any,
    rows: Sequence[Mapping[str, Any]],
    image_root: Path | None,
    *,
    system_prompt: str | None = None,
    max_prompt_length: int | None = None,
) -> tuple[list[dict[str, Tensor]], list[list[Any]]]:
    """Processor inputs and images of each row's prompt (each prompt on its own).

    Raises:
        ValueError: a missing image, a marker/image count mismatch, or a prompt longer than
            ``max_prompt_length`` tokens (prompts with images are never truncated); the message
            names the row.
    """
    encs, images = [], []
    for row in rows:
        where = str(row.get("where", row.get("sample_id", "row")))
        imgs = load_images(row.get("images") or [], image_root, where=where)
        msgs = policy.build_messages(imgs, row["prompt"], system_prompt=system_prompt, where=where)
        enc = encode_prompt(policy.processor, msgs, imgs)
        length = int(enc["input_ids"].shape[1])
        if max_prompt_length is not None and length > max_prompt_length:
            raise ValueError(
                f"{where}: prompt is {length} tokens > GSPOConfig.max_prompt_length = "
                f"{max_prompt_length} (prompts with images are never truncated)"
            )
        encs.append(enc)
        images.append(imgs)
    return encs, images


def reward_columns(rows: Sequence[Mapping[str, Any]], g: int) -> dict[str, list[Any]]:
    """The reward batch of ``rows`` × ``g`` responses: every column, each value repeated ``g`` times.

    :data:`TRUTH_COLUMNS` come first (``None`` where a row lacks one), then the other columns in
    the order they first appear (``None`` for rows without them), as TRL passes every column.

    Example:
        >>> b = reward_columns([{"prompt": "p", "answer": "A", "scene": "s1"}], 2)
        >>> list(b), b["scene"], b["motion_truth"]
        (['ground_truth_answer', 'motion_truth', 'answer', 'sample_id', 'prompt', 'scene'], ['s1', 's1'], [None, None])
    """
    keys = list(dict.fromkeys([*TRUTH_COLUMNS, *(k for r in rows for k in r)]))
    return {key: [r.get(key) for r in rows for _ in range(g)] for key in keys}


def score(
    reward: Any, texts: list[str], batch: Mapping[str, list[Any]]
) -> tuple[Tensor, dict[str, Tensor]]:
    """``reward(texts, batch)`` as ``([N] float64, {term: [N] float64})`` on the CPU.

    The reward returns ``Tensor[N]`` or ``(Tensor[N], breakdown)``.
    """
    out = reward(texts, batch)
    parts: Mapping[str, Tensor] = {}
    if isinstance(out, tuple):
        out, parts = out
    r = torch.as_tensor(out, dtype=torch.float64).reshape(-1).cpu()
    if r.shape != (len(texts),):
        raise ValueError(f"reward returned shape {tuple(r.shape)}, expected ({len(texts)},)")
    return r, {
        k: torch.as_tensor(v, dtype=torch.float64).reshape(-1).cpu() for k, v in parts.items()
    }


def rollout_metrics(
    stats: Tensor, part_names: list[str], rewards: Tensor, g: int
) -> dict[str, float]:
    """Rollout metrics from gathered ``stats`` [N_all, 4 + parts] (reward, length, truncated,
    answer parsed, then one column per breakdown term) and the gathered rewards [N_all].

    Example:
        >>> import torch
        >>> st = torch.tensor([[1.0, 8, 1, 1], [0.0, 4, 0, 0], [0.5, 6, 0, 1], [0.5, 6, 0, 1]])
        >>> m = rollout_metrics(st, [], st[:, 0], g=2)
        >>> m["frac_reward_zero_std"], m["parse_rate"], m["completions/mean_length"]
        (0.5, 0.75, 6.0)
    """
    m: dict[str, float] = {}
    r = stats[:, 0]
    m["reward"] = float(r.mean())
    m["reward_std"] = float(r.std()) if r.numel() > 1 else 0.0
    grp_std = rewards.reshape(-1, g).std(dim=1)
    m["frac_reward_zero_std"] = float((grp_std < 1e-12).double().mean())
    m["completions/mean_length"] = float(stats[:, 1].mean())
    m["completions/min_length"] = float(stats[:, 1].min())
    m["completions/max_length"] = float(stats[:, 1].max())
    m["completions/truncated_frac"] = float(stats[:, 2].mean())
    m["parse_rate"] = float(stats[:, 3].mean())
    for j, name in enumerate(part_names):
        v = stats[:, 4 + j]
        ok = ~torch.isnan(v)
        if ok.any():
            m[f"rewards/{name}/mean"] = float(v[ok].mean())
            m[f"rewards/{name}/std"] = float(v[ok].std()) if int(ok.sum()) > 1 else 0.0
    return m


def write_rollouts(
    path: Path, step: int, texts: list[str], sample_ids: list[Any], rewards: Tensor
) -> None:
    """Append one JSON line per response: ``step``, ``sample_id``, ``reward``, ``completion``."""
    from dyn3d.io.jsonl import append_jsonl

    path.parent.mkdir(parents=True, exist_ok=True)
    append_jsonl(path, ({"step": step, "sample_id": str(sid), "reward": r, "completion": text}
                        for text, sid, r in zip(texts, sample_ids, rewards.tolist())), allow_nan=True, sync=False)
