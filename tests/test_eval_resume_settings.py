"""Resuming ``bench eval`` (issue 13): the settings are stored in the output folder and a resume with
other settings refuses, naming them; ``--force-new`` starts over in a fresh sibling folder; a last
row whose newline alone is missing is kept."""

from __future__ import annotations

import json

import pytest
from _eval_fixtures import synthetic_rows, write_rows

from dyn3d.cli import main
from dyn3d.eval import evaluate
from dyn3d.eval.results import read_results
from dyn3d.eval.settings import SETTINGS_NAME


class Counting:
    """Answers A, counts the questions it is asked; exposes decoding settings like HFPolicy."""

    def __init__(self, max_new_tokens=256, temperature=0.0):
        self.name = "counting"
        self.max_new_tokens = max_new_tokens
        self.temperature = temperature
        self.asked = []

    def generate(self, batch):
        self.asked += [p for _, p in batch]
        return ["<answer>A</answer>"] * len(batch)


def _eval(data, out, model, **kw):
    return evaluate(data, model, out, model_name="counting", progress=False, plots=False, **kw)


def test_settings_are_stored_and_a_different_resume_refuses_naming_them(tmp_path):
    data = write_rows(tmp_path / "d", synthetic_rows(4))
    out = tmp_path / "o"
    _eval(data, out, Counting())
    stored = json.loads((out / SETTINGS_NAME).read_text())
    assert stored["model"] == "counting" and stored["max_new_tokens"] == 256 and stored["frame_set"] == "se3fps"
    assert "batch_size" not in stored  # how the work is done is no setting
    before = (out / "results.jsonl").read_bytes()
    with pytest.raises(ValueError, match=r"max_new_tokens=256 \(this run: 16\), temperature=0\.0 \(this run: 0\.7\)"):
        _eval(data, out, Counting(max_new_tokens=16, temperature=0.7))
    with pytest.raises(ValueError, match=r"frame.*'se3fps'.*'uniform'.*--force-new"):
        _eval(data, out, Counting(), frame_set="uniform")
    with pytest.raises(ValueError, match=r"sample_size=None \(this run: 2\)"):
        _eval(data, out, Counting(), sample_size=2)
    assert (out / "results.jsonl").read_bytes() == before  # nothing was mixed in
    m = Counting()
    _eval(data, out, m, batch_size=3)  # same settings, other batch size: resumes, nothing to ask
    assert m.asked == []


def test_a_resume_with_another_model_spec_or_frames_mode_refuses(tmp_path):
    data = write_rows(tmp_path / "d", synthetic_rows(3))
    out = tmp_path / "o"
    _eval(data, out, Counting())
    before = (out / "results.jsonl").read_bytes()
    with pytest.raises(ValueError, match=r"model='counting'.*'random:7'.*--force-new"):
        evaluate(data, Counting(), out, model_name="random:7", progress=False, plots=False)
    with pytest.raises(ValueError, match=r"frames_mode='real'.*'blank'.*--force-new"):
        _eval(data, out, Counting(), frames_mode="blank")
    assert (out / "results.jsonl").read_bytes() == before


def test_cli_force_new_starts_over_in_a_sibling_folder(tmp_path, capsys):
    data = write_rows(tmp_path / "d", synthetic_rows(4))
    out = tmp_path / "o"
    base = ["bench", "eval", "--data", str(data), "--out", str(out), "--model", "random", "--no-progress",
            "--no-plots"]  # fmt: skip
    assert main(base) == 0
    before = (out / "results.jsonl").read_bytes()
    capsys.readouterr()
    assert main([*base, "--sample-size", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("dyn3d bench eval: error:")
    assert "sample_size=None (this run: 2)" in err and "--force-new" in err
    assert main([*base, "--sample-size", "2", "--force-new"]) == 0
    assert f"starting over in {tmp_path / 'o-2'}" in capsys.readouterr().out
    assert len(read_results(tmp_path / "o-2" / "results.jsonl")) == 2
    assert (out / "results.jsonl").read_bytes() == before  # the old folder is kept as it was
    assert main([*base, "--force-new"]) == 0
    assert (tmp_path / "o-3" / "results.jsonl").is_file()


def test_complete_last_row_without_newline_is_kept_on_resume(tmp_path):
    data = write_rows(tmp_path / "d", synthetic_rows(3))
    out = tmp_path / "o"
    _eval(data, out, Counting())
    path = out / "results.jsonl"
    text = path.read_text()
    path.write_text(text[:-1])  # an editor or another tool dropped the final newline
    m = Counting()
    s = _eval(data, out, m)
    assert m.asked == []  # the last row still counts as answered
    assert path.read_text() == text and s["total"] == 3
    # a row cut short by a killed writer is still dropped and asked again
    path.write_text(text[: text.rindex("{") + 10])
    m = Counting()
    s = _eval(data, out, m)
    assert len(m.asked) == 1 and s["total"] == 3
    ids = [json.loads(line)["id"] for line in text.splitlines()]
    assert [r["id"] for r in read_results(path)] == ids


def test_a_folder_stored_under_the_old_frames_key_still_guards_its_frame_set(tmp_path):
    # eval_settings.json written before EvalConfig.frames became frame_set (issue 21) holds "frames"
    from dyn3d.eval.settings import check_settings

    (tmp_path / SETTINGS_NAME).write_text(json.dumps({"model": "counting", "frames": "se3fps"}))
    with pytest.raises(ValueError, match=r"frame_set='se3fps' \(this run: 'uniform'\)"):
        check_settings(tmp_path, {"model": "counting", "frame_set": "uniform"})
    check_settings(tmp_path, {"model": "counting", "frame_set": "se3fps", "seed": 42})
    assert json.loads((tmp_path / SETTINGS_NAME).read_text()) == {"model": "counting", "frame_set": "se3fps", "seed": 42}
