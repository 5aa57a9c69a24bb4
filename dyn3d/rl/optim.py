"""Optimiser and learning-rate schedule of the trainer engine, default or the user's.

``optimizers=(optimizer, scheduler)``: each may be ``None`` (AdamW from the config; linear warm-up
then ``config.lr_scheduler``, built by ``transformers.get_scheduler`` as TRL's trainers build it), an instance, or a factory — ``params -> optimizer`` (called with the
trainable parameters after LoRA is attached, which an instance built before the trainer cannot
see) and ``optimizer -> scheduler``. The scheduler is stepped by hand once per optimiser step
(accelerate's wrapper would step it once per process) and checkpointed with its ``state_dict``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

__all__ = ["Optimizers", "default_scheduler", "check_optimizers", "build_optimizer", "build_scheduler"]

#: ``(optimizer, scheduler)``: each an instance, a factory or ``None`` (see the module docstring).
Optimizers = tuple[Any, Any]


#: ``config.lr_scheduler`` -> ``transformers.get_scheduler`` name (constant keeps its warm-up).
_HF_SCHEDULES = {"cosine": "cosine", "linear": "linear", "constant": "constant_with_warmup"}


def default_scheduler(optimizer: Any, kind: str, warmup_steps: int, max_steps: int) -> Any:
    """Linear warm-up over ``warmup_steps``, then cosine / linear decay to 0 at ``max_steps`` or
    constant: ``transformers.get_scheduler``, the schedule TRL's and transformers' trainers use
    (the warm-up starts at 0 on step 0).

    Example:
        >>> import torch
        >>> opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
        >>> sched = default_scheduler(opt, "cosine", 2, 10)
        >>> lrs = []
        >>> for _ in range(11):
        ...     lrs.append(round(sched.get_last_lr()[0], 3)); opt.step(); sched.step()
        >>> [lrs[s] for s in (0, 1, 2, 6, 10)]
        [0.0, 0.5, 1.0, 0.5, 0.0]
    """
    from transformers import get_scheduler

    if kind not in _HF_SCHEDULES:
        raise ValueError(f"lr_scheduler must be one of {sorted(_HF_SCHEDULES)}, got {kind!r}")
    return get_scheduler(_HF_SCHEDULES[kind], optimizer, num_warmup_steps=warmup_steps,
                         num_training_steps=max_steps)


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
    """The schedule of ``optimizer`` (the raw one, not accelerate's wrapper):
    :func:`default_scheduler` by default, ``scheduler(optimizer)`` for a factory, or ``scheduler``
    itself."""
    if scheduler is None:
        return default_scheduler(optimizer, kind, warmup_steps, max_steps)
    if isinstance(scheduler, torch.optim.lr_scheduler.LRScheduler):
        if scheduler.optimizer is not optimizer:
            raise ValueError(f"{owner}: the scheduler was built on another optimizer")
        return scheduler
    return scheduler(optimizer)
