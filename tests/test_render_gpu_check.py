"""CPU-side logic of benchmarks/gpu_check.sh: syntax, environment probe and JSON assembly.

The GPU steps themselves need a CUDA machine; ``--dry-run`` runs everything else and records
them as skipped, which is what is checked here.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "gpu_check.sh"
GPU_STEPS = {"gsplat_build", "parity_tests", "render_100k_256", "render_garden", "tiny_vlm",
             "gspo_step", "bench_build", "bench_eval"}

pytestmark = pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")


def test_script_parses():
    subprocess.run(["bash", "-n", str(SCRIPT)], check=True)
    r = subprocess.run(["bash", str(SCRIPT), "--bogus"], capture_output=True, text=True)
    assert r.returncode == 2 and "--bogus" in r.stderr


@pytest.mark.slow
def test_dry_run_writes_one_json_with_gpu_steps_skipped(tmp_path):
    env = {**os.environ, "OUT": str(tmp_path / "out"), "OMP_NUM_THREADS": "1"}
    r = subprocess.run(["bash", str(SCRIPT), "--dry-run"], capture_output=True, text=True, env=env,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads((tmp_path / "out" / "gpu_check.json").read_text())
    assert doc["dry_run"] is True and doc["passed"] is False  # a dry run proves nothing on a GPU
    assert set(doc["steps"]) == GPU_STEPS
    assert all(s["status"] == "skipped" and s["reason"] for s in doc["steps"].values())
    env_ = doc["environment"]
    assert env_["python_with_torch"] and env_["torch"] and isinstance(env_["missing"], list)
    assert "cuda_available" in env_ and "nvidia_smi" in env_
    assert not list((tmp_path / "out").glob("*.tmp"))  # atomic write left no temporary
