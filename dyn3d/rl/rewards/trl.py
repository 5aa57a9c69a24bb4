"""A dyn3d reward as a TRL reward function (``GRPOTrainer(reward_funcs=[as_trl_reward()])``).

Needs no TRL at import: the wrapper is a plain function of TRL's calling convention.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import torch

from dyn3d.rl.rewards.composite import CompositeReward

__all__ = ["TRL_CONTROL_KWARGS", "as_trl_reward"]

#: Keyword arguments TRL adds beside the dataset columns; they are not reward-batch columns.
TRL_CONTROL_KWARGS: tuple[str, ...] = ("trainer_state", "log_extra", "log_metric", "environments")


def _completion_text(c: Any) -> str:
    if isinstance(c, str):
        return c
    if isinstance(c, Mapping):
        content = c.get("content", "")
        if isinstance(content, list):
            return "".join(p.get("text", "") for p in content if isinstance(p, Mapping))
        return str(content)
    if isinstance(c, list):  # conversational: [{"role": "assistant", "content": ...}]
        return "".join(
            _completion_text(m)
            for m in c
            if not isinstance(m, Mapping) or m.get("role", "assistant") == "assistant"
        )
    return "" if c is None else str(c)


def as_trl_reward(
    reward: CompositeReward | None = None, *, name: str = "kinematic_gspo"
) -> Callable[..., list[float]]:
    """Wrap a reward as a TRL reward function ``fn(prompts, completions, completion_ids, **columns)``.

    The ground truth comes from the dataset columns TRL forwards: ``answer`` (the RL row's JSON
    string or a letter) or ``ground_truth_answer`` + ``motion_truth``. Every other column (and the
    prompts, as ``prompt``) reaches the reward's terms in their batch too. Completions may be plain or
    conversational. Returns one float (the overall reward) per completion; the per-term means are
    reported through TRL's ``log_metric`` when it is passed.

    Example:
        >>> from dyn3d.rl import as_trl_reward
        >>> fn = as_trl_reward()
        >>> fn(prompts=["q"], completions=[[{"role": "assistant", "content": "<answer>B</answer>"}]],
        ...    completion_ids=[[1]], answer=['{"ground_truth_answer": "B"}'])
        [0.9]
    """
    reward = reward if reward is not None else CompositeReward()

    def reward_fn(
        prompts: Any = None, completions: Any = None, completion_ids: Any = None, **kwargs: Any
    ) -> list[float]:
        texts = [_completion_text(c) for c in (completions or [])]
        # every dataset column reaches the reward's terms, as TRL passes them to reward functions
        batch: dict[str, Any] = {k: v for k, v in kwargs.items() if k not in TRL_CONTROL_KWARGS}
        if prompts is not None and "prompt" not in batch:
            batch["prompt"] = list(prompts)
        if "ground_truth_answer" in batch or "motion_truth" in batch:
            batch["ground_truth_answer"] = batch.get("ground_truth_answer") or [None] * len(texts)
            batch["motion_truth"] = batch.get("motion_truth") or [{}] * len(texts)
        elif "answer" not in batch:
            raise ValueError(
                f"{name}: the dataset needs an 'answer' column (or 'ground_truth_answer' and "
                "'motion_truth') to compute the kinematic reward"
            )
        overall, parts = reward(texts, batch)
        log_metric = kwargs.get("log_metric")
        if callable(log_metric):
            for k, v in parts.items():
                if k != "overall" and v.numel() and not torch.isnan(v).all():
                    log_metric(f"{name}/{k}", float(torch.nanmean(v)))
        return [float(x) for x in overall]

    reward_fn.__name__ = name
    return reward_fn
