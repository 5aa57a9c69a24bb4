"""R = Σ_k w_k·R_k over named terms (``rl.md`` §2.4), and :func:`score_responses`."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch
from torch import Tensor, nn

from dyn3d.rl.parse import as_parsed
from dyn3d.rl.rewards.kinematic import KinematicReward
from dyn3d.rl.rewards.terms import AnswerReward, FormatReward
from dyn3d.rl.rewards.truth import reward_batch
from dyn3d.spec import ANSWER_REWARD_WEIGHT, FORMAT_REWARD_WEIGHT, KINEMATIC_REWARD_WEIGHT

__all__ = ["DEFAULT_REWARD_WEIGHTS", "RewardTerm", "CompositeReward", "score_responses"]

#: R = 1.0·R_ans + 0.1·R_fmt + 0.1·R_kin (γ = λ = 0.1; λ = 0 is Base GSPO)
DEFAULT_REWARD_WEIGHTS: dict[str, float] = {
    "answer": ANSWER_REWARD_WEIGHT, "format": FORMAT_REWARD_WEIGHT, "kinematic": KINEMATIC_REWARD_WEIGHT}

#: A reward term: ``(texts, batch) -> Tensor[B]`` or ``(Tensor[B], {name: Tensor[B]})``.
RewardTerm = Callable[..., Any]


class CompositeReward(nn.Module):
    """R = Σ_k w_k·R_k with a breakdown of every term (``rl.md`` §2.4).

    Args:
        terms: ``{name: term}``; a term is a callable ``(texts, batch) -> Tensor[B]`` (or returning
            ``(Tensor[B], {sub: Tensor[B]})``, whose sub-scores are logged as ``<name>_<sub>``).
            Built-in terms receive the parsed batch instead of the texts (parsed once); user terms
            receive the list of strings. Default: answer, format, kinematic.
        weights: ``{name: weight}``; default :data:`DEFAULT_REWARD_WEIGHTS` (1, 0.1, 0.1), other
            terms 1.0.

    ``forward(texts, batch) -> (overall [B], breakdown)`` where breakdown holds ``overall`` and every
    term's raw (unweighted) [B] tensor. ``batch`` is one list per column (TRL's shape: what the
    trainer passes); a list of per-sample truths is accepted and turned into columns first
    (:func:`~dyn3d.rl.rewards.truth.reward_batch`), so every term receives columns.

    Example:
        >>> from dyn3d.rl import CompositeReward
        >>> reward = CompositeReward()
        >>> overall, parts = reward(["<answer>B</answer>"], {"ground_truth_answer": ["B"]})
        >>> round(overall.item(), 6), parts["kinematic"].item()
        (0.9, -1.0)
        >>> def brevity(texts, batch):  # batch: one list per column, as the trainer passes it
        ...     import torch
        ...     assert len(batch["ground_truth_answer"]) == len(texts)
        ...     return torch.tensor([-len(t) / 100 for t in texts], dtype=torch.float64)
        >>> CompositeReward(weights={"brevity": 0.5}, extra_terms={"brevity": brevity})(
        ...     ["<answer>B</answer>"], {"ground_truth_answer": ["B"]})[1]["brevity"].tolist()
        [-0.18]
    """

    def __init__(
        self,
        terms: Mapping[str, RewardTerm] | None = None,
        weights: Mapping[str, float] | None = None,
        *,
        extra_terms: Mapping[str, RewardTerm] | None = None,
    ) -> None:
        super().__init__()
        if terms is None:
            terms = {
                "answer": AnswerReward(),
                "format": FormatReward(),
                "kinematic": KinematicReward(),
            }
        terms = dict(terms)
        for k, v in (extra_terms or {}).items():
            if k in terms:
                raise ValueError(f"CompositeReward: duplicate term name {k!r}")
            terms[k] = v
        if not terms:
            raise ValueError("CompositeReward: at least one term is required")
        for k, v in terms.items():
            if k == "overall" or not callable(v):
                raise ValueError(
                    f"CompositeReward: term {k!r} must be a callable not named 'overall'"
                )
        w = {k: DEFAULT_REWARD_WEIGHTS.get(k, 1.0) for k in terms}
        for k, v in (weights or {}).items():
            if k not in terms:
                raise ValueError(
                    f"CompositeReward: weight for unknown term {k!r} (terms: {sorted(terms)})"
                )
            w[k] = float(v)
        self.weights = w
        self.terms = nn.ModuleDict({k: v for k, v in terms.items() if isinstance(v, nn.Module)})
        self._plain = {k: v for k, v in terms.items() if not isinstance(v, nn.Module)}
        self._order = list(terms)

    def _term(self, name: str) -> RewardTerm:
        return self.terms[name] if name in self.terms else self._plain[name]

    def forward(self, texts: Any, batch: Any = None) -> tuple[Tensor, dict[str, Tensor]]:
        parsed = as_parsed(texts)
        b = len(parsed)
        batch = reward_batch(batch, b)
        builtin = (AnswerReward, FormatReward, KinematicReward)
        overall = torch.zeros(b, dtype=torch.float64)
        breakdown: dict[str, Tensor] = {}
        for name in self._order:
            term = self._term(name)
            out = term(parsed if isinstance(term, builtin) else parsed.texts, batch)
            subs: Mapping[str, Tensor] = {}
            if isinstance(out, tuple):
                out, subs = out
            r = torch.as_tensor(out, dtype=torch.float64).reshape(-1).cpu()
            if r.shape != (b,):
                raise ValueError(
                    f"CompositeReward: term {name!r} returned shape {tuple(r.shape)}, expected ({b},)"
                )
            breakdown[name] = r
            for sub, v in subs.items():
                breakdown[f"{name}_{sub}"] = (
                    torch.as_tensor(v, dtype=torch.float64).reshape(-1).cpu()
                )
            if self.weights[name] != 0.0:
                overall = overall + self.weights[name] * r
        breakdown = {"overall": overall, **breakdown}
        return overall, breakdown


def score_responses(
    responses: Sequence[str], truths: Sequence[Any], *, reward: CompositeReward | None = None
) -> dict[str, Tensor]:
    """Score responses against the authors' truths; ``{name: Tensor[B] float64}``.

    A truth is ``{"ground_truth_answer": "B", "motion_truth": {...}}``, the RL row's ``answer`` JSON
    string, or a bare letter. Keys: ``overall``, ``answer``, ``format``, ``kinematic`` and
    ``kinematic_<field>`` for the five fields (NaN where a field was not scored).

    Example:
        >>> from dyn3d.rl import score_responses
        >>> s = score_responses(["nothing parsable"], [{"ground_truth_answer": "A"}])
        >>> [round(s[k].item(), 6) for k in ("overall", "answer", "format", "kinematic")]
        [-0.2, 0.0, -1.0, -1.0]
    """
    reward = reward if reward is not None else CompositeReward()
    if len(responses) != len(truths):
        raise ValueError(f"score_responses: {len(responses)} responses but {len(truths)} truths")
    _, breakdown = reward(list(responses), list(truths))
    return breakdown
