"""Worker of the 2-process RL test: ``torchrun --standalone --nproc_per_node 2 _rl_dist_worker.py MODEL OUT``.

Each rank trains 3 steps and writes ``OUT/rank<r>.json`` with a hash of its trainable parameters,
the sample ids it consumed and the logged rewards.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
torch.set_num_threads(1)
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from _rl_fixtures import digit_reward, make_rows  # noqa: E402

from dyn3d.rl import GSPOConfig, KinematicGSPO, RLDataset  # noqa: E402


def main() -> None:
    model_dir, out = sys.argv[1], Path(sys.argv[2])
    cfg = GSPOConfig(
        model_name_or_path=model_dir,
        output_dir=str(out / "run"),
        dtype="float32",
        max_steps=3,
        max_new_tokens=6,
        num_prompts_per_rollout=4,
        num_generations=2,
        warmup_steps=0,
        learning_rate=1e-2,
        micro_batch_size=2,
        beta=0.05,
        save_steps=100,
        progress_bar=False,
        max_pixels=None,
        lora_r=4,
        lora_alpha=8,
    )
    trainer = KinematicGSPO(
        cfg, train_dataset=RLDataset(make_rows(n=12, images_per_prompt=1)), reward=digit_reward
    )
    trainer.train()
    h = hashlib.sha256()
    for name, p in sorted(trainer._unwrapped.named_parameters()):
        if p.requires_grad:
            h.update(name.encode())
            h.update(p.detach().cpu().double().numpy().tobytes())
    result = {
        "rank": trainer.rank,
        "world": trainer.world,
        "param_hash": h.hexdigest(),
        "consumed": [str(x) for x in trainer.consumed],
        "rewards": [m["reward"] for m in trainer.history],
        "losses": [m["loss"] for m in trainer.history],
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / f"rank{trainer.rank}.json").write_text(json.dumps(result))


if __name__ == "__main__":
    main()
