"""Rebuilds and reports: a rerun reports the whole output, changed inputs rebuild a scene, and a scene
without room for one trajectory type still builds its other types."""

from __future__ import annotations

import json
import os

import _build_fixtures as BF
import numpy as np
import pytest

from dyn3d.bench.build import build, scene_inputs_digest
from dyn3d.io.jsonl import read_jsonl


@pytest.fixture(scope="module")
def rooms(tmp_path_factory):
    root = tmp_path_factory.mktemp("rooms")
    BF.make_rooms(root, seeds=(0, 1), num_gaussians=1500)
    return root


def _cfg():
    return BF.tiny_config(frame_sets=("se3fps",), contact_sheets=False)


@pytest.mark.slow
def test_rerun_reports_the_whole_output_and_changed_inputs_rebuild(rooms, tmp_path):
    out = tmp_path / "out"
    first = build([rooms], out, _cfg(), trajectory_fn=BF.short_trajectories, progress=False)
    assert first.built == ["synth_00000", "synth_00001"] and first.num_questions_built > 0
    total = len(read_jsonl(out / "questions.jsonl"))
    assert first.num_questions == total and first.num_scenes == 2

    again = build([rooms], out, _cfg(), trajectory_fn=BF.short_trajectories, progress=False)
    on_disk = json.loads((out / "build_report.json").read_text())
    # the old report said "built": [], "num_questions": 0 here
    assert on_disk["built"] == [] and on_disk["skipped"] == ["synth_00000", "synth_00001"]
    assert on_disk["built_before"] == ["synth_00000", "synth_00001"]
    assert on_disk["num_questions"] == total and on_disk["num_scenes"] == 2 and on_disk["num_questions_built"] == 0
    assert again.failed == {} and again.rebuilt == {}

    # a new mtime with the same content is not a change ...
    anno = rooms / "synth_00001" / "scans" / "segments_anno.json"
    before = scene_inputs_digest(rooms / "synth_00001")
    os.utime(anno, ns=(1, 1))
    assert scene_inputs_digest(rooms / "synth_00001") == before
    # ... a new label is: that scene is rebuilt, the other one is not
    data = json.loads(anno.read_text())
    group = next(g for g in data["segGroups"] if g["objectId"] < 1000)  # an object, not the shell
    group["label"] = "renamed thing"
    anno.write_text(json.dumps(data, indent=1) + "\n")
    third = build([rooms], out, _cfg(), trajectory_fn=BF.short_trajectories, progress=False)
    assert third.built == ["synth_00001"] and list(third.rebuilt) == ["synth_00001"]
    assert "inputs changed" in third.rebuilt["synth_00001"] and third.skipped == ["synth_00000"]
    done = json.loads((out / "scenes" / "synth_00001" / "DONE.json").read_text())
    assert done["inputs_sha256"] == scene_inputs_digest(rooms / "synth_00001") != before
    assert third.num_questions == len(read_jsonl(out / "questions.jsonl"))  # merged again
    # a changed splat run counts too
    ply = rooms / "synth_00000" / "splatfacto" / "splat.ply"
    ply.write_bytes(ply.read_bytes() + b"")  # same bytes: no change
    assert build([rooms], out, _cfg(), trajectory_fn=BF.short_trajectories, progress=False).built == []
    with (rooms / "synth_00000" / "splatfacto" / "dataparser_transforms.json").open("a") as fh:
        fh.write("\n")
    assert build([rooms], out, _cfg(), trajectory_fn=BF.short_trajectories, progress=False).built == ["synth_00000"]


@pytest.mark.slow
def test_a_scene_without_room_for_the_translation_builds_its_other_types(rooms, tmp_path, monkeypatch):
    import dyn3d.geometry as geometry
    from dyn3d.scenes import load_scene

    small = load_scene(rooms / "synth_00000")
    centre = (small.bounds[0] + small.bounds[1]) / 2
    # a column of points 0.5 m around the centre: the rotation (at the centre) keeps 0.5 m of
    # clearance, but every translation runs toward the centre through the ring of points
    a = np.radians(np.arange(0, 360, 4))
    obstacle = np.array([[centre[0] + 0.5 * np.cos(t), centre[1] + 0.5 * np.sin(t), z]
                         for t in a for z in np.arange(0.9, 2.0, 0.1)])  # fmt: skip
    real = geometry.counterfactual_trajectories

    def crowded(capture_c2w, lo, hi, **kw):
        if np.allclose(lo, small.bounds[0]):
            kw["vertices"] = np.concatenate([kw["vertices"], obstacle])
        return real(capture_c2w, lo, hi, **kw)

    monkeypatch.setattr(geometry, "counterfactual_trajectories", crowded)
    out = tmp_path / "out"
    cfg = BF.tiny_config(frame_sets=("se3fps",), contact_sheets=False, trajectories=("rotation", "translation"))
    rep = build([rooms], out, cfg, progress=False)
    assert rep.built == ["synth_00000", "synth_00001"] and not rep.failed
    assert list(rep.skipped_trajectories) == ["synth_00000"]
    why = rep.skipped_trajectories["synth_00000"]["translation"]
    assert "no clearance for the translation" in why and "needs 0.2 m" in why
    rows = read_jsonl(out / "questions.jsonl")
    have = {(r["scene_id"], r["trajectory_name"]) for r in rows}
    assert ("synth_00000", "rotation") in have and ("synth_00000", "translation") not in have
    assert ("synth_00001", "translation") in have  # the other scene keeps every type
    done = json.loads((out / "scenes" / "synth_00000" / "DONE.json").read_text())
    assert done["trajectories"] == ["rotation"] and "translation" in done["skipped_trajectories"]
    assert json.loads((out / "build_report.json").read_text())["skipped_trajectories"] == rep.skipped_trajectories

    # nothing fits at all: the scene fails with every reason, the other scene still builds
    out2 = tmp_path / "out2"
    cfg2 = BF.tiny_config(frame_sets=("se3fps",), contact_sheets=False, trajectories=("translation",))
    rep2 = build([rooms], out2, cfg2, progress=False)
    assert rep2.built == ["synth_00001"] and "no trajectory type fits" in rep2.failed["synth_00000"]


def test_stats_md_has_a_row_for_every_type_b10_and_b15_included():
    from dyn3d.bench.stats import compute_stats, stats_markdown

    def row(t, dim):
        return {"type_id": t, "dimension": dim, "trajectory_name": "smooth", "delta_d_bucket": 2.0, "is_trap": False,
                "correct_answer": "A", "scene_id": "s", "question": "q", "answer_text": "a",
                "options": ["A. a", "B. b", "C. c", "D. d"]}

    md = stats_markdown(compute_stats([row("B10", "spatial"), row("B10", "spatial"), row("B17", "trajectory")]))
    table = md[md.index("## Per type"):].split("\n\n")[1].splitlines()[2:]
    assert [line.split(" | ")[0].strip("| ") for line in table] == [f"B{i}" for i in range(1, 20)]
    assert "| B10 | spatial | 2 | 66.7 | — |" in table and "| B15 | spatial | 0 | 0.0 | — |" in table
    assert "| B17 | trajectory | 1 | 33.3 | 835 |" in table  # the paper's count where it gives one
