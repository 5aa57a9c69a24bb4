"""Dyn-3D-Instruct exports: RL rows (benchmark.md §9.3, rl.md §1.2) and SFT rows (§9.4).

Training data comes only from **training scenes**; the split file keeps them disjoint from the
evaluation scenes::

    {"version": 1, "seed": 0, "train": ["scene_a", ...], "eval": ["scene_b", ...], "reserve": []}

:func:`make_split` draws a split deterministically (scenes ordered by SHA-256 of
``"{seed}|{scene_id}"``); :func:`export_instruct` reads a build, writes ``instruct/rl_train.jsonl``,
``instruct/sft_train.jsonl`` from the training scenes' questions (benchmark types and the extra
appearance-order task) and ``questions_eval.jsonl`` / ``questions_train.jsonl`` (the benchmark rows
of each side, for ``dyn3d bench eval`` with ``questions_file``).

RL prompt (dyn3d's own text, versioned as :data:`RL_PROMPT_VERSION` and stored in every row's
``reward_metadata``): one ``<image>`` line per frame, the video duration, the question with its
options, and the instruction for the response layout of rl.md §1.1.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from dyn3d.io.atomic import atomic_write_text

__all__ = [
    "RL_PROMPT_VERSION",
    "export_instruct",
    "load_split",
    "make_split",
    "rl_prompt",
    "rl_row",
    "sft_row",
]

RL_PROMPT_VERSION = "dyn3d-rl-prompt-v1"

_RL_INSTRUCTION = """Answer in exactly this layout, with nothing before or after it:
<reasoning>
truth: total_distance: <n> m; displacement_distance: <n> m; displacement_vector: [<n>, <n>, <n>] m; rotation_angle: <n> deg; average_speed: <n> m/s
cot: <one line of reasoning>
answer: <letter>
</reasoning>
<answer><letter></answer>
In the truth line, estimate the camera's own motion over the whole video: total_distance is the length of the path the camera travelled (metres); displacement_distance is the straight-line distance between its first and last positions (metres); displacement_vector is its last position minus its first position, expressed in the camera frame of the first frame with x pointing right, y pointing down and z pointing forward (metres, so moving forward gives a positive z); rotation_angle is the total rotation accumulated along the way (degrees); average_speed is total_distance divided by the video duration (metres per second). Write every <n> as a plain decimal number such as 1.25 or -0.4 (no exponent, no thousands separator). Give one line of reasoning after "cot:". Write the same option letter (A, B, C or D) after "answer:" and inside <answer></answer>."""

_SFT_INSTRUCTION = "Answer with the option's letter (A, B, C or D) only."


def rl_prompt(question: str, num_frames: int, duration_s: float) -> str:
    """The RL user text: ``num_frames`` ``<image>`` markers, duration, question, layout instruction.

    Example:
        >>> p = rl_prompt("Q?\\nA. a\\nB. b\\nC. c\\nD. d", 2, 5.0)
        >>> p.count("<image>"), "The video lasts 5 seconds." in p
        (2, True)
    """
    frames = "\n".join(f"Frame {i + 1}: <image>" for i in range(num_frames))
    return (
        f"{frames}\nThese {num_frames} frames are sampled in temporal order from one video. "
        f"The video lasts {duration_s:g} seconds.\n{question}\n\n{_RL_INSTRUCTION}"
    )


def _frame_paths(root: Path, row: Mapping[str, Any], mode: str) -> list[str]:
    rel = [f"frames/{row['scene_id']}/video_{row['trajectory_name']}/frame_{int(i):04d}.jpg"
           for i in sorted(row["keyframe_indices"])]
    for r in rel:
        if not (root / r).is_file():
            raise ValueError(f"question {row['id']!r}: frame {root / r} does not exist")
    if mode == "absolute":
        return [str((root / r).resolve()) for r in rel]
    if mode == "placeholder":
        return [f"__PROJECT_ROOT__/{r}" for r in rel]
    return rel


def rl_row(row: Mapping[str, Any], images: Sequence[str]) -> dict[str, Any]:
    """One RL row (benchmark.md §9.3) from a question row and its frame paths."""
    sid = str(row["id"])
    mt = dict(row["motion_truth"])
    family = "appearance_order" if row["type_id"] == "AO" else str(row["dimension"])
    meta = {
        "ground_truth_answer": row["correct_answer"], "question_type": row["type_id"], "motion_truth": mt,
        "scene_id": row["scene_id"], "trajectory_name": row["trajectory_name"],
        "prompt_template": RL_PROMPT_VERSION, "delta_d_bucket": row.get("delta_d_bucket"),
    }
    answer = {
        "ground_truth_answer": row["correct_answer"],
        "question_type": row["type_id"],
        "task_family": family,
        "answer_text": row["answer_text"],
        "options": list(row["options"]),
        "gt_value": row.get("answer_value"),
        "gt_secondary": None,
        "motion_truth": mt,
        "reward_metadata": meta,
        "sample_id": sid,
    }
    return {
        "prompt": rl_prompt(row["question"], len(images), float(row["duration_s"])),
        "images": list(images),
        "answer": json.dumps(answer, ensure_ascii=False),
        "sample_id": sid,
        "task_type": row["type_id"],
    }


def sft_row(row: Mapping[str, Any], images: Sequence[str]) -> dict[str, Any]:
    """One answer-only SFT row (ms-swift messages format, benchmark.md §9.4)."""
    user = "".join("<image>" for _ in images) + f"\n{row['question']}\n{_SFT_INSTRUCTION}"
    return {
        "messages": [{"role": "user", "content": user}, {"role": "assistant", "content": row["correct_answer"]}],
        "images": list(images),
        "id": str(row["id"]),
    }


def make_split(scene_ids: Sequence[str], eval_fraction: float = 0.4, seed: int = 0) -> dict[str, Any]:
    """Deterministic train/eval split of scene ids (eval gets ``round(eval_fraction · n)``, ≥ 1 when
    there are ≥ 2 scenes; train gets the rest).

    Example:
        >>> s = make_split(["a", "b", "c", "d", "e"], 0.4)
        >>> len(s["eval"]), len(s["train"]), set(s["eval"]).isdisjoint(s["train"])
        (2, 3, True)
    """
    if not 0.0 <= eval_fraction < 1.0:
        raise ValueError(f"eval_fraction must be in [0, 1), got {eval_fraction}")
    ids = sorted(set(scene_ids), key=lambda s: hashlib.sha256(f"{seed}|{s}".encode()).hexdigest())
    n_eval = round(eval_fraction * len(ids))
    if len(ids) >= 2 and eval_fraction > 0:
        n_eval = max(1, min(n_eval, len(ids) - 1))
    return {"version": 1, "seed": seed, "eval": sorted(ids[:n_eval]), "train": sorted(ids[n_eval:]), "reserve": []}


def load_split(path: str | Path) -> dict[str, Any]:
    """Read a split file; ValueError if a scene is in two parts or a field is missing."""
    path = Path(path)
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: cannot read split file ({exc})") from exc
    for k in ("train", "eval"):
        if not isinstance(d.get(k), list):
            raise ValueError(f"{path}: field {k!r} must be a list of scene ids")
    parts = {k: set(map(str, d.get(k) or [])) for k in ("train", "eval", "reserve")}
    both = (parts["train"] & parts["eval"]) | (parts["train"] & parts["reserve"]) | (parts["eval"] & parts["reserve"])
    if both:
        raise ValueError(f"{path}: scenes in more than one part (train/eval/reserve): {sorted(both)}")
    return d


def export_instruct(
    out: str | Path,
    *,
    split: str | Path | None = None,
    eval_fraction: float = 0.4,
    dest: str | Path | None = None,
    absolute_paths: bool = False,
    path_mode: str | None = None,
    sft_types: Sequence[str] | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Write Dyn-3D-Instruct RL/SFT rows from the training scenes of the build in ``out``.

    Args:
        out: a merged build (``questions.jsonl``, ``extra_questions.jsonl``, ``frames/``).
        split: split JSON; default ``out/split.json``, created with :func:`make_split` if absent.
        eval_fraction: held-out share when the split is created.
        dest: output folder (default ``out/instruct``).
        absolute_paths: shorthand for ``path_mode="absolute"``.
        path_mode: image paths "relative" (to ``out``, default), "absolute", or "placeholder"
            (``__PROJECT_ROOT__/…``, the authors' relocatable form).
        sft_types: types exported as SFT rows (default: all).
        seed: seed of a created split.

    Returns:
        ``{rl_rows, sft_rows, train_scenes, eval_scenes, dest}``.
    """
    from dyn3d.io.jsonl import read_jsonl

    out = Path(out)
    mode = path_mode or ("absolute" if absolute_paths else "relative")
    if mode not in ("relative", "absolute", "placeholder"):
        raise ValueError(f"path_mode must be relative, absolute or placeholder, got {mode!r}")
    qpath = out / "questions.jsonl"
    if not qpath.is_file():
        raise ValueError(f"{qpath}: not found (run `dyn3d bench build` / `dyn3d bench merge` first)")
    rows = read_jsonl(qpath)
    extra = read_jsonl(out / "extra_questions.jsonl") if (out / "extra_questions.jsonl").is_file() else []
    scenes = sorted({str(r["scene_id"]) for r in rows + extra})
    split_path = Path(split) if split is not None else out / "split.json"
    if split_path.is_file():
        sp = load_split(split_path)
    elif split is not None:
        raise ValueError(f"{split_path}: split file not found")
    else:
        sp = make_split(scenes, eval_fraction, seed)
        atomic_write_text(split_path, json.dumps(sp, indent=1) + "\n")
    train, ev = set(map(str, sp["train"])), set(map(str, sp["eval"]))
    dest = Path(dest) if dest is not None else out / "instruct"
    dest.mkdir(parents=True, exist_ok=True)
    rl, sft = [], []
    for r in rows + extra:
        if str(r["scene_id"]) not in train:
            continue
        imgs = _frame_paths(out, r, mode)
        rl.append(rl_row(r, imgs))
        if sft_types is None or r["type_id"] in sft_types:
            sft.append(sft_row(r, imgs))
    rl.sort(key=lambda x: x["sample_id"])
    sft.sort(key=lambda x: x["id"])

    def dump(path: Path, items: list[dict[str, Any]]) -> None:
        atomic_write_text(path, "".join(json.dumps(x, ensure_ascii=False) + "\n" for x in items))

    dump(dest / "rl_train.jsonl", rl)
    dump(dest / "sft_train.jsonl", sft)
    dump(out / "questions_eval.jsonl", [r for r in rows if str(r["scene_id"]) in ev])
    dump(out / "questions_train.jsonl", [r for r in rows if str(r["scene_id"]) in train])
    return {"rl_rows": len(rl), "sft_rows": len(sft), "train_scenes": sorted(train & set(scenes)),
            "eval_scenes": sorted(ev & set(scenes)), "dest": str(dest), "split": str(split_path)}
