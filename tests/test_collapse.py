"""The Kinematic Collapse experiment (issue 11 §1, dyn3d.experiments.collapse): the quick path end to end
(builds through the CLI, every model × frame mode, the report's numbers recomputed from the result rows,
resume) and bad input (an empty training file, overlapping seeds, unknown types)."""

from __future__ import annotations

import csv
import json
import statistics

import pytest

from dyn3d.experiments import collapse


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("collapse") / "out"
    path = collapse.main(["--quick", "--out", str(out), "--no-progress"])
    return out, path


def _rows(out, held, model, frames):
    return [json.loads(x) for x in (out / "results" / held / model / frames / "results.jsonl").read_text().splitlines()]


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_quick_end_to_end(quick_run):
    from dyn3d.experiments.training_ablation import get_setting

    out, path = quick_run
    assert path == out / "collapse.md"
    md = path.read_text(encoding="utf-8")
    assert md.startswith("# Kinematic Collapse") and "**Setting: tiny offline model on embedded synthetic rooms.**" in md
    for title in ("### Pooled over the 2 held-out sets", "### Paired differences in points",
                  "### Answers on the stem B1, B4 and B5 share", "### Mean ± sd over the held-out sets",
                  "### Per held-out set, real frames", "### visual-change as fitted on the training rooms"):
        assert title in md, title
    assert "type-prior [uses metadata (type_id)]" in md
    assert (out / "collapse.png").read_bytes()[:4] == b"\x89PNG" and "](collapse.png)" in md
    rows = list(csv.reader((out / "collapse.csv").open(encoding="utf-8")))
    assert rows[0][0] == "table" and len(rows) > 20

    # the rooms are the training ablation's setting, built through the CLI, at disjoint seeds
    setting = json.loads((out / "setting.json").read_text())
    assert setting["build_args"] == get_setting("cpu-kinematic-v1").build_args()
    train = json.loads((out / "data" / "train" / "build_report.json").read_text())["built"]
    held = {h: json.loads((out / "data" / h / "build_report.json").read_text())["built"]
            for h in ("heldout_2000", "heldout_3000")}
    assert len(train) == 2 and all(len(v) == 1 for v in held.values())
    assert not set(train) & set(held["heldout_2000"]) and not set(held["heldout_2000"]) & set(held["heldout_3000"])

    # every model × frame mode × set was evaluated on the kinematic/trajectory types only, with its mode recorded
    for h in held:
        for m in collapse.MODELS:
            for f in collapse.FRAME_MODES:
                rs = _rows(out, h, m, f)
                assert rs and {r["type_id"] for r in rs} <= set(collapse.COLLAPSE_TYPES)
                assert {r["frames_mode"] for r in rs} == {f}
        # blind baselines answer the same with any frames; visual-change reads them
        for m in ("random", "text-prior", "type-prior"):
            real = {r["id"]: r["predicted_answer"] for r in _rows(out, h, m, "real")}
            assert real == {r["id"]: r["predicted_answer"] for r in _rows(out, h, m, "blank")}

    # the reported pooled cell of visual-change on B1 (real frames), recomputed from the result rows
    b1 = [r for h in held for r in _rows(out, h, "visual-change", "real") if r["type_id"] == "B1"]
    assert b1, "the quick held-out rooms have B1 questions"
    acc = 100 * statistics.fmean(1.0 if r["is_correct"] else 0.0 for r in b1)
    sentence = next(ln for ln in md.splitlines() if ln.startswith("- **B4 against B1.**"))
    assert f"against {acc:.1f} [" in sentence and f"(n = {len(b1)}) on B1" in sentence
    vc_all = [r for h in held for r in _rows(out, h, "visual-change", "real")]
    line = next(ln for ln in md.splitlines() if ln.startswith("| visual-change | real |"))
    assert line.rstrip(" |").endswith(f"(n = {len(vc_all)})")


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_quick_resume_reuses_everything(quick_run):
    out, path = quick_run
    before = {p: p.stat().st_mtime_ns for p in (out / "results").rglob("results.jsonl")}
    built = (out / "data" / "train" / "build_report.json").stat().st_mtime_ns
    collapse.main(["--quick", "--out", str(out), "--no-progress"])
    assert {p: p.stat().st_mtime_ns for p in (out / "results").rglob("results.jsonl")} == before
    assert (out / "data" / "train" / "build_report.json").stat().st_mtime_ns == built


def test_empty_training_file_names_it(tmp_path):
    train = tmp_path / "data" / "train"
    train.mkdir(parents=True)
    (train / "questions.jsonl").write_text("")
    (train / "build_report.json").write_text(json.dumps({"built": ["synth_00000"], "skipped": []}))
    with pytest.raises(ValueError, match=r"training questions .*train/questions\.jsonl are empty"):
        collapse.run_collapse(tmp_path, train_rooms=1, heldout_sets=(2000,), rooms_per_set=1, progress=False)
    assert not (tmp_path / "data" / "heldout_2000").exists()  # refused before building anything else


@pytest.mark.parametrize("kw, msg", [
    ({"heldout_sets": (10,)}, "room seeds 0-15 and 10-17 overlap"),
    ({"heldout_sets": (2000, 2004)}, "room seeds 2000-2007 and 2004-2011 overlap"),
    ({"rooms_per_set": 0}, "need train_rooms >= 1, rooms_per_set >= 1"),
    ({"heldout_sets": ()}, "and a held-out set"),
    ({"types": ("B1", "B11")}, r"types \['B11'\] are not kinematic/trajectory types"),
])
def test_bad_sizes_and_types(tmp_path, kw, msg):
    with pytest.raises(ValueError, match=msg):
        collapse.run_collapse(tmp_path, progress=False, **kw)
    assert not (tmp_path / "data").exists()


def test_train_seed_moves_the_training_rooms_and_guards_resume(tmp_path):
    # another training sample must still never share a seed with the held-out rooms
    with pytest.raises(ValueError, match="room seeds 1990-2005 and 2000-2007 overlap"):
        collapse.run_collapse(tmp_path, train_seed=1990, progress=False)
    with pytest.raises(ValueError, match="train_seed -1"):
        collapse.run_collapse(tmp_path, train_seed=-1, progress=False)
    assert not (tmp_path / "data").exists()
    # a folder of another training sample is not resumed as if it were this one's
    (tmp_path / "setting.json").write_text(json.dumps({"room_setting": "cpu-kinematic-v1", "train_seeds": [0, 15],
                                                       "heldout_sets": {"heldout_2000": [2000, 2007]}}))
    with pytest.raises(SystemExit, match=r"^table_collapse: error: .*setting\.json: field 'train_seeds' is \[0, 15\], this run's is \[500, 515\]"):
        collapse.main(["--out", str(tmp_path), "--train-seed", "500", "--heldout-seeds", "2000", "--no-progress"])
    assert not (tmp_path / "data").exists()


def test_bad_heldout_seeds_flag(tmp_path):
    with pytest.raises(SystemExit, match="--heldout-seeds: expected comma-separated integers, got '2000,x'"):
        collapse.main(["--out", str(tmp_path), "--heldout-seeds", "2000,x"])


def test_verdict_reads_only_the_ci():
    assert collapse._verdict((5.0, 1.0, 9.0, 40)) == "the 95 % CI is above 0"
    assert collapse._verdict((-5.0, -9.0, -1.0, 40)) == "the 95 % CI is below 0"
    assert "contains 0" in collapse._verdict((5.0, -1.0, 9.0, 40))
    assert collapse._paired([{"id": "a", "is_correct": True}], [{"id": "b", "is_correct": False}]) is None
    d = collapse._paired([{"id": "a", "is_correct": True}, {"id": "b", "is_correct": True}],
                         [{"id": "b", "is_correct": False}, {"id": "a", "is_correct": True}])
    assert d[0] == 50.0 and d[3] == 2  # aligned by id, not by position


def test_plot_bars_draws_the_cis(tmp_path):
    from dyn3d.plots import plot_bars

    plain = plot_bars(["B1", "B4"], {"m": [40.0, 60.0]}, tmp_path / "a.png").read_bytes()
    with_ci = plot_bars(["B1", "B4"], {"m": [40.0, 60.0]}, tmp_path / "b.png",
                        errors={"m": [(30.0, 50.0), None]}).read_bytes()
    assert with_ci[:4] == b"\x89PNG" and with_ci != plain
