"""Atomic, verified checkpoints: a manifest (sizes, SHA-256, world size) written last, a partial or
truncated checkpoint reported by name, ``resume_from="latest"`` falling back to the newest complete
one (issue 13, "Atomic, exclusive state: Checkpoints")."""

from __future__ import annotations

import json
import warnings

import pytest
from _rl_fixtures import make_rows

from dyn3d.rl import AnswerOnlySFT, SFTConfig, SFTDataset
from dyn3d.rl.checkpoint import (
    MANIFEST,
    CheckpointError,
    commit_checkpoint,
    find_latest_checkpoint,
    staging_dir,
    verify_checkpoint,
    write_manifest,
)

pytestmark = pytest.mark.usefixtures("one_thread")


def _fake_ckpt(root, step, world=1):
    s = staging_dir(root, step)
    s.mkdir(parents=True)
    (s / "trainer_state.json").write_text(json.dumps({"step": step, "world_size": world}))
    (s / "adapter").mkdir()
    (s / "adapter" / "adapter_model.safetensors").write_bytes(b"w" * 100)
    for r in range(world):
        (s / f"rng_state_{r}.pt").write_bytes(b"r" * 50)
    write_manifest(s, step=step, world_size=world)
    return commit_checkpoint(s, root / f"checkpoint-{step}")


def test_manifest_lists_every_file_with_size_and_hash(tmp_path):
    ck = _fake_ckpt(tmp_path, 1, world=2)
    m = json.loads((ck / MANIFEST).read_text())
    assert m["world_size"] == 2 and m["step"] == 1
    assert sorted(m["files"]) == ["adapter/adapter_model.safetensors", "rng_state_0.pt",
                                  "rng_state_1.pt", "trainer_state.json"]  # fmt: skip
    assert m["files"]["rng_state_1.pt"]["size"] == 50
    assert verify_checkpoint(ck, 2)["step"] == 1


def test_truncated_missing_and_unmanifested_checkpoints_are_named(tmp_path):
    ck = _fake_ckpt(tmp_path, 1)
    (ck / "rng_state_0.pt").write_bytes(b"r" * 10)  # truncated by a crash
    with pytest.raises(CheckpointError, match=r"checkpoint-1.*rng_state_0\.pt is 10 bytes.*says 50"):
        verify_checkpoint(ck)
    ck2 = _fake_ckpt(tmp_path, 2)
    (ck2 / "adapter" / "adapter_model.safetensors").unlink()
    with pytest.raises(CheckpointError, match=r"checkpoint-2.*adapter/adapter_model\.safetensors is missing"):
        verify_checkpoint(ck2)
    ck3 = _fake_ckpt(tmp_path, 3)
    (ck3 / "adapter" / "adapter_model.safetensors").write_bytes(b"x" * 100)  # same size, other bytes
    with pytest.raises(CheckpointError, match=r"checkpoint-3.*SHA-256"):
        verify_checkpoint(ck3)
    # the failure of the issue: trainer_state.json is there, the RNG file never got written
    legacy = tmp_path / "checkpoint-4"
    legacy.mkdir()
    (legacy / "trainer_state.json").write_text('{"step": 4}')
    with pytest.raises(CheckpointError, match=rf"checkpoint-4.*no {MANIFEST}"):
        verify_checkpoint(legacy)
    with pytest.raises(CheckpointError, match="written by 1 processes, resuming with 2"):
        verify_checkpoint(_fake_ckpt(tmp_path, 5), 2)


def test_latest_falls_back_to_newest_complete_and_warns_by_name(tmp_path):
    _fake_ckpt(tmp_path, 1)
    _fake_ckpt(tmp_path, 2)
    (tmp_path / "checkpoint-2" / "rng_state_0.pt").write_bytes(b"")
    with pytest.warns(UserWarning, match=r"skipping checkpoint-2: .*rng_state_0\.pt is 0 bytes"):
        assert find_latest_checkpoint(tmp_path).name == "checkpoint-1"
    (tmp_path / "checkpoint-1" / MANIFEST).unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(CheckpointError, match="no complete checkpoint"):
            find_latest_checkpoint(tmp_path)
    assert find_latest_checkpoint(tmp_path / "nothing") is None


def _sft(model_dir, out, **kw):
    cfg = dict(model_name_or_path=str(model_dir), output_dir=str(out), dtype="float32", max_pixels=None,
               learning_rate=1e-2, gradient_accumulation_steps=1, eval_fraction=0.0, max_steps=3,
               warmup_ratio=0.0, progress_bar=False, save_steps=1, lora_target_modules=["q_proj"])  # fmt: skip
    cfg.update(kw)
    rows = [
        {"messages": [{"role": "user", "content": r["prompt"]}, {"role": "assistant", "content": "A"}],
         "images": r["images"]}
        for r in make_rows(4, images_per_prompt=1)
    ]  # fmt: skip
    return AnswerOnlySFT(SFTConfig(**cfg), train_dataset=SFTDataset(rows))


@pytest.mark.slow
def test_trainer_checkpoints_verify_and_resume_skips_a_truncated_one(tiny_vlm_dir, tmp_path):
    out = tmp_path / "run"
    _sft(tiny_vlm_dir, out).train()
    for step in (1, 2, 3):
        verify_checkpoint(out / f"checkpoint-{step}", 1)  # every save is complete and listed
    assert not list(out.glob(".checkpoint-*"))
    rng = out / "checkpoint-3" / "rng_state_0.pt"
    rng.write_bytes(rng.read_bytes()[:7])
    with pytest.raises(ValueError, match=r"checkpoint-3.*rng_state_0\.pt is 7 bytes"):
        _sft(tiny_vlm_dir, out, resume_from=str(out / "checkpoint-3"))
    with pytest.warns(UserWarning, match=r"skipping checkpoint-3"):
        resumed = _sft(tiny_vlm_dir, out, resume_from="latest")
    assert resumed.resume_dir.name == "checkpoint-2" and resumed.step == 2


@pytest.mark.slow
def test_crash_before_the_rng_file_leaves_no_checkpoint(tiny_vlm_dir, tmp_path, monkeypatch):
    """The issue's divergent resume: trainer_state.json written, then a crash before rng_state."""
    import dyn3d.rl.engine as engine

    out = tmp_path / "run"
    trainer = _sft(tiny_vlm_dir, out, max_steps=2)
    real = engine.rng_state
    calls = []

    def crash_on_second_save():
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt("killed mid-save")
        return real()

    monkeypatch.setattr(engine, "rng_state", crash_on_second_save)
    with pytest.raises(KeyboardInterrupt):
        trainer.train()
    assert (out / "checkpoint-1").is_dir() and not (out / "checkpoint-2").exists()
    assert (out / ".checkpoint-2.partial" / "trainer_state.json").is_file()  # written, never committed
    monkeypatch.setattr(engine, "rng_state", real)
    del trainer
    assert find_latest_checkpoint(out).name == "checkpoint-1"
