"""vLLM rollouts (:class:`~dyn3d.rl.vllm_sampler.VLLMSampler`) and the ``vllm:PATH`` eval adapter.

These drive the real vllm on the tiny Qwen2-VL. vllm is not part of the project's environment (it
pins its own torch); the tests that need it skip where it is not importable and run in the separate
vLLM environment described in docs/benchmarks.md ("vLLM"). The missing-vllm error runs everywhere.
"""

from __future__ import annotations

import copy
import importlib.util
import os
import sys

import pytest
import torch
from _eval_fixtures import cached_benchmark
from _rl_fixtures import digit_reward, make_rows

HAVE_VLLM = importlib.util.find_spec("vllm") is not None
needs_vllm = pytest.mark.skipif(
    not HAVE_VLLM, reason="vllm is not importable here (it runs in its own venv: docs/benchmarks.md)"
)


def test_missing_vllm_is_one_clear_line(monkeypatch, tmp_path):
    from dyn3d.eval.registry import load_model
    from dyn3d.models.tiny import build_tiny_vlm

    monkeypatch.setitem(sys.modules, "vllm", None)  # makes `import vllm` raise ImportError
    from dyn3d.rl.vllm_sampler import VLLMSampler

    with pytest.raises(ImportError, match=r"^VLLMSampler needs vllm") as err:
        VLLMSampler(tmp_path)
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="not a checkpoint folder"):
        load_model(f"vllm:{tmp_path / 'nope'}")
    path = build_tiny_vlm(tmp_path / "tiny", arch="qwen2_vl")
    with pytest.raises(ImportError, match=r"^the vllm: model spec needs vllm"):
        load_model(f"vllm:{path}")


def test_merged_weights_equal_peft_merge(tmp_path):
    """The weights sent to the engine are peft's own merge_and_unload, under checkpoint names."""
    from peft import LoraConfig, get_peft_model

    from dyn3d.models.loading import load_vlm
    from dyn3d.models.tiny import build_tiny_vlm
    from dyn3d.rl.vllm_sampler import merged_weights

    model, _ = load_vlm(build_tiny_vlm(tmp_path / "tiny", arch="qwen2_vl"))
    names = {n for n, _ in model.named_parameters()}
    peft = get_peft_model(model, LoraConfig(r=4, lora_alpha=8, target_modules=["q_proj", "v_proj"]))
    with torch.no_grad():  # a non-zero adapter (B starts at 0)
        for n, p in peft.named_parameters():
            if "lora_B" in n:
                p.normal_(0, 0.1)
    got = {n: (w.clone(), key) for n, w, key in merged_weights(peft)}
    oracle = copy.deepcopy(peft).merge_and_unload().state_dict()
    assert set(got) == names
    for n, (w, _) in got.items():
        torch.testing.assert_close(w, oracle[n], rtol=0, atol=1e-6)
    # a step on the adapter changes the version key of exactly the merged weights
    with torch.no_grad():
        for n, p in peft.named_parameters():
            if "lora_A" in n:
                p.add_(1.0)
    changed = {n for n, _, key in merged_weights(peft) if key != got[n][1]}
    assert changed and all(n.endswith(("q_proj.weight", "v_proj.weight")) for n in changed)
    assert not any("visual" in n for n in changed)


@pytest.fixture(scope="module")
def tiny_qwen2_vl(tmp_path_factory):
    from dyn3d.models.tiny import build_tiny_vlm
    from dyn3d.models.vllm import TINY_TEXT_CONFIG

    return build_tiny_vlm(tmp_path_factory.mktemp("tiny_vllm"), arch="qwen2_vl",
                          text_config=TINY_TEXT_CONFIG)


def _engine_weight(llm, name):
    return llm.apply_model(lambda m: dict(m.named_parameters())[name].detach().clone())[0]


@needs_vllm
@pytest.mark.slow
def test_vllm_sampler_trains_and_syncs_weights(tiny_qwen2_vl, tmp_path):
    from dyn3d.rl import GSPOConfig, KinematicGSPO, RLDataset
    from dyn3d.rl.vllm_sampler import VLLMSampler, merged_weights

    cfg = GSPOConfig(
        model_name_or_path=str(tiny_qwen2_vl), output_dir=str(tmp_path / "run"), dtype="float32",
        max_steps=2, max_new_tokens=8, num_prompts_per_rollout=2, num_generations=4,
        warmup_steps=0, learning_rate=5e-2, micro_batch_size=4, save_steps=100,
        progress_bar=False, max_pixels=None,
    )
    sampler = VLLMSampler(tiny_qwen2_vl, dtype="float32", max_model_len=512, enforce_eager=True)
    synced: list[int] = []
    completions: list[list[list[int]]] = []

    class Record:
        def on_rollout(self, trainer, rollout):
            synced.append(sampler.last_synced)
            completions.append(rollout.completions)

    trainer = KinematicGSPO(cfg, train_dataset=RLDataset(make_rows(4)), reward=digit_reward,
                            sampler=sampler, callbacks=[Record()])
    trainer.train()
    assert len(trainer.history) == 2
    eos = set(trainer.eos_ids)
    suppress = set(trainer.suppress_ids)
    for comps in completions:
        assert len(comps) == 2 * 4
        for c in comps:
            assert 0 < len(c) <= 8 and (len(c) == 8 or c[-1] in eos)
            assert not suppress & set(c)
    # every rollout follows a change (the checkpoint, then a step): all weights go each time
    n_all = sum(1 for _ in merged_weights(trainer._unwrapped))
    assert synced == [n_all, n_all]
    policy = trainer.policy
    assert sampler.sync(policy.model) == n_all  # the last step, not sampled from yet
    assert sampler.sync(policy.model) == 0  # nothing changed since

    # the engine now generates what the trained policy generates (greedy, text-only prompt) ...
    def both():  # token ids (a random model's text is mostly partial UTF-8 bytes)
        prompt = "Question 1: how far did the camera move?"
        inputs = policy.encode([([], prompt)])
        with torch.no_grad():
            out = policy.model.generate(**inputs, do_sample=False, max_new_tokens=8,
                                        suppress_tokens=policy._suppress_ids(),
                                        pad_token_id=policy.tokenizer.pad_token_id)
        hf = out[0, inputs["input_ids"].shape[1]:].tolist()
        text = policy.prompt_text(0, prompt)
        vl = sampler.llm.generate(
            [{"prompt": text}], _greedy(sampler.llm, policy.model.config), use_tqdm=False
        )
        return hf, list(vl[0].outputs[0].token_ids)

    before = both()
    assert before[0] and before[1] == before[0]
    # ... and follows a change of the policy once synced
    with torch.no_grad():
        head = policy.model.get_output_embeddings().weight
        head.add_(torch.randn(head.shape, generator=torch.Generator().manual_seed(0)))
    assert sampler.sync(policy.model) == n_all
    after = both()
    assert after[0] != before[0] and after[1] == after[0]


def _greedy(llm, config):
    from vllm import SamplingParams

    from dyn3d.models.vllm import vision_token_ids

    banned = set(vision_token_ids(config.to_dict()))
    vocab = llm.llm_engine.model_config.get_vocab_size()
    return SamplingParams(temperature=0.0, max_tokens=8,
                          allowed_token_ids=[i for i in range(vocab) if i not in banned])


@needs_vllm
@pytest.mark.slow
def test_vllm_spec_matches_hf_greedy(tiny_qwen2_vl, tmp_path):
    """``vllm:PATH`` answers as ``hf:PATH`` (greedy, same prompts and frames)."""
    from dyn3d.eval.registry import load_model

    frames = []
    for i, row in enumerate(make_rows(4, images_per_prompt=2, seed=3)):
        paths = []
        for j, img in enumerate(row["images"]):
            paths.append(tmp_path / f"q{i}_{j}.png")
            img.save(paths[-1])
        frames.append(paths)
    batch = [(f, f"Question {i}: how far did the camera move? A. 1 m B. 2 m") for i, f in enumerate(frames)]
    hf = load_model(f"hf:{tiny_qwen2_vl}", dtype="float32", device="cpu", max_new_tokens=12)
    vl = load_model(f"vllm:{tiny_qwen2_vl}", dtype="float32", max_new_tokens=12, max_model_len=512,
                    enforce_eager=True)
    assert vl.name == f"vllm:{tiny_qwen2_vl}"
    want, got = hf.generate(batch), vl.generate(batch)
    assert all(want) and len(got) == len(want)
    # vLLM's detokenizer holds back a trailing incomplete UTF-8 byte that hf shows as U+FFFD; one
    # miss is allowed for fp32 rounding in different kernels on a random model's near-tied logits
    same = [a.rstrip("\ufffd") == b.rstrip("\ufffd") for a, b in zip(want, got)]
    assert sum(same) >= len(batch) - 1, list(zip(want, got))
    assert all(len(os.path.commonprefix([a, b])) >= 10 for a, b in zip(want, got))


@needs_vllm
@pytest.mark.slow
def test_bench_eval_cli_with_vllm_spec(tiny_qwen2_vl, tmp_path_factory, tmp_path):
    """``dyn3d bench eval --model vllm:PATH`` runs and answers as ``--model hf:PATH``."""
    from dyn3d.cli import main
    from dyn3d.eval import read_results

    bench = cached_benchmark(tmp_path_factory)
    out = {}
    for kind, extra in (("hf", []), ("vllm", ["--model-arg", "enforce_eager=true"])):
        rc = main(["bench", "eval", "--data", str(bench), "--out", str(tmp_path / kind), "--model",
                   f"{kind}:{tiny_qwen2_vl}", "--dtype", "float32", "--max-new-tokens", "12",
                   "--no-progress", *extra])
        assert rc == 0
        out[kind] = {r["id"]: r["raw_response"] for r in read_results(tmp_path / kind / "results.jsonl")}
    assert out["vllm"].keys() == out["hf"].keys() and len(out["hf"]) > 0
    same = [out["hf"][k].rstrip("\ufffd") == out["vllm"][k].rstrip("\ufffd") for k in out["hf"]]
    assert sum(same) >= len(same) - 1
