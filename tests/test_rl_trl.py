"""Optional oracle (skipped without trl 1.20): dyn3d's reward trains through TRL's GRPOTrainer."""

from __future__ import annotations

import json

import pytest
from _rl_fixtures import MOTION, make_rows


@pytest.mark.slow
def test_trl_grpo_gspo_with_dyn3d_reward(tiny_vlm_dir, tmp_path, one_thread):
    trl = pytest.importorskip("trl", reason="optional oracle: pip install 'trl==1.20.*'")
    if not trl.__version__.startswith("1.20"):
        pytest.skip(f"pinned to trl 1.20, found {trl.__version__}")
    from datasets import Dataset
    from peft import LoraConfig
    from trl import GRPOConfig, GRPOTrainer

    from dyn3d.models.loading import load_vlm
    from dyn3d.rl import as_trl_reward

    model, processor = load_vlm(tiny_vlm_dir)
    rows = make_rows(4, images_per_prompt=2)
    ds = Dataset.from_list(
        [{"prompt": [{"role": "user", "content": r["prompt"].replace("<image>", "")}], "images": r["images"],
          "answer": json.dumps({"ground_truth_answer": "B", "motion_truth": MOTION})} for r in rows]
    )  # fmt: skip
    seen = []
    reward = as_trl_reward()

    def spy(prompts, completions, completion_ids, **kw):
        out = reward(prompts=prompts, completions=completions, completion_ids=completion_ids, **kw)
        seen.extend(out)
        return out

    args = GRPOConfig(output_dir=str(tmp_path), use_cpu=True, bf16=False, report_to="none",
                      per_device_train_batch_size=4, num_generations=4, max_completion_length=6, max_steps=1,
                      importance_sampling_level="sequence", loss_type="grpo", beta=0.0, epsilon=3e-4,
                      epsilon_high=4e-4, gradient_checkpointing=False, save_strategy="no", disable_tqdm=True)  # fmt: skip
    trainer = GRPOTrainer(model=model, processing_class=processor, reward_funcs=[spy], args=args, train_dataset=ds,
                          peft_config=LoraConfig(r=4, lora_alpha=8, target_modules=["q_proj", "v_proj"]))  # fmt: skip
    trainer.train()
    assert len(seen) == 4 and all(-0.2 - 1e-9 <= r <= 1.2 + 1e-9 for r in seen)
