"""Optimiser and learning-rate schedule of the trainer engine, default or the user's.

``optimizers=(optimizer, scheduler)``: each may be ``None`` (AdamW from the config; linear warm-up
then ``config.lr_scheduler``), an instance, or a factory — ``params -> optimizer`` (called with the
trainable parameters after LoRA is attached, which an instance built before the trainer cannot
see) and ``optimizer -> scheduler``. The scheduler is stepped by hand once per optimiser step
(accelerate's wrapper would step it once per process) and checkpointed with its ``state_dict``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import torch

__all__ = ["Optimizers", "lr_lambda", "check_optimizers", "build_optimizer", "build_scheduler"]

#: ``(optimizer, scheduler)``: each an instance, a factory or ``None`` (see the module docstring).
Optimizers = tuple[Any, Any]


def lr_lambda(kind: str, warmup_steps: int, max_steps: int) -> Callable[[int], float]:
    """LR multiplier: linear warmup over ``warmup_steps``, then cosine / linear decay or constant.

    Example:
        >>> f = lr_lambda("cosine", 2, 10)
        >>> [round(f(s), 3) for s in (0, 1, 2, 6, 10)]
        [0.5, 1.0, 1.0, 0.5, 0.0]
    """

    def fn(step: int) -> float:
        if step < warmup_steps:
            return float(step + 1) / float(max(1, warmup_steps))
        if kind == "constant":
            return 1.0
        progress = (step - warmup_steps) / float(max(1, max_steps - warmup_steps))
        progress = min(max(progress, 0.0), 1.0)
        if kind == "linear":
            return 1.0 - progress
        return 0.5 * (1.0 + math.cos(math.pi * progress))

    return fn


def check_optimizers(optimizers: Optimizers | Sequence[Any] | None, owner: str) -> Optimizers:
    """``optimizers`` as a pair; ValueError for anything else or a scheduler without its optimizer."""
    if optimizers is None:
        return None, None
    if not isinstance(optimizers, tuple | list) or len(optimizers) != 2:
        raise ValueError(
            f"{owner}: optimizers must be a pair (optimizer, scheduler), got {optimizers!r}"
        )
    opt, sched = optimizers
    if isinstance(sched, torch.optim.lr_scheduler.LRScheduler) and not isinstance(
        opt, torch.optim.Optimizer
    ):
        raise ValueError(
            f"{owner}: a scheduler instance needs the optimizer instance it was built on "
            "(or pass a factory: lambda optimizer: ...)"
        )
    return opt, sched


def build_optimizer(model: Any, config: Any, optimizer: Any, owner: str) -> Any:
    """The optimiser over ``model``'s trainable parameters: AdamW from ``config`` (learning rate,
    betas, epsilon, weight decay), ``optimizer(params)`` for a factory, or ``optimizer`` itself.

    Raises:
        ValueError: the model has no trainable parameter, or the given optimiser holds none of them.
    """
    params = [p for p in model.parameters() if p.requires_grad]
    if not params:
        raise ValueError(f"{owner}: the model has no trainable parameters")
    if optimizer is None:
        return torch.optim.AdamW(
            params,
            lr=config.learning_rate,
            betas=(config.adam_beta1, config.adam_beta2),
            eps=config.adam_epsilon,
            weight_decay=config.weight_decay,
        )
    if not isinstance(optimizer, torch.optim.Optimizer):
        optimizer = optimizer(params)
    held = {id(p) for group in optimizer.param_groups for p in group["params"]}
    if not any(id(p) in held for p in params):
        raise ValueError(
            f"{owner}: the optimizer holds none of the model's trainable parameters (the adapter "
            "is attached inside the trainer: pass a factory `lambda params: ...`, or a PeftModel "
            "and an optimizer over its parameters)"
        )
    return optimizer


def build_scheduler(
    optimizer: Any, scheduler: Any, kind: str, warmup_steps: int, max_steps: int, owner: str
) -> Any:
    """The schedule of ``optimizer`` (the raw one, not accelerate's wrapper): a ``LambdaLR`` of
    :func:`lr_lambda` by default, ``scheduler(optimizer)`` for a factory, or ``scheduler`` itself."""
    if scheduler is None:
        return torch.optim.lr_scheduler.LambdaLR(
            optimizer, lr_lambda(kind, warmup_steps, max_steps)
        )
    if isinstance(scheduler, torch.optim.lr_scheduler.LRScheduler):
        if scheduler.optimizer is not optimizer:
            raise ValueError(f"{owner}: the scheduler was built on another optimizer")
        return scheduler
    return scheduler(optimizer)
