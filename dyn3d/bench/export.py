"""Dyn-3D-Instruct exports: RL rows (benchmark.md §9.3, rl.md §1.2) and SFT rows (§9.4).

Training data comes only from **training scenes**; the split file keeps them disjoint from the
evaluation scenes::

    {"version": 1, "seed": 0, "train": ["scene_a", ...], "eval": ["scene_b", ...], "reserve": []}

:func:`make_split` draws a split deterministically (scenes ordered by SHA-256 of
``"{seed}|{scene_id}"``); :func:`export_instruct` reads a build, writes ``instruct/rl_train.jsonl``,
``instruct/sft_train.jsonl`` from the training scenes' questions (benchmark types and the extra
appearance-order task) and ``questions_eval.jsonl`` / ``questions_train.jsonl`` (the benchmark rows
of each side, for ``dyn3d bench eval`` with ``questions_file``).

Beside the rows, ``export.json`` records the export (:data:`EXPORT_INFO_NAME`): format, path mode,
prompt version, counts and ``project_root``, the bench root **relative to that folder**. The image
paths of the rows are relative to the bench root (the authors' layout), so
:class:`dyn3d.rl.RLDataset` reads ``project_root`` from this file when none is given: the rows train
wherever the export folder is written (``--dest``), as long as it moves together with the bench.

Every format of ``dyn3d bench export --format`` writes to :func:`default_dest` unless ``--dest``
is given: ``instruct`` keeps ``OUT/instruct/``, the others go to ``OUT/export/<format>/``
(``trl``: :mod:`dyn3d.rl.trl_dataset`; ``hf``: :mod:`dyn3d.bench.export_hf`; ``lmms-eval``:
:mod:`dyn3d.bench.export_lmms`).

RL prompt (dyn3d's own text, versioned as :data:`RL_PROMPT_VERSION` and stored in every row's
``reward_metadata``): one ``<image>`` line per frame, the video duration, the question with its
options, and the instruction for the response layout of rl.md §1.1.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from dyn3d.bench.questions.base import EXTRA_TYPES
from dyn3d.io.atomic import atomic_write_text
from dyn3d.io.jsonl import write_jsonl
from dyn3d.io.paths import resolve_inside, safe_component
from dyn3d.spec import ANSWER_LETTERS

__all__ = [
    "PAPER_RL_ROWS",
    "PAPER_SFT_ROWS",
    "RL_TASK_TYPES",
    "SFT_TASK_TYPES",
    "instruct_stats",
    "EXPORT_FORMATS",
    "EXPORT_INFO_NAME",
    "RL_PROMPT_VERSION",
    "default_dest",
    "export_project_root",
    "export_instruct",
    "load_split",
    "make_split",
    "rl_prompt",
    "rl_row",
    "sft_row",
]

RL_PROMPT_VERSION = "dyn3d-rl-prompt-v1"

#: The formats of ``dyn3d bench export --format`` (the first is the default).
EXPORT_FORMATS: tuple[str, ...] = ("instruct", "trl", "hf", "lmms-eval")

#: The file beside ``rl_train.jsonl`` / ``sft_train.jsonl`` that records the export and its root.
EXPORT_INFO_NAME = "export.json"


def default_dest(out: str | Path, fmt: str = "instruct") -> Path:
    """Where ``dyn3d bench export --format fmt`` writes without ``--dest``.

    Example:
        >>> default_dest("B").as_posix(), default_dest("B", "lmms-eval").as_posix()
        ('B/instruct', 'B/export/lmms-eval')
    """
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"export format must be one of {', '.join(EXPORT_FORMATS)}, got {fmt!r}")
    return Path(out) / "instruct" if fmt == "instruct" else Path(out) / "export" / fmt


def relative_root(root: str | Path, folder: str | Path) -> str:
    """``root`` as a POSIX path relative to ``folder`` (absolute when they share no ancestor).

    Example:
        >>> relative_root("/b", "/b/instruct"), relative_root("/b", "/data/x")
        ('..', '../../b')
    """
    a, b = Path(root).resolve(), Path(folder).resolve()
    try:
        return Path(os.path.relpath(a, b)).as_posix()
    except ValueError:  # another drive (Windows)
        return a.as_posix()


def export_project_root(jsonl_path: str | Path) -> Path | None:
    """The bench root an export recorded for the rows in ``jsonl_path`` (``None`` without one).

    Reads ``export.json`` in the file's folder; its ``project_root`` is relative to that folder.

    Raises:
        ValueError: ``export.json`` exists but is not JSON or has no string ``project_root``.
    """
    info = Path(jsonl_path).parent / EXPORT_INFO_NAME
    if not info.is_file():
        return None
    try:
        d = json.loads(info.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{info}: cannot read the export record ({exc})") from exc
    root = d.get("project_root") if isinstance(d, dict) else None
    if not isinstance(root, str) or not root:
        raise ValueError(f"{info}: field 'project_root' must be a non-empty path, got {root!r}")
    return (info.parent / root).resolve()

_RL_INSTRUCTION = """Answer in exactly this layout, with nothing before or after it:
<reasoning>
truth: total_distance: <n> m; displacement_distance: <n> m; displacement_vector: [<n>, <n>, <n>] m; rotation_angle: <n> deg; average_speed: <n> m/s
cot: <one line of reasoning>
answer: <letter>
</reasoning>
<answer><letter></answer>
In the truth line, estimate the camera's own motion over the whole video: total_distance is the length of the path the camera travelled (metres); displacement_distance is the straight-line distance between its first and last positions (metres); displacement_vector is its last position minus its first position, expressed in the camera frame of the first frame with x pointing right, y pointing down and z pointing forward (metres, so moving forward gives a positive z); rotation_angle is the total rotation accumulated along the way (degrees); average_speed is total_distance divided by the video duration (metres per second). Write every <n> as a plain decimal number such as 1.25 or -0.4 (no exponent, no thousands separator). Give one line of reasoning after "cot:". Write the same option letter (A, B, C or D) after "answer:" and inside <answer></answer>."""

_SFT_INSTRUCTION = "Answer with the option's letter (A, B, C or D) only."

#: The paper's SFT mix (appendix, Dyn-3D-Instruct): six task types, by dyn3d type id. Nearest object
#: is B12 (the object nearest to a reference object, VSI-Bench's relative distance).
SFT_TASK_TYPES: dict[str, str] = {
    "B12": "nearest_object",
    "D4": "direction_4way",
    "D3": "direction_3way",
    "D2": "direction_2way",
    "AO": "appearance_order",
    "RT": "route_turn",
}
#: The RL set's 24 task types (the paper's count): B1–B19 and the five Dyn-3D-Instruct tasks.
RL_TASK_TYPES: dict[str, str] = {
    "B1": "displacement", "B2": "motion_direction", "B3": "rotation", "B4": "rotation_trap",
    "B5": "translation_trap", "B6": "speed", "B7": "direction_first_frame", "B8": "direction_last_frame",
    "B9": "distance_trend", "B10": "nearest_to_camera", "B11": "coordinate_transformation",
    "B12": "nearest_object", "B13": "counting", "B14": "size", "B15": "causal_direction",
    "B16": "occlusion", "B17": "motion_type", "B18": "trajectory_shape", "B19": "path_length",
    "AO": "appearance_order", "D4": "direction_4way", "D3": "direction_3way", "D2": "direction_2way",
    "RT": "route_turn",
}
#: The paper's row counts (appendix): 9,600 SFT rows in 6 types, 24,000 RL rows in 24 types; it
#: gives no per-type counts.
PAPER_SFT_ROWS = 9600
PAPER_RL_ROWS = 24000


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
    where = f"question {row.get('id')!r}"
    sid = safe_component(row["scene_id"], source=where, field="scene_id")
    traj = safe_component(row["trajectory_name"], source=where, field="trajectory_name")
    rel = [f"frames/{sid}/video_{traj}/frame_{int(i):04d}.jpg" for i in sorted(row["keyframe_indices"])]
    for r in rel:
        resolve_inside(root, r, source=where, field="scene_id")  # no link out of the build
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
    family = RL_TASK_TYPES[row["type_id"]] if row["type_id"] in EXTRA_TYPES else str(row["dimension"])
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
    """One answer-only SFT row (ms-swift messages format, benchmark.md §9.4); ``task_type`` is the
    paper's task name (:data:`SFT_TASK_TYPES`), or the type id for a type outside the paper's mix."""
    n = len(row.get("options") or ()) or 4
    instruction = _SFT_INSTRUCTION if n == 4 else (
        f"Answer with the option's letter ({', '.join(ANSWER_LETTERS[: n - 1])} or {ANSWER_LETTERS[n - 1]}) only.")
    user = "".join("<image>" for _ in images) + f"\n{row['question']}\n{instruction}"
    return {
        "messages": [{"role": "user", "content": user}, {"role": "assistant", "content": row["correct_answer"]}],
        "images": list(images),
        "id": str(row["id"]),
        "task_type": SFT_TASK_TYPES.get(str(row["type_id"]), str(row["type_id"])),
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
    sft_types: Sequence[str] | str | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Write Dyn-3D-Instruct RL/SFT rows from the training scenes of the build in ``out``.

    Args:
        out: a merged build (``questions.jsonl``, ``extra_questions.jsonl``, ``frames/``).
        split: split JSON; default ``out/split.json``, created with :func:`make_split` if absent.
        eval_fraction: held-out share when the split is created.
        dest: output folder (default ``out/instruct``); ``export.json`` there records the bench
            root relative to it, so the rows load from any ``dest``.
        absolute_paths: shorthand for ``path_mode="absolute"``.
        path_mode: image paths "relative" (to ``out``, default), "absolute", or "placeholder"
            (``__PROJECT_ROOT__/…``, the authors' relocatable form).
        sft_types: types exported as SFT rows: None (default) = the paper's six-task mix
            (:data:`SFT_TASK_TYPES`), ``"all"`` = every type (dyn3d's earlier default), or type ids.
        seed: seed of a created split.

    Returns:
        ``{rl_rows, sft_rows, train_scenes, eval_scenes, dest}``.
    """
    from dyn3d.bench.questions.per_frame_set import built_frame_sets
    from dyn3d.io.jsonl import read_jsonl

    out = Path(out)
    if sft_types is None:
        sft_types = tuple(SFT_TASK_TYPES)
    elif sft_types == "all":
        sft_types = None
    elif isinstance(sft_types, str):
        sft_types = tuple(t for t in sft_types.split(",") if t)
    if sft_types is not None:
        unknown = [t for t in sft_types if t not in RL_TASK_TYPES]
        if unknown:
            raise ValueError(f"--sft-types: unknown type {unknown[0]!r} (use 'all' or ids of {sorted(RL_TASK_TYPES)})")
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

    write_jsonl(dest / "rl_train.jsonl", rl)
    write_jsonl(dest / "sft_train.jsonl", sft)
    atomic_write_text(dest / "stats.md", instruct_stats(rl, sft))
    info = {
        "format": "dyn3d-instruct", "version": 1, "project_root": relative_root(out, dest),
        "path_mode": mode, "prompt_template": RL_PROMPT_VERSION, "rl_rows": len(rl), "sft_rows": len(sft),
        "train_scenes": sorted(train & set(scenes)), "split": relative_root(split_path, dest),
    }
    # written last: an export.json names a finished export
    atomic_write_text(dest / EXPORT_INFO_NAME, json.dumps(info, indent=1) + "\n")
    write_jsonl(out / "questions_eval.jsonl", [r for r in rows if str(r["scene_id"]) in ev])
    write_jsonl(out / "questions_train.jsonl", [r for r in rows if str(r["scene_id"]) in train])
    for name in built_frame_sets(out):  # the sampling ablation evaluates each set's own questions
        set_rows = read_jsonl(out / f"questions_{name}.jsonl")
        write_jsonl(out / f"questions_eval_{name}.jsonl", [r for r in set_rows if str(r["scene_id"]) in ev])
        write_jsonl(out / f"questions_train_{name}.jsonl", [r for r in set_rows if str(r["scene_id"]) in train])
    return {"rl_rows": len(rl), "sft_rows": len(sft), "train_scenes": sorted(train & set(scenes)),
            "eval_scenes": sorted(ev & set(scenes)), "dest": str(dest), "split": str(split_path)}


def instruct_stats(rl: Sequence[Mapping[str, Any]], sft: Sequence[Mapping[str, Any]]) -> str:
    """``instruct/stats.md``: RL and SFT rows per task type beside the paper's counts.

    The paper gives totals only (9,600 SFT rows in six types, 24,000 RL rows in 24 types), so the
    paper's columns show the totals split evenly over its types, marked as such.

    Example:
        >>> md = instruct_stats([{"task_type": "B1"}], [{"task_type": "route_turn"}])
        >>> "| B1 | displacement | 1 | 1000 | 0 | — |" in md, "| RT | route_turn | 0 | 1000 | 1 | 1600 |" in md
        (True, True)
    """
    rl_n: dict[str, int] = {}
    for r in rl:
        rl_n[str(r["task_type"])] = rl_n.get(str(r["task_type"]), 0) + 1
    by_name = {v: k for k, v in SFT_TASK_TYPES.items()}
    sft_n: dict[str, int] = {}
    for r in sft:
        t = by_name.get(str(r.get("task_type")), str(r.get("task_type")))
        sft_n[t] = sft_n.get(t, 0) + 1
    lines = [
        "# Dyn-3D-Instruct statistics",
        "",
        f"RL rows: {len(rl)} (paper {PAPER_RL_ROWS:,}) in {sum(1 for t in RL_TASK_TYPES if rl_n.get(t))} of "
        f"{len(RL_TASK_TYPES)} task types (paper 24). SFT rows: {len(sft)} (paper {PAPER_SFT_ROWS:,}) in "
        f"{sum(1 for v in sft_n.values() if v)} task types (paper 6).",
        "",
        "The paper reports totals only; its columns here split them evenly over its task types, for scale.",
        "",
        "| type | task_type | RL rows | RL paper (even split) | SFT rows | SFT paper (even split) |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for t, name in RL_TASK_TYPES.items():
        paper_sft = PAPER_SFT_ROWS // len(SFT_TASK_TYPES) if t in SFT_TASK_TYPES else "—"
        lines.append(f"| {t} | {name} | {rl_n.get(t, 0)} | {PAPER_RL_ROWS // len(RL_TASK_TYPES)} | "
                     f"{sft_n.get(t, 0)} | {paper_sft} |")
    return "\n".join(lines) + "\n"
