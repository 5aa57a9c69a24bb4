"""Kinematic-GSPO learns: a toy reward rises, and the test fails when the update is broken.

The toy (issue 20 §1): the share of digit characters in the response, on a random-init tiny VLM; 64
rows with one flat grey image; 8 prompts × 4 responses of 8 tokens per step; full fine-tuning;
constant lr 1e-3; β = 0; one optimiser step per rollout; 40 steps. With these inputs dyn3d's reward
rose +0.20 to +0.24 (seeds 1, 2) and TRL 1.20's GRPOTrainer in GSPO mode rose +0.18 to +0.22
(``benchmarks/bench_rl.py --learning``). Each broken variant (advantages negated, the response mask
inverted, log-probabilities misaligned with their responses) rose by at most +0.0 there, so the
thresholds (≥ 0.15 intact, < 0.05 broken) sit well inside both sides.
"""

from __future__ import annotations

import statistics

import pytest
import torch
from _rl_fixtures import digit_reward, make_rows
from PIL import Image

from dyn3d.rl import GSPOConfig, KinematicGSPO, RLDataset
from dyn3d.rl.gspo import gspo_loss

pytestmark = pytest.mark.usefixtures("one_thread")


def _toy_rows() -> list[dict]:
    rows = make_rows(64, images_per_prompt=1, size=56, seed=0)
    for r in rows:
        r["images"] = [Image.new("RGB", (56, 56), (128, 128, 128))]
    return rows


def _config(model, out, **kw) -> GSPOConfig:
    base = dict(
        model_name_or_path=str(model), output_dir=str(out), dtype="float32", use_lora=False,
        lora_exclude_regex=r"(?!)", num_prompts_per_rollout=8, num_generations=4, max_new_tokens=8,
        max_steps=40, learning_rate=1e-3, lr_scheduler="constant", warmup_steps=0, beta=0.0,
        micro_batch_size=32, seed=1, progress_bar=False, log_with=[], save_steps=1000,
    )
    base.update(kw)
    return GSPOConfig(**base)


def _broken(kind: str):
    def loss(logps, old, adv, mask, **kw):
        if kind == "advantage_sign":
            adv = -adv
        elif kind == "response_mask":
            mask = ~mask
        elif kind == "logps":
            logps = logps.roll(1, dims=0)  # each response trained on another one's log-probs
        return gspo_loss(logps, old, adv, mask, **kw)

    return loss


def _rise(history: list[dict]) -> float:
    r = [h["reward"] for h in history]
    k = max(1, len(r) // 5)
    return statistics.fmean(r[-k:]) - statistics.fmean(r[:k])


@pytest.mark.slow
@pytest.mark.parametrize("broken", [None, "advantage_sign", "response_mask", "logps"])
def test_toy_reward_rises_only_when_the_update_is_intact(tiny_vlm_dir, tmp_path, broken):
    trainer = KinematicGSPO(
        _config(tiny_vlm_dir, tmp_path / "run"),
        train_dataset=RLDataset(_toy_rows()),
        reward=digit_reward,
        loss=None if broken is None else _broken(broken),
    )
    trainer.train()
    rise = _rise(trainer.history)
    if broken is None:
        assert rise >= 0.15, f"the toy reward rose only {rise:+.3f} in 40 steps"
    else:
        assert rise < 0.05, f"with a broken {broken} the toy reward still rose {rise:+.3f}"


def test_ratio_is_exactly_one_at_the_first_update_of_every_rollout(tiny_vlm_dir, tmp_path):
    seen: list[tuple[bool, float, float]] = []

    def spy(logps, old, adv, mask, **kw):
        loss, met = gspo_loss(logps, old, adv, mask, **kw)
        seen.append((old is None, float(met["ratio_min"]), float(met["ratio_max"])))
        return loss, met

    # one mini-batch per rollout: the old log-probs are the detached current ones, ratio 1 exactly
    cfg = _config(tiny_vlm_dir, tmp_path / "one", num_prompts_per_rollout=2, max_steps=3, micro_batch_size=4)
    tr = KinematicGSPO(cfg, train_dataset=RLDataset(_toy_rows()[:8]), reward=digit_reward, loss=spy)
    tr.train()
    assert len(seen) == 3 * 2  # 3 steps × 2 micro-batches of 4
    assert all(none and lo == 1.0 and hi == 1.0 for none, lo, hi in seen)
    assert all(h["ratio_min"] == 1.0 == h["ratio_max"] for h in tr.history)

    # two mini-batches: old log-probs are precomputed; the first step of each rollout still has ratio
    # 1 exactly, the second (after an update) does not
    seen.clear()
    cfg = _config(tiny_vlm_dir, tmp_path / "two", num_prompts_per_rollout=2, max_steps=4, micro_batch_size=4,
                  mini_batches_per_rollout=2)
    tr = KinematicGSPO(cfg, train_dataset=RLDataset(_toy_rows()[:8]), reward=digit_reward, loss=spy)
    tr.train()
    firsts = [h for i, h in enumerate(tr.history) if i % 2 == 0]
    assert all(h["ratio_min"] == 1.0 == h["ratio_max"] for h in firsts)
    assert any(h["ratio_min"] != 1.0 or h["ratio_max"] != 1.0 for i, h in enumerate(tr.history) if i % 2)
    assert torch.is_grad_enabled()
