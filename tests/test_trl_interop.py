"""TRL interop: the TRL export, ``to_trl_dataset``, the tiny VLM's processor, ``as_trl_reward`` on
benchmark rows, and docs/rl.md's ``GRPOTrainer`` recipe run as written (trl 1.20, the ``[test]`` extra)."""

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


def _recipe(section: str = "### 1.1 TRL's GRPOTrainer on Dyn-3D-Instruct") -> str:
    """The first ``python`` code block after ``section`` in docs/rl.md, as written."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "rl.md").read_text(encoding="utf-8")
    after = text[text.index(section):]
    start = after.index("```python\n") + len("```python\n")
    return after[start:after.index("```", start)]


#: The recipe's sizes and hardware that a 2-core CI run replaces; nothing of the objective.
TINY_SIZES = dict(per_device_train_batch_size=4, num_generations=2, max_completion_length=8, max_steps=1,
                  use_cpu=True, bf16=False, report_to="none", gradient_checkpointing=False,
                  save_strategy="no", disable_tqdm=True, logging_steps=1)  # fmt: skip


@pytest.mark.slow
def test_docs_trl_recipe_runs_as_written(bench, tiny_vlm_dir, tmp_path, monkeypatch, caplog):
    """docs/rl.md §1.1, executed as written on exported rows and the tiny VLM: only its two paths and
    :data:`TINY_SIZES` change. It sets TRL's GSPO (sequence ratios, ``loss_type="grpo"``), so TRL
    does not warn that the paper's setup is not reproduced, and the dyn3d reward reaches TRL's logs."""
    trl = pytest.importorskip("trl", reason="optional: pip install 'trl==1.20.*' (the [test] extra)")
    if not trl.__version__.startswith("1.20"):
        pytest.skip(f"pinned to trl 1.20, found {trl.__version__}")
    import dyn3d.rl
    from dyn3d.bench.export import export_instruct

    code = _recipe()
    paths = {"dyn3d_bench/instruct/rl_train.jsonl": bench / "instruct" / "rl_train.jsonl",
             "outputs/sft_qwen3vl_8b/merged": tiny_vlm_dir}
    for old, new in paths.items():
        assert code.count(f'"{old}"') == 1, f"docs/rl.md recipe no longer names {old!r}"
        code = code.replace(f'"{old}"', repr(str(new)))
    recipe_args: dict = {}

    class TinyGRPOConfig(trl.GRPOConfig):
        def __init__(self, **kw):
            recipe_args.update(kw)
            super().__init__(**{**kw, **TINY_SIZES, "output_dir": str(tmp_path / "grpo")})

    seen: list[float] = []
    real_reward = dyn3d.rl.as_trl_reward

    def spy_reward(*a, **kw):
        reward = real_reward(*a, **kw)

        def spy(prompts, completions, completion_ids, **cols):
            assert cols["ground_truth_answer"][0] in "ABCD" and "answer" in cols
            out = reward(prompts=prompts, completions=completions, completion_ids=completion_ids, **cols)
            seen.extend(out)
            return out
        spy.__name__ = getattr(reward, "__name__", "kinematic_gspo")
        return spy

    monkeypatch.setattr(trl, "GRPOConfig", TinyGRPOConfig)
    monkeypatch.setattr(dyn3d.rl, "as_trl_reward", spy_reward)
    monkeypatch.setenv("HF_DATASETS_CACHE", str(tmp_path / "cache"))
    export_instruct(bench)
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    namespace: dict = {}
    try:
        with caplog.at_level("WARNING"):
            exec(compile(code, "docs/rl.md#1.1", "exec"), namespace)
    finally:
        torch.set_num_threads(n)
    assert recipe_args["importance_sampling_level"] == "sequence" and recipe_args["loss_type"] == "grpo"
    assert not [r for r in caplog.records if "GSPO paper" in r.getMessage()]
    assert len(seen) == 4 and all(-0.2 - 1e-9 <= r <= 1.2 + 1e-9 for r in seen)
    logged = {k for entry in namespace["trainer"].state.log_history for k in entry}
    assert "reward" in logged and any(k.startswith("kinematic_gspo/") for k in logged)
