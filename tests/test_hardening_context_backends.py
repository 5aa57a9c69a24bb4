"""Issue 22, class 2, for the ``internvl:`` and ``vllm:`` backends: a question longer than the model's
context is a failed row with the reason, never an answer (``hf:`` is in test_hardening_scores.py).

InternVL runs through its checkpoint's own chat helper (remote code), and no InternVL checkpoint
exists offline. The tests here build a tiny one from scratch: a real transformers language model
(Qwen2, 1 layer) under a config with InternVL's ``llm_config``, the tiny BPE tokenizer of
:mod:`dyn3d.models.tiny` with InternVL's image tokens, and a ``chat`` that builds and tokenizes its
query the way InternVL's helper does (conversation template, ``<image>`` → ``<img>``, context
tokens, ``</img>``) and generates with that model. It is saved and loaded back through
:meth:`InternVLChat.from_pretrained` (``AutoModel`` and ``AutoTokenizer``, as ``internvl:`` loads),
registered with the Auto classes rather than shipped as remote code, so no module is written
outside the test's folder.

vLLM is not importable here (it pins its own torch; docs/benchmarks.md, "vLLM"): the prompt count
is checked against the processor's own encoding, and the engine is a stand-in that refuses what
vLLM 0.35 refuses, with its message. The real engine's test runs where vllm is installed.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from _eval_fixtures import cached_benchmark, synthetic_rows, write_rows

from dyn3d.eval import build_prompt, evaluate
from dyn3d.eval.results import read_results
from dyn3d.models.base import ContextLengthError, FailedResponse, context_overflow

HAVE_VLLM = importlib.util.find_spec("vllm") is not None
LONG = "Q " + "very " * 600 + "long?\nA. a\nB. b\nC. c\nD. d"  # ~2400 tokens of the tiny tokenizer

def _evaluate_with_long_question(model, tmp_path: Path) -> tuple[dict, dict]:
    """Evaluate three questions, the second of them LONG, in one batch: (summary, rows by id)."""
    rows = synthetic_rows(3)
    rows[1]["question"] = LONG
    s = evaluate(write_rows(tmp_path / "d", rows), model, tmp_path / "o", progress=False, plots=False,
                 batch_size=3)
    return s, {r["id"]: r for r in read_results(tmp_path / "o" / "results.jsonl")}



# ---------------------------------------------------------------------------- a tiny InternVL


@dataclass
class _Conversation:
    """InternVL 2.5's conversation template (ChatML turns), enough for ``chat``."""

    system_message: str = "You are a helpful assistant."
    roles: tuple[str, str] = ("<|im_start|>user\n", "<|im_start|>assistant\n")
    sep: str = "<|im_end|>\n"
    messages: list = field(default_factory=list)

    def append_message(self, role, message):
        self.messages.append((role, message))

    def get_prompt(self):
        out = f"<|im_start|>system\n{self.system_message}{self.sep}"
        for role, message in self.messages:
            out += role + (message + self.sep if message else "")
        return out


def _tiny_internvl_classes():
    """``(config class, model class)``, registered with AutoConfig/AutoModel once per session."""
    import torch
    from transformers import (
        AutoConfig,
        AutoModel,
        PretrainedConfig,
        PreTrainedModel,
        Qwen2Config,
        Qwen2ForCausalLM,
    )

    if hasattr(_tiny_internvl_classes, "done"):
        return _tiny_internvl_classes.done

    class TinyInternVLChatConfig(PretrainedConfig):
        model_type = "dyn3d_test_internvl_chat"
        sub_configs = {"llm_config": Qwen2Config}

        def __init__(self, llm_config=None, num_image_token=4, **kwargs):
            self.llm_config = Qwen2Config(**llm_config) if isinstance(llm_config, dict) else llm_config or Qwen2Config()
            self.num_image_token = num_image_token
            super().__init__(**kwargs)

    class TinyInternVLChat(PreTrainedModel):
        config_class = TinyInternVLChatConfig

        def __init__(self, config):
            super().__init__(config)
            self.language_model = Qwen2ForCausalLM(config.llm_config)
            self.vision_proj = torch.nn.Linear(3, config.llm_config.hidden_size)  # tile mean colour
            self.num_image_token = config.num_image_token
            self.conv_template = _Conversation()
            self.system_message = self.conv_template.system_message
            self.fed: list[int] = []  # prompt lengths the language model read
            self.post_init()

        @torch.no_grad()
        def chat(self, tokenizer, pixel_values, question, generation_config, num_patches_list=None):
            conv = _Conversation(system_message=self.system_message)
            conv.append_message(conv.roles[0], question)
            conv.append_message(conv.roles[1], None)
            query = conv.get_prompt()
            for n in num_patches_list or []:
                query = query.replace("<image>", "<img>" + "<IMG_CONTEXT>" * self.num_image_token * n + "</img>", 1)
            ids = tokenizer(query, return_tensors="pt")["input_ids"]
            self.fed.append(ids.shape[1])
            embeds = self.language_model.get_input_embeddings()(ids)
            if pixel_values is not None:  # each tile's context tokens carry its mean colour
                ctx = ids[0] == tokenizer.convert_tokens_to_ids("<IMG_CONTEXT>")
                tiles = self.vision_proj(pixel_values.float().mean(dim=(2, 3)))
                embeds[0, ctx] = tiles.repeat_interleave(self.num_image_token, dim=0).to(embeds.dtype)
            out = self.language_model.generate(inputs_embeds=embeds, attention_mask=torch.ones_like(ids),
                                               pad_token_id=tokenizer.pad_token_id, **generation_config)
            return tokenizer.decode(out[0], skip_special_tokens=True)

    AutoConfig.register(TinyInternVLChatConfig.model_type, TinyInternVLChatConfig)
    AutoModel.register(TinyInternVLChatConfig, TinyInternVLChat)
    _tiny_internvl_classes.done = (TinyInternVLChatConfig, TinyInternVLChat)
    return _tiny_internvl_classes.done


@pytest.fixture(scope="module")
def tiny_internvl(tmp_path_factory) -> Path:
    """A tiny InternVL-like checkpoint folder: context 512 positions, 4 context tokens per tile."""
    from dyn3d.models.tiny import _build_tokenizer

    config_cls, model_cls = _tiny_internvl_classes()
    tok = _build_tokenizer(0)
    tok.add_tokens(["<img>", "</img>", "<IMG_CONTEXT>"], special_tokens=True)
    llm = dict(vocab_size=len(tok), hidden_size=32, intermediate_size=64, num_hidden_layers=1,
               num_attention_heads=2, num_key_value_heads=1, max_position_embeddings=512)  # fmt: skip
    out = tmp_path_factory.mktemp("tiny_internvl")
    model_cls(config_cls(llm_config=llm, num_image_token=4)).save_pretrained(out)
    tok.save_pretrained(out)
    return out


def _frames(root: Path, n: int) -> list[Path]:
    from PIL import Image

    paths = []
    for i in range(n):
        paths.append(root / f"f{i}.png")
        Image.fromarray(np.full((24, 32, 3), 40 * i, np.uint8)).save(paths[-1])
    return paths


@pytest.mark.slow  # imports transformers
def test_internvl_counts_what_its_chat_helper_feeds_and_stops_at_the_context(tiny_internvl, tmp_path):
    from dyn3d.models.internvl import InternVLChat

    model = InternVLChat.from_pretrained(tiny_internvl, dtype="float32", device="cpu", max_new_tokens=3)
    assert model.context_length() == 512
    frames = _frames(tmp_path, 3)
    asked = [([], "Q?\nA. a\nB. b"), (frames, "How far?\nA. 1 m\nB. 2 m"), (frames[:1], "Q " + "x " * 40)]
    answers = model.generate(asked)
    assert all(isinstance(a, str) and not isinstance(a, FailedResponse) for a in answers)
    # the count is what the chat helper tokenized, frames included (4 context tokens + 2 per frame)
    assert [model.prompt_tokens(len(f), p) for f, p in asked] == model.model.fed
    assert model.model.fed[1] - model.prompt_tokens(0, asked[1][1]) >= 3 * (4 + 2)
    # at the boundary: prompt + max_new_tokens == 512 is asked, one more token is a failed response
    n = model.prompt_tokens(3, asked[1][1])
    model.max_new_tokens = 512 - n
    model.model.fed.clear()
    assert not isinstance(model.generate([asked[1]])[0], FailedResponse) and model.model.fed == [n]
    model.max_new_tokens += 1
    (failed,) = model.generate([asked[1]])
    assert isinstance(failed, FailedResponse) and model.model.fed == [n]  # never sent to chat
    assert failed.error == context_overflow(n, 513 - n, 512)
    with pytest.raises(ContextLengthError, match="exceeds the model's context of 512 tokens"):
        model.check_context(3, asked[1][1])


@pytest.mark.slow  # imports transformers
def test_internvl_question_longer_than_the_context_is_a_failed_row(tiny_internvl, tmp_path):
    from dyn3d.models.internvl import InternVLChat

    model = InternVLChat.from_pretrained(tiny_internvl, dtype="float32", device="cpu", max_new_tokens=4)
    # the hazard is real: the chat helper itself answers past its 512 positions, silently
    assert isinstance(model.model.chat(model.tokenizer, None, LONG, {"max_new_tokens": 2}), str)
    assert model.model.fed[-1] > 512
    model.model.fed.clear()
    s, res = _evaluate_with_long_question(model, tmp_path)
    n = model.prompt_tokens(0, build_prompt(LONG))
    assert res["q00001"]["error"] == context_overflow(n, 4, 512) and n > 2000
    assert res["q00001"]["predicted_answer"] is None and not res["q00001"]["is_correct"]
    assert not res["q00000"].get("error") and not res["q00002"].get("error")
    assert s["failed"] == 1 and s["total"] == 2 and len(model.model.fed) == 2  # the long one never asked


@pytest.mark.slow  # imports transformers, renders the hand-made benchmark
def test_internvl_frames_count_against_the_context(tiny_internvl, tmp_path_factory, tmp_path):
    """8 frames of 4 context tokens each push a prompt that fits without them over the context."""
    from dyn3d.models.internvl import InternVLChat

    bench = cached_benchmark(tmp_path_factory)
    model = InternVLChat.from_pretrained(tiny_internvl, dtype="float32", device="cpu", max_new_tokens=4)
    s1 = evaluate(bench, model, tmp_path / "fits", progress=False, plots=False, sample_size=2)
    assert s1.get("failed", 0) == 0 and s1["total"] == 2 and len(model.model.fed) == 2
    longest = max(model.model.fed)
    model.max_new_tokens = 512 - longest + 1  # the longest question no longer fits, frames included
    s2 = evaluate(bench, model, tmp_path / "over", progress=False, plots=False, sample_size=2)
    rows = read_results(tmp_path / "over" / "results.jsonl")
    assert s2["failed"] >= 1 and len(model.model.fed) == 2 + 2 - s2["failed"]
    assert any(f"prompt of {longest} tokens (frames included)" in (r.get("error") or "") for r in rows)


# ---------------------------------------------------------------------------- vLLM


class _VLLMValidationError(Exception):
    """vLLM 0.35's request validation error (an ``Exception``, no ``ValueError``)."""


class _StandInLLM:
    """``vllm.LLM`` where vllm cannot run: each prompt is counted by the processor's own encoding
    (what vLLM's Qwen2-VL processing expands) and refused as vLLM 0.35 refuses it, with its message;
    a refusal drops the whole call, as ``LLM.generate`` aborts the requests it already added."""

    def __init__(self, processor, max_model_len: int, *, says_max_model_len: bool = True, vocab: int = 0):
        from types import SimpleNamespace

        self.processor, self.limit = processor, max_model_len
        self.calls: list[int] = []
        if says_max_model_len:
            self.llm_engine = SimpleNamespace(model_config=SimpleNamespace(
                max_model_len=max_model_len, get_vocab_size=lambda: vocab))  # fmt: skip

    def generate(self, prompts, params, use_tqdm=False):
        from types import SimpleNamespace

        from dyn3d.models.policy import processor_inputs

        self.calls.append(len(prompts))
        for p in prompts:
            images = p.get("multi_modal_data", {}).get("image", [])
            n = int(processor_inputs(self.processor, [p["prompt"]], images)["attention_mask"].sum())
            if n > self.limit:
                raise _VLLMValidationError(
                    f"The decoder prompt (length {n}) is longer than the maximum model length of {self.limit}. "
                    "Make sure that `max_model_len` is no smaller than the number of text tokens plus "
                    "multimodal tokens.")  # fmt: skip
            if n == self.limit:
                raise _VLLMValidationError(
                    f"The decoder prompt (length {n}) plus the number of requested output tokens (at least 1) "
                    f"is longer than the maximum model length of {self.limit}. Make sure that ...")  # fmt: skip
        return [SimpleNamespace(outputs=[SimpleNamespace(text="<answer>A</answer>")]) for _ in prompts]


@pytest.fixture(scope="module")
def tiny_qwen2_vl(tmp_path_factory) -> Path:
    from dyn3d.models.tiny import build_tiny_vlm
    from dyn3d.models.vllm import TINY_TEXT_CONFIG

    return build_tiny_vlm(tmp_path_factory.mktemp("tiny_vllm"), arch="qwen2_vl", text_config=TINY_TEXT_CONFIG)


def _vllm_chat(path: Path, llm, **kwargs):
    import json

    from dyn3d.models.loading import set_max_pixels
    from dyn3d.models.vllm import VLLMChat, _load_processor

    proc = _load_processor(str(path))
    set_max_pixels(proc, 56 * 56 * 4)  # as VLLMChat.from_pretrained sets the engine's budget
    return VLLMChat(llm(proc), proc, json.loads((path / "config.json").read_text()), **kwargs)


@pytest.fixture
def fake_vllm_module(monkeypatch):
    """``from vllm import SamplingParams`` where vllm is absent (it only carries the settings)."""
    import sys
    import types

    if HAVE_VLLM:
        return
    mod = types.ModuleType("vllm")
    mod.SamplingParams = lambda **kw: types.SimpleNamespace(**kw)
    monkeypatch.setitem(sys.modules, "vllm", mod)


@pytest.mark.slow  # imports transformers
def test_vllm_prompt_count_is_the_processors_without_processing_pixels_twice(tiny_vlm_any_dir, monkeypatch):
    """On the three tiny Qwen-VL families (Qwen3-VL's image tokens differ from Qwen2's)."""
    from PIL import Image

    import dyn3d.models.vllm as vllm_mod
    from dyn3d.models.policy import processor_inputs

    chat = _vllm_chat(tiny_vlm_any_dir, lambda p: None)
    cases = [[], [(240, 320)], [(240, 320), (100, 60), (480, 640)]]
    images = [[Image.fromarray(np.zeros((h, w, 3), np.uint8)) for h, w in sizes] for sizes in cases]
    texts = [chat.prompt_text(len(im), "How far?\nA. 1 m\nB. 2 m") for im in images]
    want = [int(processor_inputs(chat.processor, [t], im)["attention_mask"].sum()) for t, im in zip(texts, images)]
    assert want[2] - want[0] > 3 * 4  # the frames count
    with monkeypatch.context() as m:  # the count from the image sizes: no pixels processed
        m.setattr(vllm_mod, "processor_inputs", lambda *a: pytest.fail("pixels processed"))
        assert [chat.prompt_tokens(im, t) for t, im in zip(texts[1:], images[1:])] == want[1:]
    monkeypatch.setattr(chat.processor, "_get_num_multimodal_tokens", None)  # a processor that cannot say
    assert [chat.prompt_tokens(im, t) for t, im in zip(texts, images)] == want


@pytest.mark.slow  # imports transformers
def test_vllm_question_longer_than_max_model_len_is_a_failed_row(tiny_qwen2_vl, fake_vllm_module, tmp_path):
    engines = []

    def engine(proc):
        engines.append(_StandInLLM(proc, 512, vocab=600))
        return engines[-1]

    chat = _vllm_chat(tiny_qwen2_vl, engine, max_new_tokens=4)
    assert chat.max_model_len() == 512
    s, res = _evaluate_with_long_question(chat, tmp_path)
    n = chat.prompt_tokens([], chat.prompt_text(0, build_prompt(LONG)))
    assert res["q00001"]["error"] == context_overflow(n, 4, 512, context="vLLM's max_model_len") and n > 2000
    assert not res["q00000"].get("error") and not res["q00002"].get("error")
    assert s["failed"] == 1 and s["total"] == 2 and engines[0].calls == [2]  # never sent: the batch runs
    # at the boundary: prompt + max_tokens == max_model_len is asked, one more is a failed response
    short = build_prompt(synthetic_rows(3)[0]["question"])  # the first question asked above
    k = chat.prompt_tokens([], chat.prompt_text(0, short))
    assert chat.generate([([], short)], max_tokens=512 - k) == ["<answer>A</answer>"]
    (failed,) = chat.generate([([], short)], max_tokens=513 - k)
    assert failed.error == context_overflow(k, 513 - k, 512, answer="max_tokens", context="vLLM's max_model_len")
    assert engines[0].calls == [2, 1]


@pytest.mark.slow  # imports transformers
def test_vllm_refusing_a_prompt_fails_that_question_alone(tiny_qwen2_vl, fake_vllm_module, tmp_path):
    """An engine that does not say its max_model_len: vLLM's own refusal, which drops the whole
    batch, becomes a failed row for the long question; the others are asked again and answered."""
    engines = []

    def engine(proc):
        engines.append(_StandInLLM(proc, 512, says_max_model_len=False))
        return engines[-1]

    chat = _vllm_chat(tiny_qwen2_vl, engine, max_new_tokens=4, suppress_vision_tokens=False)
    assert chat.max_model_len() is None
    s, res = _evaluate_with_long_question(chat, tmp_path)
    n = chat.prompt_tokens([], chat.prompt_text(0, build_prompt(LONG)))
    assert res["q00001"]["error"] == (f"vLLM refused the prompt: The decoder prompt (length {n}) is longer "
                                      "than the maximum model length of 512")  # fmt: skip
    assert not res["q00000"].get("error") and not res["q00002"].get("error")
    assert s["failed"] == 1 and s["total"] == 2 and engines[0].calls == [3, 1, 1, 1]
    # any other engine error is not a context error: it is raised, as before
    engines[0].generate = lambda *a, **k: (_ for _ in ()).throw(RuntimeError("CUDA error: out of memory"))
    with pytest.raises(RuntimeError, match="out of memory"):
        chat.generate([([], "Q?")])


@pytest.mark.skipif(not HAVE_VLLM, reason="vllm is not importable here (it runs in its own venv: docs/benchmarks.md)")
@pytest.mark.slow
def test_vllm_engine_long_question_is_a_failed_row(tiny_qwen2_vl, tmp_path):
    """The real engine: the pre-check's failed row, and vLLM's own refusal converted."""
    from vllm import SamplingParams

    from dyn3d.eval.registry import load_model

    chat = load_model(f"vllm:{tiny_qwen2_vl}", dtype="float32", max_new_tokens=8, max_model_len=512,
                      enforce_eager=True)  # fmt: skip
    assert chat.max_model_len() == 512
    s, res = _evaluate_with_long_question(chat, tmp_path)
    assert "exceeds vLLM's max_model_len of 512 tokens" in res["q00001"]["error"]
    assert s["failed"] == 1 and s["total"] == 2
    (refused,) = chat._engine_generate([{"prompt": chat.prompt_text(0, build_prompt(LONG))}],
                                       SamplingParams(max_tokens=4))  # fmt: skip
    assert isinstance(refused, FailedResponse) and "vLLM refused the prompt" in refused.error
