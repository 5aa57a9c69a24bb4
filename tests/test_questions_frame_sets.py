"""Per-frame-set question files (issue 12, the unbiased sampling ablation): keyframe-dependent types
are asked about the frames each set shows, the other types keep their SE(3)-FPS id and answer, QC
checks each file against its own frames, and eval reads the file of the set it is given."""

from __future__ import annotations

import json
import math

import _build_fixtures as BF
import numpy as np
import pytest

from dyn3d.bench.build import build
from dyn3d.bench.questions.per_frame_set import KEYFRAME_DEPENDENT_TYPES
from dyn3d.geometry import BUILTIN_SAMPLERS
from dyn3d.io.jsonl import read_jsonl
from dyn3d.spec import DIRECTIONS_4, DIRECTIONS_8

pytestmark = pytest.mark.slow


class LateFrames:
    """A user sampler that skips the start of the video: k frames spread over its second half."""

    name = "late"

    def __call__(self, c2w, k, *, frames=None):
        n = len(c2w)
        return sorted({int(round(x)) for x in np.linspace(n // 2, n - 1, k)})

    def candidates(self, n):
        return list(range(n))


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("rooms")
    BF.make_rooms(root, seeds=(0,))
    out = tmp_path_factory.mktemp("build")
    sets = {"se3fps": BUILTIN_SAMPLERS["se3fps"], "uniform": BUILTIN_SAMPLERS["uniform"], "late": LateFrames()}
    rep = build([root / "synth_00000"], out, BF.tiny_config(frame_sets=sets), trajectory_fn=BF.short_trajectories,
                progress=False)
    assert rep.built == ["synth_00000"] and not rep.failed
    return out, root / "synth_00000"


def _azimuth_label(pose_file, anno_file, frame, object_id, mode):
    """Independent oracle: the object's centroid in the camera frame of ``frame``, its sector."""
    c2w = np.array(json.loads(pose_file.read_text())["frames"][frame]["camera_to_world"], dtype=float)
    anno = json.loads(anno_file.read_text())
    obj = next(o for o in anno["segGroups"] if o["objectId"] == object_id)
    p = np.linalg.inv(c2w) @ np.array([*obj["obb"]["centroid"], 1.0])
    phi = math.degrees(math.atan2(p[0], p[2]))
    if mode == "8":
        return DIRECTIONS_8[int(math.floor((phi + 22.5) / 45.0)) % 8]
    quad = {(True, True): 0, (False, True): 1, (False, False): 2, (True, False): 3}  # (front, right)
    return DIRECTIONS_4[quad[(abs(phi) < 90.0, phi >= 0.0)]]


def test_files_and_frames(built):
    out, scene = built
    ref = {r["id"]: r for r in read_jsonl(out / "questions.jsonl")}
    assert read_jsonl(out / "questions_se3fps.jsonl") == list(ref.values())
    done = json.loads((out / "scenes" / "synth_00000" / "DONE.json").read_text())
    for name in ("uniform", "late"):
        rows = read_jsonl(out / f"questions_{name}.jsonl")
        assert rows and all(r["qc"] == {"recomputed": True, "validation_passed": True} for r in rows)
        assert (out / f"extra_questions_{name}.jsonl").is_file()
        for r in rows:
            shown = done["frame_sets"][r["trajectory_name"]][name]
            assert r["frames"] == r["keyframe_indices"] == shown and r["sampler"] == name
            if r["type_id"] in KEYFRAME_DEPENDENT_TYPES or (name == "late" and r["type_id"] == "B2"):
                continue
            # frame-set-independent: the same question, id and answer as in questions.jsonl
            same = ref[r["id"]]
            assert (r["question"], r["correct_answer"], r["answer_text"]) == (
                same["question"], same["correct_answer"], same["answer_text"])


def test_direction_questions_use_the_sets_own_frames(built):
    out, scene = built
    done = json.loads((out / "scenes" / "synth_00000" / "DONE.json").read_text())
    checked = 0
    for r in read_jsonl(out / "questions_late.jsonl"):
        if r["type_id"] not in ("B7", "B8"):
            continue
        shown = done["frame_sets"][r["trajectory_name"]]["late"]
        f = r["facts"]["keyframe_index"]
        assert f == (shown[0] if r["type_id"] == "B7" else shown[-1])
        pose = out / "videos" / "synth_00000_hq" / f"video_{r['trajectory_name']}.json"
        label = _azimuth_label(pose, scene / "scans" / "segments_anno.json", f, r["facts"]["object_ids"][0],
                               r["facts"]["direction_mode"])
        assert label == r["answer_text"]
        checked += 1
    assert checked >= 2
    # the late set never shows frame 0, so its "first frame" questions are not the SE(3)-FPS ones
    late_b7 = {r["facts"]["keyframe_index"] for r in read_jsonl(out / "questions_late.jsonl") if r["type_id"] == "B7"}
    assert late_b7 and 0 not in late_b7


def test_eval_reads_the_sets_file(built, tmp_path):
    from dyn3d.eval import evaluate

    out, _ = built
    s = evaluate(out, "oracle", tmp_path / "late", progress=False, plots=False, frame_set="late")
    late = read_jsonl(out / "questions_late.jsonl")
    assert s["accuracy"] == 1.0 and s["total"] == len(late)
    res = {r["id"]: r for r in read_jsonl(tmp_path / "late" / "results.jsonl")}
    b7 = next(r for r in late if r["type_id"] == "B7")
    assert res[b7["id"]]["correct_answer"] == b7["correct_answer"]
    with pytest.raises(ValueError, match=r"frame set 'flow' was not built \(built: \['late', 'se3fps', 'uniform'\]\)"):
        evaluate(out, "oracle", tmp_path / "flow", progress=False, plots=False, frame_set="flow")
