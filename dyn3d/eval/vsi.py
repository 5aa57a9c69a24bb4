"""VSI-Bench MCQ evaluation (evaluation.md §6): the paper's 2,490-question "VSI-MCQ" protocol.

Rows (``test.jsonl``, benchmark.md §9.5): ``id``, ``dataset``, ``scene_name``, ``question_type``,
``question``, ``options`` (a row is MCQ iff a list of ≥ 2 strings), ``ground_truth``. Frames:
``frame_cache/<dataset>/<scene_name>/32f/frame_*.jpg`` (sorted; dyn3d picks them uniformly, k = 32).
Prompt: question, newline, one option per line as stored, blank line, the instruction. Parser rules
1–4 then the free-form mapping with the D4 separator fix (rule 5). Subsets: ``full``, ``debiased``
(ids not in ``pruned_ids.txt``), ``pruned`` (ids in it). Table: Overall | Rel. Distance |
Rel. Direction (micro-average of its three levels) | App. Order | Route Plan.
"""

from __future__ import annotations

import warnings
from collections import Counter, defaultdict
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from dyn3d.eval.answer_parser import parse_answer, question_options, three_line_valid
from dyn3d.eval.config import PROTOCOL_VERSION
from dyn3d.eval.prompt import INSTRUCTION
from dyn3d.eval.questions import select_rows
from dyn3d.eval.registry import canonical_spec, load_model
from dyn3d.eval.report import group_stats
from dyn3d.eval.results import (
    done_ids,
    latest_rows,
    merge_results,
    read_results,
    result_files,
    write_summary,
)
from dyn3d.eval.run import barrier, dist_env, rank_rows, run_queries
from dyn3d.io.jsonl import iter_jsonl
from dyn3d.io.paths import resolve_inside, safe_component
from dyn3d.models.base import Query

__all__ = [
    "VSI_TASKS",
    "VSI_TASK_ORDER",
    "VSI_EXPECTED_COUNTS",
    "SUBSETS",
    "load_vsi",
    "read_pruned_ids",
    "select_subset",
    "vsi_prompt",
    "vsi_frames",
    "vsi_queries",
    "summarize_vsi",
    "vsi_markdown",
    "write_vsi_reports",
    "evaluate_vsi",
]

VSI_TASKS: dict[str, str] = {
    "object_rel_distance": "Rel. Distance",
    "object_rel_direction_easy": "Rel. Direction",
    "object_rel_direction_medium": "Rel. Direction",
    "object_rel_direction_hard": "Rel. Direction",
    "obj_appearance_order": "App. Order",
    "route_planning": "Route Plan",
}
VSI_TASK_ORDER = ("Rel. Distance", "Rel. Direction", "App. Order", "Route Plan")
# [derived] counts that reproduce every Overall of the paper's VSI table (evaluation.md §6.1)
VSI_EXPECTED_COUNTS = {"Rel. Distance": 710, "Rel. Direction": 968, "App. Order": 618, "Route Plan": 194}
SUBSETS = ("full", "debiased", "pruned")
RESULTS_NAME = "results_vsi_mcq.jsonl"
_REQUIRED = ("id", "dataset", "scene_name", "question_type", "question", "ground_truth")


def load_vsi(path: str | Path, mcq_only: bool = True) -> list[dict[str, Any]]:
    """Read VSI-Bench rows (JSON Lines); keep MCQ rows (``options`` a list of ≥ 2) by default.

    Raises:
        ValueError: missing file, bad JSON, or a missing field (file, line and field named).
    """
    path = Path(path)
    rows = []
    for n, row in iter_jsonl(path, what="VSI-Bench file"):
        for key in _REQUIRED:
            if key not in row:
                raise ValueError(f"{path}:{n}: missing field {key!r}")
        opts = row.get("options")
        if mcq_only and not (isinstance(opts, list) and len(opts) >= 2):
            continue
        rows.append(row)
    return rows


def read_pruned_ids(path: str | Path) -> set[str]:
    """``pruned_ids.txt``: one id per line (blank lines ignored)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"pruned-ids file {path} does not exist")
    return {ln.strip() for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()}


def select_subset(
    rows: Iterable[dict[str, Any]], subset: str = "full", pruned_ids: set[str] | None = None
) -> list[dict[str, Any]]:
    """``full``, ``debiased`` (not pruned) or ``pruned`` rows.

    Example:
        >>> rows = [{"id": 1}, {"id": 2}]
        >>> [r["id"] for r in select_subset(rows, "debiased", {"2"})]
        [1]
    """
    if subset not in SUBSETS:
        raise ValueError(f"VSI subset must be one of {SUBSETS}, got {subset!r}")
    rows = list(rows)
    if subset == "full":
        return rows
    if pruned_ids is None:
        raise ValueError(f"VSI subset {subset!r} needs a pruned-ids file")
    keep_pruned = subset == "pruned"
    return [r for r in rows if (str(r["id"]) in pruned_ids) == keep_pruned]


def vsi_prompt(row: Mapping[str, Any]) -> str:
    """Question, newline, each option on its own line (as stored), blank line, instruction.

    Example:
        >>> vsi_prompt({"question": "Which is closer?", "options": ["A. bed", "B. sofa"]})
        'Which is closer?\\nA. bed\\nB. sofa\\n\\nPlease answer with the option letter.'
    """
    return str(row["question"]) + "\n" + "\n".join(str(o) for o in row["options"]) + "\n\n" + INSTRUCTION


def vsi_frames(frames_root: str | Path, row: Mapping[str, Any], k: int = 32) -> list[Path]:
    """Sorted cached frames ``<frames_root>/<dataset>/<scene_name>/<k>f/frame_*.jpg``."""
    where = f"VSI row {row.get('id')!r}"
    parts = [safe_component(row[key], source=where, field=key) for key in ("dataset", "scene_name")]
    folder = resolve_inside(frames_root, *parts, f"{k}f", source=where, field="scene_name")
    return sorted(folder.glob("frame_*.jpg")) if folder.is_dir() else []


def vsi_queries(rows: Iterable[dict[str, Any]], frames_root: str | Path, k: int = 32) -> list[Query]:
    """Queries for VSI rows; ``row["correct_answer"]`` mirrors ``ground_truth`` for baselines."""
    out = []
    for r in rows:
        row = dict(r)
        row.setdefault("correct_answer", str(r["ground_truth"]).strip().upper())
        row.setdefault("type_name", r["question_type"])
        out.append(
            Query(
                id=str(r["id"]),
                frames=tuple(vsi_frames(frames_root, r, k)),
                prompt=vsi_prompt(r),
                options=tuple(question_options(row)),
                row=row,
            )
        )
    return out


def _vsi_row(q: Query, response: str, model_name: str, time_s: float) -> dict[str, Any]:
    r = q.row
    parsed = parse_answer(response, r["options"])
    gold = str(r["ground_truth"]).strip().upper()
    return {
        "id": r["id"],
        "dataset": r["dataset"],
        "scene_name": r["scene_name"],
        "question_type": r["question_type"],
        "task": VSI_TASKS.get(str(r["question_type"]), str(r["question_type"])),
        "question": r["question"],
        "options": r["options"],
        "ground_truth": gold,
        "predicted_answer": parsed.letter,
        "is_correct": parsed.letter is not None and parsed.letter == gold,
        "parse_rule": parsed.rule,
        "three_line_valid": three_line_valid(response),
        "raw_response": response,
        "frame_paths": [str(p) for p in q.frames],
        "model": model_name,
        "protocol_version": PROTOCOL_VERSION,
        "time_s": round(time_s, 6),
    }


def _task_stats(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    by_task: dict[str, list] = defaultdict(list)
    for r in rows:
        by_task[VSI_TASKS.get(str(r["question_type"]), str(r["question_type"]))].append(r)
    order = [t for t in VSI_TASK_ORDER if t in by_task] + sorted(t for t in by_task if t not in VSI_TASK_ORDER)
    return {
        "overall": group_stats(rows),
        "by_task": [{"task": t, **group_stats(by_task[t])} for t in order],
    }


def summarize_vsi(
    rows: Sequence[Mapping[str, Any]],
    pruned_ids: set[str] | None = None,
    subset: str = "full",
    protocol: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The VSI ``summary.json``: overall and per task (micro-averages), per question type, per
    dataset, gold ``answer_distribution``, ``three_line_rate``, ``debiased``/``pruned`` metrics when
    pruned ids are known, and a ``count_check`` against the paper's 2,490-question counts (a
    mismatch is reported, never raised)."""
    rows = list(rows)
    out: dict[str, Any] = {"subset": subset, **group_stats(rows)}
    out.update(_task_stats(rows))
    qt: dict[str, list] = defaultdict(list)
    ds: dict[str, list] = defaultdict(list)
    for r in rows:
        qt[str(r["question_type"])].append(r)
        ds[str(r["dataset"])].append(r)
    out["by_question_type"] = [{"question_type": k, **group_stats(qt[k])} for k in sorted(qt)]
    out["by_dataset"] = [{"dataset": k, **group_stats(ds[k])} for k in sorted(ds)]
    out["answer_distribution"] = dict(sorted(Counter(str(r["ground_truth"]) for r in rows).items()))
    out["three_line_rate"] = sum(bool(r.get("three_line_valid")) for r in rows) / len(rows) if rows else 0.0
    out["parse_rules"] = {str(k): v for k, v in sorted(Counter(r.get("parse_rule") for r in rows).items())}
    if pruned_ids is not None and subset == "full":
        out["debiased"] = _task_stats([r for r in rows if str(r["id"]) not in pruned_ids])
        out["pruned"] = _task_stats([r for r in rows if str(r["id"]) in pruned_ids])
    if subset == "full":
        counts = {t["task"]: t["total"] for t in out["by_task"]}
        mismatch = {t: {"expected": n, "found": counts.get(t, 0)} for t, n in VSI_EXPECTED_COUNTS.items()
                    if counts.get(t, 0) != n}
        out["count_check"] = {"ok": not mismatch, "mismatch": mismatch}
        if mismatch:
            warnings.warn(f"VSI-Bench MCQ counts differ from the paper's 2,490: {mismatch}", stacklevel=2)
    if protocol is not None:
        out["protocol"] = dict(protocol)
    return out


def vsi_markdown(summary: Mapping[str, Any], model: str | None = None) -> str:
    """The paper's VSI table layout (accuracy %), plus debiased/pruned rows when present."""
    model = model or str(summary.get("protocol", {}).get("model", "model"))

    def row(label: str, block: Mapping[str, Any]) -> str:
        tasks = {t["task"]: t for t in block["by_task"]}
        cells = [f"{100 * block['overall']['accuracy']:.1f}"] + [
            f"{100 * tasks[t]['accuracy']:.1f}" if t in tasks else "–" for t in VSI_TASK_ORDER
        ]
        return f"| {label} | " + " | ".join(cells) + " |"

    lines = [
        f"# VSI-Bench MCQ: {model} ({summary['subset']}, {summary['total']} questions)",
        "",
        "| model | Overall | " + " | ".join(VSI_TASK_ORDER) + " |",
        "|---|---|---|---|---|---|",
        row(model, summary),
    ]
    for name in ("debiased", "pruned"):
        if name in summary:
            lines.append(row(f"{model} ({name})", summary[name]))
    lines += [
        "",
        f"Parse rate {100 * summary['parse_rate']:.2f} %; three-line layout "
        f"{100 * summary['three_line_rate']:.2f} %; gold letters {summary['answer_distribution']}.",
        "",
    ]
    cc = summary.get("count_check")
    if cc and not cc["ok"]:
        lines += [f"Count check against the paper's 2,490 MCQ rows failed: {cc['mismatch']}", ""]
    lines += ["| dataset | total | accuracy % |", "|---|---|---|"]
    lines += [f"| {d['dataset']} | {d['total']} | {100 * d['accuracy']:.2f} |" for d in summary["by_dataset"]]
    return "\n".join(lines) + "\n"


def write_vsi_reports(summary: Mapping[str, Any], out: str | Path) -> list[Path]:
    """Write the VSI ``summary.json`` and ``tables.md`` (:func:`vsi_markdown`) into ``out``."""
    return write_summary(summary, out, vsi_markdown(summary))


def evaluate_vsi(
    data: str | Path,
    model: Any,
    out: str | Path,
    *,
    subset: str = "full",
    pruned_ids: str | Path | None = None,
    questions: str | Path | None = None,
    frames_root: str | Path | None = None,
    num_frames: int = 32,
    batch_size: int = 4,
    sample_size: int | None = None,
    seed: int = 42,
    model_name: str | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Evaluate on VSI-Bench MCQ; resumable and sharded like :func:`dyn3d.eval.evaluate`.

    Args:
        data: directory holding ``test.jsonl`` (or ``vsi_bench/test.jsonl``), ``frame_cache/`` and
            optionally ``pruned_ids.txt``.
        model: a VLM or a model SPEC string.
        out: results directory (``results_vsi_mcq.jsonl``, ``summary.json``, ``tables.md``).
        subset: ``full`` | ``debiased`` | ``pruned``.
        pruned_ids: pruned-ids file; default ``<data>/pruned_ids.txt`` when present.
    """
    data, out = Path(data), Path(out)
    if isinstance(model, str):
        model_name = model_name or model
        model = load_model(model)
    # recorded in every row and the summary: an openai: URL's credentials are scrubbed
    model_name = canonical_spec(model_name) if model_name else getattr(model, "name", type(model).__name__)
    qpath = Path(questions) if questions else next(
        (p for p in (data / "test.jsonl", data / "vsi_bench" / "test.jsonl") if p.is_file()),
        data / "test.jsonl",
    )
    ppath = Path(pruned_ids) if pruned_ids else (data / "pruned_ids.txt")
    pruned = read_pruned_ids(ppath) if (pruned_ids or ppath.is_file()) else None
    rows = select_subset(load_vsi(qpath), subset, pruned)
    rows = select_rows(rows, sample_size, seed)
    rank, world = dist_env()
    mine = rank_rows(rows, rank, world)
    out.mkdir(parents=True, exist_ok=True)
    done = done_ids(out, RESULTS_NAME, expect={"model": model_name})
    froot = Path(frames_root) if frames_root else data / "frame_cache"
    queries = vsi_queries([r for r in mine if str(r["id"]) not in done], froot, num_frames)
    path = out / (RESULTS_NAME if world == 1 else f"shard_{rank}/{RESULTS_NAME}")
    run_queries(model, queries, path, model_name=model_name, batch_size=batch_size,
                make_row=_vsi_row, progress=progress, desc="vsi")
    protocol = {"protocol_version": PROTOCOL_VERSION, "model": model_name, "frames": f"uniform k={num_frames}",
                "subset": subset, "instruction": INSTRUCTION}
    if world > 1 and (not barrier(world) or rank != 0):
        return summarize_vsi(read_results(path), None, subset, protocol)
    merged = merge_results(out, RESULTS_NAME) if len(result_files(out, RESULTS_NAME)) > 1 else read_results(path)
    wanted = {str(r["id"]) for r in rows}
    # a retried failed row is replaced by its retry; rows still failed are not answered
    merged = latest_rows(r for r in merged if str(r["id"]) in wanted)
    failed = sum(1 for r in merged if r.get("error"))
    merged = [r for r in merged if not r.get("error")]
    summary = summarize_vsi(merged, pruned, subset, protocol)
    if failed:
        summary["failed"] = failed
    summary["expected"] = len(rows)
    summary["missing"] = len(rows) - len(merged)
    write_vsi_reports(summary, out)
    return summary

