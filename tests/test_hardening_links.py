"""Issue 22, class 1: files inside a data root or an output folder that point outside it.

Each test plants the link an attacker would (a frame that links to a secret JPEG beside the
benchmark, a lock file that links to a file beside OUT) and checks that dyn3d refuses it in one
line, exit 2, and that neither the target nor anything already written changes.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from dyn3d.cli import main
from dyn3d.io.lock import LOCK_NAME, exclusive_lock
from dyn3d.io.paths import UnsafePathError, open_inside, open_no_follow


def _jpeg(path: Path, value: int = 0) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.full((8, 8, 3), value, np.uint8)).save(path)
    return path


def _row(i: int, **extra: object) -> dict:
    return {"id": i, "scene_id": "s", "trajectory_name": "fast", "type_name": "B1", "type_id": "B1",
            "question": "Q?\nA. a\nB. b", "correct_answer": "A", "keyframe_indices": [i],
            "frame_sets": {"se3fps": [i]}, **extra}  # fmt: skip


def _bench(tmp_path: Path, rows: list[dict]) -> Path:
    data = tmp_path / "bench"
    data.mkdir(exist_ok=True)
    (data / "questions.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return data


def _eval(data: Path, out: Path, capsys) -> tuple[int, list[str]]:
    capsys.readouterr()
    rc = main(["bench", "eval", "--data", str(data), "--out", str(out), "--model", "oracle",
               "--no-progress", "--no-plots"])  # fmt: skip
    return rc, capsys.readouterr().err.strip().splitlines()


def test_a_frame_linking_out_of_the_root_is_refused_and_results_are_kept(tmp_path, capsys):
    secret = _jpeg(tmp_path / "secret.jpg", 200)
    frames = tmp_path / "bench" / "frames" / "s" / "video_fast"
    _jpeg(frames / "frame_0000.jpg")
    data = _bench(tmp_path, [_row(0)])
    out = tmp_path / "out"
    rc, _ = _eval(data, out, capsys)
    assert rc == 0
    before = (out / "results.jsonl").read_bytes()
    # a second question whose frame is a link to the secret outside the data root
    (frames / "frame_0001.jpg").symlink_to(secret)
    _bench(tmp_path, [_row(0), _row(1)])
    rc, err = _eval(data, out, capsys)
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith("dyn3d bench eval: error: question 1: field 'frame'")
    assert "leaves its root" in err[0] and "frame_0001.jpg" in err[0]
    assert (out / "results.jsonl").read_bytes() == before  # nothing already written is lost


def test_a_link_that_stays_inside_the_root_is_allowed(tmp_path, capsys):
    frames = tmp_path / "bench" / "frames" / "s" / "video_fast"
    _jpeg(frames / "frame_0000.jpg")
    (frames / "frame_0001.jpg").symlink_to("frame_0000.jpg")  # documented: links inside may stay
    data = _bench(tmp_path, [_row(0), _row(1)])
    rc, err = _eval(data, tmp_path / "out", capsys)
    assert rc == 0, err


def test_hf_export_refuses_a_frame_linking_outside_the_build(tmp_path, capsys):
    secret = _jpeg(tmp_path / "secret.jpg", 200)
    frames = tmp_path / "bench" / "frames" / "s" / "video_fast"
    frames.mkdir(parents=True)
    (frames / "frame_0000.jpg").symlink_to(secret)
    data = _bench(tmp_path, [_row(0)])
    dest = tmp_path / "hf"
    capsys.readouterr()
    rc = main(["bench", "export", "--out", str(data), "--format", "hf", "--dest", str(dest)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert "field 'frame'" in err[0] and "leaves its root" in err[0]
    assert not any(p.is_file() and p.suffix == ".jpg" for p in dest.rglob("*")) if dest.exists() else True


def test_a_planted_lock_link_is_refused_and_its_target_untouched(tmp_path, capsys):
    target = tmp_path / "precious.txt"
    target.write_text("do not truncate\n")
    out = tmp_path / "out"
    out.mkdir()
    (out / LOCK_NAME).symlink_to(target)
    data = _bench(tmp_path, [_row(0)])
    _jpeg(tmp_path / "bench" / "frames" / "s" / "video_fast" / "frame_0000.jpg")
    rc, err = _eval(data, out, capsys)
    assert rc == 2 and len(err) == 1, err
    assert "is a symbolic link" in err[0] and LOCK_NAME in err[0]
    assert target.read_text() == "do not truncate\n"
    assert not (out / "results.jsonl").exists()


def test_a_lock_hard_linked_to_another_file_is_refused(tmp_path):
    target = tmp_path / "precious.txt"
    target.write_text("keep\n")
    out = tmp_path / "out"
    out.mkdir()
    os.link(target, out / LOCK_NAME)
    with pytest.raises(UnsafePathError, match="2 hard links"):
        with exclusive_lock(out):
            pass
    assert target.read_text() == "keep\n"


def test_a_results_file_link_is_refused(tmp_path, capsys):
    target = tmp_path / "precious.jsonl"
    target.write_text('{"id": "keep"}\n')
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.jsonl").symlink_to(target)
    data = _bench(tmp_path, [_row(0)])
    _jpeg(tmp_path / "bench" / "frames" / "s" / "video_fast" / "frame_0000.jpg")
    rc, err = _eval(data, out, capsys)
    assert rc == 2 and len(err) == 1 and "results.jsonl is a symbolic link" in err[0], err
    assert target.read_text() == '{"id": "keep"}\n'


def test_the_helpers(tmp_path):
    root = tmp_path / "root"
    root.mkdir()
    (root / "in.txt").write_text("in")
    (tmp_path / "out.txt").write_text("out")
    (root / "link_in").symlink_to(root / "in.txt")
    (root / "link_out").symlink_to(tmp_path / "out.txt")
    with open_inside(root, "link_in", "r", source="t") as f:
        assert f.read() == "in"
    with pytest.raises(UnsafePathError, match="leaves its root"):
        open_inside(root, "link_out", source="t")
    with pytest.raises(UnsafePathError, match="is a symbolic link"):
        open_no_follow(root / "link_in", os.O_RDONLY, source="t")


def test_a_metadata_file_linking_out_of_the_root_is_refused(tmp_path, capsys):
    outside = tmp_path / "elsewhere.json"
    outside.write_text('{"fps": 30, "secret": "do not read"}')
    _jpeg(tmp_path / "bench" / "frames" / "s" / "video_fast" / "frame_0000.jpg")
    meta = tmp_path / "bench" / "metadata" / "s"
    meta.mkdir(parents=True)
    (meta / "video_fast.meta.json").symlink_to(outside)
    data = _bench(tmp_path, [_row(0)])
    rc, err = _eval(data, tmp_path / "out", capsys)
    assert rc == 2 and len(err) == 1, err
    assert "metadata of s" in err[0] and "leaves its root" in err[0]


def test_a_checkpoint_file_linking_out_is_refused(tmp_path):
    import hashlib

    from dyn3d.rl.checkpoint import verify_checkpoint

    secret = tmp_path / "secret.bin"
    secret.write_bytes(b"x" * 10)
    ckpt = tmp_path / "run" / "checkpoint-2"
    ckpt.mkdir(parents=True)
    (ckpt / "trainer_state.json").write_text("{}")
    (ckpt / "rng_state_0.pt").symlink_to(secret)
    digest = hashlib.sha256(b"x" * 10).hexdigest()
    files = {"trainer_state.json": {"size": 2, "sha256": hashlib.sha256(b"{}").hexdigest()},
             "rng_state_0.pt": {"size": 10, "sha256": digest}}  # fmt: skip
    (ckpt / "manifest.json").write_text(json.dumps({"version": 1, "step": 2, "world_size": 1, "files": files}))
    with pytest.raises(UnsafePathError, match=r"manifest\.json: field 'files\.rng_state_0\.pt'.*leaves its root"):
        verify_checkpoint(ckpt)
    (ckpt / "rng_state_0.pt").unlink()
    (ckpt / "rng_state_0.pt").write_bytes(b"x" * 10)
    assert verify_checkpoint(ckpt)["step"] == 2  # the same checkpoint with the file itself is fine


@pytest.mark.parametrize("planted", ["scans/segments_anno.json", "splatfacto/splat.ply", "splatfacto"])
def test_a_scene_file_linking_out_of_the_scene_is_refused(tmp_path, planted):
    from dyn3d.scenes.scannetpp.loader import load_scene

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "secret").write_text("{}")
    scene = tmp_path / "scenes" / "s0"
    (scene / "scans").mkdir(parents=True)
    (scene / "scans" / "segments_anno.json").write_text('{"segGroups": []}')
    if planted == "splatfacto":
        (elsewhere / "dataparser_transforms.json").write_text("{}")
        (scene / "splatfacto").symlink_to(elsewhere, target_is_directory=True)
    else:
        (scene / "splatfacto").mkdir()
        (scene / "splatfacto" / "dataparser_transforms.json").write_text("{}")
        (scene / planted).unlink(missing_ok=True)
        (scene / planted).symlink_to(elsewhere / "secret")
    with pytest.raises(UnsafePathError, match=r"^scene .*s0: field '(input file|splatfacto run)': .*leaves its root"):
        load_scene(scene)


def test_training_row_images_stay_inside_the_project_root(tmp_path):
    from dyn3d.models.images import load_images

    secret = _jpeg(tmp_path / "secret.jpg", 200)
    root = tmp_path / "bench"
    _jpeg(root / "frames" / "s" / "video_fast" / "frame_0000.jpg")
    (root / "frames" / "s" / "video_fast" / "frame_0001.jpg").symlink_to(secret)
    ok = load_images(["__PROJECT_ROOT__/frames/s/video_fast/frame_0000.jpg"], root)
    assert ok[0].size == (8, 8)
    for bad in ("__PROJECT_ROOT__/frames/s/video_fast/frame_0001.jpg", "frames/../../secret.jpg"):
        with pytest.raises(UnsafePathError, match="leaves its root"):
            load_images([bad], root, where="rl_train.jsonl:3")


def test_review_sheets_refuse_a_frame_linking_out_of_the_build(tmp_path, capsys):
    secret = _jpeg(tmp_path / "secret.jpg", 200)
    out = tmp_path / "OUT"
    frames = out / "frames" / "s" / "video_fast"
    frames.mkdir(parents=True)
    (frames / "frame_0000.jpg").symlink_to(secret)
    row = {"id": "s_fast_B1_0", "scene_id": "s", "trajectory_name": "fast", "type_id": "B1",
           "question": "Q?\nA. a\nB. b", "correct_answer": "A", "facts": {}, "keyframe_indices": [0]}  # fmt: skip
    (out / "questions.jsonl").write_text(json.dumps(row) + "\n")
    rc = main(["bench", "review", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "review of question 's_fast_B1_0'" in err[0] and "leaves its root" in err[0]
    assert not (out / "review").exists() or not any((out / "review").iterdir())


def test_hf_export_replaces_a_link_planted_in_its_destination(tmp_path):
    from dyn3d.bench.export_hf import export_hf

    secret = _jpeg(tmp_path / "secret.jpg", 200)
    _jpeg(tmp_path / "bench" / "frames" / "s" / "video_fast" / "frame_0000.jpg", 7)
    data = _bench(tmp_path, [_row(0)])
    planted = tmp_path / "hf" / "se3fps" / "frames" / "s" / "video_fast" / "frame_0000.jpg"
    planted.parent.mkdir(parents=True)
    planted.symlink_to(secret)
    export_hf(data, tmp_path / "hf")
    assert not planted.is_symlink()
    assert planted.read_bytes() == (data / "frames" / "s" / "video_fast" / "frame_0000.jpg").read_bytes()
    assert secret.read_bytes() != planted.read_bytes()
