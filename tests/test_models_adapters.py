"""VLM adapters: HFPolicy (tiny offline Qwen-VL end to end), InternVL (mocked chat), OpenAI HTTP (stub)."""

import base64
import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest
from _eval_fixtures import cached_benchmark

from dyn3d.eval import build_prompt, evaluate, load_model, read_results
from dyn3d.models.base import VLM
from dyn3d.models.internvl import InternVLChat, internvl_pixel_values, internvl_question
from dyn3d.models.openai_compat import OpenAIChat
from dyn3d.models.policy import HFPolicy, chat_messages


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    return cached_benchmark(tmp_path_factory)


# --- hf -------------------------------------------------------------------------------------


def test_qwen_message_layout_golden():
    msgs = chat_messages("Q?\n\nPlease answer with the option letter.", 3)
    assert msgs == [{"role": "user", "content": [
        {"type": "image"}, {"type": "image"}, {"type": "image"},
        {"type": "text", "text": "Q?\n\nPlease answer with the option letter."},
    ]}]


@pytest.mark.slow
def test_hf_tiny_vlm_end_to_end(bench, tiny_vlm_dir, tmp_path):
    model = load_model(f"hf:{tiny_vlm_dir}", max_pixels=56 * 56, max_new_tokens=8, device="cpu")
    assert isinstance(model, VLM) and isinstance(model, HFPolicy)
    text = model.prompt_text(2, "Q?")
    assert text.count("<|image_pad|>") == 2 and text.endswith("<|im_start|>assistant\n")
    assert text.index("<|image_pad|>") < text.index("Q?")  # images first, then the text
    s = evaluate(bench, model, tmp_path / "h", progress=False, plots=False, batch_size=4,
                 model_name="tiny")
    rows = read_results(tmp_path / "h" / "results.jsonl")
    n = s["total"]
    assert n == len(rows) == 17 and len({r["id"] for r in rows}) == n
    assert 0.0 <= s["parse_rate"] <= 1.0 and 0.0 <= s["accuracy"] <= s["parse_rate"]
    assert s["parsed"] == sum(r["predicted_answer"] is not None for r in rows)
    assert all(isinstance(r["raw_response"], str) for r in rows)
    # greedy decoding with left padding: the same questions give the same responses in any batch size
    again = model.generate([(rows[0]["frame_paths"], build_prompt(rows[0]["question"]))])
    assert again == [rows[0]["raw_response"]]
    (tmp_path / "ids.txt").write_text("\n".join(r["id"] for r in rows[:6]))
    evaluate(bench, model, tmp_path / "b1", progress=False, plots=False, batch_size=1,
             sample_file=tmp_path / "ids.txt")
    single = {r["id"]: r["raw_response"] for r in read_results(tmp_path / "b1" / "results.jsonl")}
    assert single == {r["id"]: r["raw_response"] for r in rows[:6]}


@pytest.mark.slow
def test_hf_text_only_and_mixed_batches(tiny_vlm_dir, bench):
    model = HFPolicy.from_pretrained(tiny_vlm_dir, max_pixels=56 * 56, max_new_tokens=4, device="cpu")
    frames = sorted((bench / "frames" / "scene0" / "video_rotation").glob("*.jpg"))[:2]
    out = model.generate([(frames, "A?"), ([], "B?"), (frames, "C?")])
    assert len(out) == 3 and all(isinstance(o, str) for o in out)
    assert model.generate([([], "B?")]) == [out[1]]


@pytest.mark.slow
def test_hf_every_tiny_family(tiny_vlm_any_dir, bench):
    model = HFPolicy.from_pretrained(tiny_vlm_any_dir, max_pixels=64 * 64, max_new_tokens=3, device="cpu")
    frames = sorted((bench / "frames" / "scene0" / "video_translation").glob("*.jpg"))[:3]
    out = model.generate([(frames, "Q?"), (frames[:1], "R?")])
    assert len(out) == 2 and all(isinstance(o, str) for o in out)


@pytest.mark.slow
def test_hf_peft_adapter_and_dtype(tiny_vlm_dir, bench, tmp_path):
    import torch
    from peft import LoraConfig, PeftModel, get_peft_model

    from dyn3d.models.loading import load_vlm

    base, _ = load_vlm(tiny_vlm_dir)
    cfg = LoraConfig(r=2, lora_alpha=4, target_modules=["q_proj", "v_proj"], init_lora_weights=False)
    peft_model = get_peft_model(base, cfg)
    peft_model.save_pretrained(tmp_path / "adapter")
    model = HFPolicy.from_pretrained(tiny_vlm_dir, adapter=tmp_path / "adapter", dtype="float64",
                                     max_pixels=56 * 56, max_new_tokens=6, device="cpu")
    assert isinstance(model.model, PeftModel)
    assert next(model.model.parameters()).dtype == torch.float64
    s = evaluate(bench, model, tmp_path / "o", progress=False, plots=False, sample_size=2)
    assert s["total"] == 2 and s["protocol"]["max_new_tokens"] == 6
    assert s["protocol"]["max_pixels"] == 56 * 56 and "float64" in s["protocol"]["dtype"]


# --- InternVL ---------------------------------------------------------------------------------


def test_internvl_prompt_golden():
    prompt = build_prompt("How did the camera move?\nA. pure rotation\nB. pure translation")
    assert internvl_question(3, prompt) == (
        "Frame 1: <image>\nFrame 2: <image>\nFrame 3: <image>\n"
        "How did the camera move?\nA. pure rotation\nB. pure translation\n\n"
        "Please answer with the option letter."
    )


class _MockInternVL:
    """The remote-code chat interface: chat(tokenizer, pixel_values, question, generation_config, ...)."""

    dtype = None
    device = "cpu"

    def __init__(self):
        self.calls = []

    def chat(self, tokenizer, pixel_values, question, generation_config, num_patches_list=None):
        self.calls.append((pixel_values, question, generation_config, num_patches_list))
        return "Answer: C"


def test_internvl_with_mock_chat(bench, tmp_path):
    import torch

    mock = _MockInternVL()
    model = InternVLChat(mock, tokenizer="tok", max_new_tokens=32)
    s = evaluate(bench, model, tmp_path / "i", progress=False, plots=False, batch_size=3, sample_size=4)
    assert len(mock.calls) == s["total"] == 4 and s["parse_rate"] == 1.0
    pv, question, cfg, patches = mock.calls[0]
    assert pv.shape == (8, 3, 448, 448) and pv.dtype == torch.float32
    assert patches == [1] * 8
    assert cfg == {"max_new_tokens": 32, "do_sample": False}
    assert question.startswith("Frame 1: <image>\nFrame 2: <image>\n") and question.count("<image>") == 8
    assert question.endswith("\n\nPlease answer with the option letter.")


def test_internvl_pixel_values_normalisation(tmp_path):
    from PIL import Image

    p = tmp_path / "f.png"
    Image.fromarray(np.full((30, 50, 3), 255, np.uint8)).save(p)
    pv = internvl_pixel_values([p])
    assert pv.shape == (1, 3, 448, 448)
    want = (1.0 - np.array([0.485, 0.456, 0.406])) / np.array([0.229, 0.224, 0.225])
    np.testing.assert_allclose(pv[0, :, 100, 100].numpy(), want, rtol=1e-5)


# --- OpenAI-compatible HTTP ---------------------------------------------------------------------


class _Stub(BaseHTTPRequestHandler):
    fail_first = 0
    received: list = []

    def do_POST(self):  # noqa: N802 (http.server API)
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        cls = type(self)
        cls.received.append((self.path, dict(self.headers), body))
        if cls.fail_first > 0:
            cls.fail_first -= 1
            self.send_response(500)
            self.end_headers()
            self.wfile.write(b"overloaded")
            return
        n_images = sum(p["type"] == "image_url" for p in body["messages"][0]["content"])
        reply = {"choices": [{"message": {"role": "assistant", "content": f"{n_images} frames. Answer: B"}}]}
        data = json.dumps(reply).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, *args):
        pass


@pytest.fixture
def stub_server():
    _Stub.fail_first, _Stub.received = 0, []
    server = ThreadingHTTPServer(("127.0.0.1", 0), _Stub)
    t = threading.Thread(target=server.serve_forever, daemon=True)
    t.start()
    yield f"http://127.0.0.1:{server.server_address[1]}/v1"
    server.shutdown()
    server.server_close()


def test_openai_500_then_success(stub_server, bench):
    _Stub.fail_first = 1
    model = load_model(f"openai:{stub_server}@tiny-model", backoff=0.01, concurrency=1, api_key="k")
    frames = sorted((bench / "frames" / "scene0" / "video_smooth").glob("*.jpg"))[:3]
    out = model.generate([(frames, "Q?")])
    assert out == ["3 frames. Answer: B"]
    assert len(_Stub.received) == 2  # the 500, then the retry
    path, headers, body = _Stub.received[-1]
    assert path == "/v1/chat/completions"
    assert headers["Authorization"] == "Bearer k"
    assert body["model"] == "tiny-model" and body["max_tokens"] == 256 and body["temperature"] == 0.0
    content = body["messages"][0]["content"]
    assert [p["type"] for p in content] == ["image_url"] * 3 + ["text"] and content[-1]["text"] == "Q?"
    url = content[0]["image_url"]["url"]
    assert url.startswith("data:image/jpeg;base64,")
    assert base64.b64decode(url.split(",", 1)[1]) == Path(frames[0]).read_bytes()


def test_openai_gives_up_after_retries(stub_server):
    _Stub.fail_first = 10
    model = OpenAIChat(stub_server, "m", retries=2, backoff=0.01)
    (out,) = model.generate([([], "Q?")])  # a failed response (an error row), not an exception
    assert out == "" and "HTTP 500" in out.error and "after 3 tries" in out.error
    assert len(_Stub.received) == 3


def test_openai_full_eval_concurrent(stub_server, bench, tmp_path):
    model = OpenAIChat(stub_server, "m", backoff=0.01, concurrency=4)
    s = evaluate(bench, model, tmp_path / "o", progress=False, plots=False, batch_size=5)
    assert s["total"] == 17 and s["parse_rate"] == 1.0
    assert all(r["raw_response"] == "8 frames. Answer: B" for r in read_results(tmp_path / "o" / "results.jsonl"))


def test_openai_unreachable_and_bad_url():
    with pytest.raises(ValueError, match="http"):
        OpenAIChat("127.0.0.1:9/v1", "m")
    model = OpenAIChat("http://127.0.0.1:9/v1", "m", retries=1, backoff=0.01, timeout=1)
    (out,) = model.generate([([], "Q?")])
    assert out == "" and "connection failed" in out.error and "after 2 tries" in out.error
