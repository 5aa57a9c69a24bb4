"""Build QC of rendered frames fails one video, not its scene (issue 13): a video whose camera sees
only background is left out with its reason in the skip record, and the scene's other videos build."""

from __future__ import annotations

import json

import _build_fixtures as BF
import pytest

from dyn3d.bench.build import build
from dyn3d.io.jsonl import read_jsonl


def _away(scene, cfg):
    """The fixture's two videos, each view of the spin moved 10 km ahead along its own optical axis
    (OpenCV: +z looks forward): the room is behind the camera, no Gaussian in view."""
    t = BF.short_trajectories(scene, cfg)
    t["rotation"][:, :3, 3] += 1e4 * t["rotation"][:, :3, 2]
    return t


@pytest.mark.slow
def test_a_background_only_video_is_left_out_and_the_others_build(tmp_path):
    (room,) = BF.make_rooms(tmp_path / "rooms", seeds=(0,), num_gaussians=400)
    sid, out = room.name, tmp_path / "out"
    # what an earlier build of this scene left for the video: a rebuild must not keep it
    stale = out / "frames" / sid / "video_rotation" / "frame_0000.jpg"
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"old")
    meta = out / "metadata" / sid / "video_rotation.meta.json"
    meta.parent.mkdir(parents=True)
    meta.write_text("{}")

    rep = build([room], out, BF.tiny_config(), trajectory_fn=_away, progress=False)

    assert rep.failed == {} and rep.built == [sid], rep.failed
    assert list(rep.skipped_trajectories) == [sid] and list(rep.skipped_trajectories[sid]) == ["rotation"]
    why = rep.skipped_trajectories[sid]["rotation"]
    assert why.startswith("QC failed: frame ") and "entirely background (max alpha 0 < 0.001)" in why
    assert json.loads((out / "build_report.json").read_text())["skipped_trajectories"] == rep.skipped_trajectories
    done = json.loads((out / "scenes" / sid / "DONE.json").read_text())
    assert done["trajectories"] == ["smooth"] and done["skipped_trajectories"] == {"rotation": why}

    # every questions file of the scene and of the merged output: the smooth video's questions,
    # and no row (of any type, frame set or extra type) that names the failed video
    files = sorted(out.glob("questions*.jsonl")) + sorted(out.glob("extra_questions*.jsonl"))
    files += sorted((out / "scenes" / sid).glob("*questions*.jsonl"))
    assert len(files) >= 6 and len({f.name for f in files if f.parent == out}) >= 4
    rows = [r for f in files for r in read_jsonl(f)]
    assert {r["trajectory_name"] for r in rows} == {r["trajectory_type"] for r in rows} == {"smooth"}
    assert not [r["id"] for r in rows if ":rotation:" in str(r["id"]) or "video_rotation" in json.dumps(r)]
    assert done["num_questions"] == len(read_jsonl(out / "scenes" / sid / "questions.jsonl")) > 0
    # nothing of the failed video is on disk, the smooth video's files are
    assert not stale.parent.exists() and not meta.exists()
    assert not (out / "videos" / f"{sid}_hq" / "video_rotation.json").exists()
    assert not any(out.glob(f"frames_*/{sid}/video_rotation"))
    assert (out / "videos" / f"{sid}_hq" / "video_smooth.json").is_file()
    assert any((out / "frames" / sid / "video_smooth").glob("frame_*.jpg"))


def test_render_failure_is_one_line_with_a_count_of_the_rest():
    from dyn3d.bench.qc import render_failure, render_problems

    problems = render_problems(range(8), [0.0] * 7 + [0.5], [True] * 8)
    assert len(problems) == 7
    assert render_failure(problems) == "; ".join(problems[:5]) + "; ... and 2 more"
    assert render_failure(problems[:2]) == "; ".join(problems[:2])
