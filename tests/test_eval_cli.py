"""``dyn3d bench eval | merge-results | eval-vsi`` and a real kill -9 in the middle of a run."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _eval_fixtures import cached_benchmark, synthetic_rows, write_rows

from dyn3d.cli import main
from dyn3d.eval import read_results

REPO = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent


def test_eval_cli_oracle(tmp_path_factory, tmp_path, capsys):
    bench = cached_benchmark(tmp_path_factory)
    rc = main(["bench", "eval", "--data", str(bench), "--out", str(tmp_path / "o"), "--model", "oracle",
               "--no-progress", "--frame-set", "flow"])
    assert rc == 0
    assert "accuracy 100.00 %" in capsys.readouterr().out
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["accuracy"] == 1.0 and s["protocol"]["frames"] == "flow" and s["protocol"]["model"] == "oracle"


@pytest.mark.slow
def test_eval_cli_option_shuffle(tmp_path_factory, tmp_path):
    bench = cached_benchmark(tmp_path_factory)
    rc = main(["bench", "eval", "--data", str(bench), "--out", str(tmp_path / "o"), "--model", "geometry",
               "--no-progress", "--option-shuffle", "4"])
    assert rc == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["total"] == 12 and s["option_shuffle"]["questions"] == 3
    # the VO answer does not depend on where the options sit
    assert s["accuracy"] == 1.0


def test_merge_results_cli(tmp_path, capsys):
    from dyn3d.eval import evaluate

    data = write_rows(tmp_path / "d", synthetic_rows(30))
    for rank in range(2):
        evaluate(data, "random", tmp_path / "o", progress=False, plots=False, rank=rank, world_size=2)
    assert not (tmp_path / "o" / "results.jsonl").exists()
    assert main(["bench", "merge-results", "--out", str(tmp_path / "o"), "--no-plots"]) == 0
    assert "merged 30 rows" in capsys.readouterr().out
    assert len(read_results(tmp_path / "o" / "results.jsonl")) == 30
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["total"] == 30


def test_eval_vsi_cli(tmp_path):
    with (tmp_path / "test.jsonl").open("w") as f:
        for i in range(8):
            f.write(json.dumps({"id": i, "dataset": "scannet", "scene_name": "s", "question_type":
                                "route_planning", "question": "Turn?", "options": ["A. left", "B. right"],
                                "ground_truth": "AB"[i % 2]}) + "\n")
    with pytest.warns(UserWarning, match="2,490"):  # 8 rows, not the paper's counts
        assert main(["bench", "eval-vsi", "--data", str(tmp_path), "--out", str(tmp_path / "o"),
                     "--model", "oracle", "--no-progress"]) == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["total"] == 8 and s["accuracy"] == 1.0


def test_model_options_are_checked(tmp_path):
    data = write_rows(tmp_path / "d", synthetic_rows(2))
    base = ["bench", "eval", "--data", str(data), "--out", str(tmp_path / "o"), "--no-progress"]
    with pytest.raises(ValueError, match="does not apply"):  # --debug re-raises the one-line error
        main(base + ["--model", "random", "--dtype", "bfloat16", "--debug"])
    with pytest.raises(ValueError, match="KEY=VALUE"):
        main(base + ["--model", "random", "--model-arg", "seed", "--debug"])
    with pytest.raises(ValueError, match="unknown kind"):
        main(base + ["--model", "gpt5", "--debug"])
    assert main(base + ["--model", "random", "--model-arg", "seed=3"]) == 0


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_kill_minus_9_loses_at_most_one_batch(tmp_path):
    data = write_rows(tmp_path / "d", synthetic_rows(400))
    out = tmp_path / "o"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))
    cmd = [sys.executable, "-m", "dyn3d", "bench", "eval", "--data", str(data), "--out", str(out),
           "--model", "py:_eval_fixtures:SlowRandom", "--model-arg", "delay=0.05",
           "--batch-size", "8", "--no-progress", "--no-plots"]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    results = out / "results.jsonl"
    deadline = time.time() + 90
    while time.time() < deadline:
        if results.is_file() and results.read_text().count("\n") >= 40:
            break
        if proc.poll() is not None:
            pytest.fail(f"eval exited early: {proc.stderr.read().decode()[-2000:]}")
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    before = read_results(results)
    assert 40 <= len(before) < 400
    assert len(before) % 8 == 0  # whole batches only: the batch in flight is the only loss
    rc = main(["bench", "eval", "--data", str(data), "--out", str(out), "--no-progress", "--no-plots",
               "--model", "py:_eval_fixtures:SlowRandom", "--model-arg", "delay=0"])
    assert rc == 0
    rows = read_results(results)
    ids = [r["id"] for r in rows]
    assert len(ids) == len(set(ids)) == 400
    assert rows[: len(before)] == before  # what was written survives untouched
