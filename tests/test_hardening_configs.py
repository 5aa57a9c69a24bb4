"""Issue 22: training configs with NaN/inf, ``--set`` values that are not YAML, refused pickles.

Each hostile input is built here; each must be refused at load in one line naming the field (or
the file), exit 2 from the CLI, and a pickle's code must never run.
"""

from __future__ import annotations

import pickle
import shutil
from pathlib import Path

import pytest
import torch

from dyn3d.cli import main
from dyn3d.rl.checkpoint import load_tensors
from dyn3d.rl.config import GSPOConfig


@pytest.mark.parametrize("field", ["learning_rate", "beta", "temperature", "epsilon_low", "epsilon_high",
                                   "kinematic_weight", "adam_epsilon", "max_grad_norm", "top_p"])  # fmt: skip
@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf"), "nan", "inf"])
def test_non_finite_floats_are_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=rf"GSPOConfig\.{field} = .*: expected a finite number"):
        GSPOConfig(**{field: value})


def test_non_finite_entries_of_a_float_mapping_are_refused():
    with pytest.raises(ValueError, match=r"field_weights .*entry 'total_distance'.*finite"):
        GSPOConfig(field_weights={"total_distance": float("nan")})


def _config(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("line,field", [
    ("learning_rate: .nan", "learning_rate"),
    ("adam_beta2: .inf", "adam_beta2"),
    ("warmup_ratio: -.inf", "warmup_ratio"),
])  # fmt: skip
def test_yaml_nan_and_inf_are_refused_at_load_with_exit_2(tmp_path, capsys, line, field):
    out = tmp_path / "run"
    cfg = _config(tmp_path, f"model_name_or_path: nowhere\ntrain_file: nowhere.jsonl\noutput_dir: {out}\n{line}\n")
    rc = main(["train", "sft", "--config", str(cfg)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert str(cfg) in err[0] and f"'{field}'" in err[0] and "finite" in err[0]
    assert not out.exists()  # refused before anything is written


@pytest.mark.parametrize("value", ["[1, 2", "{a: 1", "'unclosed", "a: b: c"])
def test_a_set_value_that_is_not_yaml_names_the_key(tmp_path, capsys, value):
    cfg = _config(tmp_path, f"output_dir: {tmp_path / 'run'}\n")
    rc = main(["train", "gspo", "--config", str(cfg), "--set", f"lora_target_modules={value}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith("dyn3d train gspo: error: --set lora_target_modules: value ")
    assert "is not YAML" in err[0]


def test_nan_via_set_is_refused_naming_the_field(tmp_path, capsys):
    cfg = _config(tmp_path, f"output_dir: {tmp_path / 'run'}\n")
    rc = main(["train", "gspo", "--config", str(cfg), "--set", "beta=.nan"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert "'beta'" in err[0] and "finite" in err[0]


class _Trap:
    """Unpickling it would write a marker file (it never may)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (self.marker, "pickle code ran"))


def _trap_pickle(path: Path, marker: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("wb") as f:
        pickle.dump({"state": _Trap(marker)}, f)
    return path


def test_a_refused_checkpoint_pickle_is_one_line_naming_the_file(tmp_path):
    marker = tmp_path / "MARKER"
    p = _trap_pickle(tmp_path / "checkpoint-3" / "optimizer.pt", marker)
    with pytest.raises(ValueError, match=r"optimizer\.pt: refused: it holds pickled Python objects") as e:
        load_tensors(p)
    assert "\n" not in str(e.value)
    assert not marker.exists()
    torch.save({"step": torch.tensor(3)}, tmp_path / "ok.pt")
    assert load_tensors(tmp_path / "ok.pt")["step"].item() == 3


@pytest.mark.slow  # loads a tiny VLM through transformers and PEFT
@pytest.mark.parametrize("where", ["weights", "adapter"])
def test_hf_weights_and_adapter_pickles_are_refused_in_one_line(tmp_path, tiny_vlm_dir, capsys, where):
    from _eval_fixtures import synthetic_rows, write_rows

    marker = tmp_path / "MARKER"
    ckpt = tmp_path / "ckpt"
    shutil.copytree(tiny_vlm_dir, ckpt)
    args = ["--model", f"hf:{ckpt}"]
    if where == "weights":
        for f in ckpt.glob("model*.safetensors*"):
            f.unlink()
        target = _trap_pickle(ckpt / "pytorch_model.bin", marker).parent
    else:
        adapter = tmp_path / "adapter"
        adapter.mkdir()
        (adapter / "adapter_config.json").write_text(
            '{"peft_type": "LORA", "r": 2, "lora_alpha": 4, "target_modules": ["q_proj"], '
            f'"base_model_name_or_path": "{ckpt}", "task_type": null}}'
        )
        target = _trap_pickle(adapter / "adapter_model.bin", marker).parent
        args += ["--adapter", str(adapter)]
    data = write_rows(tmp_path / "d", synthetic_rows(1))
    rc = main(["bench", "eval", "--data", str(data), "--out", str(tmp_path / "o"), *args,
               "--device", "cpu", "--no-progress", "--no-plots"])  # fmt: skip
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("dyn3d ")]  # transformers' bars aside
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert str(target) in lines[0] and "refused: it holds pickled Python objects" in lines[0]
    assert not marker.exists()
