"""The trainer engine's extension points: ``policy=``, ``optimizers=``, ``loss=``, ``callbacks=``,
every dataset column reaching the reward, and what SFT gains from the shared base (atomic
checkpoints, ``save_total_limit``, the world-size check on resume)."""

from __future__ import annotations

import dataclasses
import json
import typing

import pytest
import torch
from _rl_fixtures import digit_reward, make_rows

from dyn3d.rl import (
    AnswerOnlySFT,
    CompositeReward,
    GSPOConfig,
    KinematicGSPO,
    RLDataset,
    SFTConfig,
    SFTDataset,
    as_trl_reward,
    gspo_loss,
)
from dyn3d.rl.checkpoint import (
    commit_checkpoint,
    find_latest_checkpoint,
    rotate_checkpoints,
    staging_dir,
    write_manifest,
)
from dyn3d.rl.rollout import Rollout

pytestmark = pytest.mark.usefixtures("one_thread")


def _cfg(model_dir, out, **kw) -> GSPOConfig:
    base = dict(model_name_or_path=str(model_dir), output_dir=str(out), dtype="float32", max_steps=1,
                max_new_tokens=6, num_prompts_per_rollout=2, num_generations=4, warmup_steps=0,
                learning_rate=1e-2, micro_batch_size=4, save_steps=100, progress_bar=False,
                max_pixels=None, beta=0.0)  # fmt: skip
    base.update(kw)
    return GSPOConfig(**base)


def _sft_cfg(model_dir, out, **kw) -> SFTConfig:
    base = dict(model_name_or_path=str(model_dir), output_dir=str(out), dtype="float32", max_pixels=None,
                learning_rate=1e-2, gradient_accumulation_steps=1, eval_fraction=0.0, max_steps=3,
                warmup_ratio=0.0, progress_bar=False, save_steps=1, lora_target_modules=["q_proj"])  # fmt: skip
    base.update(kw)
    return SFTConfig(**base)


def _sft_rows(n=4):
    return [
        {"messages": [{"role": "user", "content": r["prompt"]}, {"role": "assistant", "content": "A"}],
         "images": r["images"]}
        for r in make_rows(n, images_per_prompt=1)
    ]  # fmt: skip


# ---------------------------------------------------------------------- configs


@pytest.mark.parametrize("cls", [GSPOConfig, SFTConfig])
def test_every_config_field_is_documented(cls):
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        assert f.metadata.get("help"), f.name
    for name in ("dtype", "lr_scheduler"):
        assert typing.get_origin(hints[name]) is typing.Literal, name
    if cls is GSPOConfig:
        assert typing.get_args(hints["importance_sampling_level"]) == (
            "sequence_token",
            "sequence",
            "token",
        )
        assert "1e-2" in dict((f.name, f.metadata["help"]) for f in dataclasses.fields(cls))["beta"]


def test_sft_config_shares_the_base_fields():
    s, g = SFTConfig(), GSPOConfig()
    assert (s.save_total_limit, s.use_lora, s.trust_remote_code) == (None, True, False)
    assert (s.learning_rate, s.lora_dropout, s.seed, g.learning_rate, g.lora_dropout, g.seed) == (
        2e-5, 0.05, 42, 1e-5, 0.0, 1,
    )  # fmt: skip
    with pytest.raises(ValueError, match="SFTConfig.save_total_limit"):
        SFTConfig(save_total_limit=0)
    with pytest.raises(ValueError, match="SFTConfig.dtype"):
        SFTConfig(dtype="half")


# ---------------------------------------------------------------------- checkpoint files


def test_checkpoints_are_committed_whole(tmp_path):
    partial = staging_dir(tmp_path, 4)
    partial.mkdir()
    (partial / "trainer_state.json").write_text('{"step": 4}')
    assert find_latest_checkpoint(tmp_path) is None  # a half-written save is never resumed
    for step in (1, 2, 4):
        s = staging_dir(tmp_path, step)
        s.mkdir(exist_ok=True)
        (s / "trainer_state.json").write_text(json.dumps({"step": step}))
        (s / "rng_state_0.pt").write_bytes(b"rng")
        write_manifest(s, step=step, world_size=1)
        commit_checkpoint(s, tmp_path / f"checkpoint-{step}")
    assert find_latest_checkpoint(tmp_path).name == "checkpoint-4"
    assert not list(tmp_path.glob(".*"))
    gone = rotate_checkpoints(tmp_path, 2, keep=tmp_path / "checkpoint-4")
    assert [p.name for p in gone] == ["checkpoint-1"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint-2", "checkpoint-4"]


# ---------------------------------------------------------------------- GSPO extension points


def test_optimizer_and_scheduler_factories(tiny_vlm_dir, tmp_path):
    built = {}

    def make_opt(params):
        built["opt"] = torch.optim.SGD(params, lr=0.1)
        return built["opt"]

    def make_sched(opt):
        return torch.optim.lr_scheduler.LambdaLR(opt, lambda step: 0.5)

    trainer = KinematicGSPO(_cfg(tiny_vlm_dir, tmp_path), train_dataset=RLDataset(make_rows(2)),
                            reward=digit_reward, optimizers=(make_opt, make_sched))  # fmt: skip
    assert getattr(trainer.optimizer, "optimizer", trainer.optimizer) is built["opt"]
    held = {id(p) for g in built["opt"].param_groups for p in g["params"]}
    assert held == {id(p) for p in trainer._unwrapped.parameters() if p.requires_grad}
    trainer.train()
    assert trainer.history[0]["lr"] == pytest.approx(0.05)
    state = torch.load(tmp_path / "checkpoint-1" / "optimizer.pt", weights_only=True)
    assert "momentum" in state["param_groups"][0]  # an SGD state


def test_optimizer_instance_and_errors(tiny_vlm_dir, tmp_path):
    from dyn3d.models.loading import load_vlm
    from dyn3d.rl.lora import apply_lora

    model, processor = load_vlm(tiny_vlm_dir)
    cfg = _cfg(tiny_vlm_dir, tmp_path, lr_scheduler="constant")
    peft_model = apply_lora(model, cfg)
    opt = torch.optim.AdamW([p for p in peft_model.parameters() if p.requires_grad], lr=3e-3)
    trainer = KinematicGSPO(cfg, model=peft_model, processor=processor, reward=digit_reward,
                            train_dataset=RLDataset(make_rows(2)), optimizers=(opt, None))  # fmt: skip
    assert trainer.optimizer.optimizer is opt and trainer.scheduler.optimizer is opt
    trainer.train()
    assert trainer.history[0]["lr"] == pytest.approx(3e-3)  # the default schedule on the user's lr

    model, processor = load_vlm(tiny_vlm_dir)
    stale = torch.optim.SGD(torch.nn.Linear(2, 2).parameters(), lr=0.1)
    with pytest.raises(ValueError, match="holds none of the model's trainable parameters"):
        KinematicGSPO(_cfg(tiny_vlm_dir, tmp_path / "x"), model=model, processor=processor,
                      train_dataset=RLDataset(make_rows(2)), optimizers=(stale, None))  # fmt: skip
    sched = torch.optim.lr_scheduler.LambdaLR(stale, lambda s: 1.0)
    with pytest.raises(ValueError, match="scheduler instance needs the optimizer"):
        KinematicGSPO(_cfg(tiny_vlm_dir, tmp_path / "y"), train_dataset=RLDataset(make_rows(2)),
                      optimizers=(None, sched))  # fmt: skip


def test_loss_callable_replaces_gspo_loss(tiny_vlm_dir, tmp_path):
    calls = []

    def my_loss(logps, old_logps, advantages, mask, **kw):
        calls.append((tuple(logps.shape), old_logps, kw))
        loss, metrics = gspo_loss(logps, old_logps, advantages, mask, **kw)
        return 2.0 * loss, {**metrics, "custom/calls": torch.tensor(1.0)}

    cfg = _cfg(tiny_vlm_dir, tmp_path, micro_batch_size=2, importance_sampling_level="token")
    trainer = KinematicGSPO(cfg, train_dataset=RLDataset(make_rows(2)), reward=digit_reward,
                            loss=my_loss)  # fmt: skip
    trainer.train()
    assert len(calls) == 4  # 8 responses, micro-batches of 2
    shape, old, kw = calls[0]
    assert shape[0] == 2 and old is None  # one mini-batch: on-policy
    assert kw["level"] == "token" and kw["num_sequences"] == 8 and kw["beta"] == 0.0
    assert trainer.history[0]["custom/calls"] == 1.0  # averaged over micro-batches
    with pytest.raises(ValueError, match="loss must be callable"):
        KinematicGSPO(cfg, train_dataset=RLDataset(make_rows(2)), loss="gspo")


class Recorder:
    """A callback with all three hooks; stops training after ``stop_at`` steps."""

    def __init__(self, stop_at=None):
        self.stop_at = stop_at
        self.events = []
        self.rollouts = []

    def on_step(self, trainer, step, metrics):
        self.events.append(("step", step, "loss" in metrics))
        return self.stop_at is None or step < self.stop_at

    def on_rollout(self, trainer, rollout):
        self.events.append(("rollout", trainer.step))
        self.rollouts.append(rollout)

    def on_save(self, trainer, path):
        self.events.append(("save", path.name, (path / "trainer_state.json").is_file()))


def test_callbacks_see_steps_rollouts_and_saves(tiny_vlm_dir, tmp_path):
    rec, plain = Recorder(stop_at=1), []
    cfg = _cfg(tiny_vlm_dir, tmp_path, max_steps=4, mini_batches_per_rollout=2, micro_batch_size=2)
    trainer = KinematicGSPO(cfg, train_dataset=RLDataset(make_rows(4)), reward=digit_reward,
                            callbacks=[rec, object()])  # fmt: skip
    out = trainer.train(on_step=lambda step, m: plain.append(step))
    # stopping at step 1 finishes the rollout's second mini-batch, then checkpoints
    assert out["step"] == 2 and plain == [1, 2]
    assert rec.events == [("rollout", 0), ("step", 1, True), ("step", 2, True),
                          ("save", "checkpoint-2", True)]  # fmt: skip
    (rollout,) = rec.rollouts
    assert isinstance(rollout, Rollout) and rollout.step == 0
    assert len(rollout.texts) == 8 and rollout.advantages.shape == (8,)
    assert rollout.batch["sample_id"][:4] == [rollout.rows[0]["sample_id"]] * 4
    assert rollout.metrics["reward"] == pytest.approx(float(rollout.rewards.mean()))


class ExtraColumns:
    """A dataset whose rows carry columns beyond the RL row schema."""

    def __init__(self, rows):
        self.rows = [dict(r, scene_id=f"scene{i}", delta_d=0.5 * i) for i, r in enumerate(rows)]

    def __len__(self):
        return len(self.rows)

    def __getitem__(self, i):
        return self.rows[i]


def test_reward_receives_every_dataset_column(tiny_vlm_dir, tmp_path):
    seen = []

    def recorder(texts, batch):
        seen.append({k: list(v) for k, v in batch.items()})
        return torch.zeros(len(texts), dtype=torch.float64)

    reward = CompositeReward(extra_terms={"recorder": recorder})
    ds = ExtraColumns(RLDataset(make_rows(2)).rows)
    trainer = KinematicGSPO(_cfg(tiny_vlm_dir, tmp_path), train_dataset=ds, reward=reward)
    trainer.train()
    (batch,) = seen
    assert set(ds.rows[0]) <= set(batch)
    assert list(batch)[:5] == [
        "ground_truth_answer",
        "motion_truth",
        "answer",
        "sample_id",
        "prompt",
    ]
    assert len(batch["scene_id"]) == 8 and batch["scene_id"][:4] == [batch["scene_id"][0]] * 4
    by_sid = {r["sample_id"]: r for r in ds.rows}
    for sid, scene, dd in zip(batch["sample_id"], batch["scene_id"], batch["delta_d"], strict=True):
        assert (scene, dd) == (by_sid[sid]["scene_id"], by_sid[sid]["delta_d"])
    assert "rewards/recorder/mean" in trainer.history[0]


def test_trl_reward_forwards_every_column():
    seen = {}

    def recorder(texts, batch):
        seen.update(batch)
        return torch.zeros(len(texts), dtype=torch.float64)

    fn = as_trl_reward(CompositeReward(extra_terms={"recorder": recorder}))
    out = fn(prompts=["q1", "q2"], completions=["<answer>B</answer>", "x"], completion_ids=[[1], [2]],
             answer=["B", "C"], scene_id=["s1", "s2"], trainer_state=object(), log_metric=None)  # fmt: skip
    assert out == [pytest.approx(0.9), pytest.approx(-0.2)]
    assert seen["scene_id"] == ["s1", "s2"] and seen["prompt"] == ["q1", "q2"]
    assert "trainer_state" not in seen and "log_metric" not in seen


def test_policy_is_the_trained_object(tiny_vlm_dir, tmp_path):
    from dyn3d.models.policy import HFPolicy

    policy = HFPolicy.from_pretrained(tiny_vlm_dir, dtype="float32", max_pixels=None)
    base = policy.model
    trainer = KinematicGSPO(_cfg(tiny_vlm_dir, tmp_path), policy=policy,
                            train_dataset=RLDataset(make_rows(2)), reward=digit_reward)  # fmt: skip
    assert trainer.policy is policy and policy.model is trainer._unwrapped is not base
    trainer.train()
    assert any("lora_" in n for n, _ in policy.model.named_parameters())
    with pytest.raises(ValueError, match="either policy= or model="):
        KinematicGSPO(_cfg(tiny_vlm_dir, tmp_path / "x"), policy=policy, model=base,
                      train_dataset=RLDataset(make_rows(2)))  # fmt: skip


# ---------------------------------------------------------------------- SFT through the base


def test_sft_gains_save_limit_callbacks_and_world_size_check(tiny_vlm_dir, tmp_path):
    rec = Recorder()
    sft = AnswerOnlySFT(_sft_cfg(tiny_vlm_dir, tmp_path / "a", save_total_limit=1),
                        train_dataset=SFTDataset(_sft_rows()), callbacks=[rec])  # fmt: skip
    sft.train()
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["adapter", "checkpoint-3", "logs"]
    assert rec.events == [("step", 1, True), ("save", "checkpoint-1", True), ("step", 2, True),
                          ("save", "checkpoint-2", True), ("step", 3, True),
                          ("save", "checkpoint-3", True)]  # fmt: skip
    state_file = tmp_path / "a" / "checkpoint-3" / "trainer_state.json"
    state = json.loads(state_file.read_text())
    assert state["world_size"] == 1 and state["config"]["save_total_limit"] == 1
    state_file.write_text(json.dumps({**state, "world_size": 2}))
    write_manifest(state_file.parent, step=3, world_size=1)  # the edit is not a corrupt file
    with pytest.raises(ValueError, match="written by 2 processes"):
        AnswerOnlySFT(_sft_cfg(tiny_vlm_dir, tmp_path / "a", resume_from="latest"),
                      train_dataset=SFTDataset(_sft_rows()))  # fmt: skip
