"""Answer-only SFT on the tiny VLM and merge_adapter."""

from __future__ import annotations

import pytest
import torch
from _rl_fixtures import make_rows

from dyn3d.rl import AnswerOnlySFT, SFTConfig, SFTDataset, merge_adapter

pytestmark = pytest.mark.usefixtures("one_thread")


def _sft_rows(n=6):
    rows = make_rows(n, images_per_prompt=1)
    return [
        {"messages": [{"role": "user", "content": r["prompt"]}, {"role": "assistant", "content": "ABCD"[i % 2]}],
         "images": r["images"]}
        for i, r in enumerate(rows)
    ]  # fmt: skip


def _cfg(model_dir, out, **kw):
    base = dict(model_name_or_path=str(model_dir), output_dir=str(out), dtype="float32", max_pixels=None,
                learning_rate=1e-2, gradient_accumulation_steps=2, eval_fraction=0.0, max_steps=6,
                warmup_ratio=0.0, progress_bar=False, save_steps=3, lora_target_modules=["q_proj", "v_proj", "lm_head"])  # fmt: skip
    base.update(kw)
    return SFTConfig(**base)


def test_answer_only_labels(tiny_vlm_dir, tmp_path):
    """The loss covers exactly the assistant turn: letter + end-of-turn tokens, not the prompt."""
    from dyn3d.models.policy import assistant_turn_ids

    sft = AnswerOnlySFT(
        _cfg(tiny_vlm_dir, tmp_path, max_steps=1), train_dataset=SFTDataset(_sft_rows(2))
    )
    tok = sft.tokenizer
    enc, ans = sft._sample(0)
    assert tok.decode(ans) == "A<|im_end|>\n"
    assert tok.decode(enc["input_ids"][0]).endswith("<|im_start|>assistant\n")
    msgs = [{"role": "user", "content": [{"type": "text", "text": "q"}]}]
    assert tok.decode(assistant_turn_ids(sft.processor, msgs, "C")) == "C<|im_end|>\n"
    # loss equals the mean NLL of those tokens computed by hand from the full sequence
    from dyn3d.rl.collate import collate_prompts

    prompts = collate_prompts([enc], sft.pad_token_id)
    full = torch.cat([prompts["input_ids"], torch.tensor([ans])], dim=1)
    inputs = dict(prompts, input_ids=full, attention_mask=torch.ones_like(full),
                  mm_token_type_ids=torch.cat([prompts["mm_token_type_ids"], torch.zeros(1, len(ans), dtype=torch.long)], 1))  # fmt: skip
    with torch.no_grad():
        logits = sft._unwrapped(**inputs).logits[0].float()
        lp = torch.log_softmax(logits[-len(ans) - 1 : -1], -1).gather(
            -1, torch.tensor(ans)[:, None]
        )
        loss, _, _ = sft._loss([0])
    assert loss.item() == pytest.approx(-lp.mean().item(), abs=1e-5)


def test_sft_learns_and_merges(tiny_vlm_dir, tmp_path):
    from dyn3d.models.loading import load_vlm

    rows = _sft_rows(6)
    sft = AnswerOnlySFT(_cfg(tiny_vlm_dir, tmp_path / "sft", eval_fraction=0.34, eval_steps=3),
                        train_dataset=SFTDataset(rows))  # fmt: skip
    assert len(sft.eval_indices) == 2 and not set(sft.eval_indices) & set(sft.train_indices)
    out = sft.train()
    losses = [m["loss"] for m in sft.history]
    assert out["step"] == 6 and losses[-1] < losses[0] * 0.7, losses
    assert "eval_loss" in sft.history[2] and "eval_accuracy" in sft.history[-1]
    assert (tmp_path / "sft" / "checkpoint-3" / "optimizer.pt").is_file()
    assert (tmp_path / "sft" / "adapter" / "adapter_model.safetensors").is_file()
    merged_dir = merge_adapter(
        tiny_vlm_dir, tmp_path / "sft" / "adapter", tmp_path / "merged", dtype="float32"
    )
    merged, _ = load_vlm(merged_dir)
    peft_model, _ = load_vlm(tiny_vlm_dir, adapter_path=tmp_path / "sft" / "adapter")
    ids = torch.tensor([[1, 20, 30, 40, 50]])
    with torch.no_grad():
        torch.testing.assert_close(
            merged(input_ids=ids).logits, peft_model(input_ids=ids).logits, atol=1e-5, rtol=1e-5
        )
    assert not any("lora" in n for n, _ in merged.named_parameters())
    with pytest.raises(ValueError, match="not empty"):
        merge_adapter(tiny_vlm_dir, tmp_path / "sft" / "adapter", tmp_path / "merged")


@pytest.mark.slow
def test_sft_resume_matches(tiny_vlm_dir, tmp_path):
    import shutil

    full = AnswerOnlySFT(_cfg(tiny_vlm_dir, tmp_path / "a"), train_dataset=SFTDataset(_sft_rows()))
    full.train()
    shutil.copytree(tmp_path / "a" / "checkpoint-3", tmp_path / "b" / "checkpoint-3")
    resumed = AnswerOnlySFT(
        _cfg(tiny_vlm_dir, tmp_path / "b", resume_from="latest"),
        train_dataset=SFTDataset(_sft_rows()),
    )
    resumed.train()
    assert [m["loss"] for m in full.history[3:]] == [m["loss"] for m in resumed.history]


def test_sft_dataset_errors():
    rows = _sft_rows(1)
    rows[0]["images"] = rows[0]["images"] * 2
    with pytest.raises(ValueError, match="1 '<image>' markers but 2 images"):
        SFTDataset(rows)
    with pytest.raises(ValueError, match="roles"):
        SFTDataset(
            [
                {
                    "messages": [
                        {"role": "assistant", "content": "A"},
                        {"role": "user", "content": "q"},
                    ]
                }
            ]
        )
    with pytest.raises(ValueError, match="warmup_ratio"):
        SFTConfig(warmup_ratio=2.0)


def test_sft_full_finetuning_without_lora(tiny_vlm_dir, tmp_path):
    """use_lora=False (as GSPOConfig has): no LoRA module is added, the base weights themselves change,
    the vision tower trains too when lora_exclude_regex matches nothing, and the final model is a full
    checkpoint that loads without an adapter."""
    from safetensors.torch import load_file

    from dyn3d.models.loading import load_vlm

    sft = AnswerOnlySFT(_cfg(tiny_vlm_dir, tmp_path / "full", use_lora=False, lora_exclude_regex=r"(?!)",
                             max_steps=3, save_steps=3),
                        train_dataset=SFTDataset(_sft_rows(4)))  # fmt: skip
    model = sft._unwrapped
    assert not any("lora_" in n for n, _ in model.named_modules())
    before = {n: p.detach().clone() for n, p in model.named_parameters()}
    assert all(p.requires_grad for p in model.parameters())
    sft.train()
    after = dict(model.named_parameters())
    changed = {n for n in before if not torch.equal(before[n], after[n].detach())}
    assert any("visual" in n for n in changed) and any("language_model" in n for n in changed)
    final = tmp_path / "full" / "adapter"
    assert (final / "config.json").is_file() and not (final / "adapter_config.json").exists()
    saved = load_file(str(final / "model.safetensors"))
    assert not any("lora_" in k for k in saved)
    reloaded, _ = load_vlm(final, dtype="float32")
    name = next(n for n in changed if "language_model" in n)
    assert torch.equal(dict(reloaded.named_parameters())[name].detach(), after[name].detach())
