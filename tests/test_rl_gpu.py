"""CUDA: one Kinematic-GSPO step of the tiny VLM in bfloat16 (skipped without CUDA).

Part of ``benchmarks/gpu_check.sh``. The CPU tests run the same trainer in float32; this checks
that the bf16 CUDA path (model, LoRA adapter, rollouts, loss) runs and trains.
"""

from __future__ import annotations

import math

import pytest
import torch
from _rl_fixtures import digit_reward, make_rows

pytestmark = [pytest.mark.gpu,
              pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")]


def test_gspo_step_cuda_bf16(tiny_vlm_dir, tmp_path):
    from dyn3d.rl import GSPOConfig, KinematicGSPO, RLDataset

    cfg = GSPOConfig(model_name_or_path=str(tiny_vlm_dir), output_dir=str(tmp_path), dtype="bfloat16",
                     max_steps=1, max_new_tokens=8, num_prompts_per_rollout=2, num_generations=4,
                     warmup_steps=0, learning_rate=5e-2, micro_batch_size=2, save_steps=100,
                     progress_bar=False, max_pixels=None)
    trainer = KinematicGSPO(cfg, train_dataset=RLDataset(make_rows(2)), reward=digit_reward)
    model = trainer._unwrapped
    lora_b = {n: p.detach().clone() for n, p in model.named_parameters() if "lora_B" in n}
    assert lora_b
    first = next(p for n, p in model.named_parameters() if "lora_B" in n)
    assert first.device.type == "cuda"
    assert any(p.dtype == torch.bfloat16 for p in model.parameters())
    out = trainer.train()
    assert out["step"] == 1
    metrics = trainer.history[0]
    assert math.isfinite(metrics["loss"]) and math.isfinite(metrics["reward"])
    changed = [n for n, p in model.named_parameters() if n in lora_b and not torch.equal(p.detach(), lora_b[n])]
    assert changed, "no LoRA B matrix moved in the bf16 CUDA step"
