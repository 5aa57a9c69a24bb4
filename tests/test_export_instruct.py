"""``dyn3d bench export`` (instruct): the export records its bench root, so the rows train as
shipped — from any ``--dest`` and with the paper's YAML (docs/cluster.md's pipeline)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from _export_fixtures import tiny_bench

from dyn3d.bench.export import EXPORT_INFO_NAME, default_dest, export_instruct, export_project_root
from dyn3d.cli import main
from dyn3d.io.jsonl import read_jsonl

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow  # every test needs the tiny build (a few seconds)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A working directory holding ``dyn3d_bench/``, the name docs/cluster.md uses."""
    root = tmp_path_factory.mktemp("cluster")
    tiny_bench(root, "dyn3d_bench")
    return root


def test_export_records_the_bench_root(workdir, tmp_path):
    from dyn3d.rl.data import RLDataset, SFTDataset

    bench = workdir / "dyn3d_bench"
    res = export_instruct(bench, dest=tmp_path / "elsewhere" / "instruct", sft_types="all")
    info = json.loads((tmp_path / "elsewhere" / "instruct" / EXPORT_INFO_NAME).read_text())
    assert info["format"] == "dyn3d-instruct" and info["rl_rows"] == res["rl_rows"] > 0
    assert (tmp_path / "elsewhere" / "instruct" / info["project_root"]).resolve() == bench.resolve()
    rl_path = tmp_path / "elsewhere" / "instruct" / "rl_train.jsonl"
    assert export_project_root(rl_path) == bench.resolve()
    # the image paths stay relative to the bench root (the authors' layout) ...
    rows = read_jsonl(rl_path)
    assert all(p.startswith("frames/") and (bench / p).is_file() for r in rows for p in r["images"])
    # ... and the loaders find that root without being told
    ds = RLDataset(rl_path)
    assert Path(ds.project_root) == bench.resolve()
    assert SFTDataset(rl_path.with_name("sft_train.jsonl")).project_root == bench.resolve()
    # an explicit project_root still wins
    assert RLDataset(rl_path, project_root=tmp_path).project_root == tmp_path
    # without an export.json the root is the file's folder, as before
    (rl_path.parent / EXPORT_INFO_NAME).unlink()
    assert Path(RLDataset(rl_path).project_root) == rl_path.parent.resolve()
    # a broken record is an error naming the file and the field
    (rl_path.parent / EXPORT_INFO_NAME).write_text('{"project_root": 3}')
    with pytest.raises(ValueError, match=r"export\.json: field 'project_root'"):
        RLDataset(rl_path)


def test_moved_together_still_loads(workdir, tmp_path):
    from dyn3d.models.images import load_images
    from dyn3d.rl.data import RLDataset

    export_instruct(workdir / "dyn3d_bench", dest=workdir / "data" / "moved_instruct")
    # move the bench and its export together: the recorded relative root still holds
    shutil.copytree(workdir / "dyn3d_bench", tmp_path / "dyn3d_bench")
    shutil.copytree(workdir / "data" / "moved_instruct", tmp_path / "data" / "moved_instruct")
    ds = RLDataset(tmp_path / "data" / "moved_instruct" / "rl_train.jsonl")
    assert Path(ds.project_root) == (tmp_path / "dyn3d_bench").resolve()
    assert len(load_images(ds[0]["images"], ds.project_root)) == 8


def test_default_destinations():
    assert default_dest("B") == Path("B/instruct")
    assert [default_dest("B", f) for f in ("trl", "hf", "lmms-eval")] == [
        Path("B/export/trl"), Path("B/export/hf"), Path("B/export/lmms-eval")]
    with pytest.raises(ValueError, match="export format must be one of"):
        default_dest("B", "parquet")


def test_gspo_step_from_fresh_export_with_shipped_yaml(workdir, tiny_vlm_dir, monkeypatch):
    """docs/cluster.md steps 0 and 2 as written there; only the model path and max_steps change."""
    doc = (REPO / "docs" / "cluster.md").read_text()
    export_cmd = "dyn3d bench export --out dyn3d_bench --dest data/dyn3d_instruct"
    assert export_cmd in doc
    config = REPO / "examples" / "configs" / "gspo_qwen3vl_8b.yaml"
    assert "train gspo --config examples/configs/gspo_qwen3vl_8b.yaml" in doc
    monkeypatch.chdir(workdir)
    assert main(export_cmd.split()[1:]) == 0
    rc = main(["train", "gspo", "--config", str(config), "--set", f"model_name_or_path={tiny_vlm_dir}",
               "--set", "max_steps=1"])
    assert rc == 0
    out = workdir / "outputs" / "gspo_qwen3vl_8b"  # the YAML's output_dir, relative to the cwd
    metrics = read_jsonl(out / "logs" / "metrics.jsonl")
    assert [m["step"] for m in metrics] == [1]
    assert (out / "checkpoint-1" / "trainer_state.json").is_file() and (out / "adapter").is_dir()
    # 12 prompts x G = 4 (the YAML's rollout) were sampled from the exported frames
    assert len(read_jsonl(out / "logs" / "rollouts.jsonl")) == 48
