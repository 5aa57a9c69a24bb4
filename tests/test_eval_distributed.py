"""Multi-process evaluation: two CPU ranks under torchrun (gloo, through accelerate's PartialState)
cover every question once, split and synchronised by accelerate."""

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from _eval_fixtures import cached_benchmark

from dyn3d.eval import load_questions, read_results

REPO = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_torchrun_two_ranks_tiny_vlm(tmp_path_factory, tiny_vlm_dir, tmp_path):
    bench = cached_benchmark(tmp_path_factory)
    out = tmp_path / "out"
    env = dict(os.environ, OMP_NUM_THREADS="1", HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1")
    env.pop("RANK", None)
    env.pop("WORLD_SIZE", None)
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
        "--master_addr", "127.0.0.1", "--master_port", str(_free_port()),
        "-m", "dyn3d", "bench", "eval", "--data", str(bench), "--out", str(out),
        "--model", f"hf:{tiny_vlm_dir}", "--max-pixels", str(56 * 56), "--max-new-tokens", "4",
        "--device", "cpu", "--batch-size", "4", "--no-progress", "--no-plots",
    ]
    res = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=220)
    assert res.returncode == 0, res.stderr[-3000:]
    want = sorted(str(q["id"]) for q in load_questions(bench / "questions.jsonl"))
    shards = [[r["id"] for r in read_results(out / f"shard_{i}" / "results.jsonl")] for i in range(2)]
    assert shards[0] and shards[1], "both ranks must have worked"
    assert not set(shards[0]) & set(shards[1])
    assert sorted(shards[0] + shards[1]) == want  # every question exactly once
    # accelerate's split_between_processes: contiguous blocks in question order, rank 0 the larger
    order = [str(q["id"]) for q in load_questions(bench / "questions.jsonl")]
    half = (len(order) + 1) // 2
    assert [[str(i) for i in s] for s in shards] == [order[:half], order[half:]]
    merged = [r["id"] for r in read_results(out / "results.jsonl")]
    assert merged == want
    assert (out / "summary.json").is_file()
