"""The Kinematic Collapse experiment (issue 11 §1, dyn3d.experiments.collapse): the quick path end to end
(builds through the CLI, every model × frame mode, the report's numbers recomputed from the result rows,
resume) and bad input (an empty training file, overlapping seeds, unknown types)."""

from __future__ import annotations

import csv
import json
import statistics

import pytest

from dyn3d.experiments import collapse, collapse_cells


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
    assert collapse_cells.verdict((5.0, 1.0, 9.0, 40)) == "the 95 % CI is above 0"
    assert collapse_cells.verdict((-5.0, -9.0, -1.0, 40)) == "the 95 % CI is below 0"
    assert "contains 0" in collapse_cells.verdict((5.0, -1.0, 9.0, 40))
    assert collapse_cells.paired_diff([{"id": "a", "is_correct": True}], [{"id": "b", "is_correct": False}]) is None
    d = collapse_cells.paired_diff([{"id": "a", "is_correct": True}, {"id": "b", "is_correct": True}],
                                   [{"id": "b", "is_correct": False}, {"id": "a", "is_correct": True}])
    assert d[0] == 50.0 and d[3] == 2  # aligned by id, not by position


def test_plot_bars_draws_the_cis(tmp_path):
    from dyn3d.plots import plot_bars

    plain = plot_bars(["B1", "B4"], {"m": [40.0, 60.0]}, tmp_path / "a.png").read_bytes()
    with_ci = plot_bars(["B1", "B4"], {"m": [40.0, 60.0]}, tmp_path / "b.png",
                        errors={"m": [(30.0, 50.0), None]}).read_bytes()
    assert with_ci[:4] == b"\x89PNG" and with_ci != plain


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_added_model_replicates_through_from_pretrained(quick_run, tiny_vlm_factory):
    """A VLM checkpoint beside the baselines (`--model NAME=SPEC`, the real `hf:` from_pretrained path):
    two replicates under one name, each evaluated on its own, merged per question, in the report."""
    out, _ = quick_run
    a, b = tiny_vlm_factory(seed=0), tiny_vlm_factory(seed=1)
    before = {p: p.stat().st_mtime_ns for p in (out / "results").rglob("results.jsonl")}
    path = collapse.main(["--quick", "--out", str(out), "--no-progress", "--protocol", "likelihood",
                          "--model", f"vlm=hf:{a}", "--model", f"vlm=hf:{b}", "--model", f"other=hf:{b}"])
    # the baselines' runs are reused, untouched
    assert all(p.stat().st_mtime_ns == t for p, t in before.items())
    reps = []
    for i, d in enumerate((a, b)):
        run = out / "results" / "heldout_2000" / "vlm" / "likelihood" / f"spec_{i}"
        assert json.loads((run / "model.json").read_text()) == {"spec": f"hf:{d}"}
        rows = [json.loads(x) for x in (run / "real" / "results.jsonl").read_text().splitlines()]
        assert rows and {r["frames_mode"] for r in rows} == {"real"}
        reps.append({r["id"]: 1.0 if r["is_correct"] else 0.0 for r in rows})
    assert reps[0].keys() == reps[1].keys()
    md = path.read_text(encoding="utf-8")
    assert "### Added models, real frames, pooled" in md and "- **`vlm` on the rotation trap.**" in md
    assert "Added models, scored under the `likelihood` protocol" in md
    # each later model against the first, replicate by replicate: other's replicate 0 (checkpoint b) − vlm's
    # replicate 0 (checkpoint a), over both held-out sets, recomputed from the result files
    def acc(name):
        xs = [1.0 if json.loads(x)["is_correct"] else 0.0 for h in ("heldout_2000", "heldout_3000")
              for x in (out / "results" / h / name / "likelihood" / "spec_0" / "real" / "results.jsonl")
              .read_text().splitlines()]
        return 100 * statistics.fmean(xs)

    row = next(ln for ln in md.splitlines() if ln.startswith("| other − vlm | all |"))
    cells = [c.strip() for c in row.rstrip(" |").split("|")]
    assert cells[-2] == f"{acc('other') - acc('vlm'):+.1f}" and cells[-1] == "–"  # one replicate: no t CI
    # the pooled 'all' cell of the added model on heldout_2000 + heldout_3000, recomputed from the replicates
    pooled = []
    for h in ("heldout_2000", "heldout_3000"):
        rs = [{json.loads(x)["id"]: 1.0 if json.loads(x)["is_correct"] else 0.0
               for x in (out / "results" / h / "vlm" / "likelihood" / f"spec_{i}" / "real" / "results.jsonl")
               .read_text().splitlines()} for i in (0, 1)]
        pooled += [(rs[0][q] + rs[1][q]) / 2 for q in rs[0]]
    last = next(ln for ln in md.splitlines() if ln.startswith("| vlm | real |")).rstrip(" |").split("|")[-1].strip()
    assert last.startswith(f"{100 * statistics.fmean(pooled):.1f} [") and last.endswith(f"(n = {len(pooled)})")
    # the same name with another checkpoint is refused: its folder holds the first spec's runs
    with pytest.raises(SystemExit, match=r"spec_0/model\.json: field 'spec' is 'hf:.*', this run's is 'hf:"):
        collapse.main(["--quick", "--out", str(out), "--no-progress", "--protocol", "likelihood",
                       "--model", f"vlm=hf:{b}"])


@pytest.mark.parametrize("argv, msg", [
    (["--model", "hf:/x"], "--model: expected NAME=SPEC"),
    (["--model", "random=random"], "model name 'random' is a built-in baseline's"),
    (["--model", "..=random"], "not a safe path component"),
])
def test_bad_added_models(tmp_path, argv, msg):
    with pytest.raises(SystemExit, match=msg):
        collapse.main(["--out", str(tmp_path / "o"), "--no-progress", *argv])
    assert not (tmp_path / "o").exists()


def test_a_folder_of_other_types_is_not_resumed(tmp_path):
    (tmp_path / "setting.json").write_text(json.dumps({"room_setting": "cpu-kinematic-v1", "train_seeds": [0, 15],
        "heldout_sets": {f"heldout_{s}": [s, s + 7] for s in (2000, 3000, 4000)}, "types": ["B1", "B4"]}))
    with pytest.raises(SystemExit, match=r"field 'types' is \['B1', 'B4'\], this run's is \['B1', 'B4', 'B5'\]"):
        collapse.main(["--out", str(tmp_path), "--types", "B1,B4,B5", "--no-progress"])
    assert not (tmp_path / "data").exists()
