"""Tiny offline VLMs load through the real loading path and run forward/generate with images."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest
import torch
from PIL import Image

from dyn3d.models.loading import load_vlm, video_free_processor_class
from dyn3d.models.tiny import TINY_SPECIAL_TOKENS, build_tiny_vlm


def _image(size: int, seed: int = 0) -> Image.Image:
    rng = np.random.default_rng(seed)
    return Image.fromarray(rng.integers(0, 255, (size, size, 3), dtype=np.uint8))


def test_tiny_vlm_loads_and_runs(tiny_vlm_any_dir):
    model, processor = load_vlm(tiny_vlm_any_dir)
    arch = json.loads((tiny_vlm_any_dir / "dyn3d_tiny.json").read_text())["arch"]
    assert model.config.model_type == arch
    tok = processor.tokenizer
    # special tokens first, ids 0..6, never split
    assert [tok.convert_tokens_to_ids(t) for t in TINY_SPECIAL_TOKENS] == list(range(7))
    assert tok.eos_token == "<|im_end|>" and tok.pad_token == "<|endoftext|>"
    assert tok.padding_side == "left"
    assert tok.tokenize("<|image_pad|>") == ["<|image_pad|>"]
    n_params = sum(p.numel() for p in model.parameters())
    assert 150_000 < n_params < 350_000

    size = 64 if arch == "qwen3_vl" else 56
    messages = [
        {
            "role": "user",
            "content": [{"type": "image"}, {"type": "image"}, {"type": "text", "text": "Where?"}],
        }
    ]
    text = processor.apply_chat_template(messages, add_generation_prompt=True, tokenize=False)
    assert text.endswith("<|im_start|>assistant\n")
    assert text.count("<|image_pad|>") == 2
    inputs = processor(
        text=[text], images=[[_image(size, 0), _image(size, 1)]], return_tensors="pt", padding=True
    )
    image_id = model.config.image_token_id
    assert int((inputs["input_ids"] == image_id).sum()) == 8  # 4 LLM tokens per image
    assert inputs["image_grid_thw"].shape == (2, 3)
    with torch.no_grad():
        logits = model(**inputs).logits
    assert logits.shape == (1, inputs["input_ids"].shape[1], len(tok))
    assert torch.isfinite(logits).all()


def test_tiny_vlm_deterministic(tmp_path):
    a = build_tiny_vlm(tmp_path / "a", seed=3)
    b = build_tiny_vlm(tmp_path / "b", seed=3)
    c = build_tiny_vlm(tmp_path / "c", seed=4)

    def digest(d):
        return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(d.iterdir())}

    assert digest(a) == digest(b)
    assert digest(a)["model.safetensors"] != digest(c)["model.safetensors"]


def test_bad_arch_and_processor_type(tmp_path):
    with pytest.raises(ValueError, match="arch"):
        build_tiny_vlm(tmp_path, arch="llava")
    with pytest.raises(ValueError, match="model_type"):
        video_free_processor_class("llava")


def test_load_vlm_options(tiny_vlm_dir, tmp_path):
    model, processor = load_vlm(tiny_vlm_dir, dtype="float64", device="cpu", max_pixels=28 * 28)
    assert next(model.parameters()).dtype == torch.float64
    assert processor.image_processor.size.longest_edge == 28 * 28
    with pytest.raises(ValueError, match="dtype"):
        load_vlm(tiny_vlm_dir, dtype="float77")
    with pytest.raises(ValueError, match="adapter_config.json"):
        load_vlm(tiny_vlm_dir, adapter_path=tmp_path)


def test_load_vlm_with_adapter(tiny_vlm_dir, tmp_path):
    from peft import LoraConfig, get_peft_model

    model, _ = load_vlm(tiny_vlm_dir)
    peft_model = get_peft_model(
        model,
        LoraConfig(r=4, lora_alpha=8, target_modules=["q_proj", "v_proj"], init_lora_weights=False),
    )
    peft_model.save_pretrained(tmp_path / "adapter")
    loaded, _ = load_vlm(tiny_vlm_dir, adapter_path=tmp_path / "adapter")
    assert type(loaded).__name__.startswith("Peft")
    ids = torch.tensor([[1, 20, 30, 40]])
    with torch.no_grad():
        assert torch.allclose(peft_model(input_ids=ids).logits, loaded(input_ids=ids).logits)
