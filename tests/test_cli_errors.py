"""User mistakes end in one line on stderr and exit status 2; ``--debug`` shows the traceback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from dyn3d.cli import main, one_line

REPO = Path(__file__).resolve().parents[1]


def _one_error(capsys, prefix: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"dyn3d {prefix}: error: "), err[0]
    return err[0]


def _questions(tmp_path: Path, **row) -> Path:
    data = tmp_path / "data"
    data.mkdir(exist_ok=True)
    q = {"id": 1, "scene_id": "s", "trajectory_name": "fast", "type_name": "B1", "question": "Q?\nA. a\nB. b",
         "correct_answer": "A", **row}
    (data / "questions.jsonl").write_text(json.dumps(q) + "\n")
    return data


def test_missing_config_file(tmp_path, capsys):
    assert main(["train", "sft", "--config", str(tmp_path / "nope.yaml")]) == 2
    assert "nope.yaml" in _one_error(capsys, "train sft")


def test_bad_yaml_value(tmp_path, capsys):
    p = tmp_path / "c.yaml"
    p.write_text("lora_target_modules: q_proj\n")
    assert main(["train", "gspo", "--config", str(p)]) == 2
    line = _one_error(capsys, "train gspo")
    assert "c.yaml: field 'lora_target_modules' = 'q_proj'" in line


def test_eval_missing_data(tmp_path, capsys):
    assert main(["bench", "eval", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "o"),
                 "--model", "oracle", "--no-progress"]) == 2
    _one_error(capsys, "bench eval")


def test_eval_question_not_a_string(tmp_path, capsys):
    data = _questions(tmp_path, question=["not", "text"])
    assert main(["bench", "eval", "--data", str(data), "--out", str(tmp_path / "o"), "--model", "oracle",
                 "--no-progress"]) == 2
    assert "field 'question'" in _one_error(capsys, "bench eval")


def test_model_arg_and_unknown_model(tmp_path, capsys):
    data = _questions(tmp_path)
    base = ["bench", "eval", "--data", str(data), "--out", str(tmp_path / "o"), "--no-progress"]
    assert main(base + ["--model", "random", "--model-arg", "seed"]) == 2
    assert "KEY=VALUE" in _one_error(capsys, "bench eval")
    assert main(base + ["--model", "gpt5"]) == 2
    assert "unknown kind" in _one_error(capsys, "bench eval")


def test_render_bad_camera_path(tmp_path, capsys):
    cam = tmp_path / "cam.json"
    cam.write_text("[1, 2, 3]")
    ply = tmp_path / "s.ply"
    ply.write_text("not a ply")
    assert main(["scene", "render", str(ply), "--camera-path", str(cam), "--out", str(tmp_path / "o.mp4")]) == 2
    _one_error(capsys, "scene render")


def test_build_without_scenes(tmp_path, capsys):
    assert main(["bench", "build", "--out", str(tmp_path / "o")]) == 2
    assert "--synthetic" in _one_error(capsys, "bench build")


def test_multi_line_messages_become_one_line():
    assert one_line(ValueError("first\n  second\n")) == "first | second"
    assert one_line(ValueError()) == "ValueError"


def test_a_bug_keeps_its_traceback(monkeypatch):
    """Only user errors are caught: a TypeError from inside a command still propagates."""
    import argparse

    import dyn3d.cli as cli

    def broken(args):
        raise TypeError("a bug")

    def parser():
        p = argparse.ArgumentParser()
        p.set_defaults(func=broken, command="x")
        return p

    monkeypatch.setattr(cli, "build_parser", parser)
    with pytest.raises(TypeError, match="a bug"):
        main([])


@pytest.mark.slow
def test_exit_status_and_debug_traceback_in_a_real_process(tmp_path):
    cmd = [sys.executable, "-m", "dyn3d", "train", "sft", "--config", str(tmp_path / "nope.yaml")]
    env = {k: v for k, v in os.environ.items() if k != "DYN3D_DEBUG"}
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=env)
    assert res.returncode == 2
    assert res.stderr.strip().count("\n") == 0 and res.stderr.startswith("dyn3d train sft: error: ")
    assert "Traceback" not in res.stderr
    for extra_args, extra_env in ((["--debug"], {}), ([], {"DYN3D_DEBUG": "1"})):
        res = subprocess.run(cmd + extra_args, capture_output=True, text=True, cwd=REPO, env={**env, **extra_env})
        assert res.returncode == 1 and "Traceback (most recent call last)" in res.stderr, extra_env
        assert "nope.yaml" in res.stderr
