"""A trainer constructor that raises after locking its output folder releases the lock at once
(issue 13, "Atomic, exclusive state"): before, the half-built trainer, kept alive by the exception's
traceback, held the folder until a garbage collection, so the next run on it (in another process,
or this one after the first run had ended) was refused as "in use"."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from dyn3d.rl import AnswerOnlySFT, GSPOConfig, KinematicGSPO, SFTConfig, SFTDataset

TRY_LOCK = textwrap.dedent(
    """
    import sys
    from dyn3d.io.lock import FolderLockedError, exclusive_lock
    try:
        with exclusive_lock(sys.argv[1]):
            print("free")
    except FolderLockedError as err:
        print(err)
    """
)


def _another_process_says(folder) -> str:
    """What a second process gets when it tries the lock of ``folder``: "free" or the refusal."""
    res = subprocess.run([sys.executable, "-c", TRY_LOCK, str(folder)], capture_output=True, text=True,
                         timeout=60, check=True)  # fmt: skip
    return res.stdout.strip()


def _common(model_dir, out) -> dict:
    return dict(model_name_or_path=str(model_dir), output_dir=str(out), dtype="float32", max_pixels=None,
                max_steps=1, progress_bar=False, lora_target_modules=["q_proj"])  # fmt: skip


def _sft_rows() -> SFTDataset:
    return SFTDataset([{"messages": [{"role": "user", "content": "Q?"}, {"role": "assistant", "content": "A"}]}])


class _FailsAfterSuper(AnswerOnlySFT):
    """A subclass whose own constructor raises after ``super().__init__`` locked the folder."""

    def __init__(self, config, **kw):
        super().__init__(config, **kw)
        raise ValueError("subclass check failed")


def _failing_sft(model_dir, out):  # raises in the engine hook _load_dataset, after the policy loads
    AnswerOnlySFT(SFTConfig(**_common(model_dir, out)))


def _failing_gspo(model_dir, out):
    KinematicGSPO(GSPOConfig(**_common(model_dir, out), num_prompts_per_rollout=2, num_generations=2,
                             micro_batch_size=2))  # fmt: skip


def _failing_subclass(model_dir, out):
    _FailsAfterSuper(SFTConfig(**_common(model_dir, out)), train_dataset=_sft_rows())


@pytest.mark.slow
@pytest.mark.parametrize("fail,match", [
    (_failing_sft, "SFTConfig.train_file is empty"),
    (_failing_gspo, "GSPOConfig.train_file is empty"),
    (_failing_subclass, "subclass check failed"),
])
def test_a_failed_constructor_releases_the_output_folder(tiny_vlm_dir, tmp_path, fail, match):
    out = tmp_path / "run"
    with pytest.raises(ValueError, match=match) as failed:
        fail(tiny_vlm_dir, out)
    # the traceback (and with it the half-built trainer) is still alive here, and no gc.collect()
    assert failed.traceback
    assert _another_process_says(out) == "free"
    # the next trainer on the folder really takes it: a second process is now refused
    trainer = AnswerOnlySFT(SFTConfig(**_common(tiny_vlm_dir, out)), train_dataset=_sft_rows())
    refusal = _another_process_says(out)
    assert "is in use" in refusal and str(out) in refusal, refusal
    trainer._lock.close()
    assert _another_process_says(out) == "free"
