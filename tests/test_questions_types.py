"""Every question type B1–B19 (+ appearance order) on the hand-built video of _questions_fixtures.

The expected answers below were computed by hand from the fixture's geometry (camera strafing along
+x facing +y; camera coordinates of P = (Px - Cx, 1 - Pz, Py)), not by the library.
"""

from __future__ import annotations

import copy
import math

import _questions_fixtures as F
import pytest

from dyn3d.bench.questions import (
    BENCHMARK_TYPES,
    GenerationConfig,
    MetadataError,
    generate_questions,
)

ALL = {t: 1000 for t in (*BENCHMARK_TYPES, "AO")}
CFG = GenerationConfig(max_per_video=ALL)


@pytest.fixture(scope="module")
def rows():
    return generate_questions(F.make_meta("smooth"), CFG)


def by_type(rows, t):
    return [r for r in rows if r["type_id"] == t]


def answers(rows, t):
    return {(tuple(r["facts"]["object_labels"]), r["facts"]["direction_mode"]): r["answer_text"] for r in by_type(rows, t)}


def test_row_schema(rows):
    r = rows[0]
    for k in ("id", "scene_id", "trajectory_name", "type_name", "question", "correct_answer", "options",
              "dimension", "delta_d_bucket", "trap", "is_trap", "motion_truth", "frames", "keyframe_indices"):
        assert k in r
    for r in rows:
        assert r["question"].split("\n")[1:] == r["options"]
        letter = r["correct_answer"]
        assert r["options"]["ABCD".index(letter)] == f"{letter}. {r['answer_text']}"
        assert len({o[3:] for o in r["options"]}) == 4
        assert r["frames"] == [0, 20, 40]
        assert r["delta_d_bucket"] == 1.0
        assert set(r["motion_truth"]) == {"total_distance", "displacement_distance", "displacement_vector",
                                          "rotation_angle", "average_speed"}


def test_b1_displacement(rows):
    (r,) = by_type(rows, "B1")
    assert r["answer_text"] == "1.5 m to under 3 m"  # ‖Δ‖ = 2.4 m
    assert r["dimension"] == "kinematic" and not r["trap"]
    assert sorted(o[3:] for o in r["options"]) == sorted(
        ["less than 0.5 m", "0.5 m to under 1.5 m", "1.5 m to under 3 m", "3 m or more"])


def test_b2_direction(rows):
    (r,) = by_type(rows, "B2")
    assert r["answer_text"] == "Right"  # displacement (2.4, 0, 0) in the first camera frame: φ = 90°


def test_b3_rotation(rows):
    (r,) = by_type(rows, "B3")
    assert r["answer_text"] == "less than 15 degrees"


def test_b4_rotation_trap_and_rotation_video():
    rr = generate_questions(F.make_rotation_meta(), CFG)
    types = {r["type_id"]: r for r in rr}
    assert "B1" not in types and "B5" not in types and "B2" not in types  # no horizontal displacement
    assert types["B4"]["answer_text"] == "less than 0.5 m" and types["B4"]["trap"] and types["B4"]["is_trap"]
    assert types["B3"]["answer_text"] == "360 degrees to under 600 degrees"  # 360.0 goes to the upper bin
    assert types["B17"]["answer_text"] == "pure rotation"
    assert types["B18"]["answer_text"] == "in place"
    assert types["B6"]["answer_text"] == "less than 0.15 m/s (near-stationary)"
    assert types["B19"]["answer_text"] == "less than 0.5 m"


def test_b5_translation_trap():
    rr = generate_questions(F.make_meta("translation"), CFG)
    types = {r["type_id"] for r in rr}
    assert "B1" not in types and "B4" not in types
    (b5,) = by_type(rr, "B5")
    assert b5["answer_text"] == "1.5 m to under 3 m" and b5["trap"]


def test_b6_speed_states_duration(rows):
    (r,) = by_type(rows, "B6")
    assert r["answer_text"] == "0.4 m/s to under 0.8 m/s (moderate)"  # 2.4 m / 4.1 s = 0.585 m/s
    assert "The video lasts 4.1 seconds." in r["question"]


def test_b7_direction_first_frame(rows):
    got = answers(rows, "B7")
    # chair (0.5, 0.5, 2.0): φ = 14.0°; table (1.2, 0.6, 1.0): 50.2°; sofa (3, .55, 3): 45°;
    # plant (-1, .5, 2.5): -21.8° is 0.7° from the Front/Front-Left edge, so only a quadrant question.
    expected = {"chair": {"8": "Front", "4": "Front-Right"}, "table": {"8": "Front-Right", "4": "Front-Right"},
                "sofa": {"8": "Front-Right", "4": "Front-Right"}, "plant": {"4": "Front-Left"}}
    assert {k[0][0] for k in got} == set(expected)  # lamp, tv not visible; cups ambiguous; box never seen
    for (labels, mode), ans in got.items():
        assert expected[labels[0]][mode] == ans


def test_b8_direction_last_frame(rows):
    got = answers(rows, "B8")
    # chair (-1.9, .5, 2): -43.5°; table (-1.2, .6, 1): -50.2°; sofa (.6, .55, 3): 11.3°; lamp (1, .2, 1): 45°
    expected = {"chair": {"8": "Front-Left", "4": "Front-Left"}, "table": {"8": "Front-Left", "4": "Front-Left"},
                "sofa": {"8": "Front", "4": "Front-Right"}, "lamp": {"8": "Front-Right", "4": "Front-Right"}}
    assert {k[0][0] for k in got} == set(expected)
    for (labels, mode), ans in got.items():
        assert expected[labels[0]][mode] == ans


def test_b9_distance_trend(rows):
    got = {k[0][0]: v for k, v in answers(rows, "B9").items()}
    # keyframe centroid distances: chair 2.121 2.177 2.804; table 1.673 1.166 1.673; sofa 4.278 3.542 3.109;
    # lamp 3.550 2.425 1.428; plant 2.739 3.367 4.250; tv 1.3 0.5 1.3
    assert got == {"chair": "farther", "table": "first closer, then farther", "sofa": "closer",
                   "lamp": "closer", "plant": "farther", "tv": "first closer, then farther"}


CLOSEST = {  # camera centre to the closest box point, by hand
    0: {"chair": 1.7678, "table": 0.7483, "sofa": 3.2423, "plant": 2.4352},
    40: {"table": 0.7483, "lamp": 1.2021, "chair": 2.4052, "sofa": 2.5520},
}


def test_b10_nearest_to_camera(rows):
    got = by_type(rows, "B10")
    assert sorted(r["facts"]["keyframe_index"] for r in got) == [0, 40]
    for r in got:
        d = CLOSEST[r["facts"]["keyframe_index"]]
        labels = r["facts"]["object_labels"]
        assert set(labels) == set(d)  # exactly the four visible, uniquely labelled objects
        assert r["answer_text"] == "table"
        for lab, v in zip(labels, r["facts"]["object_values"]):
            assert v == pytest.approx(d[lab], abs=1e-4)
        assert "first" in r["question"] if r["facts"]["keyframe_index"] == 0 else "last" in r["question"]


def test_b11_reanchored(rows):
    got = {}
    for r in by_type(rows, "B11"):
        a, b = (F.OBJECTS[i - 1][1] for i in r["facts"]["reference_object_ids"])
        got[(a, b, r["facts"]["object_labels"][0], r["facts"]["direction_mode"])] = r["answer_text"]
    # origin chair (0.5, 2), +Y toward table (1.2, 1): sofa at φ = -76.8° → Left / Front-Left
    # origin table, +Y toward sofa: lamp at φ = 48.0° → Front-Right (both modes)
    hits = 0
    for mode, ans in (("8", "Left"), ("4", "Front-Left")):
        if ("chair", "table", "sofa", mode) in got:
            assert got[("chair", "table", "sofa", mode)] == ans
            hits += 1
    for mode in ("8", "4"):
        if ("table", "sofa", "lamp", mode) in got:
            assert got[("table", "sofa", "lamp", mode)] == "Front-Right"
            hits += 1
    assert hits == 2  # each triple is asked once, in one of the two modes
    # every object of a B11 question is uniquely labelled and visible in some keyframe
    assert all(k[2] not in ("cup", "box") and k[0] not in ("cup", "box") for k in got)


CENTROID_D = {  # hand-computed centroid distances
    frozenset({"chair", "table"}): 1.2247, frozenset({"chair", "sofa"}): 2.6931, frozenset({"chair", "lamp"}): 3.0822,
    frozenset({"chair", "plant"}): 1.5811, frozenset({"table", "sofa"}): 2.6912, frozenset({"table", "lamp"}): 2.2361,
    frozenset({"table", "plant"}): 2.6646, frozenset({"sofa", "lamp"}): 2.0694, frozenset({"sofa", "plant"}): 4.0314,
    frozenset({"lamp", "plant"}): 4.6583, frozenset({"tv", "chair"}): 1.7292, frozenset({"tv", "table"}): 0.7810,
    frozenset({"tv", "sofa"}): 3.1293, frozenset({"tv", "lamp"}): 2.2650, frozenset({"tv", "plant"}): 3.0150,
}


def test_b12_nearest_to_object(rows):
    got = by_type(rows, "B12")
    refs = set()
    for r in got:
        ref = F.OBJECTS[r["facts"]["reference_object_ids"][0] - 1][1]
        refs.add(ref)
        labels = r["facts"]["object_labels"]
        ds = {lab: CENTROID_D[frozenset({ref, lab})] for lab in labels}
        best = min(ds, key=ds.get)
        assert r["answer_text"] == best
        assert sorted(ds.values())[1] - ds[best] >= 0.3
    # lamp's two nearest (sofa 2.069, table 2.236) are within 0.3 m: never a valid reference
    assert "lamp" not in refs and refs == {"chair", "table", "sofa", "plant", "tv"}


def test_b13_count(rows):
    got = {r["facts"]["object_labels"][0]: r["answer_text"] for r in by_type(rows, "B13")}
    assert got == {"chair": "1", "table": "1", "sofa": "1", "lamp": "1", "plant": "1", "tv": "1", "cup": "2"}
    for r in by_type(rows, "B13"):
        nums = sorted(int(o[3:]) for o in r["options"])
        assert min(nums) >= 0 and len(set(nums)) == 4


LONGEST = {"chair": 1.0, "table": 1.6, "sofa": 2.0, "lamp": 1.5, "plant": 1.0, "tv": 0.2}


def test_b14_largest(rows):
    got = by_type(rows, "B14")
    assert {r["answer_text"] for r in got} == {"sofa", "table", "lamp"}
    for r in got:
        sizes = sorted((LONGEST[lab] for lab in r["facts"]["object_labels"]), reverse=True)
        assert LONGEST[r["answer_text"]] == sizes[0] and sizes[0] >= 1.15 * sizes[1]


def test_b15_causal_direction(rows):
    (r,) = by_type(rows, "B15")
    # lamp is out of view at frames 0 and 20 and in view at 40; in frame 0 it is at (3.4, 0.2, 1.0): φ = 73.6°
    assert r["facts"]["object_labels"] == ["lamp"]
    assert r["answer_text"] == {"8": "Right", "4": "Front-Right"}[r["facts"]["direction_mode"]]


def test_b16_unoccluded(rows):
    got = {r["facts"]["keyframe_index"]: r for r in by_type(rows, "B16")}
    # frame 0: chair is the only uniquely labelled object whose centre is in view and unoccluded
    # (plant's centre is behind a depth of 1.0 m at z = 2.5 m); frame 40: sofa (chair now occluded).
    assert got[0]["answer_text"] == "chair" and got[40]["answer_text"] == "sofa"


def test_b16_needs_depth():
    m = F.make_meta()
    for o in m["objects"]:
        for p in o["per_keyframe"]:
            p.pop("rendered_depth_m")
    assert not [r for r in generate_questions(m, CFG) if r["type_id"] == "B16"]


def test_b17_b18_trajectory(rows):
    assert by_type(rows, "B17")[0]["answer_text"] == "pure translation"
    assert by_type(rows, "B18")[0]["answer_text"] == "straight"
    assert by_type(rows, "B17")[0]["dimension"] == "trajectory"


def test_b17_b18_mixed_and_loop():
    m = F.make_meta()
    m["objects"] = []
    m["camera_motion"].update(total_distance=6.0, displacement_distance=1.0, rotation_angle=200.0)
    types = {r["type_id"]: r["answer_text"] for r in generate_questions(m, CFG)}
    assert types["B17"] == "translation plus rotation" and types["B18"] == "closed loop"
    m["camera_motion"].update(displacement_distance=3.0)
    types = {r["type_id"]: r["answer_text"] for r in generate_questions(m, CFG)}
    assert types["B18"] == "curved"
    m["camera_motion"].update(displacement_distance=5.4)  # ratio exactly 0.9: inside the ambiguity band
    assert "B18" not in {r["type_id"] for r in generate_questions(m, CFG)}


def test_b19_path_length(rows):
    assert by_type(rows, "B19")[0]["answer_text"] == "0.5 m to under 4 m"


def test_appearance_order(rows):
    got = by_type(rows, "AO")
    # first visible keyframe: chair/table/sofa/plant 0, tv 1 (frame 20 only), lamp 2
    assert {r["answer_text"] for r in got} == {f"{x}, tv, lamp" for x in ("chair", "table", "sofa", "plant")}


def test_out_of_range_motion_gives_nothing():
    m = F.make_meta()
    m["camera_motion"]["average_speed"] = 12.0  # over the 10 m/s sane-motion limit
    assert generate_questions(m, CFG) == []
    m["camera_motion"]["average_speed"] = 7.0  # a fast video of the paper's 5 m Δd bucket is kept
    assert generate_questions(m, CFG) != []


def test_caps_and_default_config():
    rows = generate_questions(F.make_meta())
    from collections import Counter

    c = Counter(r["type_id"] for r in rows)
    assert c["B7"] == 2 and c["B11"] == 2 and c["B1"] == 1
    assert all(math.isfinite(r["delta_d_m"]) for r in rows)


@pytest.mark.parametrize("path,value", [
    (("camera_motion", "total_distance"), float("nan")),
    (("keyframes", "indices"), [5, 3]),
    (("intrinsics",), None),
])
def test_bad_metadata_names_field(path, value):
    m = copy.deepcopy(F.make_meta())
    d = m
    for k in path[:-1]:
        d = d[k]
    if value is None:
        del d[path[-1]]
    else:
        d[path[-1]] = value
    with pytest.raises(MetadataError, match=path[-1]):
        generate_questions(m, CFG)
