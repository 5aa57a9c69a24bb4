"""text-prior (the blind baseline: only what a model sees) and type-prior (uses metadata: type_id)."""

import json
import random
from dataclasses import replace

import pytest
from _eval_fixtures import cached_benchmark

from dyn3d.eval import evaluate, load_model, read_results
from dyn3d.eval.baselines.text_prior import TextPriorBaseline
from dyn3d.eval.prompt import build_prompt, make_queries
from dyn3d.eval.questions import load_questions
from dyn3d.models.base import Query

METADATA = ("type_id", "type_name", "trajectory_name", "is_trap", "dimension", "scene_id", "answer_text",
            "correct_answer", "delta_d_bucket", "frame_sets", "keyframe_indices", "sampler", "id")


def _q(stem, options, qid="q"):
    text = stem + "\n" + "\n".join(f"{'ABCD'[i]}. {o}" for i, o in enumerate(options))
    return Query(qid, (), build_prompt(text), options=tuple(options))


def test_back_off_stem_then_masked_stem_then_overall_then_letter():
    prior = TextPriorBaseline([
        ("How far did you walk in 5 s?", "far"), ("How far did you walk in 5 s?", "far"),
        ("How far did you walk in 9 s?", "near"),
        ("What is red?", "chair"), ("What is red?", "chair"), ("What is blue?", "sofa"),
    ])
    # 1. the exact stem (case and spaces do not matter): "far" 2 : 0
    assert prior.answer([_q("how  FAR did you walk in 5 s?", ["near", "far"])]) == ["B"]
    # 2. unseen stem, its masked form "how far did you walk in # s?" counts far 2, near 1
    assert prior.answer([_q("How far did you walk in 7 s?", ["near", "far"])]) == ["B"]
    # 3. unseen stem and masked stem: overall answer frequency (chair 2 > near 1)
    assert prior.answer([_q("Which one?", ["near", "chair", "x"])]) == ["B"]
    # a tie at one level is broken by the next
    prior2 = TextPriorBaseline([("Q1?", "x"), ("Q1?", "y"), ("Q2?", "y")])
    assert prior2.answer([_q("Q1?", ["x", "y"])]) == ["B"]  # tie at the stem, y wins overall (2 : 1)
    # 4. nothing known: the fixed letter A
    assert prior.answer([_q("Which one?", ["x", "y"])]) == ["A"]
    # the exact stem wins over its masked form (which would say "far", 2 : 1)
    assert prior.answer([_q("How far did you walk in 9 s?", ["far", "near"])]) == ["B"]


def test_never_reads_metadata(tmp_path_factory, tmp_path):
    bench = cached_benchmark(tmp_path_factory)
    prior = load_model(f"text-prior:{bench / 'questions.jsonl'}")
    rows = load_questions(bench / "questions.jsonl")
    queries = make_queries(rows, bench / "frames", metadata_root=bench / "metadata")
    rng = random.Random(0)
    scrambled = []
    for q in queries:
        row = dict(q.row)
        for key in METADATA:
            if key in row:
                row[key] = rng.choice(["B4", "rotation", True, None, "spatial", "xyz", 7])
        scrambled.append(replace(q, row=row, meta={"scrambled": True}))
    assert prior.answer(queries) == prior.answer(scrambled)
    # training on a copy whose metadata is scrambled fits the same prior
    train = tmp_path / "train.jsonl"
    with train.open("w") as f:
        for r in rows:
            s = {**r, **{k: rng.choice(["B5", "fast", False]) for k in ("type_id", "type_name",
                                                                           "trajectory_name", "is_trap")}}
            f.write(json.dumps(s) + "\n")
    assert load_model(f"text-prior:{train}").answer(queries) == prior.answer(queries)


def test_empty_or_missing_training_file_names_it(tmp_path):
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    with pytest.raises(ValueError, match=f"text-prior: {empty} has no training question"):
        load_model(f"text-prior:{empty}")
    with pytest.raises(ValueError, match="nowhere.jsonl does not exist"):
        load_model(f"text-prior:{tmp_path / 'nowhere.jsonl'}")


def test_prior_is_the_type_prior_and_is_labelled(tmp_path_factory, tmp_path):
    bench = cached_benchmark(tmp_path_factory)
    train = bench / "questions.jsonl"
    with pytest.raises(ValueError, match=r"type-prior: fitted on .*questions\.jsonl, which holds"):
        evaluate(bench, f"prior:{train}", tmp_path / "refused", progress=False, plots=False)
    # fitted on the scored questions on purpose: this checks the alias and the label, not accuracy
    fit = {"allow_overlap": True}
    a = evaluate(bench, load_model(f"prior:{train}", **fit), tmp_path / "a", progress=False, plots=False,
                 model_name=f"prior:{train}")
    b = evaluate(bench, load_model(f"type-prior:{train}", **fit), tmp_path / "b", progress=False, plots=False,
                 model_name=f"type-prior:{train}")
    assert a["protocol"]["model"] == b["protocol"]["model"] == f"type-prior:{train}"
    ra, rb = read_results(tmp_path / "a" / "results.jsonl"), read_results(tmp_path / "b" / "results.jsonl")
    assert [r["raw_response"] for r in ra] == [r["raw_response"] for r in rb]
    assert "[uses metadata (type_id)]" in (tmp_path / "a" / "tables.md").read_text()
    assert load_model(f"prior:{train}").name == "type-prior"


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_text_prior_cannot_be_right_on_both_b4_and_b5(tmp_path_factory, tmp_path):
    from _baselines_fixtures import built_trap_benchmark

    bench = built_trap_benchmark(tmp_path_factory)
    rows = load_questions(bench / "questions.jsonl")
    by = {(r["scene_id"], r["type_id"]): r for r in rows if r["type_id"] in ("B1", "B4", "B5")}
    scenes = {s for s, _ in by}
    assert scenes and all((s, t) in by for s in scenes for t in ("B1", "B4", "B5"))
    from dyn3d.eval.answer_parser import question_options, split_question

    for s in scenes:
        # the premise: B1, B4 and B5 share one stem and one option set (in another order)
        stems = {split_question(by[(s, t)]["question"])[0] for t in ("B1", "B4", "B5")}
        opts = {frozenset(question_options(by[(s, t)])) for t in ("B1", "B4", "B5")}
        assert len(stems) == 1 and len(opts) == 1
        assert by[(s, "B4")]["answer_text"] != by[(s, "B5")]["answer_text"]
    # even fitted on these very questions, it answers B4 and B5 with the same text
    fitted_here = load_model(f"text-prior:{bench / 'questions.jsonl'}", allow_overlap=True)  # on purpose
    s = evaluate(bench, fitted_here, tmp_path / "t", progress=False, plots=False, types="B4,B5")
    res = read_results(tmp_path / "t" / "results.jsonl")
    for sc in scenes:
        b4, b5 = (next(r for r in res if r["scene_id"] == sc and r["type_id"] == t) for t in ("B4", "B5"))
        assert b4["predicted_text"] == b5["predicted_text"]
        assert not (b4["is_correct"] and b5["is_correct"])
    assert s["accuracy"] <= 0.5
    # the metadata prior can: it knows which question is the trap
    t = evaluate(bench, load_model(f"type-prior:{bench / 'questions.jsonl'}", allow_overlap=True), tmp_path / "p",
                 progress=False, plots=False, types="B4,B5")
    assert t["accuracy"] == 1.0
