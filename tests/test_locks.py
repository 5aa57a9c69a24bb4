"""Exclusive output folders (issue 13, "Eval outputs"): a second run on one folder refuses at once
with one line naming the folder and the holder's PID; a stale lock of a dead PID is taken over.
Every check uses a real second process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from _eval_fixtures import synthetic_rows, write_rows

from dyn3d.io.lock import LOCK_NAME, FolderLockedError, exclusive_lock, lock_holder

HOLDER = textwrap.dedent(
    """
    import sys
    from dyn3d.io.lock import exclusive_lock
    with exclusive_lock(sys.argv[1], sys.argv[2]):
        print("locked", flush=True)
        sys.stdin.read()  # hold until the test closes our stdin
    """
)


class Holder:
    """A second process holding the lock of ``folder`` until :meth:`release`."""

    def __init__(self, folder, name=LOCK_NAME):
        self.proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder), name],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
        assert self.proc.stdout.readline().strip() == "locked"
        self.pid = self.proc.pid

    def release(self):
        self.proc.stdin.close()
        assert self.proc.wait(timeout=20) == 0


@pytest.fixture
def holder():
    made = []

    def make(folder, name=LOCK_NAME):
        made.append(Holder(folder, name))
        return made[-1]

    yield make
    for h in made:
        if h.proc.poll() is None:
            h.proc.kill()
            h.proc.wait()


def test_second_process_refuses_at_once_naming_folder_and_pid(tmp_path, holder):
    h = holder(tmp_path / "out")
    assert lock_holder(tmp_path / "out" / LOCK_NAME) == h.pid
    t0 = time.perf_counter()
    with pytest.raises(FolderLockedError) as err, exclusive_lock(tmp_path / "out"):
        pass
    assert time.perf_counter() - t0 < 1.0  # refuses, never waits
    msg = str(err.value)
    assert "\n" not in msg and str(tmp_path / "out") in msg and f"pid {h.pid}" in msg
    h.release()
    assert not (tmp_path / "out" / LOCK_NAME).exists()  # a finished run leaves no lock file
    with exclusive_lock(tmp_path / "out") as p:
        assert lock_holder(p) == os.getpid()


def test_stale_lock_of_a_killed_process_is_taken_over(tmp_path, holder):
    h = holder(tmp_path)
    os.kill(h.pid, signal.SIGKILL)
    h.proc.wait()
    assert lock_holder(tmp_path / LOCK_NAME) == h.pid  # the dead PID is still written there
    with exclusive_lock(tmp_path) as p:
        assert lock_holder(p) == os.getpid()
    (tmp_path / LOCK_NAME).write_text("999999999\n")  # a lock file naming a PID that never ran
    with exclusive_lock(tmp_path) as p:
        assert lock_holder(p) == os.getpid()


def test_reentrant_in_one_process(tmp_path):
    with exclusive_lock(tmp_path), exclusive_lock(tmp_path):
        assert lock_holder(tmp_path / LOCK_NAME) == os.getpid()
    assert not (tmp_path / LOCK_NAME).exists()


def test_two_evals_on_one_out(tmp_path, holder):
    from dyn3d.eval import evaluate

    data = write_rows(tmp_path / "d", synthetic_rows(5))
    h = holder(tmp_path / "o")
    with pytest.raises(ValueError, match=rf"{tmp_path / 'o'} is in use .*pid {h.pid}"):
        evaluate(data, "random", tmp_path / "o", progress=False, plots=False)
    assert not (tmp_path / "o" / "results.jsonl").exists()
    # the command line: one line, exit 2, before any work
    cmd = [sys.executable, "-m", "dyn3d", "bench", "eval", "--data", str(data), "--out", str(tmp_path / "o"),
           "--model", "random", "--no-progress", "--no-plots"]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dyn3d bench eval: error:") and f"pid {h.pid}" in lines[0]
    h.release()
    s = evaluate(data, "random", tmp_path / "o", progress=False, plots=False)
    assert s["total"] == 5


def test_build_shards_lock_separately(tmp_path, holder):
    from dyn3d.bench.build import build, build_lock_name

    h = holder(tmp_path / "out", build_lock_name((0, 2)))
    with pytest.raises(ValueError, match=rf"in use .*pid {h.pid}"):
        build([], tmp_path / "out", shard=(0, 2), progress=False)
    # another shard of the same build is not blocked (no scenes: nothing to do)
    assert build([], tmp_path / "out", shard=(1, 2), progress=False).built == []
    h2 = holder(tmp_path / "whole")
    cmd = [sys.executable, "-m", "dyn3d", "bench", "build", "--synthetic", "1", "--out", str(tmp_path / "whole")]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and f"pid {h2.pid}" in res.stderr and res.stderr.count("\n") == 1
    assert not (tmp_path / "whole" / "rooms").exists()  # refused before making any room


@pytest.mark.slow
def test_trainer_output_dir_is_locked(tiny_vlm_dir, tmp_path, holder):
    from dyn3d.rl import SFTConfig, SFTDataset
    from dyn3d.rl.sft import AnswerOnlySFT

    h = holder(tmp_path / "run")
    cfg = SFTConfig(model_name_or_path=str(tiny_vlm_dir), output_dir=str(tmp_path / "run"), dtype="float32",
                    max_pixels=None, max_steps=1, progress_bar=False, lora_target_modules=["q_proj"])  # fmt: skip
    with pytest.raises(ValueError, match=rf"run is in use .*pid {h.pid}"):
        AnswerOnlySFT(cfg, train_dataset=SFTDataset(
            [{"messages": [{"role": "user", "content": "Q?"}, {"role": "assistant", "content": "A"}]}]))
    assert not (tmp_path / "run" / "logs").exists()  # refused before touching the logs


def test_eval_vsi_refuses_a_locked_out(tmp_path, holder, capsys):
    from dyn3d.cli import main

    h = holder(tmp_path / "vsi")
    rc = main(["bench", "eval-vsi", "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "vsi"),
               "--model", "random", "--no-progress"])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0 and f"pid {h.pid}" in err
