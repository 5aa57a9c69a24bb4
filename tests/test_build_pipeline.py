"""The benchmark build on embedded rooms: layout, QC, determinism, letters, resume, shards, failures,
exports. Builds are tiny (48×32 px, 20/16-frame trajectories) so the whole file stays fast."""

from __future__ import annotations

import importlib
import json
from collections import Counter
from pathlib import Path

import _build_fixtures as BF
import pytest

from dyn3d.bench.build import BuildConfig, build, discover_scenes, merge, parse_shard
from dyn3d.bench.metadata import load_metadata
from dyn3d.io.jsonl import read_jsonl

pytestmark = pytest.mark.slow
# the module (dyn3d.bench re-exports the function ``build`` under the same name)
build_mod = importlib.import_module("dyn3d.bench.build")


@pytest.fixture(scope="module")
def rooms(tmp_path_factory):
    root = tmp_path_factory.mktemp("rooms")
    BF.make_rooms(root, seeds=(0, 1, 2))
    return root


@pytest.fixture(scope="module")
def built(rooms, tmp_path_factory):
    out = tmp_path_factory.mktemp("build")
    cfg = BF.tiny_config()
    rep = build([rooms / "synth_00000", rooms / "synth_00001"], out, cfg, trajectory_fn=BF.short_trajectories,
                progress=False)
    assert rep.built == ["synth_00000", "synth_00001"] and not rep.failed
    return out


def test_layout_and_qc(built):
    rows = read_jsonl(built / "questions.jsonl")
    assert rows and [str(r["id"]) for r in rows] == sorted(str(r["id"]) for r in rows)
    assert all(r["qc"] == {"recomputed": True, "validation_passed": True} for r in rows)
    assert all(r["type_id"] != "AO" for r in rows)
    assert read_jsonl(built / "extra_questions.jsonl")  # appearance order goes to the extra file
    for sid in ("synth_00000", "synth_00001"):
        for traj, n in (("smooth", 20), ("rotation", 16)):
            pose = json.loads((built / "videos" / f"{sid}_hq" / f"video_{traj}.json").read_text())
            assert len(pose["frames"]) == n and len(pose["frames"][0]["camera_to_world"]) == 4
            assert pose["camera_axes"] == "opencv" and pose["width"] == 48
            meta = load_metadata(built / "metadata" / sid / f"video_{traj}.meta.json")
            kf = meta["keyframes"]["indices"]
            assert len(kf) == 8 and kf[0] == 0 and kf[-1] == n - 1
            vrows = [r for r in rows if r["scene_id"] == sid and r["trajectory_name"] == traj]
            sets = vrows[0]["frame_sets"]
            assert set(sets) == {"se3fps", "uniform", "flow"} and sets["se3fps"] == kf
            union = sorted(set().union(*sets.values()))
            names = sorted(p.name for p in (built / "frames" / sid / f"video_{traj}").glob("*.jpg"))
            assert names == [f"frame_{i:04d}.jpg" for i in union]  # only the needed frames are rendered
            for s, idx in sets.items():
                sub = sorted(p.name for p in (built / f"frames_{s}" / sid / f"video_{traj}").glob("*.jpg"))
                assert sub == [f"frame_{i:04d}.jpg" for i in idx]
            assert (built / "contact_sheets" / sid / f"video_{traj}.png").stat().st_size > 0
    stats = json.loads((built / "stats.json").read_text())
    assert stats["num_questions"] == len(rows) and stats["num_videos"] == 4
    assert "Δd buckets" in (built / "stats.md").read_text()


def test_review_sheets(built, tmp_path):
    from dyn3d.bench.stats import review_sheets

    paths = review_sheets(built, per_type=2, dest=tmp_path)
    types = {r["type_id"] for f in ("questions.jsonl", "extra_questions.jsonl") for r in read_jsonl(built / f)}
    assert {p.stem for p in paths} == types and all(p.stat().st_size > 0 for p in paths)


def test_letters_balanced_within_each_scene(built):
    rows = read_jsonl(built / "questions.jsonl")
    for sid in {r["scene_id"] for r in rows}:
        c = Counter(r["correct_answer"] for r in rows if r["scene_id"] == sid)
        assert max(c.values()) - min(c.values()) <= 1, c


def test_two_builds_byte_identical(rooms, built, tmp_path):
    out = tmp_path / "again"
    build([rooms / "synth_00000", rooms / "synth_00001"], out, BF.tiny_config(),
          trajectory_fn=BF.short_trajectories, progress=False)
    files = sorted(p.relative_to(built) for p in built.rglob("*") if p.is_file() and p.name != "build_report.json")
    assert files == sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file() and p.name != "build_report.json")
    for f in files:
        if f.name == "DONE.json":
            continue  # records the output path
        assert (built / f).read_bytes() == (out / f).read_bytes(), f


def test_datasets_loads_questions(built):
    datasets = pytest.importorskip("datasets")
    ds = datasets.load_dataset("json", data_files=str(built / "questions.jsonl"), split="train")
    assert len(ds) == len(read_jsonl(built / "questions.jsonl"))
    assert set(ds.column_names) >= {"id", "scene_id", "trajectory_name", "type_name", "question", "correct_answer"}


def test_export_instruct(built, tmp_path):
    from dyn3d.bench.export import export_instruct, load_split

    split = tmp_path / "split.json"
    split.write_text(json.dumps({"train": ["synth_00000"], "eval": ["synth_00001"]}))
    res = export_instruct(built, split=split, dest=tmp_path / "instruct")
    rl = read_jsonl(tmp_path / "instruct" / "rl_train.jsonl")
    sft = read_jsonl(tmp_path / "instruct" / "sft_train.jsonl")
    assert res["train_scenes"] == ["synth_00000"] and len(rl) == res["rl_rows"] > 0 and 0 < len(sft) <= len(rl)
    assert all(r["sample_id"].startswith("synth_00000:") for r in rl)  # no evaluation scene leaks in
    assert any(r["task_type"] == "AO" for r in rl)
    for r in rl:
        assert r["prompt"].count("<image>") == len(r["images"]) == 8
        ans = json.loads(r["answer"])
        assert ans["ground_truth_answer"] in "ABCD"
        assert set(ans["motion_truth"]) == {"total_distance", "displacement_distance", "displacement_vector",
                                            "rotation_angle", "average_speed"}
        assert all((built / p).is_file() for p in r["images"])
        assert "The video lasts" in r["prompt"] and "displacement_vector: [<n>, <n>, <n>] m" in r["prompt"]
    for r in sft:
        assert r["messages"][0]["content"].count("<image>") == len(r["images"])
        assert r["messages"][1]["content"] in ("A", "B", "C", "D")
        assert r["task_type"] in ("nearest_object", "direction_4way", "direction_3way", "direction_2way",
                                  "appearance_order", "route_turn")  # the paper's SFT mix
    ev = read_jsonl(built / "questions_eval.jsonl")
    assert ev and {r["scene_id"] for r in ev} == {"synth_00001"}
    # the RL engineer's loader reads the rows
    from dyn3d.rl.data import RLDataset, SFTDataset

    assert len(RLDataset(tmp_path / "instruct" / "rl_train.jsonl", project_root=built)) == len(rl)
    assert len(SFTDataset(tmp_path / "instruct" / "sft_train.jsonl", project_root=built)) == len(sft)
    bad = tmp_path / "bad_split.json"
    bad.write_text(json.dumps({"train": ["a"], "eval": ["a"]}))
    with pytest.raises(ValueError, match="more than one part"):
        load_split(bad)


def test_interrupt_resume_shards_and_failure(rooms, tmp_path, monkeypatch):
    cfg = BF.tiny_config(frame_sets=("se3fps",), trajectories=("smooth",), contact_sheets=False)
    broken = tmp_path / "src" / "synth_broken"
    (broken / "scans").mkdir(parents=True)
    (broken / "scans" / "segments_anno.json").write_text("{not json")
    scenes = [rooms, tmp_path / "src"]

    # reference: an uninterrupted build in two shards, merged
    ref = tmp_path / "ref"
    r0 = build(scenes, ref, cfg, shard=(0, 2), trajectory_fn=BF.short_trajectories, progress=False)
    r1 = build(scenes, ref, cfg, shard=(1, 2), trajectory_fn=BF.short_trajectories, progress=False)
    assert sorted(r0.built + r1.built) == ["synth_00000", "synth_00001", "synth_00002"]
    assert set(r0.failed) | set(r1.failed) == {"synth_broken"}  # reported, the others went on
    assert not (ref / "questions.jsonl").exists()  # shards do not merge by themselves
    merge(ref)

    # interrupted build: Ctrl-C while the second scene is being built
    out = tmp_path / "out"
    real = build_mod.build_scene
    calls: list[str] = []

    def flaky(scene_dir, *a, **kw):
        calls.append(Path(scene_dir).name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(scene_dir, *a, **kw)

    monkeypatch.setattr(build_mod, "build_scene", flaky)
    with pytest.raises(KeyboardInterrupt):
        build(scenes, out, cfg, trajectory_fn=BF.short_trajectories, progress=False)
    first = out / "scenes" / "synth_00000" / "DONE.json"
    stamp = first.stat().st_mtime_ns
    calls.clear()
    monkeypatch.setattr(build_mod, "build_scene", lambda d, *a, **kw: (calls.append(Path(d).name), real(d, *a, **kw))[1])
    rep = build(scenes, out, cfg, trajectory_fn=BF.short_trajectories, progress=False)
    assert rep.skipped == ["synth_00000"] and rep.built == ["synth_00001", "synth_00002"]
    assert calls == ["synth_00001", "synth_00002", "synth_broken"]  # nothing redone; the failed one retried
    assert first.stat().st_mtime_ns == stamp
    assert (out / "scenes" / "synth_broken" / "FAILED.json").is_file()
    assert (out / "questions.jsonl").read_bytes() == (ref / "questions.jsonl").read_bytes()  # nothing lost

    # a finished build with other options is refused, not silently mixed
    with pytest.raises(ValueError, match="other options"):
        build(scenes, out, BF.tiny_config(frame_sets=("se3fps",), trajectories=("smooth",), seed=1,
                                          contact_sheets=False), trajectory_fn=BF.short_trajectories, progress=False)


def test_bad_inputs(tmp_path):
    with pytest.raises(ValueError, match="i/n"):
        parse_shard("3")
    with pytest.raises(ValueError, match="0 <= i < n"):
        parse_shard("2/2")
    with pytest.raises(ValueError, match="not a directory"):
        discover_scenes([tmp_path / "nope"])
    with pytest.raises(ValueError, match="neither a scene"):
        discover_scenes([tmp_path])
    with pytest.raises(ValueError, match="frame_sets"):
        BuildConfig(frame_sets=("uniform",))
    with pytest.raises(ValueError, match="both width and height"):
        BuildConfig(width=100)
    with pytest.raises(ValueError, match="no finished scene"):
        merge(tmp_path)


def test_misregistered_scene_fails(rooms, tmp_path):
    import shutil

    bad = tmp_path / "src" / "synth_00000"
    shutil.copytree(rooms / "synth_00000", bad)
    p = bad / "splatfacto" / "dataparser_transforms.json"
    d = json.loads(p.read_text())
    d["scale"] *= 1.3  # a wrong scale: the splat no longer sits on the mesh
    p.write_text(json.dumps(d))
    rep = build([tmp_path / "src"], tmp_path / "out", BF.tiny_config(trajectories=("rotation",)),
                trajectory_fn=BF.short_trajectories, progress=False, merge_outputs=False)
    assert not rep.built and "Gaussians and mesh disagree" in rep.failed["synth_00000"]
