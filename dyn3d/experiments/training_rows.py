"""The training rows of the ablation: SFT targets in the response layout and RL rows, every
question with its options in several seeded orders (the letter then carries no prior)."""

from __future__ import annotations

import json
import math
import random
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from dyn3d.experiments.training_setting import TrainingSetting
from dyn3d.io.jsonl import write_jsonl

__all__ = ["RESPONSE_LAYOUTS", "response_text", "training_rows", "write_rows"]

#: The SFT response layouts. ``text_first`` (v1): the answer text, then the paper's reasoning block
#: and ``<answer>``. ``scan``: the answer text, then the options copied in the prompt's order, each
#: marked ``- no`` until the chosen one, marked ``- yes <answer>X</answer>``, then the reasoning
#: block. Why ``scan`` (issue 20): a small model learns which answer *text* fits the frames long
#: before it learns which letter the prompt gave that text; copying the option lines in order is
#: easy for it, and the letter then stands at the start of the line it marks, a few tokens back.
RESPONSE_LAYOUTS: tuple[str, ...] = ("text_first", "scan")


def _truth_line(mt: Mapping[str, Any]) -> str:
    v = [float(x) for x in mt["displacement_vector"]]
    return (f"truth: total_distance: {float(mt['total_distance']):.2f} m; displacement_distance: "
            f"{float(mt['displacement_distance']):.2f} m; displacement_vector: [{v[0]:.2f}, {v[1]:.2f}, {v[2]:.2f}] m; "
            f"rotation_angle: {float(mt['rotation_angle']):.1f} deg; average_speed: {float(mt['average_speed']):.2f} m/s")


def response_text(answer_text: str, letter: str, motion_truth: Mapping[str, Any], *,
                  options: Sequence[str] | None = None, layout: str = "text_first") -> str:
    """The training response in ``layout`` (:data:`RESPONSE_LAYOUTS`): the answer text first, then
    (``scan``) the option lines up to the chosen one, then ``<reasoning>`` (truth line, cot, answer)
    and ``<answer>`` (``rl.md`` §1.1), which both parsers read.

    Example:
        >>> mt = {"total_distance": 2, "displacement_distance": 1, "displacement_vector": [0, 0, 1],
        ...       "rotation_angle": 5, "average_speed": 0.4}
        >>> r = response_text("1.5 m to under 3 m", "C", mt)
        >>> r.splitlines()[0], r.splitlines()[-1]
        ('1.5 m to under 3 m', '<answer>C</answer>')
        >>> from dyn3d.eval.answer_parser import parse_answer
        >>> from dyn3d.rl.parse import parse_one
        >>> parse_answer(r).letter, parse_one(r).answer, parse_one(r).scalars["average_speed"]
        ('C', 'C', 0.4)
        >>> s = response_text("3 m", "B", mt, options=["1 m", "3 m", "5 m", "9 m"], layout="scan")
        >>> s.splitlines()[:3], parse_answer(s).letter, parse_one(s).scalars["average_speed"]
        (['3 m', 'A. 1 m - no', 'B. 3 m - yes <answer>B</answer>'], 'B', 0.4)
    """
    from dyn3d.spec import OPTION_LETTERS

    if layout not in RESPONSE_LAYOUTS:
        raise ValueError(f"response layout must be one of {RESPONSE_LAYOUTS}, got {layout!r}")
    lines = [answer_text]
    if layout == "scan":
        if not options:
            raise ValueError("response layout 'scan' needs the question's options")
        for lt, opt in zip(OPTION_LETTERS, options):
            if lt == letter:
                lines.append(f"{lt}. {opt} - yes <answer>{lt}</answer>")
                break
            lines.append(f"{lt}. {opt} - no")
    return ("\n".join(lines) + f"\n<reasoning>\n{_truth_line(motion_truth)}\ncot: {answer_text}\n"
            f"answer: {letter}\n</reasoning>\n<answer>{letter}</answer>")


def _option_orders(row: Mapping[str, Any], n: int, seed: int) -> list[tuple[list[str], str]]:
    """``n`` option orders of a question (the original first, then seeded distinct shuffles) as
    ``(options, correct letter)``."""
    from dyn3d.eval.answer_parser import question_options
    from dyn3d.spec import OPTION_LETTERS

    opts = question_options(dict(row))
    gold = opts[OPTION_LETTERS.index(str(row["correct_answer"]).strip().upper())]
    rng = random.Random(f"{seed}|{row['id']}")
    orders = [list(opts)]
    seen = {tuple(opts)}
    for _ in range(20 * n):
        if len(orders) >= min(n, math.factorial(len(opts))):
            break
        o = list(opts)
        rng.shuffle(o)
        if tuple(o) not in seen:
            seen.add(tuple(o))
            orders.append(o)
    return [(o, OPTION_LETTERS[o.index(gold)]) for o in orders]


def training_rows(bench: str | Path, setting: TrainingSetting, seed: int = 0,
                  questions_file: str = "questions.jsonl") -> tuple[list[dict], list[dict]]:
    """SFT and RL rows from ``bench/questions_file`` (the setting's types, every option order).

    The prompt is the evaluation's (:func:`dyn3d.eval.prompt.build_prompt`, frames first), so a
    trained model is evaluated on what it was trained on; image paths are relative to ``bench``.
    """
    from dyn3d.eval.answer_parser import split_question
    from dyn3d.eval.prompt import build_mcq_text, build_prompt, frame_paths
    from dyn3d.io.jsonl import read_jsonl
    from dyn3d.models.policy import IMAGE_MARKER
    from dyn3d.spec import OPTION_LETTERS

    bench = Path(bench)
    rows = [r for r in read_jsonl(bench / questions_file) if str(r.get("type_id")) in setting.types]
    if not rows:
        raise ValueError(f"{bench / questions_file}: no question of types {list(setting.types)}")
    sft, rl = [], []
    for r in rows:
        imgs = [str(p.relative_to(bench)) for p in frame_paths(bench / "frames", r)]
        stem, _ = split_question(str(r["question"]))
        for j, (opts, letter) in enumerate(_option_orders(r, setting.option_orders, seed)):
            prompt = IMAGE_MARKER * len(imgs) + build_prompt(build_mcq_text(stem, opts))
            text = opts[OPTION_LETTERS.index(letter)]
            sid = f"{r['id']}#o{j}"
            sft.append({"messages": [{"role": "user", "content": prompt},
                                     {"role": "assistant", "content": response_text(
                                         text, letter, r["motion_truth"], options=opts,
                                         layout=setting.response_layout)}],
                        "images": imgs, "id": sid})
            rl.append({"prompt": prompt, "images": imgs, "sample_id": sid, "task_type": r["type_id"],
                       "answer": json.dumps({"ground_truth_answer": letter, "motion_truth": r["motion_truth"],
                                             "question_type": r["type_id"], "answer_text": text})})
    return sft, rl


def write_rows(path: Path, rows: Sequence[Mapping[str, Any]]) -> Path:
    """Write ``rows`` as JSON Lines to ``path`` atomically (all or nothing)."""
    return write_jsonl(path, rows)
