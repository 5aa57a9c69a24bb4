"""A dyn3d reward as a TRL reward function (``GRPOTrainer(reward_funcs=[as_trl_reward()])``).

Needs no TRL at import: the wrapper is a plain function of TRL's calling convention.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import torch

from dyn3d.rl.rewards.composite import CompositeReward
from dyn3d.rl.rewards.truth import load_truth

__all__ = ["GOLD_COLUMNS", "TRL_CONTROL_KWARGS", "as_trl_reward", "gold_columns"]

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


#: Columns that may hold the gold letter, most explicit first: the RL rows' field, the benchmark's
#: (``questions.jsonl``, ``results.jsonl``), VSI-Bench's, then the RL rows' ``answer`` JSON (or bare
#: letter) and its ``reward_metadata``.
GOLD_COLUMNS: tuple[str, ...] = ("ground_truth_answer", "correct_answer", "ground_truth")


def _present(v: Any) -> bool:
    return v is not None and not (isinstance(v, str) and not v.strip())


def _row_truth(batch: Mapping[str, Any], i: int) -> tuple[Any, Mapping[str, Any]]:
    """``(gold or None, motion truth)`` of row ``i`` of a column batch."""
    def col(k: str) -> Any:
        v = batch.get(k)
        return v[i] if isinstance(v, list | tuple) and i < len(v) else None

    answer = load_truth(col("answer")) if _present(col("answer")) else {}
    meta = col("reward_metadata")
    meta = meta if isinstance(meta, Mapping) else {}
    gold = next((col(k) for k in GOLD_COLUMNS if _present(col(k))), None)
    for cand in (answer.get("ground_truth_answer"), meta.get("ground_truth_answer")):
        if gold is None and _present(cand):
            gold = cand
    mt = next((m for m in (col("motion_truth"), answer.get("motion_truth"), meta.get("motion_truth"))
               if isinstance(m, Mapping) and m), {})
    return gold, mt


def gold_columns(batch: Mapping[str, Any], n: int, *, name: str = "reward") -> tuple[list[str], list[Any]]:
    """The gold letter and motion truth of each of ``n`` rows, from whichever columns carry them.

    The letter comes from the first present of ``ground_truth_answer``, ``correct_answer`` (benchmark
    rows), ``ground_truth`` (VSI-Bench rows), the ``answer`` column (the RL rows' JSON string, or a
    bare letter), ``reward_metadata.ground_truth_answer``; the motion truth from ``motion_truth``,
    else ``answer``'s, else ``reward_metadata``'s (empty when none: the kinematic term scores 0).

    Raises:
        ValueError: a row has no gold letter in any of these columns (a reward of 0 would look like
            a wrong answer), naming the row and the columns the batch has.

    Example:
        >>> gold_columns({"correct_answer": ["C"], "answer": ['{"ground_truth_answer": "A"}']}, 1)
        (['C'], [{}])
    """
    gold: list[str] = []
    mts: list[Any] = []
    for i in range(n):
        g, mt = _row_truth(batch, i)
        if g is None:
            looked = ", ".join(f"'{c}'" for c in GOLD_COLUMNS)
            raise ValueError(
                f"{name}: row {i} of the batch has no gold answer: no value in its {looked} or "
                f"'answer' column, nor in reward_metadata.ground_truth_answer (the batch has columns "
                f"{sorted(batch)})"
            )
        gold.append(str(g).strip())
        mts.append(dict(mt))
    return gold, mts


def as_trl_reward(
    reward: CompositeReward | None = None, *, name: str = "kinematic_gspo"
) -> Callable[..., list[float]]:
    """Wrap a reward as a TRL reward function ``fn(prompts, completions, completion_ids, **columns)``.

    The ground truth comes from the dataset columns TRL forwards (:func:`gold_columns`):
    ``ground_truth_answer``, ``correct_answer`` (benchmark rows) or ``ground_truth`` (VSI-Bench),
    else ``answer`` (the RL row's JSON string or a letter); a row with none of them is an error,
    never a silent 0. The motion truth comes from ``motion_truth`` or ``answer``. Every other column (and the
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
        batch["ground_truth_answer"], batch["motion_truth"] = gold_columns(batch, len(texts), name=name)
        overall, parts = reward(texts, batch)
        log_metric = kwargs.get("log_metric")
        if callable(log_metric):
            for k, v in parts.items():
                if k != "overall" and v.numel() and not torch.isnan(v).all():
                    log_metric(f"{name}/{k}", float(torch.nanmean(v)))
        return [float(x) for x in overall]

    reward_fn.__name__ = name
    return reward_fn
