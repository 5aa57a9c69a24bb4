"""Evaluation harness: oracle/random baselines, result log, resume, shards, shuffles, summaries."""

import json
from pathlib import Path

import pytest
from _eval_fixtures import cached_benchmark, synthetic_rows, write_rows

from dyn3d.eval import (
    EvalConfig,
    OracleBaseline,
    PriorBaseline,
    RandomBaseline,
    build_prompt,
    evaluate,
    load_questions,
    merge_results,
    read_results,
)
from dyn3d.eval.prompt import frame_paths, shuffle_options
from dyn3d.eval.questions import select_rows
from dyn3d.eval.report import markdown_tables, summarize


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    return cached_benchmark(tmp_path_factory)


def _strip_time(rows):
    return [{k: v for k, v in r.items() if k != "time_s"} for r in rows]


def test_oracle_scores_100_percent(bench, tmp_path):
    s = evaluate(bench, "oracle", tmp_path / "o", progress=False)
    n = len(load_questions(bench / "questions.jsonl"))
    assert s["total"] == n and s["correct"] == n and s["accuracy"] == 1.0 and s["parse_rate"] == 1.0
    rows = read_results(tmp_path / "o" / "results.jsonl")
    assert len(rows) == n
    assert all(len(r["frame_paths"]) == 8 and all(Path(p).is_file() for p in r["frame_paths"]) for r in rows)
    for key in ("id", "type_name", "question", "correct_answer", "predicted_answer", "is_correct",
                "raw_response", "frame_paths", "scene_id", "trajectory_name", "dimension",
                "delta_d_bucket", "parse_rule", "model", "protocol_version", "time_s"):
        assert key in rows[0], key
    for name in ("summary.json", "tables.md", "accuracy_vs_delta_d.png"):
        assert (tmp_path / "o" / name).is_file()
    assert (tmp_path / "o" / "accuracy_vs_delta_d.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_oracle_catches_a_broken_chain(tmp_path):
    rows = synthetic_rows(4)
    rows[2]["answer_text"] = "not an option"
    data = write_rows(tmp_path / "d", rows)
    with pytest.raises(ValueError, match="q00002"):
        evaluate(data, "oracle", tmp_path / "o", progress=False, plots=False)


def test_random_is_chance_on_2400_questions(tmp_path):
    data = write_rows(tmp_path / "d", synthetic_rows(2400, seed=1))
    s = evaluate(data, RandomBaseline(seed=0), tmp_path / "r", progress=False, plots=False, batch_size=64)
    assert s["total"] == 2400
    assert 0.22 <= s["accuracy"] <= 0.28, s["accuracy"]
    assert s["parse_rate"] == 1.0
    # seeded per question: another batch size / order gives identical answers
    s2 = evaluate(data, RandomBaseline(seed=0), tmp_path / "r2", progress=False, plots=False, batch_size=7)
    a = _strip_time(read_results(tmp_path / "r" / "results.jsonl"))
    b = _strip_time(read_results(tmp_path / "r2" / "results.jsonl"))
    assert a == b and s2["accuracy"] == s["accuracy"]
    s3 = evaluate(data, RandomBaseline(seed=1), tmp_path / "r3", progress=False, plots=False, batch_size=64)
    assert s3["correct"] != s["correct"] or _strip_time(read_results(tmp_path / "r3" / "results.jsonl")) != a


class _Crashing(RandomBaseline):
    def __init__(self, crash_on_call: int):
        super().__init__(seed=0)
        self.calls = 0
        self.crash_on_call = crash_on_call

    def answer(self, queries):
        self.calls += 1
        if self.calls == self.crash_on_call:
            raise RuntimeError("simulated crash")
        return super().answer(queries)


def test_resume_after_crash_no_duplicates_no_loss(tmp_path):
    data = write_rows(tmp_path / "d", synthetic_rows(50))
    out = tmp_path / "o"
    with pytest.raises(RuntimeError, match="simulated crash"):
        evaluate(data, _Crashing(crash_on_call=3), out, progress=False, plots=False, batch_size=8)
    partial = read_results(out / "results.jsonl")
    assert len(partial) == 16  # two full batches written, the batch in flight lost
    # a killed writer can also leave half a line behind
    with (out / "results.jsonl").open("a") as f:
        f.write('{"id": "q00016", "type_na')
    s = evaluate(data, RandomBaseline(seed=0), out, progress=False, plots=False, batch_size=8)
    rows = read_results(out / "results.jsonl")
    ids = [r["id"] for r in rows]
    assert len(ids) == len(set(ids)) == 50 and s["total"] == 50 and s.get("missing") == 0
    ref = evaluate(data, RandomBaseline(seed=0), tmp_path / "ref", progress=False, plots=False)
    assert ref["correct"] == s["correct"]
    # a third run has nothing left to do
    evaluate(data, RandomBaseline(seed=0), out, progress=False, plots=False)
    assert len(read_results(out / "results.jsonl")) == 50


def test_shards_cover_every_question_once_and_merge(tmp_path):
    data = write_rows(tmp_path / "d", synthetic_rows(101))
    out = tmp_path / "o"
    for rank in range(3):
        evaluate(data, RandomBaseline(), out, progress=False, plots=False, rank=rank, world_size=3)
    shard_ids = [r["id"] for i in range(3) for r in read_results(out / f"shard_{i}" / "results.jsonl")]
    assert sorted(shard_ids) == sorted(r["id"] for r in synthetic_rows(101))
    merged = merge_results(out)
    assert [r["id"] for r in merged] == sorted(shard_ids)
    # duplicates across shards (e.g. a rerun with another world size) are removed; later shard wins
    dup = dict(read_results(out / "shard_0" / "results.jsonl")[0], raw_response="LATER")
    with (out / "shard_2" / "results.jsonl").open("a") as f:
        f.write(json.dumps(dup) + "\n")
    merged = merge_results(out)
    assert len(merged) == 101
    assert next(r for r in merged if r["id"] == dup["id"])["raw_response"] == "LATER"


def test_select_rows_matches_authors_sampling():
    import random

    rows = synthetic_rows(30)
    got = select_rows(rows, 10, seed=42)
    want = [rows[i] for i in random.Random(42).sample(range(30), 10)]
    assert got == want
    assert select_rows(rows, 100) == rows


def test_sample_file(tmp_path):
    data = write_rows(tmp_path / "d", synthetic_rows(20))
    (tmp_path / "ids.txt").write_text("q00003\nq00007\n")
    s = evaluate(data, "random", tmp_path / "o", progress=False, plots=False, sample_file=tmp_path / "ids.txt")
    assert s["total"] == 2
    (tmp_path / "bad.txt").write_text("nope\n")
    with pytest.raises(ValueError, match="nope"):
        evaluate(data, "random", tmp_path / "o2", progress=False, sample_file=tmp_path / "bad.txt")


@pytest.mark.parametrize(
    "mutate,match",
    [
        (lambda r: r.pop("question"), "missing field 'question'"),
        (lambda r: r.update(correct_answer="E"), "correct_answer"),
        (lambda r: r.update(id="q00000"), "duplicate id"),
    ],
)
def test_bad_question_rows(tmp_path, mutate, match):
    rows = synthetic_rows(3)
    mutate(rows[1])
    write_rows(tmp_path, rows)
    with pytest.raises(ValueError, match=match) as err:
        load_questions(tmp_path / "questions.jsonl")
    assert "questions.jsonl:2" in str(err.value)


def test_not_json_line(tmp_path):
    (tmp_path / "questions.jsonl").write_text("{not json\n")
    with pytest.raises(ValueError, match=r"questions.jsonl:1: not valid JSON"):
        load_questions(tmp_path / "questions.jsonl")


def test_frame_sets(bench, tmp_path):
    row = load_questions(bench / "questions.jsonl")[0]
    for name in ("se3fps", "uniform", "flow"):
        paths = frame_paths(bench / "frames", row, name)
        assert [int(p.stem.split("_")[1]) for p in paths] == sorted(row["frame_sets"][name])
    s = evaluate(bench, "oracle", tmp_path / "u", progress=False, plots=False, frame_set="uniform")
    assert s["protocol"]["frames"] == "uniform" and s["accuracy"] == 1.0
    r = read_results(tmp_path / "u" / "results.jsonl")[0]
    assert [int(Path(p).stem.split("_")[1]) for p in r["frame_paths"]] == sorted(row["frame_sets"]["uniform"])
    bad = dict(row, frame_sets={"se3fps": [999]})
    with pytest.raises(ValueError, match="frame_0999.jpg"):
        frame_paths(bench / "frames", bad, "se3fps")
    with pytest.raises(ValueError, match="'flow'"):
        frame_paths(bench / "frames", {k: v for k, v in row.items() if k != "frame_sets"}, "flow")
    with pytest.raises(ValueError, match="frame_set"):
        EvalConfig(frame_set="../random")  # any set the build made is accepted, but only a folder name


def test_eval_config_frames_is_a_deprecated_alias_of_frame_set(bench, tmp_path):
    # EvalConfig.frames (the frame set, not the CLI's --frames mode) was renamed frame_set in issue 21
    import dataclasses

    with pytest.warns(DeprecationWarning, match="EvalConfig.frame_set"):
        cfg = EvalConfig(frames="uniform")
    assert cfg.frame_set == "uniform" and dataclasses.replace(cfg, batch_size=2).frame_set == "uniform"
    with pytest.warns(DeprecationWarning):
        assert cfg.frames == "uniform"
    with pytest.warns(DeprecationWarning), pytest.raises(ValueError, match="disagree"):
        EvalConfig(frames="flow", frame_set="uniform")
    with pytest.warns(DeprecationWarning):  # evaluate(..., frames=) still reaches frame_set
        s = evaluate(bench, "oracle", tmp_path / "u", progress=False, plots=False, frames="uniform")
    assert s["protocol"]["frames"] == "uniform" and s["accuracy"] == 1.0


def test_empty_frame_folder_still_scores_a_row(tmp_path):
    data = write_rows(tmp_path / "d", synthetic_rows(3))
    s = evaluate(data, "random", tmp_path / "o", progress=False, plots=False)
    assert s["total"] == 3
    assert all(r["frame_paths"] == [] for r in read_results(tmp_path / "o" / "results.jsonl"))


def test_prompt_golden():
    q = "What is the motion type of the camera?\nA. pure rotation\nB. pure translation\n"
    assert build_prompt(q) == (
        "What is the motion type of the camera?\nA. pure rotation\nB. pure translation"
        "\n\nPlease answer with the option letter."
    )


def _b17_rows(n):
    classes = ["pure rotation", "pure translation", "translation plus rotation", "nearly static"]
    rows = []
    for i in range(n):
        gold = i % 4
        opts = classes[:]
        opts.insert(gold, opts.pop(i % 3))  # some permutation with the true class at `gold`
        true = opts[gold]
        rows.append({
            "id": f"b{i:04d}", "scene_id": f"s{i // 5}", "trajectory_name":
            ("fast", "smooth", "slow", "rotation", "translation")[i % 5], "type_name": "B17",
            "question": "How did the camera move?\n" + "\n".join(f"{'ABCD'[j]}. {o}" for j, o in enumerate(opts)),
            "correct_answer": "ABCD"[gold], "answer_text": true,
        })
    return rows


def test_b17_shuffles_balance_the_gold_letter():
    rows = _b17_rows(835)
    variants = [v for r in rows for v in shuffle_options(r, 4)]
    assert len(variants) == 3340
    for i in range(0, 3340, 4):
        group = variants[i : i + 4]
        assert sorted(v["correct_answer"] for v in group) == ["A", "B", "C", "D"]
        texts = {v["options"]["ABCD".index(v["correct_answer"])][3:] for v in group}
        assert texts == {group[0]["answer_text"]}
        assert len({v["question"].split("\n")[0] for v in group}) == 1
    assert variants[5]["id"] == "b0001#shuf1"


def test_option_shuffle_run_and_confusion(tmp_path):
    rows = _b17_rows(40) + synthetic_rows(10)
    data = write_rows(tmp_path / "d", rows)
    s = evaluate(data, "oracle", tmp_path / "o", progress=False, option_shuffle=4)
    assert s["total"] == 160 and s["accuracy"] == 1.0
    sh = s["option_shuffle"]
    assert sh["questions"] == 40 and sh["instances"] == 160
    assert sh["gold_positions"] == {"A": 40, "B": 40, "C": 40, "D": 40}
    assert sh["decoupled_average"] == 1.0
    assert (tmp_path / "o" / "b17_confusion.png").is_file()

    class AlwaysMixed:  # answers "translation plus rotation" whatever the letter
        def answer(self, queries):
            return ["ABCD"[list(q.options).index("translation plus rotation")] for q in queries]

    s = evaluate(data, AlwaysMixed(), tmp_path / "m", progress=False, plots=False, option_shuffle=4)
    sh = s["option_shuffle"]
    assert sh["by_class"]["pure rotation"]["accuracy"] == 0.0
    assert sh["confusion_rate"]["pure rotation"] == {"translation plus rotation": 1.0}
    assert sh["by_class"]["translation plus rotation"]["accuracy"] == 1.0
    assert sh["decoupled_average"] == 0.0
    assert "Confusion matrix" in (tmp_path / "m" / "tables.md").read_text()


def test_micro_vs_macro_and_table3_identity():
    rows = []
    for dim, n, acc in (("kinematic", 3023, 0.626), ("spatial", 11626, 0.583), ("trajectory", 1414, 0.818)):
        k = round(acc * n)
        rows += [{"dimension": dim, "type_name": dim[:3], "predicted_answer": "A", "is_correct": i < k,
                  "delta_d_bucket": 1.0} for i in range(n)]
    s = summarize(rows)
    assert s["total"] == 16063
    assert abs(100 * s["main"]["overall"] - 61.2) <= 0.05  # question-weighted, as the paper's table
    macro = s["macro"]["accuracy_over_dimensions"]
    assert abs(100 * macro - (62.6 + 58.3 + 81.8) / 3) < 0.05 and abs(macro - s["accuracy"]) > 0.05
    md = markdown_tables(s, model="toy")
    assert "| toy | 62.59 | 58.30 | 81.82 | 61.18 |" in md


def test_breakdowns_and_pilot_layout(bench, tmp_path):
    s = evaluate(bench, "random", tmp_path / "r", progress=False, plots=False)
    assert [d["dimension"] for d in s["by_dimension"]] == ["kinematic", "spatial", "trajectory"]
    assert [t["trajectory_name"] for t in s["by_trajectory"]] == ["smooth", "rotation", "translation"]
    totals = [t["total"] for t in s["by_type"]]
    assert totals == sorted(totals, reverse=True)
    assert sum(d["total"] for d in s["by_delta_d"]) == s["total"]
    assert set(s["pilot"]) == {"all", "kinematic", "spatial", "trajectory"}
    assert sum(s["pilot_counts"]["all"].values()) == s["total"]
    md = (tmp_path / "r" / "tables.md").read_text()
    assert "Table 1 layout" in md and "Table 3 layout" in md and "Parse rate" in md


def test_prior_baseline(tmp_path):
    train = _b17_rows(20)
    for r in train:  # the training split says: mostly pure rotation
        r["answer_text"] = "pure rotation"
    train_path = write_rows(tmp_path / "train", train) / "questions.jsonl"
    # the two splits come from one generator, so they share ids and texts: measured on purpose
    prior = PriorBaseline.from_jsonl(train_path, allow_overlap=True)
    data = write_rows(tmp_path / "d", _b17_rows(12))
    s = evaluate(data, prior, tmp_path / "o", progress=False, plots=False)
    rows = read_results(tmp_path / "o" / "results.jsonl")
    assert all(r["predicted_text"] == "pure rotation" for r in rows)
    assert s["correct"] == sum(r["answer_text"] == "pure rotation" for r in _b17_rows(12))
    with pytest.raises(ValueError, match="does not exist"):
        PriorBaseline.from_jsonl(tmp_path / "missing.jsonl")


def test_model_spec_strings(tmp_path):
    from dyn3d.eval import load_model

    assert isinstance(load_model("random:5"), RandomBaseline) and load_model("random:5").seed == 5
    assert isinstance(load_model("oracle"), OracleBaseline)
    with pytest.raises(ValueError, match="unknown kind"):
        load_model("nonsense:x")
    with pytest.raises(ValueError, match="BASE_URL@MODEL"):
        load_model("openai:http://127.0.0.1:1/v1")
    with pytest.raises(ValueError, match="needs"):
        load_model("hf")
    m = load_model("py:dyn3d.eval.baselines:RandomBaseline", seed=9)
    assert m.seed == 9


def test_resume_refuses_another_model_or_frame_set(tmp_path):
    data = write_rows(tmp_path / "d", synthetic_rows(5))
    evaluate(data, "random", tmp_path / "o", progress=False, plots=False)
    with pytest.raises(ValueError, match="model='random'"):
        evaluate(data, "oracle", tmp_path / "o", progress=False, plots=False)
    with pytest.raises(ValueError, match="frame_set='se3fps'"):
        evaluate(data, "random", tmp_path / "o", progress=False, plots=False, frame_set="uniform")


def test_oracle_answers_vsi_style_lettered_options():
    # VSI-Bench rows keep "A. " inside each option string; the oracle must still find the answer.
    from dyn3d.models.base import Query

    opts = ("A. chair", "B. bed", "C. sofa", "D. table")
    q = Query("v1", (), "Which is closest?", options=opts, row={"correct_answer": "C"})
    assert OracleBaseline().answer([q]) == ["<answer>C</answer>"]
    q2 = Query("v2", (), "Which?", options=("chair", "bed"), row={"answer_text": "B. bed"})
    assert OracleBaseline().answer([q2]) == ["<answer>B</answer>"]
