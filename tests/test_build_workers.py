"""The build's speed work changes no question: byte-identical question files whatever the number of
workers, and the same bytes as the build before the restructuring (issue 23).

The recorded digests come from a tiny build (one embedded room, 3,000 Gaussians, 48×32 px,
20/16-frame trajectories, all three frame sets) made with the code of commit a6a01ab, the last one
before the build was split and parallelised. They hold as long as the room itself is unchanged:
``inputs`` (its :func:`~dyn3d.bench.build.scene_inputs_digest`) is checked first, so a change to
the room generator is told apart from a change to the build.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import _build_fixtures as BF
import pytest

from dyn3d.bench.build import build, scene_inputs_digest

pytestmark = pytest.mark.usefixtures("one_thread")

#: sha256 of each merged question file of the tiny build, made at commit a6a01ab (the build before
#: issue 23); ``inputs`` is the room's input digest then.
BEFORE = {
    "inputs": "11f8e0345452df1a",
    "questions.jsonl": "a9f21f0490a4b0dae6e94b7d6f5cc8c35ef2179eeb1329c4ef2a43681c535d6c",
    "questions_flow.jsonl": "0aeea437ee87a305c3116a39215b57dfe951d4706d0869fed08c317af855bcd9",
    "questions_uniform.jsonl": "9935fa55417bfb8841ec8f5d6abb5cfbf1912c20fd2265e05dc531e1cfcfd4cb",
    "extra_questions.jsonl": "4b33ac881764241f7cf3531490b9bccf02db4d69f71238648d327ea515e586c5",
    "extra_questions_flow.jsonl": "57a220cc9662c441546b12b975905d96bc2f40b658ce084b943b679b45950d2b",
    "extra_questions_uniform.jsonl": "a9c07ded295f3932434dbc1bb4a05ad443bd533d4fcba33491d077e7174b72b5",
}


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Path:
    return BF.make_rooms(tmp_path_factory.mktemp("rooms"), seeds=(0,), num_gaussians=3000)[0]


def _build(room: Path, out: Path, workers: int) -> Path:
    rep = build([room], out, BF.tiny_config(workers=workers), trajectory_fn=BF.short_trajectories, progress=False)
    assert rep.built == [room.name] and not rep.failed
    return out


@pytest.fixture(scope="module")
def one_worker(room, tmp_path_factory) -> Path:
    return _build(room, tmp_path_factory.mktemp("w1"), workers=1)


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_questions_as_before_the_restructuring(room, one_worker):
    if scene_inputs_digest(room) != BEFORE["inputs"]:
        pytest.fail("the embedded room generator changed (inputs digest "
                    f"{scene_inputs_digest(room)} != {BEFORE['inputs']}): the recorded question digests no longer "
                    "apply; re-record BEFORE from a build of the old code on the new room")
    got = {name: _sha(one_worker / name) for name in BEFORE if name != "inputs"}
    assert got == {k: v for k, v in BEFORE.items() if k != "inputs"}


@pytest.mark.slow
def test_workers_do_not_change_outputs(room, one_worker, tmp_path):
    two = _build(room, tmp_path / "w2", workers=2)
    files = sorted(p.relative_to(one_worker) for p in one_worker.rglob("*")
                   if p.is_file() and p.suffix in (".jsonl", ".jpg") or p.name.endswith(".meta.json"))
    assert any(f.suffix == ".jpg" for f in files) and any(f.name == "questions_flow.jsonl" for f in files)
    assert sorted(p.relative_to(two) for p in two.rglob("*") if p.is_file() and p.suffix in (".jsonl", ".jpg")
                  or p.name.endswith(".meta.json")) == files
    differ = [str(f) for f in files if (one_worker / f).read_bytes() != (two / f).read_bytes()]
    assert not differ, differ
    done = (two / "scenes" / room.name / "DONE.json").read_text()
    assert '"workers": 2' in done


def test_worker_count_is_checked():
    with pytest.raises(ValueError, match="workers"):
        BF.tiny_config(workers=-1)


def test_cli_keyframes_only_and_workers(room, tmp_path, capsys):
    from dyn3d.cli import main

    base = ["bench", "build", "--scenes", str(room), "--width", "48", "--height", "32", "--trajectories", "rotation",
            "--trajectory-frames", "rotation=16", "--no-progress"]
    for extra, message in ((["--keyframes-only", "--frame-sets", "se3fps"], "--keyframes-only"),
                           (["--workers", "-1"], "workers")):
        assert main([*base, "--out", str(tmp_path / "bad"), *extra]) == 2
        err = capsys.readouterr().err
        assert err.startswith("dyn3d bench build: error: ") and message in err and err.count("\n") == 1, err
    out = tmp_path / "kf"
    assert main([*base, "--out", str(out), "--keyframes-only", "--workers", "2"]) == 0
    videos = out / "frames" / room.name
    assert sorted(p.name for p in out.glob("frames_*")) == ["frames_se3fps"]
    assert len(list((videos / "video_rotation").glob("*.jpg"))) == 8  # the keyframes alone were rendered
    assert not (out / "contact_sheets").exists()
    assert all(set(r["frame_sets"]) == {"se3fps"} for r in _rows(out / "questions.jsonl"))


def _rows(path: Path) -> list[dict]:
    from dyn3d.io.jsonl import read_jsonl

    return read_jsonl(path)
