"""Every ``examples/table_*.py`` runs with ``--quick`` on the embedded default (reusing the quick demo's
benchmark, tiny VLM and evaluations), writes Markdown + CSV, names its setting at the top and keeps the
paper's numbers in their own labelled section."""

from __future__ import annotations

import csv
import runpy
import subprocess
import sys
from pathlib import Path

import pytest
from _demo_fixtures import quick_demo  # noqa: F401 - session fixture

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
SCRIPTS = {
    "table_pilot_displacement": ("pilot_displacement", ["### Accuracy by Δd bucket", "### Questions per Δd cell"]),
    "table_b17_misalignment": ("b17_misalignment", ["### Option-shuffled B17", "### Confusion of true vs predicted"]),
    "table_dataset_stats": ("dataset_stats", ["### Benchmark statistics", "### Comparison table: the Dyn-3D row"]),
    "table_main_results": ("main_results", ["### Main results", "| oracle | 100.00 | 100.00 | 100.00 | 100.00 |"]),
    "table_vsi": ("vsi", ["### VSI-Bench MCQ", "| random | ", "| oracle | 100.0", "| tiny | "]),
    "table_training_ablation": ("table", ["(a) untrained", "(b) SFT only", "(c) Base GSPO (λ = 0)",
                                          "(d) Kinematic-GSPO"]),
    "table_sampling_ablation": ("sampling_ablation", ["(a) uniform", "(b) flow proxy", "(c) oracle SE(3)-FPS"]),
}
PAPER_MARK = "## The paper's numbers"


def _run(script: str, args: list[str], monkeypatch) -> None:
    monkeypatch.setattr(sys, "argv", [str(EXAMPLES / f"{script}.py"), *args])
    runpy.run_path(str(EXAMPLES / f"{script}.py"), run_name="__main__")


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_help(script):
    out = subprocess.run([sys.executable, str(EXAMPLES / f"{script}.py"), "--help"], capture_output=True, text=True,
                         check=True, cwd=ROOT)
    for flag in ("--quick", "--data", "--out", "--paper"):
        assert flag in out.stdout, (script, flag)
    if script != "table_dataset_stats":
        assert "--model" in out.stdout


@pytest.mark.slow
@pytest.mark.timeout(1800)
@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_quick_run(script, quick_demo, tmp_path, monkeypatch, capsys):  # noqa: F811
    name, must = SCRIPTS[script]
    paper = script in ("table_main_results", "table_pilot_displacement", "table_training_ablation")
    args = ["--quick", "--workdir", str(quick_demo), "--out", str(tmp_path), "--no-progress"]
    if script == "table_training_ablation":
        # The quick setting trains four arms for minutes; the script's path is what this test checks,
        # so it runs the test suite's micro setting (tests/test_training_ablation.py checks the rest).
        args += ["--setting", "micro"]
    _run(script, args + (["--paper"] if paper else []), monkeypatch)
    md = (tmp_path / f"{name}.md").read_text(encoding="utf-8")
    assert f"wrote {tmp_path / f'{name}.md'}" in capsys.readouterr().out
    lines = md.splitlines()
    assert lines[0].startswith("# ") and lines[2].startswith("**Setting: tiny offline model on embedded synthetic rooms.**")
    measured = md.split(PAPER_MARK)[0]
    for text in must:
        assert text in measured, (script, text)
    assert (PAPER_MARK in md) == paper
    if paper:
        assert "not measured here" in md.split(PAPER_MARK)[1]
    rows = list(csv.reader((tmp_path / f"{name}.csv").open(encoding="utf-8")))
    assert rows[0][0] == "table" and len(rows) > 1
    for link in [ln for ln in lines if ln.startswith("![")]:
        assert (tmp_path / link.split("](")[1].rstrip(")")).is_file(), link


def test_user_setting_needs_models(tmp_path):
    from dyn3d.experiments import run_main_results, run_training_ablation

    (tmp_path / "questions.jsonl").write_text("")
    with pytest.raises(ValueError, match="give the model"):
        run_main_results(tmp_path / "o", data=tmp_path)
    with pytest.raises(ValueError, match="no questions.jsonl"):
        run_main_results(tmp_path / "o", data=tmp_path / "missing", models=["random"])
    with pytest.raises(ValueError, match="exactly four"):
        run_training_ablation(tmp_path / "o", data=tmp_path, models=["random"])
