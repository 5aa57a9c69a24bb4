"""`dyn3d train gspo|sft|merge-adapter` end to end on the tiny VLM, and the shipped configs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from _rl_fixtures import make_rows

from dyn3d.cli import main
from dyn3d.rl import GSPOConfig, SFTConfig

CONFIGS = Path(__file__).resolve().parents[1] / "examples" / "configs"


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.mark.parametrize("name", ["gspo_qwen3vl_8b", "gspo_internvl3_5_8b"])
def test_shipped_gspo_configs_have_paper_values(name):
    cfg = GSPOConfig.from_yaml(CONFIGS / f"{name}.yaml")
    assert (cfg.num_prompts_per_rollout, cfg.num_generations, cfg.max_new_tokens) == (12, 4, 192)
    assert (cfg.learning_rate, cfg.weight_decay, cfg.warmup_steps, cfg.max_steps) == (
        1e-5,
        0.01,
        150,
        3000,
    )
    assert (
        cfg.epsilon_low,
        cfg.epsilon_high,
        cfg.beta,
        cfg.format_weight,
        cfg.kinematic_weight,
    ) == (3e-4, 4e-4, 0.01, 0.1, 0.1)
    assert (cfg.lora_r, cfg.lora_alpha, len(cfg.lora_target_modules)) == (32, 64, 7)
    assert cfg.top_p == 0.95 and cfg.top_k is None and cfg.temperature == 1.0


@pytest.mark.parametrize("name", ["sft_qwen3vl_8b", "sft_internvl3_5_8b"])
def test_shipped_sft_configs_have_paper_values(name):
    cfg = SFTConfig.from_yaml(CONFIGS / f"{name}.yaml")
    assert (
        cfg.learning_rate == 2e-5
        and cfg.per_device_batch_size * cfg.gradient_accumulation_steps * 2 == 16
    )
    assert (cfg.lora_r, cfg.lora_alpha, cfg.num_train_epochs, cfg.eval_fraction) == (
        32,
        64,
        1,
        0.05,
    )


def _write_rows(tmp_path: Path) -> tuple[Path, Path]:
    rows = make_rows(4, images_per_prompt=1)
    (tmp_path / "frames").mkdir()
    rl, sft = [], []
    for i, r in enumerate(rows):
        r["images"][0].save(tmp_path / "frames" / f"f{i}.jpg")
        rl.append(json.dumps({**r, "images": [f"frames/f{i}.jpg"]}))
        sft.append(json.dumps({"messages": [{"role": "user", "content": r["prompt"]},
                                            {"role": "assistant", "content": "B"}],
                               "images": [f"frames/f{i}.jpg"]}))  # fmt: skip
    (tmp_path / "rl.jsonl").write_text("\n".join(rl) + "\n")
    (tmp_path / "sft.jsonl").write_text("\n".join(sft) + "\n")
    return tmp_path / "rl.jsonl", tmp_path / "sft.jsonl"


def test_cli_sft_merge_gspo(tiny_vlm_dir, tmp_path, capsys):
    rl, sft = _write_rows(tmp_path)
    sft_cfg = {"model_name_or_path": str(tiny_vlm_dir), "train_file": str(sft), "output_dir": str(tmp_path / "sft"),
               "dtype": "float32", "max_pixels": None, "max_steps": 2, "gradient_accumulation_steps": 2,
               "eval_fraction": 0.0, "progress_bar": False}  # fmt: skip
    (tmp_path / "sft.yaml").write_text(yaml.safe_dump(sft_cfg))
    assert (
        main(
            ["train", "sft", "--config", str(tmp_path / "sft.yaml"), "--set", "learning_rate=1e-3"]
        )
        == 0
    )
    assert (tmp_path / "sft" / "adapter" / "adapter_config.json").is_file()
    merged = tmp_path / "merged"
    assert main(["train", "merge-adapter", "--base", str(tiny_vlm_dir), "--adapter", str(tmp_path / "sft" / "adapter"),
                 "--out", str(merged), "--dtype", "float32"]) == 0  # fmt: skip
    gspo_cfg = {"model_name_or_path": str(merged), "train_file": str(rl), "output_dir": str(tmp_path / "gspo"),
                "dtype": "float32", "max_pixels": None, "max_steps": 1, "max_new_tokens": 6,
                "num_prompts_per_rollout": 2, "warmup_steps": 0, "progress_bar": False}  # fmt: skip
    (tmp_path / "gspo.yaml").write_text(yaml.safe_dump(gspo_cfg))
    assert main(["train", "gspo", "--config", str(tmp_path / "gspo.yaml")]) == 0
    assert (tmp_path / "gspo" / "checkpoint-1" / "trainer_state.json").is_file()
    # resume from the last checkpoint and train one more step
    assert (
        main(
            [
                "train",
                "gspo",
                "--config",
                str(tmp_path / "gspo.yaml"),
                "--set",
                "max_steps=2",
                "--resume",
                "latest",
            ]
        )
        == 0
    )
    state = json.loads((tmp_path / "gspo" / "checkpoint-2" / "trainer_state.json").read_text())
    assert state["step"] == 2 and state["data_position"] == 4
    logs = tmp_path / "gspo" / "logs"
    assert [json.loads(x)["step"] for x in (logs / "metrics.jsonl").read_text().splitlines()] == [
        1,
        2,
    ]
    assert (
        len((logs / "rollouts.jsonl").read_text().splitlines()) == 2 * 2 * 4
    )  # 2 rollouts x 2 prompts x G
    # a fresh run in the same directory starts its logs anew
    assert main(["train", "gspo", "--config", str(tmp_path / "gspo.yaml")]) == 0
    assert [json.loads(x)["step"] for x in (logs / "metrics.jsonl").read_text().splitlines()] == [1]
    assert "finished at step 2" in capsys.readouterr().out
    with pytest.raises(ValueError, match="unknown GSPOConfig field"):
        main(["train", "gspo", "--config", str(tmp_path / "gspo.yaml"), "--set", "learnin_rate=1", "--debug"])
