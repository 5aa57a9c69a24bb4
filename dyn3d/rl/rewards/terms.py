"""R_fmt and R_ans (``rl.md`` §2.1, §2.2, §2.5): functional and as modules."""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from dyn3d.rl.parse import NUMBER_PATTERN, ParsedBatch, as_parsed
from dyn3d.rl.rewards.truth import truth_columns
from dyn3d.spec import MOTION_FIELDS

__all__ = ["format_reward", "strict_format_reward", "answer_reward", "FormatReward", "AnswerReward"]


def format_reward(parsed: ParsedBatch) -> Tensor:
    """R_fmt: +1 reasoning and tag, 0 tag only, −0.5 ``answer:`` line only, −1 no answer. [B]"""
    has_answer = parsed.answer_index >= 0
    r = torch.where(parsed.has_answer_tag, 0.0, -0.5).to(torch.float64)
    r = torch.where(parsed.has_answer_tag & parsed.has_reasoning, 1.0, r)
    return torch.where(has_answer, r, -1.0)


def _ordered(truth: str) -> bool:
    pos = 0
    for f in MOTION_FIELDS:
        m = re.compile(rf"{f}\s*:", re.IGNORECASE).search(truth, pos)
        if m is None:
            return False
        pos = m.end()
    return True


def strict_format_reward(parsed: ParsedBatch) -> Tensor:
    """Strict-format R_fmt = 0.5·dense + 0.5·exact (``rl.md`` §2.5; off by default). [B]

    dense = fraction of 12 checks: reasoning present; outer tag present; the five fields in order on
    the truth line; the five unit checks; the truth line is exactly the five-field pattern; a
    non-empty ``cot:`` line; an inner ``answer:`` line; inner letter = outer letter.
    exact = the whole response is the layout of §1.1 with inner letter = outer letter.
    """
    n = NUMBER_PATTERN
    unit_res = {
        "total_distance": re.compile(rf"total_distance\s*:\s*{n}\s*m(?:\s*;|\s*$)", re.I),
        "displacement_distance": re.compile(
            rf"displacement_distance\s*:\s*{n}\s*m(?:\s*;|\s*$)", re.I
        ),
        "displacement_vector": re.compile(
            r"displacement_vector\s*:\s*\[[^\]\n]+\]\s*m(?:\s*;|\s*$)", re.I
        ),
        "rotation_angle": re.compile(rf"rotation_angle\s*:\s*{n}\s*deg(?:\s*;|\s*$)", re.I),
        "average_speed": re.compile(rf"average_speed\s*:\s*{n}\s*m/s(?:\s*;|\s*$)", re.I),
    }
    body = (
        rf"total_distance\s*:\s*{n}\s*m\s*;\s*displacement_distance\s*:\s*{n}\s*m\s*;\s*"
        rf"displacement_vector\s*:\s*\[\s*{n}\s*,\s*{n}\s*,\s*{n}\s*\]\s*m\s*;\s*"
        rf"rotation_angle\s*:\s*{n}\s*deg\s*;\s*average_speed\s*:\s*{n}\s*m/s"
    )
    truth_re = re.compile(rf"\s*{body}\s*", re.I)
    layout_re = re.compile(
        rf"\s*<reasoning>\s*\ntruth\s*:\s*{body}\s*\ncot\s*:\s*\S[^\n]*\n"
        rf"answer\s*:\s*([A-D])\s*\n</reasoning>\s*\n<answer>\s*\1\s*</answer>\s*",
        re.I,
    )
    out = []
    for text, r in zip(parsed.texts, parsed.responses):
        truth = r.truth_line or ""
        checks = [
            r.reasoning is not None,
            r.outer_answer is not None,
            _ordered(truth),
            *(rx.search(truth) is not None for rx in unit_res.values()),
            truth_re.fullmatch(truth) is not None,
            r.cot is not None,
            r.inner_answer is not None,
            r.outer_answer is not None and r.outer_answer == r.inner_answer,
        ]
        dense = sum(map(float, checks)) / len(checks)
        exact = layout_re.fullmatch(text) is not None
        out.append(0.5 * dense + 0.5 * float(exact))
    return torch.tensor(out, dtype=torch.float64)


def answer_reward(parsed: ParsedBatch, gold: Sequence[str | None]) -> Tensor:
    """R_ans: 1 where the parsed letter equals the upper-cased, non-empty gold letter, else 0. [B]"""
    if len(gold) != len(parsed):
        raise ValueError(f"answer_reward: {len(parsed)} responses but {len(gold)} gold answers")
    out = [
        1.0 if a is not None and g is not None and str(g).strip().upper() == a else 0.0
        for a, g in zip(parsed.answers, gold)
    ]
    return torch.tensor(out, dtype=torch.float64)


class FormatReward(nn.Module):
    """R_fmt (``rl.md`` §2.2); ``strict=True`` selects the strict variant of §2.5.

    ``forward(texts, batch=None) -> Tensor[B]`` (texts may be a parsed batch).

    Example:
        >>> from dyn3d.rl import FormatReward
        >>> FormatReward()(["<reasoning>x</reasoning><answer>A</answer>", "<answer>A</answer>",
        ...                 "answer: A", "nothing"]).tolist()
        [1.0, 0.0, -0.5, -1.0]
    """

    def __init__(self, strict: bool = False) -> None:
        super().__init__()
        self.strict = bool(strict)

    def forward(self, texts: Any, batch: Any = None) -> Tensor:
        p = as_parsed(texts)
        return strict_format_reward(p) if self.strict else format_reward(p)


class AnswerReward(nn.Module):
    """R_ans (``rl.md`` §2.1): ``forward(texts, batch) -> Tensor[B]`` of 0/1.

    Example:
        >>> from dyn3d.rl import AnswerReward
        >>> AnswerReward()(["<answer>B</answer>", "answer: c", "B"], ["B", "C", "B"]).tolist()
        [1.0, 1.0, 0.0]
    """

    def forward(self, texts: Any, batch: Any) -> Tensor:
        p = as_parsed(texts)
        return answer_reward(p, truth_columns(batch, len(p))["ground_truth_answer"])
