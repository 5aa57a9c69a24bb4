"""``dyn3d model tiny`` and the ``tiny`` model spec: the new user's tiny VLM, written where asked or
taken from dyn3d's cache, and evaluated as the ``hf:`` checkpoint it is with the tiny options."""

from __future__ import annotations

import json
import shutil

import pytest
from _eval_fixtures import cached_benchmark

from dyn3d.cli import main
from dyn3d.models.tiny import tiny_eval_options


def test_model_tiny_keeps_its_own_folder_and_refuses_others(tiny_vlm_dir, tmp_path, capsys):
    out = tmp_path / "model"
    shutil.copytree(tiny_vlm_dir, out)  # the (qwen2_5_vl, seed 0) model the verb would write
    weights = (out / "model.safetensors").stat().st_mtime_ns
    assert main(["model", "tiny", "--out", str(out)]) == 0
    assert (out / "model.safetensors").stat().st_mtime_ns == weights  # found, not rebuilt
    assert main(["model", "tiny", "--out", str(out), "--seed", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"dyn3d model tiny: error: {out}: holds the tiny qwen2_5_vl of seed 0, not the qwen2_5_vl "
                   "of seed 1; choose another folder")
    other = tmp_path / "notes"
    other.mkdir()
    (other / "mine.txt").write_text("keep me")
    assert main(["model", "tiny", "--out", str(other)]) == 2
    assert "exists and is not a tiny VLM folder" in capsys.readouterr().err
    assert [p.name for p in other.iterdir()] == ["mine.txt"]  # nothing written there


@pytest.mark.slow
def test_bench_eval_tiny_spec_is_the_tiny_checkpoint_with_its_options(tiny_vlm_dir, tmp_path_factory, tmp_path,
                                                                     monkeypatch, one_thread):
    bench = cached_benchmark(tmp_path_factory)
    cache = tmp_path / "cache"
    monkeypatch.setenv("DYN3D_CACHE", str(cache))
    shutil.copytree(tiny_vlm_dir, cache / "models" / "tiny_qwen2_5_vl_seed0")  # as if built earlier
    common = ["bench", "eval", "--data", str(bench), "--no-progress", "--no-plots", "--sample-size", "4"]
    assert main([*common, "--model", "tiny", "--out", str(tmp_path / "tiny")]) == 0
    opts = tiny_eval_options()
    assert main([*common, "--model", f"hf:{tiny_vlm_dir}", "--out", str(tmp_path / "hf"),
                 "--dtype", opts["dtype"], "--max-pixels", str(opts["max_pixels"]),
                 "--max-new-tokens", str(opts["max_new_tokens"])]) == 0

    def rows(name):
        return {r["id"]: r["predicted_text"] for r in map(json.loads, (tmp_path / name / "results.jsonl").open())}

    assert rows("tiny") == rows("hf") and len(rows("tiny")) == 4
    summary = json.loads((tmp_path / "tiny" / "summary.json").read_text())
    assert summary["protocol"]["model"] == "tiny" and summary["protocol"]["max_pixels"] == opts["max_pixels"]
