"""Both exporters read ``questions.jsonl`` as untrusted input: the fields that become paths or
Python names (``scene_id``, ``trajectory_name``, ``frame_sets`` names and indices) are checked
before anything is written, with one line naming the file, line, field and value."""

from __future__ import annotations

import json

import pytest

from dyn3d.bench.export_hf import export_hf
from dyn3d.bench.export_lmms import export_lmms_eval

GOOD = {"id": "q0", "scene_id": "s0", "trajectory_name": "fast", "question": "Q?\nA. a\nB. b",
        "correct_answer": "A", "options": ["A. a", "B. b"], "type_id": "B1", "dimension": "kinematic",
        "keyframe_indices": [0, 1], "frame_sets": {"se3fps": [0, 1]}}


@pytest.mark.parametrize("export", [export_hf, export_lmms_eval])
@pytest.mark.parametrize("change, msg", [
    ({"scene_id": "../../etc"}, r"questions\.jsonl.*line 2.*scene_id.*'\.\./\.\./etc'.*not a safe path component"),
    ({"trajectory_name": "a/b"}, r"line 2.*trajectory_name.*'a/b'"),
    ({"scene_id": None}, r"line 2.*scene_id.*expected a string"),
    ({"frame_sets": {"se3fps": [0], "x(doc):\n import os #": [0]}}, r"questions\.jsonl:2: field 'frame_sets'.*must be letters"),
    ({"frame_sets": {"../up": [0]}}, r"frame-set name '\.\./up'"),
    ({"frame_sets": {"se3fps": [0, -1]}}, r"questions\.jsonl:2: field 'frame_sets\.se3fps' = \[0, -1\]: expected integers >= 0"),
    ({"frame_sets": {"se3fps": "0,1"}}, r"field 'frame_sets\.se3fps' = '0,1'"),
    ({"frame_sets": [0, 1]}, r"field 'frame_sets' = \[0, 1\]: expected an object"),
])
def test_hostile_rows_are_refused_before_writing(tmp_path, export, change, msg):
    rows = [GOOD, {**GOOD, "id": "q1", **change}]
    (tmp_path / "questions.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    dest = tmp_path / "dest"
    with pytest.raises(ValueError, match=msg) as e:
        export(tmp_path, dest)
    assert "\n" not in str(e.value).replace("x(doc):\\n", "")
    assert not dest.exists()


@pytest.mark.parametrize("export", [export_hf, export_lmms_eval])
def test_requested_frame_set_names_are_checked(tmp_path, export):
    (tmp_path / "questions.jsonl").write_text(json.dumps(GOOD) + "\n")
    with pytest.raises(ValueError, match=r"frame_sets: frame-set name 'se3fps\(doc\)' must be"):
        export(tmp_path, tmp_path / "dest", frame_sets=["se3fps(doc)"])
    assert not (tmp_path / "dest").exists()


def test_colliding_function_names_are_refused(tmp_path):
    row = {**GOOD, "frame_sets": {"se3fps": [0, 1], "a-b": [0], "a_b": [1]}}
    (tmp_path / "questions.jsonl").write_text(json.dumps(row) + "\n")
    with pytest.raises(ValueError, match=r"frame sets \['a-b', 'a_b', 'se3fps'\] give one lmms-eval function name twice"):
        export_lmms_eval(tmp_path, tmp_path / "dest")
    assert not (tmp_path / "dest").exists()
