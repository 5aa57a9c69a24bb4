"""``dyn3d bench build / merge / export`` end to end on one embedded room with the paper's
trajectories (rotation and translation only, plus one robot-rig video; tiny renders, SE(3)-FPS
frames only)."""

from __future__ import annotations

import json

import pytest

from dyn3d.cli import main
from dyn3d.io.jsonl import read_jsonl

pytestmark = pytest.mark.slow


def test_cli_build_merge_export(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["bench", "build", "--synthetic", "1", "--out", str(out), "--width", "48", "--height", "32",
            "--frame-sets", "se3fps", "--trajectories", "rotation,translation", "--rig", "1",
            "--no-contact-sheets", "--no-progress", "--profile", "all"]  # every trap (paper: B5 on 1 in 8)
    assert main(args) == 0
    assert "built 1" in capsys.readouterr().out
    rows = read_jsonl(out / "questions.jsonl")
    types = {r["type_id"] for r in rows if r["trajectory_name"] in ("rotation", "translation")}
    assert {"B4", "B5", "B17", "B18"} <= types and "B1" not in types  # B1 is replaced by the traps
    b4 = next(r for r in rows if r["type_id"] == "B4")
    assert b4["answer_text"] == "less than 0.5 m" and b4["trap"]
    assert next(r for r in rows if r["type_id"] == "B17" and r["trajectory_name"] == "translation")[
        "answer_text"] == "pure translation"
    assert {r["trajectory_type"] for r in rows if r["trajectory_name"] == "rig_0"} == {"rig"}  # embodied rig video
    # rerun: everything is skipped
    assert main(args) == 0
    assert "skipped 1" in capsys.readouterr().out
    (out / "questions.jsonl").unlink()
    assert main(["bench", "merge", "--out", str(out)]) == 0
    assert read_jsonl(out / "questions.jsonl") == rows
    assert main(["bench", "export", "--out", str(out)]) == 0
    split = json.loads((out / "split.json").read_text())
    assert split["train"] == ["synth_00000"] and split["eval"] == []
    assert read_jsonl(out / "instruct" / "rl_train.jsonl")
    assert main(["bench", "build", "--out", str(out)]) == 2  # no scenes given
    capsys.readouterr()
    assert main(["bench", "build", "--synthetic", "1", "--out", str(out), "--shard", "x"]) == 2
    assert "--shard must look like i/n" in capsys.readouterr().err
    assert main(["bench", "build", "--scenes", str(tmp_path / "nope"), "--out", str(out)]) == 2
    assert "is not a directory" in capsys.readouterr().err
