"""``dyn3d demo``: the quick pipeline end to end, its report, resume, the CLI, and the experiment helpers."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from _demo_fixtures import quick_demo  # noqa: F401 - session fixture

from dyn3d import experiments as ex

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------ the quick demo


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_quick_demo_report_has_every_table_and_picture(quick_demo):  # noqa: F811
    from dyn3d.demo import BASELINE_NOTES, DEMO_MODELS

    report = quick_demo / "report.md"
    text = report.read_text(encoding="utf-8")
    assert text.startswith("# dyn3d demo report")
    assert "**Setting: tiny offline model on embedded synthetic rooms.**" in text
    for title in ("### Benchmark statistics", "### Questions per Δd bucket", "### Questions per type",
                  "### Questions per trajectory", "### Comparison table: the Dyn-3D row",
                  "### Held-out accuracy by frames", "### Held-out accuracy per dimension and frames",
                  "### Kinematic Collapse probe", "### Main results on the held-out room",
                  "### Accuracy by Δd bucket", "### Questions per Δd cell",
                  "### What each baseline can and cannot know", "### What the numbers show"):
        assert title in text, title
    # every baseline is explained, type-prior is marked as reading metadata in the tables
    for name in BASELINE_NOTES:
        assert f"* `{name}` " in text, name
    frames = text.split("### Held-out accuracy by frames")[1].split("\n### ")[0]
    assert "| type-prior [uses metadata (type_id)] | generate |" in frames
    body = [ln for ln in frames.splitlines() if ln.startswith("| ") and not ln.startswith("| model")]
    assert len(body) == len(DEMO_MODELS)
    # every accuracy cell carries its n and a CI; no column is empty in every row
    for ln in body:
        cells = [c.strip() for c in ln.strip("|").split("|")]
        for c in cells[2:5]:
            assert re.fullmatch(r"\d+\.\d \(n = \d+\) \[\d+, \d+\]", c), (ln, c)
    for table in text.split("\n### ")[1:]:
        rows = [[c.strip() for c in ln.strip("|").split("|")] for ln in table.splitlines()
                if ln.startswith("| ") and not set(ln) <= set("|- ")]
        if len(rows) > 1:
            for j in range(len(rows[0])):
                assert any(r[j] not in ("", "–") for r in rows[1:]), (table.splitlines()[0], rows[0][j])
    # no paper number is printed as if measured
    assert "The paper's numbers" not in text and "16063" not in text
    # every picture link resolves: top-down map, five contact sheets, reward curve
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert len(links) == 1 + 5 + 1
    for rel in links:
        assert (report.parent / rel).is_file(), rel
    assert any("trajectories_" in rel for rel in links) and any("reward_curve" in rel for rel in links)
    assert (quick_demo / "report.csv").is_file()


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_quick_demo_numbers_are_consistent(quick_demo):  # noqa: F811
    from dyn3d.demo import DEMO_MODELS, TRAINED_LABELS

    eval_ids = {json.loads(line)["id"] for line in (quick_demo / "bench" / "questions_eval.jsonl").open()}
    assert eval_ids
    for mode in ("results", "results_swapped", "results_blank"):
        for label in DEMO_MODELS:
            s = json.loads((quick_demo / mode / ex.evaluation._slug(label) / "summary.json").read_text())
            assert s["total"] == len(eval_ids) and s["missing"] == 0, (mode, label)
            assert s["protocol"]["frames_mode"] == {"results": "real"}.get(mode, mode[8:]), (mode, label)
            want = "likelihood" if label in TRAINED_LABELS else "generate"
            assert s["protocol"]["protocol"] == want, (mode, label)
    oracle = json.loads((quick_demo / "results" / "oracle" / "summary.json").read_text())
    assert oracle["accuracy"] == 1.0 and oracle["parse_rate"] == 1.0
    # the main table in the report carries the measured oracle row
    assert "| oracle | " in (quick_demo / "report.md").read_text() and "| 100.00 |" in (quick_demo / "report.md").read_text()
    # held-out evaluation: no evaluated question comes from a training room
    split = json.loads((quick_demo / "bench" / "split.json").read_text())
    assert set(split["train"]).isdisjoint(split["eval"])
    rows = [json.loads(line) for line in (quick_demo / "bench" / "questions_eval.jsonl").open()]
    assert {r["scene_id"] for r in rows} <= set(split["eval"])
    # the training rows come from the training room(s) only
    train_rows = [json.loads(line) for line in (quick_demo / "train" / "rows" / "sft.jsonl").open()]
    assert train_rows and all(r["images"][0].split("/")[1] in split["train"] for r in train_rows)
    # five trajectories per room, SE(3)-FPS keyframes (k = 8) on every question
    qs = [json.loads(line) for line in (quick_demo / "bench" / "questions.jsonl").open()]
    assert {r["trajectory_name"] for r in qs} == {"fast", "smooth", "slow", "rotation", "translation"}
    assert all(len(r["frame_sets"]["se3fps"]) == 8 for r in qs)
    # GSPO ran its steps from the SFT warm start (a full model, no adapter) and logged the reward
    metrics = [json.loads(line) for line in (quick_demo / "train" / "kinematic_gspo" / "logs" / "metrics.jsonl").open()]
    assert [m["step"] for m in metrics if "reward" in m] == [1, 2, 3, 4]
    cfg = json.loads((quick_demo / "train" / "kinematic_gspo" / "logs" / "config.json").read_text())
    assert cfg["model_name_or_path"] == str(quick_demo / "train" / "sft" / "adapter") and cfg["use_lora"] is False
    assert (quick_demo / "train" / "kinematic_gspo" / "adapter" / "config.json").is_file()
    assert (quick_demo / "train" / "sft" / "adapter" / "config.json").is_file()
    sft_metrics = [json.loads(line) for line in (quick_demo / "train" / "sft" / "logs" / "metrics.jsonl").open()]
    assert len([m for m in sft_metrics if "loss" in m]) == 40


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_rerun_resumes_without_redoing_work(quick_demo):  # noqa: F811
    from dyn3d.demo import run_demo

    watched = [quick_demo / "results" / ex.evaluation._slug("tiny + SFT + Kinematic-GSPO") / "results.jsonl",
               quick_demo / "train" / "kinematic_gspo" / "logs" / "metrics.jsonl",
               quick_demo / "bench" / "questions.jsonl"]
    before = {p: p.read_bytes() for p in watched}
    frames_before = {p: p.stat().st_mtime_ns for p in (quick_demo / "bench" / "frames").rglob("*.jpg")}
    msgs: list[str] = []
    report = run_demo(quick_demo, quick=True, progress=False, echo=msgs.append)
    assert report == quick_demo / "report.md" and "Report:" in msgs[-1]
    assert [m.split("]")[0] for m in msgs[:6]] == [f"[dyn3d demo {i}/6" for i in range(1, 7)]
    build = json.loads((quick_demo / "bench" / "build_report.json").read_text())
    assert build["built"] == [] and len(build["skipped"]) == 2
    for p, data in before.items():
        assert p.read_bytes() == data, p
    assert {p: p.stat().st_mtime_ns for p in (quick_demo / "bench" / "frames").rglob("*.jpg")} == frames_before
    log = json.loads((quick_demo / "demo_log.json").read_text())
    assert len(log["runs"]) >= 2 and all(r.get("finished") for r in log["runs"])


# ------------------------------------------------------------------ CLI


def test_cli_demo_registered_without_torch():
    code = ("import sys, argparse; import dyn3d.cli.demo as d; p = argparse.ArgumentParser(); "
            "d.register(p.add_subparsers()); print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "False"


def test_cli_demo_help_and_bad_steps(tmp_path, capsys):
    from dyn3d.cli import main

    with pytest.raises(SystemExit) as e:
        main(["demo", "--help"])
    assert e.value.code == 0
    assert "--quick" in capsys.readouterr().out
    with pytest.raises(ValueError, match="train_steps must be >= 1"):
        main(["demo", "--out", str(tmp_path / "d"), "--steps", "0", "--debug"])  # --debug re-raises
    with pytest.raises(ValueError, match="num_rooms must be >= 2"):
        ex.prepare_embedded_benchmark(tmp_path / "w", num_rooms=1)


# ------------------------------------------------------------------ experiment helpers


def test_table_markdown_csv_and_bad_row(tmp_path):
    t = ex.Table("T", ["model", "acc"], [["a", 12.345], ["b", None]], notes=["a note"])
    md = t.to_markdown()
    assert "| a | 12.35 |" in md and "| b | – |" in md and "a note" in md
    with pytest.raises(ValueError, match="row .* has 1 cells, expected 2"):
        ex.Table("T", ["model", "acc"], [["only"]])
    setting = ex.Setting(True, ("random",), "bench")
    p = ex.write_report(tmp_path, "t", "Title", setting, [t])
    text = p.read_text()
    assert text.index("**Setting: tiny offline model") < text.index("### T")
    assert "paper" not in text.lower().replace("not the paper's setting and not comparable to it", "")
    assert (tmp_path / "t.csv").read_text().splitlines() == ["table,model,acc", "T,a,12.345", "T,b,"]
    p = ex.write_report(tmp_path, "t2", "Title", setting, [t], paper=[ex.paper_main_table()])
    text = p.read_text()
    head, tail = text.split("## The paper's numbers")
    assert "61.2" not in head and "61.2" in tail and "not measured here" in tail
    assert "61.2" not in (tmp_path / "t2.csv").read_text()  # the CSV holds measured cells only


def test_model_arguments():
    assert ex.parse_model_arg("base=hf:/m") == ("base", "hf:/m")
    assert ex.parse_model_arg("hf:/a=b") == ("hf:/a=b", "hf:/a=b")
    models = ex.resolve_models(["r=random:3", "oracle"])
    assert list(models) == ["r", "oracle"] and models["r"].seed == 3
    with pytest.raises(ValueError, match="not KEY=VALUE"):
        ex.resolve_models(["hf:/x,adapter"])
    with pytest.raises(ValueError, match="needs the tiny VLM"):
        ex.resolve_models(["tiny"])
    with pytest.raises(ValueError, match="unknown kind"):
        ex.resolve_models(["nonsense:1"])


def test_tables_from_summaries_match_hand_counts():
    from dyn3d.eval.report import summarize

    rows = [
        {"type_name": "B1", "dimension": "kinematic", "predicted_answer": "A", "is_correct": True,
         "delta_d_bucket": 0.1, "trajectory_name": "fast"},
        {"type_name": "B7", "dimension": "spatial", "predicted_answer": "B", "is_correct": False,
         "delta_d_bucket": 0.1, "trajectory_name": "fast"},
        {"type_name": "B7", "dimension": "spatial", "predicted_answer": None, "is_correct": False,
         "delta_d_bucket": 2.0, "trajectory_name": "slow"},
        {"type_name": "B17", "dimension": "trajectory", "predicted_answer": "C", "is_correct": True,
         "delta_d_bucket": 2.0, "trajectory_name": "slow"},
    ]
    s = summarize(rows)
    main = ex.main_results_table({"m": s})
    assert main.rows == [["m", 100.0, 0.0, 100.0, 50.0, 75.0, 4]]
    acc, cnt = ex.pilot_tables({"m": s})
    assert acc.rows[0] == ["m", "All", 50.0, None, None, 50.0, None]
    assert cnt.rows[0] == ["m", "All", 2, 0, 0, 2, 0]


# ------------------------------------------------------------------ README


def _readme_python_blocks() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_readme_lists_the_demo_and_its_picture():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    for needle in ("dyn3d demo", "pip install torch==2.13.0", 'pip install -e ".[dev]"', "pytest"):
        assert needle in text
    pic = re.search(r"!\[[^\]]*\]\((docs/img/[^)]+\.png)\)", text)
    assert pic and (ROOT / pic.group(1)).is_file()
    # every `dyn3d ...` command of the Commands table is a registered command
    from dyn3d.cli import build_parser

    parser = build_parser()
    table = text.split("## Commands")[1].split("\n## ")[0]
    for cmd in re.findall(r"^\| `dyn3d ([a-z-]+(?: [a-z-]+)?)", table, flags=re.M):
        words = [w for w in cmd.split() if not w.startswith("-")]
        with pytest.raises(SystemExit) as e:
            parser.parse_args([*words, "--help"])
        assert e.value.code == 0, cmd


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_readme_python_example_runs(tmp_path):
    blocks = _readme_python_blocks()
    assert len(blocks) == 1
    code = blocks[0]
    for name in ("se3_fps", "GaussianScene", "KinematicReward", "KinematicGSPO"):
        assert name in code
    env = {**__import__("os").environ, "HF_HUB_OFFLINE": "1", "TOKENIZERS_PARALLELISM": "false"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, env=env,
                         timeout=850)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.strip().splitlines()
    assert lines[0].startswith("R_kin") and "'total_distance': 1.0" in lines[0]
    assert -0.2 - 1e-9 <= float(lines[-1]) <= 1.2 + 1e-9
