"""Issue 22, class 2: results that look normal but are wrong (and used to exit 0).

Stale rows after the questions changed under the same ids, impossible questions, a blind baseline
fitted on the questions it is scored on, and a prompt longer than the model's context: each is
built here and must be re-asked, refused in one line (exit 2) or recorded as a failed row, with
nothing already written lost.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from _eval_fixtures import synthetic_rows, write_rows

from dyn3d.cli import main
from dyn3d.eval import evaluate
from dyn3d.eval.questions import load_questions, question_digest
from dyn3d.eval.results import read_results


class _Counting:
    """Answers ``A`` to everything and records the prompts it was asked."""

    name = "counting"

    def __init__(self) -> None:
        self.asked: list[str] = []

    def generate(self, batch):
        self.asked += [p for _, p in batch]
        return ["<answer>A</answer>"] * len(batch)


def test_a_resume_re_asks_questions_changed_under_their_ids(tmp_path):
    rows = synthetic_rows(6)
    for r in rows:
        r["correct_answer"] = "A"
    data = write_rows(tmp_path / "d", rows)
    out = tmp_path / "o"
    first = _Counting()
    s1 = evaluate(data, first, out, progress=False, plots=False, model_name="m")
    assert len(first.asked) == 6 and s1["accuracy"] == 1.0
    old_rows = read_results(out / "results.jsonl")
    assert all(r["question_sha256"] == question_digest(q) for r, q in zip(old_rows, rows))
    # the questions change under the same ids: two get another gold letter, one another text
    rows[1]["correct_answer"] = "B"
    rows[4]["correct_answer"] = "C"
    rows[2]["question"] = rows[2]["question"].replace("Q?", "Which one now?")
    write_rows(data, rows)
    again = _Counting()
    s2 = evaluate(data, again, out, progress=False, plots=False, model_name="m")
    assert len(again.asked) == 3 and "Which one now?" in "".join(again.asked)  # only the changed ones
    assert s2["total"] == 6 and s2["correct"] == 4  # the stale "correct" rows of 1 and 4 are not scored
    now = read_results(out / "results.jsonl")
    assert now[:6] == old_rows  # appended, nothing already written is lost or altered


@pytest.mark.parametrize("change,pattern", [
    ({"question": "Q?\nA. a\nB. b", "correct_answer": "C"},
     r"field 'correct_answer' = 'C': not among the options \(A, B, from field 'question'\)"),
    ({"question": "Q?", "options": ["x", "y"], "correct_answer": "D"},
     r"field 'correct_answer' = 'D': not among the options \(A, B, from field 'options'\)"),
    ({"question": "Q?\nA. a\nA. b\nB. c", "correct_answer": "B"},
     r"field 'question': option letter 'A' appears 2 times \(letters AAB\)"),
    ({"question": "Q?", "options": ["A. x", "B. y", "B. z"], "correct_answer": "A"},
     r"field 'options': option letter 'B' appears 2 times"),
])  # fmt: skip
def test_impossible_questions_are_refused_at_load(tmp_path, capsys, change, pattern):
    rows = synthetic_rows(3)
    rows[2].update(change)
    data = write_rows(tmp_path / "d", rows)
    with pytest.raises(ValueError, match=r"questions\.jsonl:3: " + pattern):
        load_questions(data / "questions.jsonl")
    rc = main(["bench", "eval", "--data", str(data), "--out", str(tmp_path / "o"), "--model", "oracle",
               "--no-progress", "--no-plots"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "questions.jsonl:3: " in err[0], err
    assert not (tmp_path / "o" / "results.jsonl").exists()


def test_lettered_options_in_their_own_order_still_load(tmp_path):
    rows = synthetic_rows(2)
    rows[0].update(options=["A. x", "B. y", "C. z"], correct_answer="C")
    assert len(load_questions(write_rows(tmp_path / "d", rows) / "questions.jsonl")) == 2


def _split(tmp_path: Path) -> tuple[Path, list[dict]]:
    rows = synthetic_rows(12)
    data = write_rows(tmp_path / "B", rows)
    for name, part in (("questions_train.jsonl", rows[:6]), ("questions_eval.jsonl", rows[6:])):
        (data / name).write_text("".join(json.dumps(r) + "\n" for r in part))
    return data, rows


def test_text_prior_fitted_on_the_scored_questions_is_refused(tmp_path, capsys):
    data, _ = _split(tmp_path)
    out = tmp_path / "o"
    rc = main(["bench", "eval", "--data", str(data), "--out", str(out), "--model",
               f"text-prior:{data / 'questions.jsonl'}", "--no-progress", "--no-plots"])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert "holds 12 of the 12 questions scored" in err[0] and "questions_eval.jsonl" in err[0]
    assert not out.exists()
    # the training split fits, the whole set is scored: its 6 training questions are in it
    rc = main(["bench", "eval", "--data", str(data), "--out", str(out), "--model",
               f"text-prior:{data / 'questions_train.jsonl'}", "--no-progress", "--no-plots"])  # fmt: skip
    assert rc == 2 and "holds 6 of the 12" in capsys.readouterr().err


def test_text_prior_held_out_runs_and_an_id_overlap_warns(tmp_path, capsys):
    data, rows = _split(tmp_path)
    rc = main(["bench", "eval", "--data", str(data), "--questions-file", "questions_eval.jsonl", "--out",
               str(tmp_path / "o"), "--model", f"text-prior:{data / 'questions_train.jsonl'}",
               "--no-progress", "--no-plots"])  # fmt: skip
    assert rc == 0 and "warning" not in capsys.readouterr().err
    # another build that reuses ids (other questions): scored, with a warning naming the overlap
    other = [dict(r, question=r["question"].replace("Q?", "Other?")) for r in rows[6:]]
    (data / "other_train.jsonl").write_text("".join(json.dumps(r) + "\n" for r in other))
    rc = main(["bench", "eval", "--data", str(data), "--questions-file", "questions_eval.jsonl", "--out",
               str(tmp_path / "o2"), "--model", f"text-prior:{data / 'other_train.jsonl'}",
               "--no-progress", "--no-plots"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 0 and "warning: text-prior: its fit file" in err and "shares 6 ids" in err


@pytest.mark.slow  # loads the tiny VLM (transformers)
def test_a_question_longer_than_the_context_is_a_failed_row(tmp_path, tiny_vlm_dir):
    from dyn3d.eval.registry import load_model

    rows = synthetic_rows(3)
    rows[1]["question"] = "Q " + "very " * 3000 + "long?\nA. a\nB. b\nC. c\nD. d"
    data = write_rows(tmp_path / "d", rows)
    model = load_model(f"hf:{tiny_vlm_dir}", device="cpu", max_new_tokens=4)
    assert model.context_length() == 2048
    s = evaluate(data, model, tmp_path / "o", progress=False, plots=False, batch_size=3)
    res = {r["id"]: r for r in read_results(tmp_path / "o" / "results.jsonl")}
    assert "exceeds the model's context of 2048 tokens" in res["q00001"]["error"]
    assert not res["q00000"].get("error") and not res["q00002"].get("error")
    assert s["failed"] == 1 and s["total"] == 2
    # the likelihood protocol: the same question is a failed row too, never a scored answer
    s = evaluate(data, model, tmp_path / "lik", progress=False, plots=False, protocol="likelihood")
    res = {r["id"]: r for r in read_results(tmp_path / "lik" / "results.jsonl")}
    assert "exceeds the model's context of 2048 tokens" in res["q00001"]["error"]
    assert "the longest option's tokens" in res["q00001"]["error"]
    assert not res["q00000"].get("error") and s["failed"] == 1 and s["total"] == 2


def _shard_scene(out: Path, sid: str, digest: str) -> None:
    d = out / "scenes" / sid
    d.mkdir(parents=True)
    rows = [dict(r, id=f"{sid}_{r['id']}", scene_id=sid, type_id=r["type_name"], dimension="kinematic",
                 trajectory_type="linear") for r in synthetic_rows(4)]  # fmt: skip
    (d / "questions.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (d / "DONE.json").write_text(json.dumps({"scene_id": sid, "config_sha256": digest}))


def test_bench_merge_refuses_shards_built_with_different_settings(tmp_path, capsys):
    out = tmp_path / "build"
    _shard_scene(out, "s0", "aaaa1111")
    _shard_scene(out, "s1", "aaaa1111")
    assert main(["bench", "merge", "--out", str(out)]) == 0  # one build's shards merge
    merged = (out / "questions.jsonl").read_bytes()
    assert merged.count(b"\n") == 8
    _shard_scene(out, "s2", "bbbb2222")  # a shard of a build with another seed / k / sampler
    capsys.readouterr()
    rc = main(["bench", "merge", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert "different settings" in err[0] and "aaaa1111: s0, s1" in err[0] and "bbbb2222: s2" in err[0]
    assert (out / "questions.jsonl").read_bytes() == merged  # the earlier merge is kept as it was
