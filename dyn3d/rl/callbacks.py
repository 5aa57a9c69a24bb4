"""Trainer callbacks: objects a trainer calls at fixed points of training (``callbacks=[...]``).

A callback is any object with some of these methods (all optional, looked up by name):

* ``on_step(trainer, step, metrics)`` — after every optimiser step, with that step's metrics
  (already logged); returning ``False`` stops training (a checkpoint is written first);
* ``on_rollout(trainer, rollout)`` — GSPO only: after a rollout is sampled, scored and turned into
  advantages, before the optimiser steps on it (a :class:`~dyn3d.rl.rollout.Rollout`);
* ``on_save(trainer, path)`` — after a checkpoint directory is complete, on every process.

:class:`TrainerCallback` is a base with no-op methods, for those who like to subclass.

Example:
    >>> from dyn3d.rl.callbacks import call_callbacks
    >>> class Stop:
    ...     def on_step(self, trainer, step, metrics):
    ...         return step < 2
    >>> call_callbacks([Stop(), object()], "on_step", None, 2, {})
    False
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

__all__ = ["TrainerCallback", "call_callbacks"]


class TrainerCallback:
    """No-op base of a trainer callback; override the hooks you need."""

    def on_step(self, trainer: Any, step: int, metrics: dict[str, float]) -> bool | None:
        return None

    def on_rollout(self, trainer: Any, rollout: Any) -> None:
        return None

    def on_save(self, trainer: Any, path: Any) -> None:
        return None


def call_callbacks(callbacks: Iterable[Any], hook: str, *args: Any) -> bool:
    """Call ``hook(*args)`` on every callback that has it, in order.

    Returns ``False`` when any of them returned ``False`` (a request to stop), else ``True``.
    """
    keep_going = True
    for cb in callbacks:
        fn = getattr(cb, hook, None)
        if fn is not None and fn(*args) is False:
            keep_going = False
    return keep_going
