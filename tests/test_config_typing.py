"""Trainer configs: every YAML value is checked against its field's annotated type.

Before the check, ``use_lora: "false"`` stayed a string and ``bool("false")`` is True, a string
``lora_target_modules`` reached peft, and a string ``field_weights`` reached the reward.
"""

from __future__ import annotations

import pytest

from dyn3d.cli import main
from dyn3d.rl.config import GSPOConfig, SFTConfig


def _yaml(tmp_path, text):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("cls", [GSPOConfig, SFTConfig])
@pytest.mark.parametrize(
    "text,want",
    [("'false'", False), ("'no'", False), ("'0'", False), ("'off'", False), ("false", False),
     ("0", False), ("'true'", True), ("'Yes'", True), ("'1'", True), ("true", True), ("1", True)],
)
def test_booleans_are_parsed_not_truthy(tmp_path, cls, text, want):
    p = _yaml(tmp_path, f"use_lora: {text}\ntrust_remote_code: {text}\ngradient_checkpointing: {text}\n")
    cfg = cls.from_yaml(p)
    assert cfg.use_lora is want and cfg.trust_remote_code is want and cfg.gradient_checkpointing is want


@pytest.mark.parametrize("cls", [GSPOConfig, SFTConfig])
@pytest.mark.parametrize("text", ["'maybe'", "2", "0.5", "[true]", "{a: 1}", "''"])
def test_non_booleans_are_refused(tmp_path, cls, text):
    p = _yaml(tmp_path, f"use_lora: {text}\n")
    with pytest.raises(ValueError, match=r"c\.yaml: field 'use_lora' = .*expected a boolean"):
        cls.from_yaml(p)


@pytest.mark.parametrize(
    "line,pattern",
    [
        ("lora_target_modules: q_proj", r"field 'lora_target_modules' = 'q_proj': expected a list of str"),
        ("lora_target_modules: [q_proj, 3]", r"field 'lora_target_modules'.*item 1 \(3\): expected a string"),
        ("field_weights: speed", r"field 'field_weights' = 'speed': expected a mapping"),
        ("field_weights: {speed: fast}", r"field 'field_weights'.*entry 'speed': expected a number"),
        ("lora_r: 8.5", r"field 'lora_r' = 8.5: expected an integer"),
        ("lora_r: true", r"field 'lora_r' = True: expected an integer, got a boolean"),
        ("top_k: many", r"field 'top_k' = 'many': expected an integer"),
        ("learning_rate: [1]", r"field 'learning_rate' = \[1\]: expected a number"),
        ("dtype: half", r"field 'dtype' = 'half': expected one of 'bfloat16'"),
        ("scale_rewards: true", r"field 'scale_rewards' = True: expected one of 'group'"),
        ("model_name_or_path: 7", r"field 'model_name_or_path' = 7: expected a string"),
        ("log_with: tensorboard", r"field 'log_with' = 'tensorboard': expected a list of str"),
        ("image_processor_kwargs: 3", r"field 'image_processor_kwargs' = 3: expected a mapping"),
    ],
)
def test_wrong_types_name_file_field_and_value(tmp_path, line, pattern):
    with pytest.raises(ValueError, match=r"c\.yaml: " + pattern):
        GSPOConfig.from_yaml(_yaml(tmp_path, line + "\n"))


def test_unambiguous_strings_are_converted(tmp_path):
    p = _yaml(tmp_path, "learning_rate: 1e-5\nlora_r: '16'\nmax_steps: 1e3\ntop_k: null\n"
                        "field_weights: {speed: '2'}\nlora_alpha: 32.0\n")
    cfg = GSPOConfig.from_yaml(p)
    assert (cfg.learning_rate, cfg.lora_r, cfg.max_steps, cfg.top_k) == (1e-5, 16, 1000, None)
    assert cfg.field_weights == {"speed": 2.0} and cfg.lora_alpha == 32
    assert type(cfg.lora_r) is int and type(cfg.max_steps) is int


def test_constructor_checks_types_too():
    assert GSPOConfig(use_lora="false").use_lora is False
    with pytest.raises(ValueError, match=r"GSPOConfig\.lora_target_modules = 'q_proj'"):
        GSPOConfig(lora_target_modules="q_proj")
    with pytest.raises(ValueError, match=r"SFTConfig\.eval_steps = 'often'"):
        SFTConfig(eval_steps="often")


def test_set_overrides_are_checked(tmp_path, capsys):
    p = _yaml(tmp_path, "max_steps: 1\n")
    rc = main(["train", "gspo", "--config", str(p), "--set", "use_lora=perhaps"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert err[0].startswith("dyn3d train gspo: error: ") and "'use_lora' = 'perhaps'" in err[0]


@pytest.mark.slow  # imports the trainer engine (transformers, peft)
def test_missing_model_path_is_a_clear_error(tmp_path):
    from dyn3d.rl.engine import load_policy

    with pytest.raises(FileNotFoundError, match=r"model checkpoint folder /nonexistent/ckpt does not exist"):
        load_policy(SFTConfig(model_name_or_path="/nonexistent/ckpt"))
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_policy(SFTConfig(model_name_or_path=str(tmp_path / "missing")))
    with pytest.raises(ValueError, match="model_name_or_path is empty"):
        load_policy(SFTConfig())
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no config.json"):
        load_policy(SFTConfig(model_name_or_path=str(tmp_path / "empty")))


@pytest.mark.parametrize(
    "model,pattern",
    [
        ("{sh_degree: true}", r"'pipeline.model.sh_degree' = True"),
        ("{sh_degree: '3'}", r"'pipeline.model.sh_degree' = '3'"),
        ("{background_color: ['0.5', '0.5', '0.5']}", r"'pipeline.model.background_color' = \['0.5'"),
        ("{background_color: [0.5, 0.5]}", r"'pipeline.model.background_color' = \[0.5, 0.5\]"),
        ("{rasterize_mode: fast}", r"'pipeline.model.rasterize_mode' = 'fast'"),
    ],
)
def test_splatfacto_config_yml_is_typed(tmp_path, model, pattern):
    from dyn3d.render.nerfstudio import read_splatfacto_settings

    p = tmp_path / "config.yml"
    p.write_text(f"pipeline:\n  model: {model}\n")
    with pytest.raises(ValueError, match=r"config\.yml: " + pattern):
        read_splatfacto_settings(p)
    p.write_text("pipeline: 3\n")  # not a mapping: the defaults, as for a missing section
    assert read_splatfacto_settings(p).sh_degree == 3
