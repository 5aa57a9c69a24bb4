"""Two processes under DDP and under FSDP2, launched with ``accelerate launch --config_file``.

Each test runs this file as the training script (``__main__`` below) twice:

1. **first launch**: an uninterrupted GSPO run and an uninterrupted SFT run (2 optimiser steps
   each, a checkpoint after every step), then an SFT run that stops after step 1 (``on_step``
   returns False: the checkpoint is written and the process exits normally) and a GSPO run whose
   rank 0 is SIGKILLed right after checkpoint 1 is committed (the launcher then tears the other
   rank down: a real crash, no clean-up code runs);
2. **second launch**: both cut runs resume from ``resume_from="latest"`` (the sharded checkpoint
   under FSDP) and finish step 2.

The test then checks that the resumed runs' ``logs/metrics.jsonl`` rows equal the uninterrupted
runs' exactly (every logged value but wall-clock times), that the adapter the distributed run saved
is the one the ranks trained (their gathered logits), and that it merges (``merge_adapter``) into a
checkpoint that ``from_pretrained`` loads in one process with the same logits.

The GPU variants run the same with the GPU accelerate configs; they skip only where CUDA (two
devices for two processes: NCCL refuses two ranks on one GPU) is absent.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch

HERE = Path(__file__).resolve().parent
CONFIGS = HERE.parent / "examples" / "configs" / "accelerate"
#: logged values that are wall-clock measurements, not results
TIMING_PREFIX = "time/"


# ---------------------------------------------------------------------------------------- worker


def _gspo_cfg(model_dir: str, out: Path, **kw: Any) -> Any:
    from dyn3d.rl import GSPOConfig

    base: dict[str, Any] = dict(
        model_name_or_path=model_dir,
        output_dir=str(out),
        dtype="float32",
        max_steps=2,
        max_new_tokens=6,
        num_prompts_per_rollout=2,  # one prompt per rank
        num_generations=2,
        warmup_steps=0,
        learning_rate=1e-2,
        micro_batch_size=2,
        beta=0.05,  # the reference pass (adapter disabled) runs under the wrapper too
        save_steps=1,
        progress_bar=False,
        max_pixels=None,
        lora_r=4,
        lora_alpha=8,
    )
    base.update(kw)
    return GSPOConfig(**base)


def _sft_cfg(model_dir: str, out: Path, **kw: Any) -> Any:
    from dyn3d.rl import SFTConfig

    base: dict[str, Any] = dict(
        model_name_or_path=model_dir,
        output_dir=str(out),
        dtype="float32",
        max_pixels=None,
        learning_rate=1e-2,
        per_device_batch_size=1,
        gradient_accumulation_steps=1,
        eval_fraction=0.0,
        max_steps=2,
        warmup_ratio=0.0,
        save_steps=1,
        logging_steps=1,  # both steps in metrics.jsonl, so both are compared
        progress_bar=False,
        lora_r=4,
        lora_alpha=8,
    )
    base.update(kw)
    return SFTConfig(**base)


def _rl_rows() -> Any:
    from _rl_fixtures import make_rows

    from dyn3d.rl import RLDataset

    return RLDataset(make_rows(n=4, images_per_prompt=1))


def _sft_rows() -> Any:
    from _rl_fixtures import make_rows

    from dyn3d.rl import SFTDataset

    rows = make_rows(4, images_per_prompt=1)
    return SFTDataset(
        [
            {
                "messages": [
                    {"role": "user", "content": r["prompt"]},
                    {"role": "assistant", "content": "ABCD"[i % 4]},
                ],
                "images": r["images"],
            }
            for i, r in enumerate(rows)
        ]
    )


def _probe_inputs(trainer: Any) -> dict[str, torch.Tensor]:
    """A fixed prompt with one image, encoded as the trainers encode theirs."""
    from _rl_fixtures import make_rows

    from dyn3d.rl.collate import encode_prompt

    row = make_rows(1, images_per_prompt=1, seed=7)[0]
    msgs = trainer.policy.build_messages(row["images"], row["prompt"], where="probe")
    enc = encode_prompt(trainer.processor, msgs, row["images"])
    return {k: v for k, v in enc.items() if isinstance(v, torch.Tensor)}  # drops "_text"


def _probe_logits(trainer: Any, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
    """Logits of the wrapped (DDP / FSDP) model on ``inputs``; every rank must call it."""
    dev = trainer.accelerator.device
    trainer.model.eval()
    with torch.no_grad():
        out = trainer.model(**{k: v.to(dev) for k, v in inputs.items()})
    return out.logits.float().cpu()


class _KillAfterSave:
    """``on_save`` callback: SIGKILL this process once checkpoint ``step`` is committed."""

    def __init__(self, step: int) -> None:
        self.step = step

    def on_save(self, trainer: Any, path: Path) -> None:
        if trainer.step == self.step and trainer.rank == 0:
            sys.stdout.flush()
            os.kill(os.getpid(), signal.SIGKILL)


def _worker(phase: str, model_dir: str, out: Path) -> None:
    from dyn3d.rl import AnswerOnlySFT, KinematicGSPO

    torch.set_num_threads(1)
    from _rl_fixtures import digit_reward

    if phase == "first":
        full = KinematicGSPO(
            _gspo_cfg(model_dir, out / "gspo_full"), train_dataset=_rl_rows(), reward=digit_reward
        )
        full.train()
        logits = _probe_logits(full, _probe_inputs(full))
        if full.rank == 0:
            from torch.distributed.tensor import DTensor

            (out / "runtime.json").write_text(
                json.dumps(
                    {
                        "distributed_type": str(full.accelerator.distributed_type).split(".")[-1],
                        "is_fsdp2": bool(getattr(full.accelerator, "is_fsdp2", False)),
                        "fsdp_module": full._fsdp2,
                        "sharded_params": sum(
                            isinstance(p, DTensor) for p in full.model.parameters()
                        ),
                        "world": full.world,
                    }
                )
            )
            torch.save(
                {"logits": logits, "world": full.world, "inputs": _probe_inputs(full)},
                out / "probe.pt",
            )
        del full
        AnswerOnlySFT(_sft_cfg(model_dir, out / "sft_full"), train_dataset=_sft_rows()).train()
        # stop after step 1: the trainer writes checkpoint-1 and returns
        AnswerOnlySFT(_sft_cfg(model_dir, out / "sft_cut"), train_dataset=_sft_rows()).train(
            on_step=lambda step, metrics: step < 1
        )
        KinematicGSPO(
            _gspo_cfg(model_dir, out / "gspo_cut"),
            train_dataset=_rl_rows(),
            reward=digit_reward,
            callbacks=[_KillAfterSave(1)],
        ).train()
        raise SystemExit("unreachable: rank 0 is killed after checkpoint-1")
    if phase == "resume":
        AnswerOnlySFT(
            _sft_cfg(model_dir, out / "sft_cut", resume_from="latest"), train_dataset=_sft_rows()
        ).train()
        KinematicGSPO(
            _gspo_cfg(model_dir, out / "gspo_cut", resume_from="latest"),
            train_dataset=_rl_rows(),
            reward=digit_reward,
        ).train()
        return
    raise SystemExit(f"unknown phase {phase!r}")


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    _worker(sys.argv[1], sys.argv[2], Path(sys.argv[3]))
    sys.exit(0)


# ---------------------------------------------------------------------------------------- tests

_two_gpus = [
    pytest.mark.gpu,
    pytest.mark.skipif(
        torch.cuda.device_count() < 2,
        reason="needs 2 CUDA devices (NCCL refuses two ranks on one GPU)",
    ),
]
VARIANTS = [
    pytest.param("cpu_two_processes.yaml", (), "MULTI_CPU", id="ddp-cpu"),
    pytest.param("cpu_fsdp2.yaml", (), "FSDP", id="fsdp2-cpu"),
    pytest.param("two_gpus.yaml", (), "MULTI_GPU", id="ddp-gpu", marks=_two_gpus),
    pytest.param(
        "multinode_fsdp.yaml",
        ("--num_machines", "1", "--num_processes", "2", "--rdzv_backend", "static"),
        "FSDP",
        id="fsdp2-gpu",
        marks=_two_gpus,
    ),
]


def _free_port() -> int:
    # the configs' static rendezvous would otherwise take the default port 29500, which any
    # other job on the machine may hold
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _launch(config: str, extra: tuple[str, ...], phase: str, model_dir: Path, out: Path):
    cmd = [sys.executable, "-m", "accelerate.commands.launch", "--config_file",
           str(CONFIGS / config), *extra, "--main_process_port", str(_free_port()),
           str(Path(__file__).resolve()), phase, str(model_dir), str(out)]  # fmt: skip
    env = dict(os.environ, OMP_NUM_THREADS="1", HF_HUB_OFFLINE="1", TOKENIZERS_PARALLELISM="false")
    return subprocess.run(cmd, capture_output=True, text=True, timeout=400, env=env)


def _metrics(run: Path) -> list[dict[str, Any]]:
    from dyn3d.rl.tracking import read_metrics

    rows = read_metrics(run / "logs" / "metrics.jsonl")
    return [{k: v for k, v in r.items() if not k.startswith(TIMING_PREFIX)} for r in rows]


def _tensors(adapter_dir: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    return load_file(str(adapter_dir / "adapter_model.safetensors"))


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize(("config", "extra", "dist_type"), VARIANTS)
def test_two_processes_kill_resume_merge(config, extra, dist_type, tiny_vlm_dir, tmp_path):
    first = _launch(config, extra, "first", tiny_vlm_dir, tmp_path)
    log = first.stdout[-3000:] + first.stderr[-6000:]
    # the GSPO run's rank 0 SIGKILLed itself after checkpoint-1: the launch fails with that signal
    assert first.returncode != 0 and "SIGKILL" in first.stderr, log
    runtime = json.loads((tmp_path / "runtime.json").read_text())
    assert runtime["world"] == 2 and runtime["distributed_type"] == dist_type, runtime
    if dist_type == "FSDP":
        # really sharded (accelerate alone falls back to DDP on CPU)
        assert runtime["is_fsdp2"] and runtime["sharded_params"] > 0, runtime
    cut = tmp_path / "gspo_cut"
    assert sorted(p.name for p in cut.glob("checkpoint-*")) == ["checkpoint-1"]
    assert len(_metrics(cut)) == 1
    ckpt = cut / "checkpoint-1"
    manifest = json.loads((ckpt / "manifest.json").read_text())
    assert manifest["world_size"] == 2
    opt_files = sorted(p.name for p in ckpt.glob("optimizer*.pt"))
    sharded = dist_type == "FSDP"
    assert opt_files == (["optimizer_0.pt", "optimizer_1.pt"] if sharded else ["optimizer.pt"])

    second = _launch(config, extra, "resume", tiny_vlm_dir, tmp_path)
    assert second.returncode == 0, second.stdout[-3000:] + second.stderr[-6000:]

    # the resumed runs log exactly what the uninterrupted ones did (wall-clock times aside)
    for kind, keys in (("sft", ("loss", "grad_norm", "lr")), ("gspo", ("loss", "reward", "grad_norm", "kl"))):  # fmt: skip
        full, resumed = _metrics(tmp_path / f"{kind}_full"), _metrics(tmp_path / f"{kind}_cut")
        assert [r["step"] for r in full] == [1, 2], (kind, full)
        assert all(k in r for r in full for k in keys), (kind, full)
        assert resumed == full, kind
        a, b = (
            _tensors(tmp_path / f"{kind}_full" / "adapter"),
            _tensors(tmp_path / f"{kind}_cut" / "adapter"),
        )
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), kind  # fmt: skip
    # step 2 moved the adapter, so equal adapters are not equal by being untouched
    a1 = _tensors(tmp_path / "gspo_full" / "checkpoint-1" / "adapter")
    a2 = _tensors(tmp_path / "gspo_full" / "adapter")
    assert any(not torch.equal(a1[k], a2[k]) for k in a1)

    # the saved adapter is what the ranks trained, and merges into a one-process checkpoint
    from dyn3d.models.loading import load_vlm
    from dyn3d.rl import merge_adapter

    probe = torch.load(tmp_path / "probe.pt", weights_only=True)
    model, _ = load_vlm(tiny_vlm_dir, dtype="float32", device="cpu",
                        adapter_path=tmp_path / "gspo_full" / "adapter")  # fmt: skip
    with torch.no_grad():
        unmerged = model(**probe["inputs"]).logits.float()
    # the same weights and the same ops as the ranks' forward (gathered shards under FSDP)
    torch.testing.assert_close(unmerged, probe["logits"], rtol=0, atol=1e-6)
    merged_dir = merge_adapter(tiny_vlm_dir, tmp_path / "gspo_full" / "adapter",
                               tmp_path / "merged", dtype="float32")  # fmt: skip
    merged, _ = load_vlm(merged_dir, dtype="float32", device="cpu")
    assert not any("lora" in n for n, _ in merged.named_parameters())
    with torch.no_grad():
        logits = merged(**probe["inputs"]).logits.float()
    # (W + s·BA)x is not bit-identical to Wx + s·B(Ax) in float32
    torch.testing.assert_close(logits, probe["logits"], rtol=1e-5, atol=1e-5)
    base, _ = load_vlm(tiny_vlm_dir, dtype="float32", device="cpu")
    with torch.no_grad():
        before = base(**probe["inputs"]).logits.float()
    assert (before - probe["logits"]).abs().max() > 1e-3  # the adapter changes the logits

    # the 2-process checkpoint refuses a 1-process resume (data split and RNG streams differ)
    from _rl_fixtures import digit_reward

    from dyn3d.rl import KinematicGSPO
    from dyn3d.rl.checkpoint import CheckpointError

    with pytest.raises(CheckpointError, match="written by 2 processes, resuming with 1"):
        KinematicGSPO(_gspo_cfg(str(tiny_vlm_dir), tmp_path / "one", resume_from=str(ckpt)),
                      train_dataset=_rl_rows(), reward=digit_reward)  # fmt: skip
