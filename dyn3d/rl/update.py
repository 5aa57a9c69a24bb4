"""GSPO updates: the pieces of the optimiser steps taken on one rollout (``rl.md`` §3–§4).

``ppo_epochs × mini_batches_per_rollout`` optimiser steps per rollout. Mini-batches are contiguous
chunks of the rollout, each split into micro-batches of ``micro_batch_size`` responses. With the
paper's single mini-batch the old log-probs are the detached current ones (ratio exactly 1);
otherwise they are computed once per rollout, under ``no_grad``, with exactly the training
forward's micro-batch layout, so the first mini-batch still has ratio 1.

Each micro-batch loss is its partial sum over the global mini-batch (``num_sequences`` /
``num_tokens`` over all micro-batches and processes), scaled by the world size (DDP averages) and
the accumulation steps (accelerate divides), so the step equals a full-batch step.

:meth:`dyn3d.rl.trainer.KinematicGSPO.optimise_rollout` runs the steps; the functions here take
what they need as arguments (no trainer).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager, nullcontext
from typing import Any

import torch
from torch import Tensor

from dyn3d.rl.collate import collate_prompts, training_inputs

__all__ = [
    "Layout",
    "micro_layout",
    "micro_inputs",
    "precompute_logps",
    "reduce_step_metrics",
]

#: ``layout[m][k]``: response indices of micro-batch ``k`` of mini-batch ``m``.
Layout = list[list[list[int]]]


def micro_layout(n: int, mini_batches: int, micro_batch_size: int) -> Layout:
    """Contiguous mini-batches of ``n / mini_batches`` responses, cut into micro-batches.

    Example:
        >>> micro_layout(8, 2, 3)
        [[[0, 1, 2], [3]], [[4, 5, 6], [7]]]
    """
    mini = n // mini_batches
    mbs = micro_batch_size
    return [
        [list(range(s + k, min(s + k + mbs, s + mini))) for k in range(0, mini, mbs)]
        for s in range(0, n, mini)
    ]


def micro_inputs(
    encodings: Sequence[dict[str, Tensor]],
    completion_ids: Tensor,
    completion_mask: Tensor,
    idx: Sequence[int],
    *,
    num_generations: int,
    pad_token_id: int,
    device: Any,
) -> tuple[dict[str, Tensor], Tensor, Tensor]:
    """Training inputs of responses ``idx`` of a rollout: ``(inputs, ids [b, t], mask [b, t])``.

    Args:
        encodings: the P prompt encodings (batch dim 1 each); response ``i`` answers prompt
            ``i // num_generations``.
        completion_ids, completion_mask: [N, T] right-padded completions of the rollout.
        idx: the responses of this micro-batch.

    The completions are trimmed to the longest among ``idx`` (at least one column).
    """
    rows = list(idx)
    t = max(int(completion_mask[rows].sum(-1).max()), 1)
    ids = completion_ids[rows, :t].to(device)
    mask = completion_mask[rows, :t].to(device)
    prompts = collate_prompts([encodings[i // num_generations] for i in rows], pad_token_id, device)
    return training_inputs(prompts, ids, mask), ids, mask


@torch.no_grad()
def precompute_logps(
    logps_fn: Callable[[dict[str, Tensor], Tensor], Tensor],
    batches: Sequence[Sequence[tuple[dict[str, Tensor], Tensor]]],
    *,
    context: Callable[[], AbstractContextManager[Any]] = nullcontext,
) -> list[list[Tensor]]:
    """Per-token log-probs [b, t] (CPU) of every micro-batch, without gradients.

    Args:
        logps_fn: ``(inputs, completion ids) -> logps [b, t]`` of the policy to score (the current
            one for the old log-probs, the reference for the KL).
        batches: ``batches[m][k] = (inputs, ids)`` of micro-batch ``k`` of mini-batch ``m``, in the
            training forward's layout (so the first mini-batch's ratio is exactly 1).
        context: entered around each forward (for example a PEFT model's ``disable_adapter`` for
            the reference policy).
    """
    out: list[list[Tensor]] = []
    for micro_list in batches:
        row = []
        for inputs, ids in micro_list:
            with context():
                row.append(logps_fn(inputs, ids).detach().cpu())
        out.append(row)
    return out


def reduce_step_metrics(accelerator: Any, agg: dict[str, float], world: int) -> dict[str, float]:
    """Combine one step's metrics over processes.

    ``"loss"`` holds partial sums over the global mini-batch, which add up; the other metrics are
    per-process means, averaged over processes.
    """
    keys = sorted(agg)
    vals = torch.tensor([agg[k] for k in keys], dtype=torch.float64, device=accelerator.device)
    red = accelerator.reduce(vals, reduction="sum").cpu()
    return {k: v if k == "loss" else v / world for k, v in zip(keys, red.tolist())}
