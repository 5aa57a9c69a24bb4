"""The seams users touch in training (issue 21): one VLM contract, one reward batch, the default
reward with an extra term, and the trainer's diagnostics and warnings (issue 20 §2, §5)."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings

import pytest
import torch
from _eval_fixtures import cached_benchmark
from _rl_fixtures import digit_reward, make_rows

from dyn3d.models import TrainablePolicy, check_policy
from dyn3d.models.images import load_images
from dyn3d.models.loading import load_vlm
from dyn3d.models.policy import chat_messages, chat_text, processor_inputs
from dyn3d.rl import GSPOConfig, KinematicGSPO, RLDataset, score_responses
from dyn3d.rl.rewards import CompositeReward
from dyn3d.rl.trainer import default_reward

pytestmark = pytest.mark.usefixtures("one_thread")


class MyVLM:
    """A user's own wrapper around a transformers VLM: not an HFPolicy, no dyn3d base class."""

    def __init__(self, path):
        self.model, self.processor = load_vlm(str(path), dtype="float32")

    def build_messages(self, frames, prompt, *, system_prompt=None, where="row"):
        n = frames if isinstance(frames, int) else len(frames)
        return chat_messages(prompt, n, system_prompt=system_prompt, where=where)

    def generate(self, batch):
        out = []
        for frames, prompt in batch:
            imgs = load_images(frames)
            text = chat_text(self.processor, self.build_messages(imgs, prompt))
            feed = processor_inputs(self.processor, [text], list(imgs))
            with torch.no_grad():
                ids = self.model.generate(**feed, max_new_tokens=4, do_sample=False)
            out.append(self.processor.batch_decode(ids[:, feed["input_ids"].shape[1]:], skip_special_tokens=True)[0])
        return out


def _cfg(model, out, **kw):
    base = dict(model_name_or_path=str(model), output_dir=str(out), dtype="float32", num_prompts_per_rollout=2,
                num_generations=2, max_new_tokens=6, max_steps=1, warmup_steps=0, progress_bar=False, log_with=[])
    base.update(kw)
    return GSPOConfig(**base)


def test_a_user_vlm_evaluates_and_trains_one_step(tiny_vlm_dir, tmp_path, tmp_path_factory):
    from dyn3d.eval import evaluate

    vlm = MyVLM(tiny_vlm_dir)
    assert isinstance(vlm, TrainablePolicy)
    evaluate(cached_benchmark(tmp_path_factory), vlm, tmp_path / "eval", progress=False, plots=False, types=("B1",))
    answered = [json.loads(x) for x in (tmp_path / "eval" / "results.jsonl").read_text().splitlines()]
    assert answered and all("raw_response" in r and r["model"] for r in answered)
    before = {k: v.clone() for k, v in vlm.model.state_dict().items()}
    tr = KinematicGSPO(_cfg(tiny_vlm_dir, tmp_path / "run", use_lora=False, lora_exclude_regex=r"(?!)",
                            learning_rate=1e-2, beta=0.0), policy=vlm, train_dataset=RLDataset(make_rows(4)),
                       reward=digit_reward)
    tr.train()
    assert tr.step == 1
    changed = [k for k, v in vlm.model.state_dict().items() if not torch.equal(v, before[k])]
    assert changed, "one GSPO step on the user's VLM changed no weight"


def test_a_wrapper_that_only_evaluates_is_refused_at_construction_naming_what_is_missing(tiny_vlm_dir, tmp_path):
    class EvalOnly:
        def __init__(self):
            self.model = object()

        def generate(self, batch):
            return [""] * len(batch)

    with pytest.raises(TypeError, match=r"missing processor, build_messages \("):
        KinematicGSPO(_cfg(tiny_vlm_dir, tmp_path / "run"), policy=EvalOnly(), train_dataset=RLDataset(make_rows(2)))
    with pytest.raises(TypeError, match="missing model, processor, build_messages"):
        check_policy(object(), "AnswerOnlySFT")


def test_every_reward_term_receives_columns_whatever_the_caller_passes():
    seen = []

    def term(texts, batch):  # written from the CompositeReward docstring: one list per column
        seen.append(batch)
        return torch.tensor([float(len(batch["ground_truth_answer"][i] or "")) for i in range(len(texts))],
                            dtype=torch.float64)

    reward = CompositeReward(extra_terms={"mine": term})
    texts = ["<answer>B</answer>", "<answer>A</answer>"]
    rows = [{"ground_truth_answer": "B", "scene": "s1"}, json.dumps({"ground_truth_answer": "C"})]
    by_rows = reward(texts, rows)[1]
    by_cols = reward(texts, {"ground_truth_answer": ["B", "C"], "scene": ["s1", None]})[1]
    assert torch.equal(by_rows["answer"], by_cols["answer"]) and by_rows["answer"].tolist() == [1.0, 0.0]
    assert all(isinstance(b, dict) and len(b["ground_truth_answer"]) == 2 for b in seen)
    assert seen[0]["scene"] == ["s1", None]
    s = score_responses(texts, ["B", "C"], reward=reward)
    assert s["mine"].tolist() == [1.0, 1.0]
    with pytest.raises(ValueError, match="column 'scene' has 1 entries for 2 responses"):
        reward(texts, {"ground_truth_answer": ["B", "C"], "scene": ["s1"]})


def test_default_reward_takes_extra_terms_and_keeps_every_config_setting():
    def brevity(texts, batch):
        return torch.tensor([-len(t) / 10 for t in texts], dtype=torch.float64)

    cfg = GSPOConfig(strict_format=True, field_weights={"rotation_angle": 0.0}, kinematic_weight=0.3)
    r = default_reward(cfg, extra_terms={"brevity": brevity}, extra_weights={"brevity": 0.2})
    assert r.weights == {"answer": 1.0, "format": 0.1, "kinematic": 0.3, "brevity": 0.2}
    assert r.terms["format"].strict and r.terms["kinematic"].field_weights == {"rotation_angle": 0.0}
    overall, parts = r(["<answer>A</answer>"], {"ground_truth_answer": ["A"]})
    assert parts["brevity"].tolist() == [-1.8]
    with pytest.raises(ValueError, match="not in extra_terms"):
        default_reward(cfg, extra_weights={"nope": 1.0})


def test_diagnostics_are_logged_per_step_and_plotted(tiny_vlm_dir, tmp_path):
    rows = make_rows(6)
    cfg = _cfg(tiny_vlm_dir, tmp_path / "run", max_steps=2, beta=0.0, probe_steps=2, probe_size=3,
               log_with=[], logging_steps=1)
    tr = KinematicGSPO(cfg, train_dataset=RLDataset(rows), probe_dataset=RLDataset(rows[:3]),
                       reward=digit_reward)
    tr.train()
    logged = [json.loads(x) for x in (tmp_path / "run" / "logs" / "metrics.jsonl").read_text().splitlines()]
    assert [m["step"] for m in logged] == [1, 2]
    for m in logged:
        for key in ("reward", "reward_std", "frac_reward_zero_std", "clip_ratio/low_mean", "clip_ratio/high_mean",
                    "kl", "entropy", "grad_norm", "completions/mean_length", "parse_rate",
                    "probe/pass@1", "probe/pass@2"):
            assert key in m, key
        assert m["kl"] >= 0 and 0 <= m["probe/pass@1"] <= m["probe/pass@2"] <= 1
    assert logged[0]["kl"] == pytest.approx(0.0, abs=1e-9)  # step 1 is taken at the reference
    assert (tmp_path / "run" / "logs" / "metrics.png").is_file()


def test_the_probe_reads_its_images_from_its_own_root(tiny_vlm_dir, tmp_path):
    """Probe rows of other rooms: their image paths are relative to the probe dataset's root, not
    the training rows' (the ablation probes validation rooms while training on training rooms)."""
    for name, rows in (("train", make_rows(4, seed=1)), ("val", make_rows(3, seed=2))):
        root = tmp_path / name
        out = []
        for i, r in enumerate(rows):
            paths = []
            for j, img in enumerate(r["images"]):
                rel = f"frames/{name}_{i}_{j}.png"
                (root / "frames").mkdir(parents=True, exist_ok=True)
                img.save(root / rel)
                paths.append(rel)
            out.append({**r, "images": paths})
        (root / "rl.jsonl").write_text("".join(json.dumps(r) + "\n" for r in out))
    cfg = _cfg(tiny_vlm_dir, tmp_path / "run", beta=0.0, probe_steps=1, probe_size=3,
               train_file=str(tmp_path / "train" / "rl.jsonl"), project_root=str(tmp_path / "train"))
    probe = RLDataset(str(tmp_path / "val" / "rl.jsonl"), project_root=str(tmp_path / "val"))
    tr = KinematicGSPO(cfg, probe_dataset=probe, reward=digit_reward)
    tr.train()
    assert tr.history[-1]["probe/n"] == 3.0


def test_a_run_with_no_reward_variance_warns_while_running_and_at_the_end(tiny_vlm_dir, tmp_path):
    def flat(texts, batch):
        return torch.zeros(len(texts), dtype=torch.float64)

    tr = KinematicGSPO(_cfg(tiny_vlm_dir, tmp_path / "run", max_steps=2), train_dataset=RLDataset(make_rows(4)),
                       reward=flat)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tr.train()
    msgs = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert sum("every group's rewards are equal" in m for m in msgs) == 2
    assert any("in every rollout every group" in m for m in msgs)
    assert tr.zero_variance_rollouts == [0, 1]


def test_a_cpu_launch_that_asked_for_several_processes_says_it_runs_one():
    child = ("from dyn3d.rl.engine import warn_single_cpu_launch; import warnings; "
             "warnings.simplefilter('ignore'); print(warn_single_cpu_launch())")
    parent = f"import subprocess, sys; subprocess.run([sys.executable, '-c', {child!r}])"
    env = {"ACCELERATE_USE_CPU": "True", "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", parent, "launch", "--cpu", "--num_processes", "2"], env=env,
                         capture_output=True, text=True, timeout=120).stdout
    assert "started ONE process" in out and "cpu_two_processes.yaml" in out
    out = subprocess.run([sys.executable, "-c", parent, "launch", "--cpu"], env=env, capture_output=True, text=True,
                         timeout=120).stdout
    assert out.strip() == "None"
