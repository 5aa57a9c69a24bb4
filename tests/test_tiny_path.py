"""The README's tiny SFT → merge → Kinematic-GSPO run, executed as written: its bash block's ``dyn3d``
lines, with the repository's ``examples/configs`` YAMLs, from a scratch folder. Only the step and
question counts shrink (``--set max_steps=…``, ``--sample-size``), so the run fits the suite."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import pytest

from dyn3d.cli import main

REPO = Path(__file__).resolve().parents[1]
SECTION = "## A tiny training run: SFT → merge → Kinematic-GSPO"

#: What the test appends to a command of the README, by its first two words: fewer steps and questions.
SHRINK = {
    ("train", "sft"): ["--set", "max_steps=2", "--set", "save_steps=2"],
    ("train", "gspo"): ["--set", "max_steps=1", "--set", "save_steps=1"],
    ("bench", "eval"): ["--sample-size", "4", "--no-progress", "--no-plots"],
    ("bench", "build"): ["--no-progress"],
}


def readme_commands(section: str = SECTION) -> list[list[str]]:
    """The ``dyn3d`` command lines of the first ``bash`` block after ``section`` in README.md
    (continuation lines joined, comments dropped), without the leading ``dyn3d``."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    after = text[text.index(section):]
    start = after.index("```bash\n") + len("```bash\n")
    block = after[start:after.index("```", start)].replace("\\\n", " ")
    lines = [shlex.split(ln, comments=True) for ln in block.splitlines()]
    return [words[1:] for words in lines if words and words[0] == "dyn3d"]


def test_readme_tiny_path_is_the_documented_command_sequence():
    verbs = [tuple(c[:2]) for c in readme_commands()]
    assert verbs == [("bench", "build"), ("bench", "export"), ("model", "tiny"), ("train", "sft"),
                     ("train", "merge-adapter"), ("train", "gspo"), ("bench", "eval"), ("bench", "eval")]
    configs = [c[c.index("--config") + 1] for c in readme_commands() if "--config" in c]
    assert configs == ["examples/configs/sft_tiny.yaml", "examples/configs/gspo_tiny.yaml"]
    assert all((REPO / c).is_file() for c in configs)


@pytest.mark.slow
def test_readme_tiny_path_runs_as_written(tmp_path, monkeypatch, one_thread):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("DYN3D_CACHE", str(tmp_path / "cache"))
    (tmp_path / "examples").symlink_to(REPO / "examples", target_is_directory=True)
    for args in readme_commands():
        assert main(args + SHRINK.get(tuple(args[:2]), [])) == 0, args
    runs = tmp_path / "runs" / "tiny"
    assert (runs / "sft" / "merged" / "config.json").is_file()
    assert (runs / "gspo" / "adapter" / "adapter_config.json").is_file()
    for name in ("eval_tiny", "eval_gspo"):
        summary = json.loads((runs / name / "summary.json").read_text())
        assert summary["total"] == 4, name
    # `--model tiny` evaluated the very model `dyn3d model tiny` wrote (one build, byte for byte)
    cached = tmp_path / "cache" / "models" / "tiny_qwen2_5_vl_seed0" / "model.safetensors"
    assert cached.read_bytes() == (runs / "model" / "model.safetensors").read_bytes()
