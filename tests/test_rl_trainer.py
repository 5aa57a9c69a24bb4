"""KinematicGSPO on the tiny offline Qwen2.5-VL: end to end, learning, resume, 2 processes."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from _rl_fixtures import digit_reward, make_rows

from dyn3d.rl import GSPOConfig, KinematicGSPO, RLDataset
from dyn3d.rl.sampler import HFGenerateSampler, RolloutRequest, Sampler
from dyn3d.rl.tracking import read_metrics

HERE = Path(__file__).resolve().parent


pytestmark = pytest.mark.usefixtures("one_thread")


def _cfg(model_dir, out, **kw) -> GSPOConfig:
    base = dict(
        model_name_or_path=str(model_dir),
        output_dir=str(out),
        dtype="float32",
        max_steps=2,
        max_new_tokens=8,
        num_prompts_per_rollout=2,
        num_generations=4,
        warmup_steps=0,
        learning_rate=1e-2,
        micro_batch_size=2,
        save_steps=100,
        progress_bar=False,
        max_pixels=None,
    )
    base.update(kw)
    return GSPOConfig(**base)


def _snapshot(model):
    return {n: p.detach().clone() for n, p in model.named_parameters()}


def test_two_steps_lora_clip_path_and_frozen_vision(tiny_vlm_dir, tmp_path):
    """rl.md §10: 2 RL steps, 2 images per prompt, G = 4, 2 mini-batches per rollout."""
    cfg = _cfg(tiny_vlm_dir, tmp_path, mini_batches_per_rollout=2, learning_rate=5e-2, beta=0.05)
    trainer = KinematicGSPO(cfg, train_dataset=RLDataset(make_rows(4)), reward=digit_reward)
    before = _snapshot(trainer._unwrapped)
    out = trainer.train()
    assert out["step"] == 2 and len(trainer.history) == 2
    after = _snapshot(trainer._unwrapped)
    trainable = {n for n, p in trainer._unwrapped.named_parameters() if p.requires_grad}
    assert trainable and all("lora_" in n for n in trainable)
    assert not any("visual" in n for n in trainable), "vision tower must stay frozen"
    for n in before:
        changed = not torch.equal(before[n], after[n])
        if n in trainable and "lora_B" in n:
            assert changed, n  # B starts at 0 and gets the policy gradient
        if n not in trainable:
            assert not changed, n
    first, second = trainer.history
    # mini-batch 1 is on-policy (old = current): ratio exactly 1; mini-batch 2 is off-policy
    assert first["ratio_mean"] == 1.0 and first["clip_ratio/region_mean"] == 0.0
    assert second["ratio_mean"] != 1.0
    assert first["kl"] == 0.0  # LoRA B = 0 at step 0: pi = pi_ref
    for key in (
        "reward",
        "reward_std",
        "frac_reward_zero_std",
        "completions/mean_length",
        "lr",
        "loss",
        "entropy",
    ):
        assert key in first, key
    ckpt = tmp_path / "checkpoint-2"
    for name in ("adapter/adapter_model.safetensors", "adapter/adapter_config.json", "optimizer.pt",
                 "scheduler.pt", "rng_state_0.pt", "trainer_state.json"):  # fmt: skip
        assert (ckpt / name).is_file(), name
    assert (tmp_path / "adapter" / "adapter_model.safetensors").is_file()
    logged = read_metrics(tmp_path / "logs" / "metrics.jsonl")
    assert [r["step"] for r in logged] == [1, 2]
    assert (tmp_path / "logs" / "metrics.png").stat().st_size > 1000


def test_default_reward_logs_every_term(tiny_vlm_dir, tmp_path):
    cfg = _cfg(tiny_vlm_dir, tmp_path, max_steps=1, beta=0.0)
    trainer = KinematicGSPO(cfg, train_dataset=RLDataset(make_rows(2)))
    trainer.train()
    m = trainer.history[0]
    for key in ("answer", "format", "kinematic"):
        assert f"rewards/{key}/mean" in m, key
    # a random model writes nothing parsable: R = 0 + 0.1*(-1) + 0.1*(-1); no field was scored
    assert m["reward"] == pytest.approx(-0.2)
    assert "rewards/kinematic_total_distance/mean" not in m
    rollouts = (tmp_path / "logs" / "rollouts.jsonl").read_text().splitlines()
    assert len(rollouts) == 2 * 4


class FixedSampler:
    """A user sampler: always answers the same token ids (here: the text '<answer>B</answer>')."""

    def __init__(self, ids):
        self.ids = ids
        self.requests: list[RolloutRequest] = []

    def __call__(self, model, processor, request):
        self.requests.append(request)
        n = len(request.prompts) * request.num_generations
        return [list(self.ids) if i % 2 else list(self.ids[:3]) for i in range(n)]


def test_user_sampler_and_reward_term(tiny_vlm_dir, tmp_path):
    from dyn3d.models.loading import load_vlm

    model, processor = load_vlm(tiny_vlm_dir)
    ids = processor.tokenizer("<answer>B</answer>", add_special_tokens=False)["input_ids"]
    sampler = FixedSampler(ids)
    assert isinstance(sampler, Sampler)
    seen = []

    def reward(texts, batch):
        seen.append((list(texts), list(batch["sample_id"])))
        return torch.tensor([float(t == "<answer>B</answer>") for t in texts])

    cfg = _cfg(tiny_vlm_dir, tmp_path, max_steps=1, beta=0.0)
    trainer = KinematicGSPO(cfg, model=model, processor=processor, train_dataset=RLDataset(make_rows(2)),
                            reward=reward, sampler=sampler)  # fmt: skip
    trainer.train()
    texts, sids = seen[0]
    assert texts[1] == "<answer>B</answer>" and texts[0] != texts[1]
    assert sids[:4] == [sids[0]] * 4  # G = 4 responses per prompt, prompt-major
    req = sampler.requests[0]
    assert req.inputs["input_ids"].shape[0] == 8 and req.num_generations == 4
    assert set(req.suppress_token_ids) >= {model.config.image_token_id, model.config.video_token_id}
    assert trainer.history[0]["reward"] == 0.5


def test_micro_batch_size_does_not_change_the_gradient(tiny_vlm_dir, tmp_path):
    """Partial losses over the global mini-batch: micro-batch 1 and 8 give the same step."""
    from dyn3d.models.loading import load_vlm

    out = {}
    for mbs in (1, 8):
        model, processor = load_vlm(tiny_vlm_dir)
        ids = processor.tokenizer("<answer>B</answer> and more words", add_special_tokens=False)[
            "input_ids"
        ]

        def reward(texts, batch):
            return torch.tensor([float(len(t)) for t in texts])

        for level, avg in (("sequence_token", "seq"), ("token", "token")):
            cfg = _cfg(tiny_vlm_dir, tmp_path / f"{mbs}{level}", max_steps=1, micro_batch_size=mbs, beta=0.05,
                       importance_sampling_level=level, loss_avg_mode=avg, lora_target_modules=["q_proj", "lm_head"])  # fmt: skip
            trainer = KinematicGSPO(cfg, model=model if level == "token" else load_vlm(tiny_vlm_dir)[0],
                                    processor=processor, train_dataset=RLDataset(make_rows(2)),
                                    reward=reward, sampler=FixedSampler(ids))  # fmt: skip
            trainer.train()
            out[(mbs, level)] = trainer.history[0]
    for level in ("sequence_token", "token"):
        a, b = out[(1, level)], out[(8, level)]
        assert a["grad_norm"] > 0 and a["grad_norm"] == pytest.approx(b["grad_norm"], rel=1e-4), (
            level
        )
        assert a["loss"] == pytest.approx(b["loss"], rel=1e-4, abs=1e-7), level


def test_per_field_kinematic_metrics(tiny_vlm_dir, tmp_path):
    from dyn3d.models.loading import load_vlm

    model, processor = load_vlm(tiny_vlm_dir)
    text = ("<reasoning>\ntruth: total_distance: 9 m; displacement_distance: 1 m; displacement_vector: "
            "[0, 0, 1] m; rotation_angle: 30 deg; average_speed: 0.2 m/s\ncot: forward\nanswer: A\n"
            "</reasoning>\n<answer>A</answer>")  # fmt: skip
    ids = processor.tokenizer(text, add_special_tokens=False)["input_ids"]
    cfg = _cfg(tiny_vlm_dir, tmp_path, max_steps=1, beta=0.0, max_new_tokens=len(ids))
    trainer = KinematicGSPO(cfg, model=model, processor=processor, train_dataset=RLDataset(make_rows(2)),
                            sampler=FixedSampler(ids))  # fmt: skip
    trainer.train()
    m = trainer.history[0]
    # odd responses are the full layout (td wrong by 2 bins), even ones 3 tokens of it
    assert m["rewards/kinematic_total_distance/mean"] == -1.0
    assert m["rewards/kinematic_rotation_angle/mean"] == 1.0
    assert m["rewards/format/mean"] == pytest.approx(0.0)  # (+1 and -1) / 2


def test_hf_sampler_suppresses_image_tokens(tiny_vlm_dir):
    from dyn3d.models.loading import load_vlm
    from dyn3d.models.policy import chat_messages as build_messages
    from dyn3d.rl.collate import collate_prompts, encode_prompt

    model, processor = load_vlm(tiny_vlm_dir)
    image_id = model.config.image_token_id
    with torch.no_grad():  # make <|image_pad|> the overwhelming favourite
        model.lm_head.weight[image_id] = (
            50.0 * model.lm_head.weight[image_id] / model.lm_head.weight[image_id].norm()
        )
    rows = make_rows(1, images_per_prompt=1)
    enc = encode_prompt(processor, build_messages(rows[0]["prompt"], 1), rows[0]["images"])
    req = RolloutRequest(prompts=["p"], images=[rows[0]["images"]], num_generations=4,
                         inputs=collate_prompts([enc] * 4, 0), max_new_tokens=6)  # fmt: skip
    torch.manual_seed(0)
    free = HFGenerateSampler()(model, processor, req)
    assert sum(t == image_id for c in free for t in c) > 0
    req.suppress_token_ids = (
        image_id,
        model.config.video_token_id,
        model.config.vision_start_token_id,
    )
    torch.manual_seed(0)
    suppressed = HFGenerateSampler()(model, processor, req)
    assert sum(t in req.suppress_token_ids for c in suppressed for t in c) == 0
    assert all(len(c) == 6 for c in suppressed)


def test_completion_logps_match_generate_scores(tiny_vlm_dir):
    """Training forward log-probs equal the sampler's (alignment of prompt/completion columns)."""
    from dyn3d.models.loading import load_vlm
    from dyn3d.models.policy import chat_messages as build_messages
    from dyn3d.rl.collate import (
        collate_prompts,
        completion_logps,
        encode_prompt,
        pad_completions,
        training_inputs,
    )

    model, processor = load_vlm(tiny_vlm_dir)
    rows = make_rows(2, images_per_prompt=0)  # 1 and 2 images: different prompt lengths
    encs = [
        encode_prompt(processor, build_messages(r["prompt"], len(r["images"])), r["images"])
        for r in rows
    ]
    inputs = collate_prompts(encs, processor.tokenizer.pad_token_id)
    torch.manual_seed(0)
    with torch.no_grad():
        out = model.generate(**inputs, max_new_tokens=5, do_sample=True, output_logits=True,
                             return_dict_in_generate=True, eos_token_id=None)  # fmt: skip
    comp = out.sequences[:, inputs["input_ids"].shape[1] :]
    want = torch.stack([torch.log_softmax(x.float(), -1) for x in out.logits], 1)
    want = want.gather(-1, comp.unsqueeze(-1)).squeeze(-1)
    ids, mask = pad_completions(comp.tolist(), 0)
    with torch.no_grad():
        got, ent = completion_logps(
            model, training_inputs(inputs, ids, mask), ids, with_entropy=True
        )
    torch.testing.assert_close(got, want, atol=1e-5, rtol=0)
    assert (ent > 0).all()


def test_config_validation_and_yaml(tmp_path):
    with pytest.raises(ValueError, match="num_generations"):
        GSPOConfig(num_generations=1)
    with pytest.raises(ValueError, match="mini_batches_per_rollout"):
        GSPOConfig(mini_batches_per_rollout=5)
    with pytest.raises(ValueError, match="importance_sampling_level"):
        GSPOConfig(importance_sampling_level="gspo")
    p = tmp_path / "c.yaml"
    p.write_text("max_steps: 7\nbogus_field: 1\n")
    with pytest.raises(ValueError, match=r"c\.yaml.*bogus_field"):
        GSPOConfig.from_yaml(p)
    p.write_text("max_steps: 7\nlearning_rate: 1e-5\n")  # YAML 1.1 reads 1e-5 as a string
    assert GSPOConfig.from_yaml(p).learning_rate == 1e-5
    p.write_text("learning_rate: fast\n")
    with pytest.raises(ValueError, match="'learning_rate' = 'fast'"):
        GSPOConfig.from_yaml(p)
    p.write_text("max_steps: 7\nbeta: 0.0\n")
    c = GSPOConfig.from_yaml(p, {"seed": 3})
    assert (c.max_steps, c.beta, c.seed, c.lora_r, c.lora_alpha) == (7, 0.0, 3, 32, 64)
    d = GSPOConfig()
    assert (d.num_prompts_per_rollout, d.num_generations, d.temperature, d.top_p, d.top_k) == (
        12,
        4,
        1.0,
        0.95,
        None,
    )
    assert (d.learning_rate, d.weight_decay, d.warmup_steps, d.max_steps, d.max_new_tokens) == (
        1e-5,
        1e-2,
        150,
        3000,
        192,
    )
    assert (d.epsilon_low, d.epsilon_high, d.beta, d.format_weight, d.kinematic_weight) == (
        3e-4,
        4e-4,
        1e-2,
        0.1,
        0.1,
    )
    assert d.importance_sampling_level == "sequence_token" and d.loss_avg_mode == "seq"


def test_dataset_errors(tmp_path):
    rows = make_rows(2)
    rows[1]["prompt"] = "no markers"
    with pytest.raises(ValueError, match="0 '<image>' markers but 2 images"):
        RLDataset(rows)
    ok = make_rows(2)
    ok.append({"prompt": "<image>x", "images": ["a.jpg"]})  # no gold letter: skipped
    ds = RLDataset(ok)
    assert len(ds) == 2 and ds.skipped == 1
    bad = tmp_path / "rl.jsonl"
    bad.write_text('{"prompt": "x"}\nnot json\n')
    with pytest.raises(ValueError, match=r"rl\.jsonl:2: not valid JSON"):
        RLDataset(bad)


def test_rl_jsonl_with_project_root_placeholder(tiny_vlm_dir, tmp_path):
    rows = make_rows(2, images_per_prompt=1)
    (tmp_path / "frames").mkdir()
    lines = []
    for i, r in enumerate(rows):
        r["images"][0].save(tmp_path / "frames" / f"f{i}.jpg")
        lines.append(json.dumps({**r, "images": [f"__PROJECT_ROOT__/frames/f{i}.jpg"]}))
    (tmp_path / "rl.jsonl").write_text("\n".join(lines) + "\n")
    cfg = _cfg(
        tiny_vlm_dir, tmp_path / "out", train_file=str(tmp_path / "rl.jsonl"), max_steps=1, beta=0.0
    )
    trainer = KinematicGSPO(cfg, reward=digit_reward)
    trainer.train()
    assert sorted(trainer.consumed) == ["s0", "s1"]


@pytest.mark.slow
def test_learning_raises_mean_reward(tiny_vlm_dir, tmp_path):
    """A toy reward (fraction of digit characters) rises clearly within a few dozen steps.

    A random-init tiny model has near-uniform logits whose range the final norm caps, so the
    adapter also covers ``lm_head`` here (users may target it too).
    """
    targets = [
        "q_proj",
        "k_proj",
        "v_proj",
        "o_proj",
        "gate_proj",
        "up_proj",
        "down_proj",
        "lm_head",
    ]
    cfg = _cfg(tiny_vlm_dir, tmp_path, max_steps=24, num_prompts_per_rollout=4, micro_batch_size=16,
               learning_rate=1e-2, beta=0.0, lr_scheduler="constant", lora_target_modules=targets)  # fmt: skip
    trainer = KinematicGSPO(
        cfg, train_dataset=RLDataset(make_rows(8, images_per_prompt=1)), reward=digit_reward
    )
    trainer.train()
    r = [m["reward"] for m in trainer.history]
    first, last = sum(r[:4]) / 4, sum(r[-4:]) / 4
    assert last > first + 0.3, r
    assert last > 0.8, r


@pytest.mark.slow
def test_resume_matches_uninterrupted_run(tiny_vlm_dir, tmp_path):
    targets = ["q_proj", "v_proj", "lm_head"]
    kw = dict(max_steps=6, save_steps=3, beta=0.05, warmup_steps=2, lora_target_modules=targets)
    full = KinematicGSPO(_cfg(tiny_vlm_dir, tmp_path / "a", **kw), train_dataset=RLDataset(make_rows(3)),
                         reward=digit_reward)  # fmt: skip
    full.train()
    shutil.copytree(tmp_path / "a" / "checkpoint-3", tmp_path / "b" / "checkpoint-3")
    (tmp_path / "b" / "logs").mkdir(parents=True)
    # a crashed run may have logged past its checkpoint; resuming drops those lines
    (tmp_path / "b" / "logs" / "metrics.jsonl").write_text('{"step": 3}\n{"step": 4, "stale": 1}\n')
    resumed = KinematicGSPO(_cfg(tiny_vlm_dir, tmp_path / "b", resume_from="latest", **kw),
                            train_dataset=RLDataset(make_rows(3)), reward=digit_reward)  # fmt: skip
    assert resumed.step == 3
    resumed.train()
    for a, b in zip(full.history[3:], resumed.history, strict=True):
        for key in (
            "loss",
            "reward",
            "kl",
            "ratio_mean",
            "grad_norm",
            "lr",
            "completions/mean_length",
        ):
            assert a[key] == b[key], key
    assert full.consumed[3 * 2 :] == resumed.consumed
    fa, fb = _snapshot(full._unwrapped), _snapshot(resumed._unwrapped)
    assert all(torch.equal(fa[n], fb[n]) for n in fa)
    steps = [r["step"] for r in read_metrics(tmp_path / "b" / "logs" / "metrics.jsonl")]
    assert steps == [3, 4, 5, 6]
    with pytest.raises(ValueError, match="resume_from"):
        KinematicGSPO(
            _cfg(tiny_vlm_dir, tmp_path / "c", resume_from=str(tmp_path)),
            train_dataset=RLDataset(make_rows(2)),
        )


@pytest.mark.slow
def test_resume_off_policy_mini_batches(tiny_vlm_dir, tmp_path):
    """With 2 mini-batches per rollout, checkpoints fall on rollout ends (step 2) and resume exactly."""
    kw = dict(
        max_steps=4,
        save_steps=2,
        mini_batches_per_rollout=2,
        beta=0.05,
        lora_target_modules=["q_proj", "lm_head"],
    )
    full = KinematicGSPO(_cfg(tiny_vlm_dir, tmp_path / "a", **kw), train_dataset=RLDataset(make_rows(3)),
                         reward=digit_reward)  # fmt: skip
    full.train()
    shutil.copytree(tmp_path / "a" / "checkpoint-2", tmp_path / "b" / "checkpoint-2")
    resumed = KinematicGSPO(_cfg(tiny_vlm_dir, tmp_path / "b", resume_from=str(tmp_path / "b" / "checkpoint-2"), **kw),
                            train_dataset=RLDataset(make_rows(3)), reward=digit_reward)  # fmt: skip
    resumed.train()
    assert [m["loss"] for m in full.history[2:]] == [m["loss"] for m in resumed.history]
    assert [m["ratio_mean"] for m in resumed.history][0] == 1.0


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_two_processes_gloo(tiny_vlm_dir, tmp_path):
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           str(HERE / "_rl_dist_worker.py"), str(tiny_vlm_dir), str(tmp_path)]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stderr[-4000:]
    r0 = json.loads((tmp_path / "rank0.json").read_text())
    r1 = json.loads((tmp_path / "rank1.json").read_text())
    assert r0["world"] == r1["world"] == 2
    assert r0["param_hash"] == r1["param_hash"]
    # 3 rollouts x 4 prompts = the 12 rows, each consumed exactly once by one of the ranks
    consumed = r0["consumed"] + r1["consumed"]
    assert len(r0["consumed"]) == len(r1["consumed"]) == 6
    assert sorted(consumed) == sorted(f"s{i}" for i in range(12))
    # rewards are gathered before the statistics: both ranks log the same global values
    assert r0["rewards"] == r1["rewards"] and r0["losses"] == r1["losses"]


@pytest.mark.parametrize("arch", ["qwen2_vl", "qwen3_vl"])
def test_other_qwen_families(tiny_vlm_factory, tmp_path, arch):
    model_dir = tiny_vlm_factory(arch)
    size = 64 if arch == "qwen3_vl" else 56
    cfg = _cfg(model_dir, tmp_path, max_steps=1, mini_batches_per_rollout=2, beta=0.05)
    trainer = KinematicGSPO(
        cfg, train_dataset=RLDataset(make_rows(2, size=size)), reward=digit_reward
    )
    trainer.train()
    m = trainer.history[0]
    assert m["ratio_mean"] == 1.0 and m["kl"] == 0.0 and math.isfinite(m["loss"])
