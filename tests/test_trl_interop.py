"""TRL interop: the TRL export, ``to_trl_dataset``, the tiny VLM's processor, ``as_trl_reward`` on
benchmark rows, and one real ``GRPOTrainer`` step (trl 1.20, the ``[test]`` extra) on exported rows."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dyn3d.rl import as_trl_reward

MOTION = {"total_distance": 2.0, "displacement_distance": 1.5, "displacement_vector": [0.0, 0.0, 1.5],
          "rotation_angle": 10.0, "average_speed": 0.2}
PERFECT = ("<reasoning>\ntruth: total_distance: 2.0 m; displacement_distance: 1.5 m; displacement_vector: "
           "[0.0, 0.0, 1.5] m; rotation_angle: 10.0 deg; average_speed: 0.2 m/s\ncot: forward\nanswer: C\n"
           "</reasoning>\n<answer>C</answer>")


def _call(fn, text, **columns):
    return fn(prompts=["q"], completions=[[{"role": "assistant", "content": text}]], completion_ids=[[1]],
              **{k: [v] for k, v in columns.items()})


# --------------------------------------------------------------------------- as_trl_reward's gold answer
def test_trl_reward_reads_benchmark_and_authors_fields():
    fn = as_trl_reward()
    # a benchmark row (questions.jsonl) carries correct_answer only: the right letter scores 1 + 0.1
    assert _call(fn, "<answer>C</answer>", correct_answer="C") == pytest.approx([0.9])
    assert _call(fn, "<answer>A</answer>", correct_answer="C") == pytest.approx([-0.1])
    # VSI-Bench rows: ground_truth
    assert _call(fn, "<answer>C</answer>", ground_truth="C") == pytest.approx([0.9])
    # the explicit RL field wins over the benchmark's and over the answer JSON
    assert _call(fn, "<answer>C</answer>", ground_truth_answer="C", correct_answer="A",
                 answer=json.dumps({"ground_truth_answer": "A"})) == pytest.approx([0.9])
    # reward_metadata (the authors' nesting) as the last resort
    assert _call(fn, "<answer>C</answer>", reward_metadata={"ground_truth_answer": "C"}) == pytest.approx([0.9])


def test_trl_reward_keeps_the_motion_truth_of_the_answer_column():
    """With a ground_truth_answer column next to the RL row's answer JSON, R_kin still gets its truth."""
    fn = as_trl_reward()
    answer = json.dumps({"ground_truth_answer": "C", "motion_truth": MOTION})
    both = _call(fn, PERFECT, ground_truth_answer="C", answer=answer)
    assert both == pytest.approx([1.0 + 0.1 + 0.1])  # R_ans + 0.1 R_fmt + 0.1 R_kin, all perfect
    assert _call(fn, PERFECT, correct_answer="C", motion_truth=MOTION) == pytest.approx([1.2])


def test_trl_reward_without_gold_is_an_error():
    fn = as_trl_reward()
    with pytest.raises(ValueError, match=r"row 0 of the batch has no gold answer: .*'answer' column.*columns \['prompt', 'question'\]"):
        _call(fn, "<answer>C</answer>", question="Q?")
    with pytest.raises(ValueError, match="no gold answer"):  # present but empty counts as missing
        _call(fn, "<answer>C</answer>", correct_answer="  ")


# --------------------------------------------------------------------------- the tiny VLM's processor
def test_tiny_vlm_names_a_full_processor(tiny_vlm_dir):
    """AutoProcessor must never fall back to the bare tokenizer (TRL's KeyError: 'pixel_values')."""
    from transformers import AutoProcessor, ProcessorMixin

    cfg = json.loads((tiny_vlm_dir / "processor_config.json").read_text())
    assert cfg["processor_class"] == "Qwen2_5_VLProcessor"
    video = json.loads((tiny_vlm_dir / "video_preprocessor_config.json").read_text())
    assert video["video_processor_type"] == "Qwen2VLVideoProcessor" and video["patch_size"] == 14
    try:
        import torchvision  # noqa: F401
    except ImportError:
        # without torchvision transformers cannot build any Qwen processor: it must say so
        with pytest.raises((ImportError, OSError), match="[Tt]orchvision"):
            AutoProcessor.from_pretrained(tiny_vlm_dir)
    else:
        proc = AutoProcessor.from_pretrained(tiny_vlm_dir)
        assert isinstance(proc, ProcessorMixin) and hasattr(proc, "image_processor")
    # dyn3d's loader gives the full (video-free) processor either way
    from dyn3d.models.loading import load_vlm

    _, proc = load_vlm(tiny_vlm_dir)
    from PIL import Image

    out = proc(text=["<|vision_start|><|image_pad|><|vision_end|>hi"], images=[Image.new("RGB", (56, 56))],
               return_tensors="pt")
    assert "pixel_values" in out and out["image_grid_thw"].tolist() == [[1, 4, 4]]


# --------------------------------------------------------------------------- exported rows
@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    from _export_fixtures import tiny_bench

    return tiny_bench(tmp_path_factory.mktemp("trl"))


@pytest.mark.slow
def test_trl_export_loads_with_datasets_and_equals_to_trl_dataset(bench, tmp_path, monkeypatch):
    datasets = pytest.importorskip("datasets", reason="datasets comes with the [test] extra (trl)")
    from dyn3d.cli import main
    from dyn3d.rl import to_trl_dataset

    monkeypatch.setenv("HF_DATASETS_CACHE", str(tmp_path / "cache"))
    assert main(["bench", "export", "--out", str(bench), "--format", "trl"]) == 0
    dest = bench / "export" / "trl"  # the default destination of --format trl
    loaded = datasets.load_dataset(str(dest), split="train", cache_dir=str(tmp_path / "cache"))
    direct = to_trl_dataset(bench / "instruct" / "rl_train.jsonl")
    assert isinstance(direct, datasets.Dataset) and len(loaded) == len(direct) > 0
    assert loaded.column_names == direct.column_names == [
        "images", "prompt", "answer", "ground_truth_answer", "sample_id", "task_type"]
    assert loaded.features == direct.features
    assert loaded.features["images"] == direct.features["images"]  # Sequence(Image())
    for a, b in zip(loaded, direct):
        assert {k: v for k, v in a.items() if k != "images"} == {k: v for k, v in b.items() if k != "images"}
        assert len(a["images"]) == len(b["images"]) == 8
        assert all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(a["images"], b["images"]))
    row = direct[0]
    user = row["prompt"][0]
    assert user["role"] == "user" and [p["type"] for p in user["content"]].count("image") == 8
    # the markers' labels stay next to their images ("Frame 1: " then the first image)
    assert user["content"][0] == {"type": "text", "text": "Frame 1: "} and user["content"][1]["type"] == "image"
    assert json.loads(row["answer"])["ground_truth_answer"] == row["ground_truth_answer"]
    # the folder is self-contained: its frames are files inside it
    assert all(p.is_relative_to(dest) for p in dest.rglob("*.jpg")) and any(dest.rglob("*.jpg"))


@pytest.mark.slow
def test_grpo_trainer_step_on_exported_rows(bench, tiny_vlm_dir, tmp_path, monkeypatch):
    """One real TRL GRPOTrainer step with as_trl_reward() on to_trl_dataset rows, as in docs/rl.md."""
    trl = pytest.importorskip("trl", reason="optional: pip install 'trl==1.20.*' (the [test] extra)")
    if not trl.__version__.startswith("1.20"):
        pytest.skip(f"pinned to trl 1.20, found {trl.__version__}")
    from peft import LoraConfig
    from trl import GRPOConfig, GRPOTrainer

    from dyn3d.bench.export import export_instruct
    from dyn3d.models.loading import load_vlm
    from dyn3d.rl import to_trl_dataset

    monkeypatch.setenv("HF_DATASETS_CACHE", str(tmp_path / "cache"))
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        export_instruct(bench)
        train = to_trl_dataset(bench / "instruct" / "rl_train.jsonl").select(range(2))
        model, processor = load_vlm(tiny_vlm_dir)
        seen: list[float] = []
        reward = as_trl_reward()

        def spy(prompts, completions, completion_ids, **kw):
            assert kw["ground_truth_answer"][0] in "ABCD" and "answer" in kw
            out = reward(prompts=prompts, completions=completions, completion_ids=completion_ids, **kw)
            seen.extend(out)
            return out

        args = GRPOConfig(output_dir=str(tmp_path / "grpo"), use_cpu=True, bf16=False, report_to="none",
                          per_device_train_batch_size=4, num_generations=2, max_completion_length=8, max_steps=1,
                          importance_sampling_level="sequence", beta=0.0, gradient_checkpointing=False,
                          save_strategy="no", disable_tqdm=True, logging_steps=1)  # fmt: skip
        trainer = GRPOTrainer(model=model, processing_class=processor, reward_funcs=[spy], args=args,
                              train_dataset=train,
                              peft_config=LoraConfig(r=4, lora_alpha=8, target_modules=["q_proj", "v_proj"]))
        trainer.train()
    finally:
        torch.set_num_threads(n)
    assert len(seen) == 4 and all(-0.2 - 1e-9 <= r <= 1.2 + 1e-9 for r in seen)
    logged = {k for entry in trainer.state.log_history for k in entry}
    assert "reward" in logged and any(k.startswith("kinematic_gspo/") for k in logged)
