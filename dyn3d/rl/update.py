"""GSPO updates: the optimiser steps taken on one rollout (``rl.md`` §3–§4).

``ppo_epochs × mini_batches_per_rollout`` optimiser steps per rollout. Mini-batches are contiguous
chunks of the rollout, each split into micro-batches of ``micro_batch_size`` responses. With the
paper's single mini-batch the old log-probs are the detached current ones (ratio exactly 1);
otherwise they are computed once per rollout, under ``no_grad``, with exactly the training
forward's micro-batch layout, so the first mini-batch still has ratio 1.

Each micro-batch loss is its partial sum over the global mini-batch (``num_sequences`` /
``num_tokens`` over all micro-batches and processes), scaled by the world size (DDP averages) and
the accumulation steps (accelerate divides), so the step equals a full-batch step.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from dyn3d.rl.collate import collate_prompts, completion_logps, training_inputs
from dyn3d.rl.rollout import Rollout

if TYPE_CHECKING:
    from dyn3d.rl.trainer import KinematicGSPO

__all__ = [
    "micro_layout",
    "micro_inputs",
    "precompute_logps",
    "reduce_step_metrics",
    "optimise_rollout",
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
    trainer: KinematicGSPO, idx: Sequence[int], rollout: Rollout
) -> tuple[dict[str, Tensor], Tensor, Tensor]:
    """Training inputs of responses ``idx``: ``(inputs, completion ids [b, t], mask [b, t])``,
    trimmed to the longest completion among them."""
    g = trainer.config.num_generations
    dev = trainer.accelerator.device
    comp_ids, comp_mask = rollout.completion_ids, rollout.completion_mask
    t = max(int(comp_mask[list(idx)].sum(-1).max()), 1)
    ids = comp_ids[list(idx), :t].to(dev)
    mask = comp_mask[list(idx), :t].to(dev)
    prompts = collate_prompts([rollout.encodings[i // g] for i in idx], trainer.pad_token_id, dev)
    return training_inputs(prompts, ids, mask), ids, mask


def _logps(
    trainer: KinematicGSPO,
    model: Any,
    inputs: dict[str, Tensor],
    ids: Tensor,
    entropy: bool = False,
) -> tuple[Tensor, Tensor | None]:
    return completion_logps(
        model, inputs, ids, temperature=trainer.config.temperature, with_entropy=entropy
    )


@torch.no_grad()
def precompute_logps(
    trainer: KinematicGSPO, layout: Layout, rollout: Rollout, *, ref: bool
) -> list[list[Tensor]]:
    """Per-token log-probs [b, t] (CPU) for every micro-batch of ``layout``: of the reference
    policy (``ref``; the adapter disabled, or the frozen copy) or of the current one (old)."""
    out: list[list[Tensor]] = []
    trainer.model.train()  # same mode (dropout) as the training forward
    for micro_list in layout:
        row = []
        for mb in micro_list:
            inputs, ids, _ = micro_inputs(trainer, mb, rollout)
            if ref and trainer._is_peft:
                with trainer._unwrapped.disable_adapter():
                    lp, _ = _logps(trainer, trainer.model, inputs, ids)
            elif ref:
                lp, _ = _logps(trainer, trainer.ref_model, inputs, ids)
            else:
                lp, _ = _logps(trainer, trainer.model, inputs, ids)
            row.append(lp.detach().cpu())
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


def optimise_rollout(trainer: KinematicGSPO, rollout: Rollout) -> Iterator[dict[str, float]]:
    """Take the optimiser steps on ``rollout``; yield each step's metrics (recorded and logged).

    Stops early once ``trainer.step`` reaches ``max_steps``.
    """
    cfg, acc = trainer.config, trainer.accelerator
    n = len(rollout.completions)
    comp_mask = rollout.completion_mask
    layout = micro_layout(n, cfg.mini_batches_per_rollout, cfg.micro_batch_size)
    ref_lp = precompute_logps(trainer, layout, rollout, ref=True) if cfg.beta != 0.0 else None
    need_old = cfg.mini_batches_per_rollout > 1 or cfg.ppo_epochs > 1
    old_lp = precompute_logps(trainer, layout, rollout, ref=False) if need_old else None
    adv = rollout.advantages

    for _epoch in range(cfg.ppo_epochs):
        for m_i, micro_list in enumerate(layout):
            if trainer.step >= trainer.max_steps:
                return
            t_step = time.perf_counter()
            chunk = [i for mb in micro_list for i in mb]
            n_tok = acc.reduce(
                comp_mask[chunk].sum().to(acc.device, torch.float64), reduction="sum"
            )
            n_seq = len(chunk) * trainer.world
            agg: dict[str, float] = {}
            grad_norm = None
            trainer.model.train()
            for k, mb in enumerate(micro_list):
                inputs, ids, mask = micro_inputs(trainer, mb, rollout)
                with acc.accumulate(trainer.model):
                    logps, ent = _logps(trainer, trainer.model, inputs, ids, entropy=True)
                    old = None if old_lp is None else old_lp[m_i][k].to(acc.device)
                    ref = None if ref_lp is None else ref_lp[m_i][k].to(acc.device)
                    loss, met = trainer.loss(
                        logps,
                        old,
                        adv[mb].to(acc.device, logps.dtype),
                        mask,
                        ref_logps=ref,
                        level=cfg.importance_sampling_level,
                        average=cfg.loss_avg_mode,
                        eps_low=cfg.epsilon_low,
                        eps_high=cfg.epsilon_high,
                        beta=cfg.beta,
                        dual_clip=cfg.clip_ratio_dual,
                        entropy=ent,
                        log_ratio_clamp=cfg.log_ratio_clamp,
                        kl_clamp=cfg.kl_clamp,
                        num_sequences=n_seq,
                        num_tokens=float(n_tok),
                    )
                    # partial sums over the global mini-batch: undo DDP's mean over ranks and
                    # accelerate's division by the accumulation steps
                    acc.backward(loss * trainer.world * trainer.micro_per_mini)
                    if acc.sync_gradients:
                        if cfg.max_grad_norm is not None:
                            grad_norm = acc.clip_grad_norm_(
                                [p for p in trainer.model.parameters() if p.requires_grad],
                                cfg.max_grad_norm,
                            )
                        trainer.optimizer.step()
                        trainer.scheduler.step()
                        trainer.optimizer.zero_grad(set_to_none=True)
                agg["loss"] = agg.get("loss", 0.0) + float(loss.detach())
                for key, v in met.items():
                    agg[key] = agg.get(key, 0.0) + float(v) / len(micro_list)
            metrics = reduce_step_metrics(acc, agg, trainer.world)
            trainer.step += 1
            metrics.update(rollout.metrics)
            metrics["lr"] = trainer.scheduler.get_last_lr()[0]
            if grad_norm is not None:
                metrics["grad_norm"] = float(grad_norm)
            metrics["time/step_s"] = time.perf_counter() - t_step
            trainer._record(metrics)
            yield metrics
