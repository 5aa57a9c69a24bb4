"""``dyn3d bench export --format hf``: a Hugging Face datasets folder, one config per frame set, with
a dataset card; ``datasets.load_dataset`` (the real library) decodes every question's frames."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
from _export_fixtures import tiny_bench

from dyn3d.cli import main
from dyn3d.io.jsonl import read_jsonl

pytestmark = pytest.mark.slow  # the tiny build takes a few seconds


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    return tiny_bench(tmp_path_factory.mktemp("hf"))


def test_hf_export_loads_with_datasets(bench, tmp_path, monkeypatch):
    datasets = pytest.importorskip("datasets", reason="datasets comes with the [test] extra (trl)")
    import yaml
    from PIL import Image

    monkeypatch.setenv("HF_DATASETS_CACHE", str(tmp_path / "cache"))
    dest = tmp_path / "dyn3d_hf"
    assert main(["bench", "export", "--out", str(bench), "--format", "hf", "--dest", str(dest)]) == 0
    questions = {str(r["id"]): r for r in read_jsonl(bench / "questions.jsonl")}
    card = (dest / "README.md").read_text()
    meta = yaml.safe_load(card.split("---\n")[1])
    assert [c["config_name"] for c in meta["configs"]] == ["se3fps", "uniform", "flow"]
    assert meta["configs"][0]["default"] is True and "license" in meta and meta["license_name"] is None
    assert f"| questions | {len(questions)} |" in card and "## Statistics of this build" in card
    stats = (bench / "stats.md").read_text().splitlines()
    assert all(ln in card for ln in stats if not ln.startswith("# "))  # the build's own tables
    for fs in ("se3fps", "uniform", "flow"):
        ds = datasets.load_dataset(str(dest), fs, split="test", cache_dir=str(tmp_path / "cache"))
        assert len(ds) == len(questions)
        assert ds.features["images"] == datasets.Sequence(datasets.Image())
        for row in ds:
            q = questions[row["id"]]
            assert row["frame_indices"] == sorted(q["frame_sets"][fs]) and row["frame_set"] == fs
            assert row["correct_answer"] == q["correct_answer"] and json.loads(row["row"]) == q
            assert json.loads(row["motion_truth"]) == q["motion_truth"]
            assert len(row["images"]) == len(row["frame_indices"]) == 8
            first = bench / "frames" / q["scene_id"] / f"video_{q['trajectory_name']}" / \
                f"frame_{row['frame_indices'][0]:04d}.jpg"
            with Image.open(first) as im:  # decoded pixels are the build's frame
                assert np.array_equal(np.asarray(row["images"][0].convert("RGB")), np.asarray(im.convert("RGB")))
    # without a config name, the card's default (SE(3)-FPS) loads
    ds = datasets.load_dataset(str(dest), split="test", cache_dir=str(tmp_path / "cache"))
    assert set(ds["frame_set"]) == {"se3fps"}
    # the default destination is OUT/export/hf
    assert main(["bench", "export", "--out", str(bench), "--format", "hf"]) == 0
    assert (bench / "export" / "hf" / "se3fps" / "metadata.jsonl").is_file()


def test_hf_export_errors_name_the_question(bench, tmp_path):
    from dyn3d.bench.export_hf import export_hf

    with pytest.raises(ValueError, match="no frame set 'mine'"):
        export_hf(bench, tmp_path / "x", frame_sets=["mine"])
    with pytest.raises(ValueError, match=r"questions\.jsonl: not found"):
        export_hf(tmp_path, tmp_path / "y")


def test_two_exports_load_as_themselves_in_one_cache(bench, tmp_path):
    """Two builds exported to folders of the same name, and a changed build re-exported over the
    first, each load their own rows from one shared cache (the key is the build's content)."""
    datasets = pytest.importorskip("datasets", reason="datasets comes with the [test] extra (trl)")
    cache = str(tmp_path / "cache")
    # a second benchmark: the same frames, every other question
    other = tmp_path / "other_bench"
    shutil.copytree(bench / "frames", other / "frames", copy_function=os.link)
    lines = (bench / "questions.jsonl").read_text().splitlines(keepends=True)
    (other / "questions.jsonl").write_text("".join(lines[::2]))
    first, second = tmp_path / "a" / "hf", tmp_path / "b" / "hf"
    for src, dest in ((bench, first), (other, second)):
        assert main(["bench", "export", "--out", str(src), "--format", "hf", "--dest", str(dest)]) == 0

    def ids(dest):
        return sorted(datasets.load_dataset(str(dest), "se3fps", split="test", cache_dir=cache)["id"])

    want_first = sorted(str(r["id"]) for r in read_jsonl(bench / "questions.jsonl"))
    want_second = sorted(str(r["id"]) for r in read_jsonl(other / "questions.jsonl"))
    assert len(want_second) < len(want_first)
    assert ids(first) == want_first
    assert ids(second) == want_second
    assert ids(first) == want_first  # the first is still itself once the second is cached
    # the same folder, re-exported from the changed build: its new rows, not the cached ones
    assert main(["bench", "export", "--out", str(other), "--format", "hf", "--dest", str(first)]) == 0
    assert ids(first) == want_second
