"""GSPO rollouts: sample G responses per prompt, score them, and turn rewards into advantages.

One rollout = ``num_prompts_per_rollout`` prompts (split over processes in contiguous slices) × G
sampled responses, scored by the reward on each process, **gathered over all processes** before
the group advantages (a group may span ranks), then sliced back (``rl.md`` §3).
:func:`collect_rollout` does it for a :class:`~dyn3d.rl.trainer.KinematicGSPO` and returns a
:class:`Rollout`; :mod:`dyn3d.rl.update` takes the optimiser steps on it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from dyn3d.models.images import load_images
from dyn3d.rl.collate import collate_prompts, encode_prompt, pad_completions
from dyn3d.rl.engine import shuffled_positions
from dyn3d.rl.gspo import group_advantages
from dyn3d.rl.sampler import RolloutRequest

if TYPE_CHECKING:
    from dyn3d.rl.trainer import KinematicGSPO

__all__ = [
    "TRUTH_COLUMNS",
    "Rollout",
    "collect_rollout",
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
    """Rollout metrics from gathered ``stats`` [N_all, 3 + parts] (reward, length, truncated,
    then one column per breakdown term) and the gathered rewards [N_all]."""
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
    for j, name in enumerate(part_names):
        v = stats[:, 3 + j]
        ok = ~torch.isnan(v)
        if ok.any():
            m[f"rewards/{name}/mean"] = float(v[ok].mean())
            m[f"rewards/{name}/std"] = float(v[ok].std()) if int(ok.sum()) > 1 else 0.0
    return m


def write_rollouts(
    path: Path, step: int, texts: list[str], sample_ids: list[Any], rewards: Tensor
) -> None:
    """Append one JSON line per response: ``step``, ``sample_id``, ``reward``, ``completion``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a", encoding="utf-8") as fh:
        for text, sid, r in zip(texts, sample_ids, rewards.tolist()):
            fh.write(
                json.dumps({"step": step, "sample_id": str(sid), "reward": r, "completion": text})
                + "\n"
            )


def collect_rollout(trainer: KinematicGSPO) -> Rollout:
    """Sample, score and advantage the next rollout of ``trainer`` (advances its data position).

    The main process appends the completions to ``logs/rollouts.jsonl``.
    """
    cfg, acc = trainer.config, trainer.accelerator
    g = cfg.num_generations
    t0 = time.perf_counter()
    start = trainer.data_position + trainer.rank * trainer.local_prompts
    idx = shuffled_positions(len(trainer.dataset), cfg.seed, start, trainer.local_prompts)
    trainer.data_position += cfg.num_prompts_per_rollout
    rows = [trainer.dataset[i] for i in idx]
    trainer.consumed.extend(r.get("sample_id", i) for r, i in zip(rows, idx))
    encs, images = encode_rows(
        trainer.policy,
        rows,
        trainer.image_root,
        system_prompt=cfg.system_prompt,
        max_prompt_length=cfg.max_prompt_length,
    )

    repeated = [e for e in encs for _ in range(g)]
    request = RolloutRequest(
        prompts=[e["_text"] for e in encs],  # type: ignore[misc]
        images=images,
        num_generations=g,
        inputs=collate_prompts(repeated, trainer.pad_token_id, acc.device),
        max_new_tokens=cfg.max_new_tokens,
        temperature=cfg.temperature,
        top_p=cfg.top_p,
        top_k=cfg.top_k,
        suppress_token_ids=tuple(trainer.suppress_ids),
        eos_token_ids=tuple(trainer.eos_ids),
        pad_token_id=int(trainer.pad_token_id),
    )
    completions = [
        list(map(int, c))[: cfg.max_new_tokens]
        for c in trainer.sampler(trainer.model, trainer.processor, request)
    ]
    n = len(encs) * g
    if len(completions) != n:
        raise ValueError(f"sampler returned {len(completions)} completions, expected {n}")
    t_gen = time.perf_counter() - t0
    texts = trainer.tokenizer.batch_decode(completions, skip_special_tokens=True)
    batch = reward_columns(rows, g)
    rewards, parts = score(trainer.reward, texts, batch)

    # gather rewards of all processes before the group statistics (a group may span ranks)
    all_rewards = acc.gather(rewards.to(acc.device)).double().cpu()
    adv_all = group_advantages(all_rewards, g, cfg.advantage_eps, scale=cfg.scale_rewards)
    adv = adv_all[trainer.rank * n : (trainer.rank + 1) * n]

    eos = set(trainer.eos_ids)
    lengths = torch.tensor([len(c) for c in completions], dtype=torch.float64)
    truncated = torch.tensor(
        [float(len(c) >= cfg.max_new_tokens and (not c or c[-1] not in eos)) for c in completions],
        dtype=torch.float64,
    )
    stats = torch.stack([rewards, lengths, truncated, *parts.values()], dim=1).to(acc.device)
    all_stats = acc.gather(stats).cpu()
    metrics = rollout_metrics(all_stats, list(parts), all_rewards, g)
    metrics["time/generate_s"] = t_gen
    if acc.is_main_process:
        write_rollouts(
            trainer.output_dir / "logs" / "rollouts.jsonl",
            trainer.step,
            texts,
            batch["sample_id"],
            rewards,
        )
    comp_ids, comp_mask = pad_completions(completions, trainer.pad_token_id)
    return Rollout(
        step=trainer.step,
        rows=rows,
        encodings=encs,
        images=images,
        completions=completions,
        texts=texts,
        batch=batch,
        rewards=rewards,
        parts=parts,
        advantages=adv,
        completion_ids=comp_ids,
        completion_mask=comp_mask,
        metrics=metrics,
    )
