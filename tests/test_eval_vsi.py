"""VSI-Bench MCQ: loading, subsets, prompt, free-form mapping, per-task table, counts."""

import json
import warnings

import numpy as np
import pytest

from dyn3d.eval import read_results
from dyn3d.eval.vsi import (
    VSI_EXPECTED_COUNTS,
    evaluate_vsi,
    load_vsi,
    select_subset,
    summarize_vsi,
    vsi_markdown,
    vsi_prompt,
)

_TYPES = {
    "Rel. Distance": ["object_rel_distance"],
    "Rel. Direction": ["object_rel_direction_easy", "object_rel_direction_medium", "object_rel_direction_hard"],
    "App. Order": ["obj_appearance_order"],
    "Route Plan": ["route_planning"],
}


def _rows(counts):
    rows = []
    i = 0
    for task, n in counts.items():
        for j in range(n):
            qt = _TYPES[task][j % len(_TYPES[task])]
            opts = ["A. chair", "B. bed", "C. table lamp", "D. sofa"] if j % 2 else ["A. left", "B. right", "C. back", "D. front"]
            rows.append({"id": i, "dataset": ("scannet", "scannetpp", "arkitscenes")[i % 3],
                         "scene_name": f"scene{i % 4}", "question_type": qt,
                         "question": f"Question {i}?", "options": opts, "ground_truth": "ABCD"[i % 4]})
            i += 1
    # a numeric (non-MCQ) row that must be skipped
    rows.append({"id": i, "dataset": "scannet", "scene_name": "scene0", "question_type": "object_counting",
                 "question": "How many?", "options": None, "ground_truth": "3"})
    return rows


def _write(tmp_path, rows, pruned=()):
    with (tmp_path / "test.jsonl").open("w") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")
    if pruned:
        (tmp_path / "pruned_ids.txt").write_text("\n".join(str(p) for p in pruned) + "\n")
    return tmp_path


def _frames(tmp_path, rows, k=32):
    from PIL import Image

    for r in rows[:2]:
        d = tmp_path / "frame_cache" / r["dataset"] / r["scene_name"] / f"{k}f"
        d.mkdir(parents=True, exist_ok=True)
        for i in range(k):
            Image.fromarray(np.full((8, 8, 3), i, np.uint8)).save(d / f"frame_{i:03d}.jpg")


def test_prompt_golden():
    row = {"question": "Which object is closer to the bed?", "options": ["A. chair", "B. sofa"]}
    assert vsi_prompt(row) == (
        "Which object is closer to the bed?\nA. chair\nB. sofa\n\nPlease answer with the option letter."
    )


def test_load_keeps_mcq_rows_and_validates(tmp_path):
    rows = _rows({"Rel. Distance": 3})
    _write(tmp_path, rows)
    assert len(load_vsi(tmp_path / "test.jsonl")) == 3
    bad = dict(rows[0])
    del bad["ground_truth"]
    (tmp_path / "bad.jsonl").write_text(json.dumps(bad) + "\n")
    with pytest.raises(ValueError, match=r"bad.jsonl:1: missing field 'ground_truth'"):
        load_vsi(tmp_path / "bad.jsonl")


def test_subsets():
    rows = [{"id": i} for i in range(5)]
    pruned = {"1", "3"}
    assert [r["id"] for r in select_subset(rows, "debiased", pruned)] == [0, 2, 4]
    assert [r["id"] for r in select_subset(rows, "pruned", pruned)] == [1, 3]
    assert len(select_subset(rows, "full")) == 5
    with pytest.raises(ValueError, match="pruned-ids"):
        select_subset(rows, "pruned", None)
    with pytest.raises(ValueError, match="subset"):
        select_subset(rows, "other", pruned)


class _FreeForm:
    """Answers with option text, never a letter: exercises parser rule 5 (D4)."""

    def generate(self, batch):
        return ["bed" if "B. bed" in prompt else "The front" for _frames, prompt in batch]


def test_full_run_counts_table_and_free_form(tmp_path):
    rows = _rows(VSI_EXPECTED_COUNTS)
    data = _write(tmp_path, rows, pruned=range(0, 2490, 10))
    _frames(tmp_path, rows)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the counts match: no warning
        s = evaluate_vsi(data, _FreeForm(), tmp_path / "out", progress=False, batch_size=64)
    assert s["total"] == 2490 and s["count_check"]["ok"]
    assert s["parse_rate"] == 1.0  # every reply mapped through the free-form rule
    assert s["parse_rules"] == {"5": 2490}
    tasks = {t["task"]: t for t in s["by_task"]}
    assert [t["task"] for t in s["by_task"]] == ["Rel. Distance", "Rel. Direction", "App. Order", "Route Plan"]
    assert {k: v["total"] for k, v in tasks.items()} == VSI_EXPECTED_COUNTS
    res = read_results(tmp_path / "out" / "results_vsi_mcq.jsonl")
    direction = [r for r in res if r["task"] == "Rel. Direction"]
    assert tasks["Rel. Direction"]["accuracy"] == sum(r["is_correct"] for r in direction) / 968  # micro
    # the answer maps to B ("bed") or D ("front")
    assert {r["predicted_answer"] for r in res} == {"B", "D"}
    assert res[0]["frame_paths"] and len(res[0]["frame_paths"]) == 32
    assert s["debiased"]["overall"]["total"] == 2490 - 249 and s["pruned"]["overall"]["total"] == 249
    md = (tmp_path / "out" / "tables.md").read_text()
    assert "| model | Overall | Rel. Distance | Rel. Direction | App. Order | Route Plan |" in md
    assert "(debiased)" in md
    assert s["answer_distribution"] == {"A": 623, "B": 623, "C": 622, "D": 622}
    assert {d["dataset"] for d in s["by_dataset"]} == {"scannet", "scannetpp", "arkitscenes"}


def test_count_mismatch_is_reported_not_raised(tmp_path):
    rows = _rows({"Rel. Distance": 4, "Route Plan": 2})
    data = _write(tmp_path, rows)
    with pytest.warns(UserWarning, match="2,490"):
        s = evaluate_vsi(data, "oracle", tmp_path / "out", progress=False)
    assert s["accuracy"] == 1.0 and not s["count_check"]["ok"]
    assert s["count_check"]["mismatch"]["Rel. Distance"] == {"expected": 710, "found": 4}
    assert "Count check" in vsi_markdown(s)


def test_debiased_subset_run_and_resume(tmp_path):
    rows = _rows({"Rel. Distance": 10, "App. Order": 10})
    data = _write(tmp_path, rows, pruned=[0, 1, 2])
    s = evaluate_vsi(data, "random", tmp_path / "out", subset="debiased", progress=False)
    assert s["total"] == 17 and "count_check" not in s
    s2 = evaluate_vsi(data, "random", tmp_path / "out", subset="debiased", progress=False)
    assert s2["total"] == 17 and len(read_results(tmp_path / "out" / "results_vsi_mcq.jsonl")) == 17


def test_three_line_rate():
    rows = [{"id": 1, "question_type": "route_planning", "dataset": "scannet", "ground_truth": "A",
             "predicted_answer": "A", "is_correct": True, "three_line_valid": True},
            {"id": 2, "question_type": "route_planning", "dataset": "scannet", "ground_truth": "B",
             "predicted_answer": None, "is_correct": False, "three_line_valid": False}]
    s = summarize_vsi(rows, subset="pruned")
    assert s["three_line_rate"] == 0.5 and s["accuracy"] == 0.5 and s["parse_rate"] == 0.5
