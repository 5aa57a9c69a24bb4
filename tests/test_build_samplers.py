"""A user's frame sampler in the build: through the Python API (``frame_sets={name: sampler}``) and the
CLI (``--frame-sets name=module:Class``); its frame set is produced, recorded and readable by eval."""

from __future__ import annotations

import json
import sys
import textwrap

import _build_fixtures as BF
import pytest

from dyn3d.bench.build import BuildConfig, build, parse_frame_sets
from dyn3d.cli import main
from dyn3d.eval.prompt import frame_paths
from dyn3d.geometry import BUILTIN_SAMPLERS, SE3FPSSampler
from dyn3d.io.jsonl import read_jsonl

pytestmark = pytest.mark.slow

#: A module of user samplers, written to a temporary folder on ``sys.path`` (as a user's package).
USER_MODULE = "dyn3d_user_samplers"
USER_SOURCE = textwrap.dedent('''
    import numpy as np


    class EveryThird:
        """Pose-only: every third frame, and the last."""

        name = "every_third"

        def __call__(self, c2w, k, *, frames=None):
            n = len(c2w)
            idx = list(range(0, n, 3))[: k - 1]
            return idx if idx[-1] == n - 1 else idx + [n - 1]

        def candidates(self, n):
            return list(range(n))


    class Brightest:
        """Image-based: the k brightest of every second frame (and the last); records what it read."""

        name = "brightest"
        read = []

        def candidates(self, n):
            return sorted(set(range(0, n, 2)) | {n - 1})

        def __call__(self, c2w, k, *, frames=None):
            if frames is None:
                raise ValueError("Brightest needs the frames")
            cand = self.candidates(len(c2w))
            score = {i: float(np.asarray(frames[i]).mean()) for i in cand}
            Brightest.read.append(cand)
            return sorted(sorted(cand, key=lambda i: (-score[i], i))[:k])


    class NotASampler:
        name = "nope"
''')


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    root = tmp_path_factory.mktemp("rooms")
    BF.make_rooms(root, seeds=(0,))
    return root / "synth_00000"


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    (tmp_path / f"{USER_MODULE}.py").write_text(USER_SOURCE)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, USER_MODULE, raising=False)
    return __import__(USER_MODULE)


def _check_frame_set(out, name, traj, n, sampler_name):
    """The set is in DONE.json, the questions, the metadata and its frame folder; eval reads it."""
    done = json.loads((out / "scenes" / "synth_00000" / "DONE.json").read_text())
    sets = done["frame_sets"][traj]
    assert list(sets)[0] == "se3fps" and sampler_name in sets
    idx = sets[sampler_name]
    assert idx == sorted(set(idx)) and 0 <= idx[0] and idx[-1] == n - 1
    meta = json.loads((out / "metadata" / "synth_00000" / f"video_{traj}.meta.json").read_text())
    assert meta["generator"]["parameters"]["frame_sets"][sampler_name] == idx
    rows = [r for r in read_jsonl(out / "questions.jsonl") if r["trajectory_name"] == traj]
    assert rows and all(r["frame_sets"][sampler_name] == idx for r in rows)
    sub = sorted(p.name for p in (out / f"frames_{sampler_name}" / "synth_00000" / f"video_{traj}").glob("*.jpg"))
    assert sub == [f"frame_{i:04d}.jpg" for i in idx]
    paths = frame_paths(out / "frames", rows[0], sampler_name)
    assert [p.name for p in paths] == sub and all(p.is_file() for p in paths)
    return idx, done


def test_user_sampler_through_the_python_api(room, tmp_path, user_module):
    out = tmp_path / "out"
    bright = user_module.Brightest()
    frame_sets = {"se3fps": SE3FPSSampler(), "bright": bright, "third": user_module.EveryThird()}
    rep = build([room], out, BF.tiny_config(trajectories=("rotation",), contact_sheets=False),
                frame_sets=frame_sets, trajectory_fn=BF.short_trajectories, progress=False)
    assert rep.built == ["synth_00000"] and not rep.failed
    n = 16  # the short rotation video
    idx, done = _check_frame_set(out, "bright", "rotation", n, "bright")
    assert len(idx) == 8 and set(idx) <= set(bright.candidates(n))
    # the image sampler read its candidates only, rendered in the low-resolution pass
    assert user_module.Brightest.read == [bright.candidates(n)]
    assert done["rendered_frames"]["rendered_low_res"] == len(bright.candidates(n))
    third, _ = _check_frame_set(out, "third", "rotation", n, "third")
    assert third == [0, 3, 6, 9, 12, 15]
    assert list(done["frame_sets"]["rotation"]) == ["se3fps", "bright", "third"]

    # a user's set changes the digest (resume never mixes it with another build) and is stable
    assert BuildConfig(frame_sets=frame_sets).digest() != BuildConfig().digest()
    assert BuildConfig(frame_sets=frame_sets).digest() == BuildConfig(frame_sets=dict(frame_sets)).digest()
    assert BuildConfig(frame_sets=("se3fps", "uniform", "flow")).digest() == BuildConfig().digest()
    assert BuildConfig(frame_sets=dict(BUILTIN_SAMPLERS)).digest() == BuildConfig().digest()
    rep = build([room], out, BF.tiny_config(trajectories=("rotation",), contact_sheets=False),
                frame_sets=frame_sets, trajectory_fn=BF.short_trajectories, progress=False)
    assert rep.skipped == ["synth_00000"]

    with pytest.raises(ValueError, match="must contain 'se3fps'"):
        BuildConfig(frame_sets={"bright": bright})
    with pytest.raises(ValueError, match="not a FrameSampler"):
        BuildConfig(frame_sets={"se3fps": SE3FPSSampler(), "x": user_module.NotASampler()})
    with pytest.raises(ValueError, match="frame-set name"):
        BuildConfig(frame_sets={"se3fps": SE3FPSSampler(), "a/b": bright})
    with pytest.raises(ValueError, match="unknown frame set 'bogus'"):
        BuildConfig(frame_sets=("se3fps", "bogus"))


def test_user_sampler_through_the_cli(room, tmp_path, user_module, capsys):
    out = tmp_path / "out"
    base = ["bench", "build", "--scenes", str(room), "--out", str(out), "--width", "48", "--height", "32",
            "--trajectories", "rotation", "--no-contact-sheets", "--no-progress"]
    assert main([*base, "--frame-sets", "se3fps", "--frame-sets", f"third={USER_MODULE}:EveryThird"]) == 0
    assert "built 1" in capsys.readouterr().out
    n = 120  # the paper's rotation video
    idx, done = _check_frame_set(out, "third", "rotation", n, "third")
    assert idx == [0, 3, 6, 9, 12, 15, 18, 119]
    assert list(done["frame_sets"]["rotation"]) == ["se3fps", "third"]

    bad = {
        "bogus": "unknown frame set 'bogus'",
        "uniform": "must contain 'se3fps'",
        "se3fps,x=no_such_module_xyz:Cls": "cannot import module 'no_such_module_xyz'",
        f"se3fps,x={USER_MODULE}:Missing": "has no 'Missing'",
        f"se3fps,x={USER_MODULE}:NotASampler": "is not a FrameSampler",
        "se3fps,x=": "expected NAME or NAME=module:Class",
    }
    for spec, message in bad.items():
        assert main([*base, "--out", str(tmp_path / "bad"), "--frame-sets", spec]) == 2, spec
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, (spec, err)
        assert err.startswith("dyn3d bench build: error: ")
    assert list(parse_frame_sets(["se3fps, flow", f"t={USER_MODULE}:EveryThird"])) == ["se3fps", "flow", "t"]
