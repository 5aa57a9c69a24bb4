"""HFPolicy (issue 15): the object ``bench eval`` evaluates is the object the trainers train.

Evaluate, take one training step, evaluate again, all through one :class:`HFPolicy`; and the one
message builder reproduces what evaluation (``HFVLM``/``qwen_messages``) and training
(``rl.data.build_messages``) produced before they were merged.
"""

from __future__ import annotations

import pytest
import torch
from _eval_fixtures import cached_benchmark
from _rl_fixtures import digit_reward, make_rows
from PIL import Image

from dyn3d.eval import build_prompt, evaluate, load_model, read_results
from dyn3d.models import VLM, HFPolicy, build_tiny_vlm
from dyn3d.models.images import ImageNotFoundError, load_images
from dyn3d.models.policy import chat_messages
from dyn3d.rl.collate import encode_prompt

# Captured from the pre-merge code: qwen_messages(2, PROMPT) (evaluation) and
# rl.data.build_messages("<image><image>" + PROMPT, 2) (training) both gave this.
PROMPT = "Q?\n\nPlease answer with the option letter."
GOLDEN_TWO_FRAMES = [
    {
        "role": "user",
        "content": [
            {"type": "image"},
            {"type": "image"},
            {"type": "text", "text": PROMPT},
        ],
    }
]
# rl.data.build_messages("A<image>B<image>", 2, system_prompt="S")
GOLDEN_MARKERS_SYSTEM = [
    {"role": "system", "content": "S"},
    {
        "role": "user",
        "content": [
            {"type": "text", "text": "A"},
            {"type": "image"},
            {"type": "text", "text": "B"},
            {"type": "image"},
        ],
    },
]
# HFVLM.prompt_text(2, "Q?") and its input_ids on the tiny Qwen2.5-VL (seed 0), two 56×56 frames,
# max_pixels 56·56; rl.collate.encode_prompt gave the same ids.
GOLDEN_TEXT = (
    "<|im_start|>user\n<|vision_start|><|image_pad|><|vision_end|><|vision_start|><|image_pad|>"
    "<|vision_end|>Q?<|im_end|>\n<|im_start|>assistant\n"
)
GOLDEN_IDS = [1, 91, 89, 268, 205, 3, 5, 5, 5, 5, 4, 3, 5, 5, 5, 5, 4, 55, 37, 2, 205, 1, 303, 89,
              79, 89, 276, 90, 205]  # fmt: skip


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    return cached_benchmark(tmp_path_factory)


@pytest.fixture
def policy(tmp_path) -> HFPolicy:
    path = build_tiny_vlm(tmp_path / "tiny")
    return HFPolicy.from_pretrained(path, max_pixels=56 * 56, max_new_tokens=4)


def _frames() -> list[Image.Image]:
    return [Image.new("RGB", (56, 56), (200, 10, 10)), Image.new("RGB", (56, 56), (10, 200, 10))]


# --- one message layout ----------------------------------------------------------------------


def test_messages_match_pre_merge_eval_and_training(policy):
    assert policy.build_messages(["a.jpg", "b.jpg"], PROMPT) == GOLDEN_TWO_FRAMES  # evaluation
    assert policy.build_messages(2, "<image><image>" + PROMPT) == GOLDEN_TWO_FRAMES  # training
    assert policy.build_messages(2, "A<image>B<image>", system_prompt="S") == GOLDEN_MARKERS_SYSTEM
    assert chat_messages("Q?", 0) == [{"role": "user", "content": [{"type": "text", "text": "Q?"}]}]
    with pytest.raises(ValueError, match="r7: prompt has 1 '<image>' markers but 2 images"):
        policy.build_messages(2, "<image>Q?", where="r7")


def test_eval_text_and_training_ids_match_pre_merge(policy):
    frames = _frames()
    assert policy.prompt_text(frames, "Q?") == GOLDEN_TEXT
    enc = policy.encode([(frames, "Q?")])
    assert enc["input_ids"].tolist() == [GOLDEN_IDS]
    train = encode_prompt(policy.processor, policy.build_messages(frames, "<image><image>Q?"), frames)
    assert train["_text"] == GOLDEN_TEXT
    for key, value in enc.items():
        torch.testing.assert_close(train[key], value, rtol=0, atol=0)


def test_encode_batches_left_padded_and_keeps_padding_side(policy):
    tok = policy.tokenizer
    tok.padding_side = "right"
    frames = _frames()
    enc = policy.encode([(frames, "Q?"), (frames[:1], "a longer question?", "A")])
    assert tok.padding_side == "right"  # only the call pads on the left
    assert enc["input_ids"].shape[0] == 2 and enc["image_grid_thw"].shape[0] == 3
    short = enc["attention_mask"][0]
    assert short[0] == 0 and short[-1] == 1  # left padding
    full = policy.prompt_text(frames[:1], "a longer question?", response="A")
    assert full.startswith(policy.prompt_text(frames[:1], "a longer question?"))


def test_one_image_loader(tmp_path):
    (tmp_path / "f").mkdir()
    Image.new("L", (5, 4)).save(tmp_path / "f" / "1.png")
    ims = load_images(["__PROJECT_ROOT__/f/1.png", "f/1.png", Image.new("L", (2, 2))], tmp_path)
    assert [im.mode for im in ims] == ["RGB"] * 3 and ims[0].size == (5, 4)
    with pytest.raises(ValueError, match=r"row 1: image .*missing\.png does not exist"):
        load_images(["missing.png"], tmp_path, where="row 1")
    with pytest.raises(FileNotFoundError):  # what evaluation code saw before the merge
        load_images([tmp_path / "missing.png"])
    assert issubclass(ImageNotFoundError, ValueError)


def test_hf_spec_builds_a_policy_and_rejects_unknown_options_before_loading(tmp_path):
    with pytest.raises(ValueError, match="bad options"):
        load_model(f"hf:{tmp_path / 'does-not-exist'}", not_an_option=1)


# --- evaluate, train one step, evaluate again: one object ------------------------------------


class _PrefillLogits:
    """Records the last-position logits of every forward pass of ``policy``'s LM head."""

    def __init__(self, policy: HFPolicy) -> None:
        self.seen: list[torch.Tensor] = []
        head = policy.model.get_output_embeddings()
        self.handle = head.register_forward_hook(self._hook)

    def _hook(self, module, args, output) -> None:
        self.seen.append(output.detach()[:, -1].clone())  # the first call is the prompt pass

    def close(self) -> None:
        self.handle.remove()


def _eval(bench, policy: HFPolicy, out) -> tuple[dict, list[dict], torch.Tensor]:
    rec = _PrefillLogits(policy)
    try:
        s = evaluate(bench, policy, out, progress=False, plots=False, sample_size=1, seed=0)
    finally:
        rec.close()
    assert s["total"] == 1 and rec.seen
    return s, read_results(out / "results.jsonl"), rec.seen[0]


def _direct_logits(policy: HFPolicy, row: dict) -> torch.Tensor:
    enc = policy.encode([(row["frame_paths"], build_prompt(row["question"]))])
    policy.model.eval()
    with torch.no_grad():
        return policy.model(**enc).logits[:, -1].float()


def _check_same_object_eval(bench, policy, tmp_path, train_step) -> None:
    assert isinstance(policy, VLM)
    s1, rows1, before = _eval(bench, policy, tmp_path / "e1")
    torch.testing.assert_close(before, _direct_logits(policy, rows1[0]), atol=1e-4, rtol=1e-4)
    train_step()
    s2, rows2, after = _eval(bench, policy, tmp_path / "e2")
    assert rows2[0]["id"] == rows1[0]["id"]
    assert not torch.allclose(before, after, atol=1e-4), "evaluation did not see the new weights"
    # ... and exactly the weights the policy now holds
    torch.testing.assert_close(after, _direct_logits(policy, rows2[0]), atol=1e-4, rtol=1e-4)
    assert s2["protocol"]["model"] == s1["protocol"]["model"] == policy.name


def test_evaluate_update_evaluate_through_one_object(bench, policy, tmp_path):
    """A hand-written step on ``policy.encode`` (prompt + response): eval sees it."""

    def step() -> None:
        enc = policy.encode([(_frames(), "<image><image>Which way?", "A")])
        model = policy.model
        model.train()
        labels = enc["input_ids"].masked_fill(enc["attention_mask"] == 0, -100)
        loss = model(**enc, labels=labels).loss
        loss.backward()
        with torch.no_grad():
            for p in model.parameters():
                if p.grad is not None:
                    p -= 0.5 * p.grad
                    p.grad = None

    _check_same_object_eval(bench, policy, tmp_path, step)


def test_evaluate_train_one_gspo_step_evaluate(bench, policy, tmp_path):
    """KinematicGSPO(policy=...) trains the policy in place (LoRA wrapping replaces ``.model``)."""
    from dyn3d.rl import GSPOConfig, KinematicGSPO, RLDataset

    cfg = GSPOConfig(
        model_name_or_path="",
        output_dir=str(tmp_path / "run"),
        dtype="float32",
        max_steps=1,
        max_new_tokens=8,
        num_prompts_per_rollout=2,
        num_generations=4,
        warmup_steps=0,
        learning_rate=5e-2,
        micro_batch_size=4,
        save_steps=100,
        progress_bar=False,
        max_pixels=None,
    )
    holder: dict = {}

    def step() -> None:
        trainer = KinematicGSPO(cfg, policy=policy, train_dataset=RLDataset(make_rows(2)),
                                reward=digit_reward)  # fmt: skip
        trainable = {n: p.detach().clone() for n, p in policy.model.named_parameters()
                     if p.requires_grad}  # fmt: skip
        assert trainable, "the trainer must train policy.model"
        trainer.train()
        now = dict(policy.model.named_parameters())
        holder["changed"] = [n for n, p in trainable.items() if not torch.equal(p, now[n])]

    _check_same_object_eval(bench, policy, tmp_path, step)
    assert holder["changed"], "one GSPO step changed no parameter of policy.model"
