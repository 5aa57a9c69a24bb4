"""Dyn-3D-Instruct as the paper describes it: the six-task SFT mix by default (``task_type`` names),
``sft_types="all"`` for every type, 24 RL task types, and ``instruct/stats.md`` beside the paper.
Rows come from the hand-built video (no rendering); frame files are empty placeholders."""

from __future__ import annotations

import json

import _questions_fixtures as F
import pytest

from dyn3d.bench.export import RL_TASK_TYPES, SFT_TASK_TYPES, export_instruct
from dyn3d.bench.questions import BENCHMARK_TYPES, EXTRA_TYPES, GenerationConfig, generate_questions
from dyn3d.cli import main
from dyn3d.io.jsonl import read_jsonl

PAPER_SFT = {"nearest_object", "direction_4way", "direction_3way", "direction_2way", "appearance_order", "route_turn"}


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    cfg = GenerationConfig(max_per_video={t: 3 for t in (*BENCHMARK_TYPES, *EXTRA_TYPES)})
    rows = []
    for sid in ("train_a", "eval_b"):
        for meta in (F.make_meta("smooth"), F.make_rotation_meta()):
            rows += generate_questions(dict(meta, scene_id=sid), cfg)
    for r in rows:
        for i in r["keyframe_indices"]:
            p = out / "frames" / r["scene_id"] / f"video_{r['trajectory_name']}" / f"frame_{i:04d}.jpg"
            p.parent.mkdir(parents=True, exist_ok=True)
            p.touch()
    bench_rows = [r for r in rows if r["type_id"] not in EXTRA_TYPES]
    extra = [r for r in rows if r["type_id"] in EXTRA_TYPES]
    (out / "questions.jsonl").write_text("".join(json.dumps(r) + "\n" for r in bench_rows))
    (out / "extra_questions.jsonl").write_text("".join(json.dumps(r) + "\n" for r in extra))
    (out / "split.json").write_text(json.dumps({"train": ["train_a"], "eval": ["eval_b"]}))
    return out, rows


def test_paper_sft_mix_by_default(bench, tmp_path):
    out, rows = bench
    res = export_instruct(out, dest=tmp_path / "i")
    sft = read_jsonl(tmp_path / "i" / "sft_train.jsonl")
    rl = read_jsonl(tmp_path / "i" / "rl_train.jsonl")
    assert {r["task_type"] for r in sft} == PAPER_SFT and len(sft) == res["sft_rows"]
    train = [r for r in rows if r["scene_id"] == "train_a"]
    assert len(sft) == sum(1 for r in train if r["type_id"] in ("B12", "D4", "D3", "D2", "AO", "RT"))
    assert len(rl) == len(train) and {r["task_type"] for r in rl} == {r["type_id"] for r in train}
    two_way = next(r for r in sft if r["task_type"] == "direction_2way")
    assert "(A or B)" in two_way["messages"][0]["content"] and two_way["messages"][1]["content"] in ("A", "B")
    md = (tmp_path / "i" / "stats.md").read_text()
    assert "(paper 9,600)" in md and "(paper 24,000)" in md
    n_rt = sum(1 for r in sft if r["task_type"] == "route_turn")
    assert f"| RT | route_turn | {n_rt} | 1000 | {n_rt} | 1600 |" in md


def test_all_types_and_bad_names(bench, tmp_path):
    out, _ = bench
    export_instruct(out, dest=tmp_path / "all", sft_types="all")
    sft = read_jsonl(tmp_path / "all" / "sft_train.jsonl")
    assert len(sft) == len(read_jsonl(tmp_path / "all" / "rl_train.jsonl"))
    assert {"B1", "B17", "nearest_object"} <= {r["task_type"] for r in sft}
    with pytest.raises(ValueError, match="unknown type 'B99'"):
        export_instruct(out, dest=tmp_path / "bad", sft_types="B1,B99")
    assert main(["bench", "export", "--out", str(out), "--dest", str(tmp_path / "cli"), "--sft-types", "all"]) == 0
    assert len(read_jsonl(tmp_path / "cli" / "sft_train.jsonl")) == len(sft)


def test_the_papers_24_rl_task_types():
    assert len(RL_TASK_TYPES) == 24 and set(RL_TASK_TYPES) == set(BENCHMARK_TYPES) | set(EXTRA_TYPES)
    assert set(SFT_TASK_TYPES.values()) == PAPER_SFT and "route_turn" in RL_TASK_TYPES.values()
