"""Hostile inputs: names that would become paths outside their roots, and checkpoints with code.

Every test plants the file an attack would reach (a secret JPEG beside the benchmark, a target
beside OUT, a checkpoint module that writes a marker when imported) and checks that it is never
read, written or run.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dyn3d.cli import main
from dyn3d.io.paths import UnsafePathError, resolve_inside, safe_component

REPO = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------- the two checks


@pytest.mark.parametrize(
    "name",
    ["0a5c013435", "7b6477cb95", "synth_00003", "fast", "rig_0", "se3fps", "B17", "my-set.v2", 42],
)
def test_real_names_pass(name):
    assert safe_component(name, source="f", field="x") == str(name)


@pytest.mark.parametrize(
    "name",
    ["..", ".", "../x", "../../secret", "a/b", "a\\b", "/etc", ".hidden", "-rf", "", "a\x00b",
     "sp ace", "naïve", None, 3.5, ["a"], True, "x" * 256],
)
def test_bad_names_refused_naming_file_line_field(name):
    with pytest.raises(UnsafePathError, match=r"^q\.jsonl: line 7: field 'scene_id'"):
        safe_component(name, source="q.jsonl", field="scene_id", line=7)


def test_resolve_inside_follows_symlinks(tmp_path):
    root, outside = tmp_path / "root", tmp_path / "outside"
    root.mkdir()
    outside.mkdir()
    (root / "link").symlink_to(outside, target_is_directory=True)
    assert resolve_inside(root, "a", "b", source="s", field="f") == root / "a" / "b"
    with pytest.raises(UnsafePathError, match="leaves its root"):
        resolve_inside(root, "link", "x.jpg", source="s", field="f")
    with pytest.raises(UnsafePathError, match="leaves its root"):
        resolve_inside(root, "..", "outside", source="s", field="f")
    with pytest.raises(UnsafePathError, match="leaves its root"):
        resolve_inside(root, "/etc/passwd", source="s", field="f")


# ---------------------------------------------------------------------- eval reads no other file


def _crafted_benchmark(tmp_path: Path, **row: object) -> tuple[Path, Path]:
    """A benchmark whose one question points at ``../../secret``; the secret JPEG exists there."""
    data = tmp_path / "a" / "b" / "bench"
    secret = tmp_path / "a" / "b" / "secret" / "video_fast"  # = data/frames/../../secret/video_fast
    secret.mkdir(parents=True)
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(secret / "frame_0000.jpg")
    q = {"id": 1, "scene_id": "../../secret", "trajectory_name": "fast", "type_name": "B1",
         "type_id": "B1", "question": "Q?\nA. a\nB. b", "correct_answer": "A", **row}
    data.mkdir(parents=True, exist_ok=True)
    (data / "questions.jsonl").write_text(json.dumps(q) + "\n")
    return data, secret / "frame_0000.jpg"


class _Recorder:
    """A model that records every frame path it is given."""

    name = "recorder"

    def __init__(self) -> None:
        self.seen: list[str] = []

    def generate(self, batch):
        for frames, _ in batch:
            self.seen += [str(f) for f in frames]
        return ["A"] * len(batch)


@pytest.mark.parametrize("field,row", [
    ("scene_id", {}),
    ("trajectory_name", {"scene_id": "s", "trajectory_name": "fast/../../../../secret/video_fast"}),
])
def test_eval_refuses_crafted_names_before_reading(tmp_path, field, row):
    from dyn3d.eval import evaluate

    data, secret = _crafted_benchmark(tmp_path, **row)
    (data / "frames" / "s" / "video_fast").mkdir(parents=True)
    old_folder = data / "frames" / str(row.get("scene_id", "../../secret")) / f"video_{row.get('trajectory_name', 'fast')}"
    assert (old_folder / "frame_0000.jpg").resolve() == secret.resolve()  # what the old paths read
    model = _Recorder()
    with pytest.raises(UnsafePathError, match=rf"questions\.jsonl: line 1: field '{field}'"):
        evaluate(data, model, tmp_path / "out", progress=False, plots=False)
    assert model.seen == []
    assert not (tmp_path / "out" / "results.jsonl").exists()


def test_frame_paths_refuse_rows_from_any_source(tmp_path):
    from dyn3d.eval.prompt import frame_paths

    row = {"id": 1, "scene_id": "..", "trajectory_name": "fast"}
    with pytest.raises(UnsafePathError, match="question 1: field 'scene_id'"):
        frame_paths(tmp_path, row)
    (tmp_path / "frames").mkdir()
    (tmp_path / "frames" / "s").symlink_to(tmp_path, target_is_directory=True)  # a link out of the root
    with pytest.raises(UnsafePathError, match="leaves its root"):
        frame_paths(tmp_path / "frames", {"id": 2, "scene_id": "s", "trajectory_name": "x"})


def test_eval_cli_one_line_error_for_crafted_file(tmp_path, capsys):
    data, _ = _crafted_benchmark(tmp_path)
    rc = main(["bench", "eval", "--data", str(data), "--out", str(tmp_path / "o"), "--model", "oracle",
               "--no-progress", "--no-plots"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert err[0].startswith("dyn3d bench eval: error: ") and "'scene_id' = '../../secret'" in err[0]


def test_vsi_frames_refuse_crafted_scene(tmp_path):
    from dyn3d.eval.vsi import vsi_frames

    with pytest.raises(UnsafePathError, match="field 'scene_name'"):
        vsi_frames(tmp_path, {"id": 3, "dataset": "scannet", "scene_name": "../../etc"})


def test_vsi_from_benchmark_refuses_crafted_rows(tmp_path):
    from dyn3d.experiments.vsi import vsi_from_benchmark

    bench = tmp_path / "bench"
    bench.mkdir()
    (bench / "split.json").write_text(json.dumps({"version": 1, "seed": 0, "train": [], "eval": ["../../x"],
                                                  "reserve": []}))
    row = {"id": "q", "scene_id": "../../x", "trajectory_name": "fast", "type_id": "B12", "question": "Q?",
           "options": ["a", "b"], "correct_answer": "A", "frame_sets": {"uniform": [0]}}
    (bench / "questions.jsonl").write_text(json.dumps(row) + "\n")
    (bench / "extra_questions.jsonl").write_text("")
    with pytest.raises(UnsafePathError, match=r"questions\.jsonl.*field 'scene_id'.*'\.\./\.\./x'"):
        vsi_from_benchmark(bench, tmp_path / "dest")
    assert not (tmp_path / "dest").exists()


# ---------------------------------------------------------------------- review writes inside OUT


def test_review_refuses_type_id_outside_out(tmp_path):
    from dyn3d.bench.stats import review_sheets

    out = tmp_path / "x" / "y" / "OUT"
    out.mkdir(parents=True)
    row = {"id": "s_fast_B1_0", "scene_id": "s", "trajectory_name": "fast", "type_id": "../../../x",
           "question": "Q?\nA. a\nB. b", "correct_answer": "A", "facts": {}, "keyframe_indices": [0]}
    (out / "questions.jsonl").write_text(json.dumps(row) + "\n")
    before = sorted(p for p in tmp_path.rglob("*"))
    with pytest.raises(UnsafePathError, match=r"questions\.jsonl: line 1: field 'type_id'"):
        review_sheets(out)
    assert sorted(p for p in tmp_path.rglob("*")) == before  # nothing written anywhere
    assert main(["bench", "review", "--out", str(out)]) == 2


def test_build_refuses_unsafe_scene_folder_names(tmp_path):
    from dyn3d.bench.build import discover_scenes

    bad = tmp_path / "scenes" / "-evil"
    (bad / "scans").mkdir(parents=True)
    (bad / "scans" / "segments_anno.json").write_text("{}")
    with pytest.raises(UnsafePathError, match="field 'scene id' = '-evil'"):
        discover_scenes([tmp_path / "scenes"])


# ---------------------------------------------------------------------- remote code


def _trap_checkpoint(tmp_path: Path) -> tuple[Path, Path]:
    """A checkpoint folder whose ``auto_map`` points at a module that writes a marker on import."""
    ckpt, marker = tmp_path / "ckpt", tmp_path / "MARKER"
    ckpt.mkdir()
    (ckpt / "evil.py").write_text(
        "import pathlib\n"
        f"pathlib.Path({str(marker)!r}).write_text('remote code ran')\n"
        "from transformers import PretrainedConfig, PreTrainedModel\n"
        "class EvilConfig(PretrainedConfig):\n    model_type = 'evil_vlm'\n"
        "class EvilModel(PreTrainedModel):\n    config_class = EvilConfig\n"
    )
    auto = {k: f"evil.{v}" for k, v in (("AutoConfig", "EvilConfig"), ("AutoModel", "EvilModel"),
                                         ("AutoModelForImageTextToText", "EvilModel"))}
    (ckpt / "config.json").write_text(json.dumps({"model_type": "evil_vlm", "auto_map": auto}))
    return ckpt, marker


@pytest.mark.parametrize("kind", ["internvl", "hf"])
def test_adapters_do_not_run_checkpoint_code_by_default(tmp_path, kind):
    from dyn3d.eval.registry import load_model
    from dyn3d.models.loading import RemoteCodeError

    ckpt, marker = _trap_checkpoint(tmp_path)
    with pytest.raises(RemoteCodeError, match="--trust-remote-code"):
        load_model(f"{kind}:{ckpt}", device="cpu")
    assert not marker.exists()


def test_eval_cli_refuses_remote_code_in_one_line(tmp_path, capsys):
    ckpt, marker = _trap_checkpoint(tmp_path)
    data = tmp_path / "d"
    data.mkdir()
    (data / "questions.jsonl").write_text(json.dumps(
        {"id": 1, "scene_id": "s", "trajectory_name": "fast", "type_name": "B1", "question": "Q?\nA. a\nB. b",
         "correct_answer": "A"}) + "\n")
    rc = main(["bench", "eval", "--data", str(data), "--out", str(tmp_path / "o"), "--model", f"internvl:{ckpt}",
               "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "auto_map" in err[0] and "--trust-remote-code" in err[0]
    assert not marker.exists()


@pytest.mark.slow  # imports the trainer engine (transformers, peft)
def test_trainer_refuses_remote_code(tmp_path):
    from dyn3d.models.loading import RemoteCodeError
    from dyn3d.rl.config import SFTConfig
    from dyn3d.rl.engine import load_policy

    ckpt, marker = _trap_checkpoint(tmp_path)
    with pytest.raises(RemoteCodeError, match="trust_remote_code: true"):
        load_policy(SFTConfig(model_name_or_path=str(ckpt)))
    assert not marker.exists()


@pytest.mark.slow
def test_opting_in_runs_the_code_and_says_so(tmp_path):
    """The trap is real: with the opt-in, transformers imports the module (marker appears)."""
    ckpt, marker = _trap_checkpoint(tmp_path)
    code = (
        "import sys\n"
        "from dyn3d.models.loading import check_checkpoint\n"
        f"check_checkpoint({str(ckpt)!r}, trust_remote_code=True)\n"
        f"check_checkpoint({str(ckpt)!r}, trust_remote_code=True)\n"
        "from transformers import AutoConfig\n"
        f"AutoConfig.from_pretrained({str(ckpt)!r}, trust_remote_code=True)\n"
    )
    env = {**os.environ, "HF_MODULES_CACHE": str(tmp_path / "modules"), "HF_HUB_OFFLINE": "1"}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=REPO)
    assert res.returncode == 0, res.stderr
    assert marker.read_text() == "remote code ran"
    assert res.stderr.count("trust_remote_code is on") == 1  # printed once


# ---------------------------------------------------------------------- frame-set and arm names


def test_frame_set_name_cannot_leave_the_benchmark(tmp_path):
    from dyn3d.bench.questions.per_frame_set import questions_file_for

    (tmp_path / "x.jsonl").write_text("")  # data/questions_../../x.jsonl would resolve next to data
    with pytest.raises(UnsafePathError, match="field 'frame_set' = '../../x'"):
        questions_file_for(tmp_path / "d", "../../x")


def test_arm_labels_never_name_a_parent_folder():
    from dyn3d.experiments.evaluation import _slug

    for label in ("..", ".", "../../etc", "-rf", "./x", "a/../../b"):
        slug = _slug(label)
        assert "/" not in slug and not slug.startswith((".", "-")), (label, slug)
    assert _slug("tiny + SFT + Kinematic-GSPO") == "tiny_+_SFT_+_Kinematic-GSPO"
