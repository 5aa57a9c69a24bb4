"""The independent QC recomputation (dyn3d.bench.qc) agrees with the generators on the hand-built
video and catches deliberately corrupted answers."""

from __future__ import annotations

import copy

import _questions_fixtures as F
import numpy as np
import pytest

from dyn3d.bench.qc import QCError, VideoEvidence, check_questions, load_boxes, verify_questions
from dyn3d.bench.questions import BENCHMARK_TYPES, GenerationConfig, generate_questions

CFG = GenerationConfig(max_per_video={t: 1000 for t in (*BENCHMARK_TYPES, "AO")})


@pytest.fixture(scope="module")
def evidence(tmp_path_factory):
    anno = F.write_segments_anno(tmp_path_factory.mktemp("qc") / "segments_anno.json")
    return VideoEvidence(F.poses(), F.FPS, F.W, F.H, F.F, F.F, F.CX, F.CY, load_boxes(anno), F.depth_maps())


@pytest.fixture(scope="module")
def rows():
    return generate_questions(F.make_meta("smooth"), CFG)


def test_all_types_agree(rows, evidence):
    rows = copy.deepcopy(rows)
    report = check_questions(rows, evidence, CFG)
    assert report.checked == len(rows) and report.passed
    assert {r["type_id"] for r in rows} >= set(BENCHMARK_TYPES) - {"B4", "B5"}
    assert all(r["qc"] == {"recomputed": True, "validation_passed": True} for r in rows)


def test_rotation_video_agrees(evidence):
    ev = VideoEvidence(F.rotation_poses(), F.FPS, F.W, F.H, F.F, F.F, F.CX, F.CY, [], None)
    rows = generate_questions(F.make_rotation_meta(rotation_angle=round(360 * 40 / 41, 6)), CFG)
    assert {"B3", "B4", "B17", "B18"} <= {r["type_id"] for r in rows}
    assert check_questions(rows, ev, CFG).passed


def _swap_letter(row):
    wrong = "ABCD"[("ABCD".index(row["correct_answer"]) + 1) % 4]
    row["correct_answer"] = wrong


@pytest.mark.parametrize("t", ["B1", "B2", "B6", "B7", "B9", "B10", "B11", "B12", "B13", "B14", "B15", "B16", "B17", "AO"])
def test_corrupted_letter_is_caught(rows, evidence, t):
    rows = copy.deepcopy(rows)
    victim = next(r for r in rows if r["type_id"] == t)
    _swap_letter(victim)
    with pytest.raises(QCError) as exc:
        check_questions(rows, evidence, CFG)
    assert victim["id"] in str(exc.value)
    assert "1 of" in str(exc.value)  # only the corrupted question fails
    assert victim["qc"]["validation_passed"] is False


def test_corrupted_option_text_and_geometry_are_caught(rows, evidence):
    rows = copy.deepcopy(rows)
    b9 = next(r for r in rows if r["type_id"] == "B9" and r["answer_text"] == "closer")
    i = "ABCD".index(b9["correct_answer"])
    other = next(o[3:] for o in b9["options"] if o[3:] == "farther")
    j = [o[3:] for o in b9["options"]].index(other)
    # swap the two option texts in the options and in the question text: the letter now points at "farther"
    opts = b9["options"]
    ti, tj = opts[i][3:], opts[j][3:]
    opts[i], opts[j] = opts[i][:3] + tj, opts[j][:3] + ti
    b9["question"] = b9["question"].split("\n")[0] + "\n" + "\n".join(opts)
    rep = verify_questions(rows, evidence, CFG)
    assert [f[0] for f in rep.failures] == [b9["id"]]

    # a wrong motion_truth is caught too
    rows2 = copy.deepcopy(rows[:1])
    rows2[0]["motion_truth"]["total_distance"] = 9.9
    assert not verify_questions(rows2, evidence, CFG).passed


def test_moved_box_is_caught(rows, evidence):
    # the generators saw the metadata; if the raw box disagrees, QC must fail the affected questions
    boxes = [copy.copy(b) for b in evidence.boxes]
    lamp = next(b for b in boxes if b.label == "lamp")
    boxes[boxes.index(lamp)] = type(lamp)(lamp.object_id, lamp.label, lamp.centroid + np.array([-3.0, 2.0, 0.0]),
                                          lamp.rotation, lamp.lengths)
    ev = VideoEvidence(evidence.c2w, evidence.fps, evidence.width, evidence.height, evidence.fx, evidence.fy,
                       evidence.cx, evidence.cy, boxes, evidence.depth_maps)
    rep = verify_questions(copy.deepcopy(rows), ev, CFG)
    failed = {i.split(":")[2] for i, _ in rep.failures}
    assert "B15" in failed and "B8" in failed


def test_missing_depth_fails_b16(rows, evidence):
    ev = VideoEvidence(evidence.c2w, evidence.fps, evidence.width, evidence.height, evidence.fx, evidence.fy,
                       evidence.cx, evidence.cy, evidence.boxes, None)
    rep = verify_questions(copy.deepcopy(rows), ev, CFG)
    assert {i.split(":")[2] for i, _ in rep.failures} == {"B16"}


def test_evidence_from_files(tmp_path, rows):
    import json

    pose = {"frames": [{"camera_to_world": m.tolist()} for m in F.poses()], "fps": F.FPS, "width": F.W,
            "height": F.H, "intrinsics": {"fx": F.F, "fy": F.F, "cx": F.CX, "cy": F.CY}}
    (tmp_path / "video_smooth.json").write_text(json.dumps(pose))
    anno = F.write_segments_anno(tmp_path / "segments_anno.json")
    ev = VideoEvidence.from_files(tmp_path / "video_smooth.json", anno, F.depth_maps())
    assert check_questions(copy.deepcopy(rows), ev, CFG).passed
    (tmp_path / "bad.json").write_text(json.dumps({"frames": []}))
    with pytest.raises(ValueError, match="bad.json"):
        VideoEvidence.from_files(tmp_path / "bad.json", anno)


def test_qc_is_a_separate_code_path():
    # QC may share the spec's vocabulary (dyn3d.spec constants, config thresholds, bin texts) but
    # none of the generators' geometry helpers, and it never reads the metadata.
    import ast
    import inspect

    import dyn3d.bench.qc as qc
    import dyn3d.bench.qc_answers as qc_answers
    import dyn3d.bench.qc_evidence as qc_evidence
    import dyn3d.spec as spec

    # the three files of the QC path, read together; they may import each other
    tree = ast.Module(body=[n for m in (qc, qc_answers, qc_evidence) for n in ast.parse(inspect.getsource(m)).body],
                      type_ignores=[])
    imported = {(n.module, a.name) for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names}
    qc_path = {"dyn3d.bench.qc_answers", "dyn3d.bench.qc_evidence"}
    ours = {x for x in imported if x[0] and x[0].startswith("dyn3d") and x[0] != "dyn3d.spec" and x[0] not in qc_path}
    assert ours == {("dyn3d.bench.questions.base", "GenerationConfig"), ("dyn3d.bench.questions.bins", "BINS")}
    # only constants from the spec: its functions (bin_index, delta_d_bucket) would be shared code
    from_spec = {name for mod, name in imported if mod == "dyn3d.spec"}
    assert from_spec and not any(callable(getattr(spec, name)) for name in from_spec)
    assert not any(isinstance(n, ast.Import) and any(a.name.startswith("dyn3d") for a in n.names)
                   for n in ast.walk(tree))
    assert "metadata" not in {x[0].split(".")[-1] for x in ours}
