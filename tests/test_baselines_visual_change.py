"""visual-change: kinematic/trajectory answers from image change alone (no assertion about B4)."""

import json
import random
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from _eval_fixtures import cached_benchmark

from dyn3d.cli import main
from dyn3d.eval import load_model
from dyn3d.eval.baselines.text_prior import TextPriorBaseline
from dyn3d.eval.baselines.visual_change import VISUAL_TYPES, VisualChangeBaseline, change_features
from dyn3d.eval.prompt import build_prompt, make_queries
from dyn3d.eval.questions import load_questions
from dyn3d.models.base import Query


def test_visual_types_are_the_kinematic_and_trajectory_types():
    assert sorted(VISUAL_TYPES, key=lambda t: int(t[1:])) == [
        "B1", "B2", "B3", "B4", "B5", "B6", "B17", "B18", "B19"]


def test_flow_feature_measures_a_known_shift(tmp_path):
    import cv2

    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur((rng.random((64, 96)) * 255).astype(np.uint8), (0, 0), 2.0)
    base = cv2.resize(base, (96, 64))
    shifted = np.roll(base, 2, axis=1)  # 2 px to the right; the long side is already 96 -> 64 px
    cv2.imwrite(str(tmp_path / "a.png"), base)
    cv2.imwrite(str(tmp_path / "b.png"), shifted)
    f = change_features([tmp_path / "a.png", tmp_path / "b.png"])
    # independent truth: a 2 px shift at 96 px is 2·64/96 ≈ 1.33 px at the 64-px feature scale
    assert f["flow"] == pytest.approx(2 * 64 / 96, rel=0.25)
    same = change_features([tmp_path / "a.png", tmp_path / "a.png"])
    assert same["photo"] == 0.0 and same["flow"] < 0.01
    assert change_features([tmp_path / "a.png"]) == {"flow": 0.0, "photo": 0.0}


def test_thresholds_sit_at_the_midpoints_of_the_medians():
    stem = "How far?"
    train = [(stem, "near", {"flow": v, "photo": 1.0}) for v in (0.9, 1.0, 1.1)]
    train += [(stem, "far", {"flow": v, "photo": 1.0}) for v in (9.0, 10.0, 11.0)]
    vc = VisualChangeBaseline(train, TextPriorBaseline([(stem, "far")]))
    m = vc.models["how far?"]
    assert m["feature"] == "flow"  # photo does not separate the answers; flow does
    mid = float(np.exp((np.log(1.0 + 1e-3) + np.log(10.0 + 1e-3)) / 2))  # geometric midpoint ≈ 3.16
    assert vc.choose(stem, ["far", "near"], {"flow": mid * 0.97, "photo": 1.0}) == 1
    assert vc.choose(stem, ["far", "near"], {"flow": mid * 1.03, "photo": 1.0}) == 0
    assert vc.choose("Unseen?", ["far", "near"], {"flow": 1.0, "photo": 1.0}) is None


def test_fits_on_frames_caches_and_ignores_metadata(tmp_path_factory):
    bench = cached_benchmark(tmp_path_factory)
    vc = load_model(f"visual-change:{bench / 'questions.jsonl'}")
    rows = load_questions(bench / "questions.jsonl")
    queries = make_queries(rows, bench / "frames", metadata_root=bench / "metadata")
    fitted = len(vc.cache)
    assert fitted == 3  # one feature pair per (scene, video, frame set)
    answers = vc.answer(queries)
    assert len(vc.cache) == fitted  # the test questions' frames were measured in training already
    rng = random.Random(1)
    scrambled = [replace(q, row={k: (rng.choice(["B4", "rotation", True, 3]) if k not in ("question",) else v)
                                 for k, v in q.row.items()}, meta=None) for q in queries]
    assert vc.answer(scrambled) == answers
    feats = [vc.features(q) for q in queries]
    assert all(f["flow"] > 0 and f["photo"] > 0 for f in feats)  # every video moves


def test_bad_inputs_name_the_file(tmp_path, tmp_path_factory):
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    with pytest.raises(ValueError, match=f"visual-change: {empty} has no training question"):
        load_model(f"visual-change:{empty}")
    bench = cached_benchmark(tmp_path_factory)
    vc = load_model(f"visual-change:{bench / 'questions.jsonl'}")
    row = load_questions(bench / "questions.jsonl")[0]
    q = Query("lonely", (), build_prompt(row["question"]), options=tuple(o[3:] for o in row["options"]), row=row)
    with pytest.raises(ValueError, match="visual-change: question 'lonely' has no frames"):
        vc.answer([q])
    # a training question whose frames are missing: the file and line are named
    rows = [json.loads(x) for x in (bench / "questions.jsonl").read_text().splitlines()]
    rows[0] = {**rows[0], "scene_id": "nowhere"}
    bad = tmp_path / "train.jsonl"
    bad.write_text("".join(json.dumps(r) + "\n" for r in rows))
    with pytest.raises(ValueError, match=rf"visual-change: {bad}:1: "):
        load_model(f"visual-change:{bad}", data_root=bench)


def test_cli_passes_the_data_root(tmp_path_factory, tmp_path):
    bench = cached_benchmark(tmp_path_factory)
    train = tmp_path / "train.jsonl"  # outside the benchmark: frames must come from --data
    train.write_text((bench / "questions.jsonl").read_text())
    out = tmp_path / "o"
    # fitted on the questions it would score: refused in one line (exit 2), nothing written
    assert main(["bench", "eval", "--data", str(bench), "--out", str(tmp_path / "refused"), "--model",
                 f"visual-change:{train}", "--no-progress", "--no-plots"]) == 2
    assert not (tmp_path / "refused" / "results.jsonl").exists()
    assert main(["bench", "eval", "--data", str(bench), "--out", str(out), "--model", f"visual-change:{train}",
                 "--model-arg", "allow_overlap=true", "--no-progress", "--no-plots"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["total"] == 17 and Path(s["protocol"]["model"].split(":", 1)[1]) == train


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_runs_on_a_built_benchmark_with_every_frames_mode(tmp_path_factory, tmp_path):
    from _baselines_fixtures import built_trap_benchmark

    from dyn3d.eval import evaluate

    bench = built_trap_benchmark(tmp_path_factory)
    train = bench / "questions.jsonl"
    # fitted on the very questions it answers, on purpose: this checks the frames modes, not accuracy
    vc = load_model(f"visual-change:{train}", data_root=bench, allow_overlap=True)
    for mode in ("real", "blank", "first"):  # swapped needs all five videos (translation -> fast)
        s = evaluate(bench, vc, tmp_path / mode, progress=False, plots=False, frames_mode=mode)
        assert s["total"] > 0 and s["frames_mode"] == mode
