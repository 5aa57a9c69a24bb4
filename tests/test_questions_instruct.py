"""The Dyn-3D-Instruct SFT task generators: 4-, 3- and 2-way object-relative direction (D4, D3, D2) and
route turn (RT) on the hand-built video, checked against a plain-formula oracle written here from the
object table, against the independent QC, and with the option counts and letters of each task."""

from __future__ import annotations

import copy
import math
from collections import Counter

import _questions_fixtures as F
import pytest

from dyn3d.bench.qc import QCError, VideoEvidence, check_questions, load_boxes
from dyn3d.bench.questions import DIMENSIONS, EXTRA_TYPES, GenerationConfig, generate_questions
from dyn3d.bench.questions.relative_direction import relative_direction_label
from dyn3d.bench.questions.route import route_turn_label

TYPES = ("D4", "D3", "D2", "RT")
CFG = GenerationConfig(types=TYPES, max_per_video={t: 1000 for t in TYPES})
XY = {oid: (c[0], c[1]) for oid, _, c, _ in F.OBJECTS}


def _turn(origin, toward, target):
    """Signed angle (degrees, + = clockwise = right, z up) from vector ``toward`` to target - origin."""
    vx, vy = target[0] - origin[0], target[1] - origin[1]
    cross = toward[0] * vy - toward[1] * vx  # > 0: target is counter-clockwise (left)
    dot = toward[0] * vx + toward[1] * vy
    return -math.degrees(math.atan2(cross, dot))


def _oracle(row) -> str:
    a, b = (XY[i] for i in row["facts"]["reference_object_ids"])
    c = XY[row["facts"]["object_ids"][0]]
    ab = (b[0] - a[0], b[1] - a[1])
    if row["type_id"] == "RT":
        phi = _turn(b, ab, c)
        return ("go straight" if abs(phi) < 45 else "turn back" if abs(phi) >= 135
                else "turn right" if phi > 0 else "turn left")
    phi = _turn(a, ab, c)
    if row["type_id"] == "D2":
        return "right" if phi > 0 else "left"
    if row["type_id"] == "D3":
        return "back" if abs(phi) >= 135 else "right" if phi > 0 else "left"
    return ("Front-" if abs(phi) < 90 else "Rear-") + ("Right" if phi >= 0 else "Left")


@pytest.fixture(scope="module")
def rows():
    return generate_questions(F.make_meta("smooth"), CFG)


@pytest.fixture(scope="module")
def evidence(tmp_path_factory):
    anno = F.write_segments_anno(tmp_path_factory.mktemp("qc") / "segments_anno.json")
    return VideoEvidence(F.poses(), F.FPS, F.W, F.H, F.F, F.F, F.CX, F.CY, load_boxes(anno), F.depth_maps())


def test_hand_values():
    # standing at the table (1.2, 1.0) facing the sofa (3, 3): the lamp (3.4, 1.0) is 48° to the right
    row = {"type_id": "D4", "facts": {"reference_object_ids": [2, 3], "object_ids": [4]}}
    assert _oracle(row) == "Front-Right"
    assert relative_direction_label(48.0, "4") == "Front-Right"
    assert relative_direction_label(48.0, "3") == relative_direction_label(48.0, "2") == "right"
    assert relative_direction_label(-140.0, "3") == "back" and relative_direction_label(-140.0, "2") == "left"
    assert relative_direction_label(178.0, "2", margin_deg=5.0) is None  # left and right meet behind
    # from the plant (-1, 2.5) to the chair (0.5, 2.0), then to the lamp (3.4, 1.0): nearly straight on
    assert route_turn_label(_turn((0.5, 2.0), (1.5, -0.5), (3.4, 1.0))) == "go straight"
    assert route_turn_label(46.0, margin_deg=5.0) is None


def test_answers_match_the_oracle_and_qc(rows, evidence):
    by_type = Counter(r["type_id"] for r in rows)
    assert all(by_type[t] >= 10 for t in TYPES), by_type
    for r in rows:
        assert r["answer_text"] == _oracle(r), r["id"]
        n = {"D3": 3, "D2": 2}.get(r["type_id"], 4)
        assert len(r["options"]) == n and r["correct_answer"] in "ABCD"[:n]
        assert r["question"].split("\n")[-n:] == r["options"]
    assert check_questions(copy.deepcopy(rows), evidence, CFG).passed
    assert set(TYPES) <= set(EXTRA_TYPES) and all(DIMENSIONS[t] == "spatial" for t in TYPES)


def test_letters_cycle_over_each_tasks_options(rows):
    for t, n in (("D2", 2), ("D3", 3), ("D4", 4), ("RT", 4)):
        c = Counter(r["correct_answer"] for r in rows if r["type_id"] == t)
        assert set(c) == set("ABCD"[:n]) and max(c.values()) - min(c.values()) <= 1, (t, c)


@pytest.mark.parametrize("t", TYPES)
def test_corrupted_answer_is_caught(rows, evidence, t):
    rows = copy.deepcopy(rows)
    victim = next(r for r in rows if r["type_id"] == t)
    n = len(victim["options"])
    victim["correct_answer"] = "ABCD"[("ABCD".index(victim["correct_answer"]) + 1) % n]
    with pytest.raises(QCError) as exc:
        check_questions(rows, evidence, CFG)
    assert victim["id"] in str(exc.value) and "1 of" in str(exc.value)
