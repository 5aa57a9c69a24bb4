"""Rewards: a hand-computed golden table (rl.md §1.3, §2), batching, property tests, TRL wrapper."""

from __future__ import annotations

import json
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dyn3d.rl import (
    DISPLACEMENT_DISTANCE_BINS,
    KINEMATIC_BINS,
    MOTION_FIELDS,
    TOTAL_DISTANCE_BINS,
    AnswerReward,
    CompositeReward,
    FormatReward,
    KinematicReward,
    MotionTruth,
    as_trl_reward,
    bin_index,
    parse_response,
    score_responses,
    vector_score,
)

GT_MOTION = {
    "total_distance": 2.0,  # bin 1 of (0.5, 4, 9)
    "displacement_distance": 1.0,  # bin 1 of (0.5, 1.5, 3)
    "displacement_vector": [0.0, 0.0, 1.0],  # norm 1 -> bin 1
    "rotation_angle": 30.0,  # bin 1 of (15, 360, 600)
    "average_speed": 0.2,  # bin 1 of (0.15, 0.4, 0.8)
}
_UNITS = {"total_distance": "m", "displacement_distance": "m", "displacement_vector": "m",
          "rotation_angle": "deg", "average_speed": "m/s"}  # fmt: skip


def layout(letter="B", outer=None, pre="", post="", units=None, cot="the camera walks", **vals):
    """Full §1.1 layout; a field given as None is left out; units may be overridden per field."""
    values = {"total_distance": "2", "displacement_distance": "1",
              "displacement_vector": "[0, 0, 1]", "rotation_angle": "30", "average_speed": "0.2"}  # fmt: skip
    values.update(vals)
    u = dict(_UNITS, **(units or {}))
    parts = [f"{f}: {values[f]} {u[f]}" for f in MOTION_FIELDS if values[f] is not None]
    outer = letter if outer is None else outer
    return (
        f"{pre}<reasoning>\ntruth: {'; '.join(parts)}\ncot: {cot}\nanswer: {letter}\n</reasoning>\n"
        f"<answer>{outer}</answer>{post}"
    )


def reasoning_only(body, tail=""):
    return f"<reasoning>\n{body}\n</reasoning>{tail}"


# (id, response, motion-truth overrides or None for {}, gold, R_ans, R_fmt, R_kin, R, field scores)
# field scores (td, dd, vec, rot, spd) where given; None = not scored (NaN).
TABLE = [
    # --- the worked examples of rl.md §2.4
    ("full_correct", layout(), {}, "B", 1, 1, 1.0, 1.2, (1, 1, 1, 1, 1)),
    ("tag_only", "<answer>B</answer>", {}, "B", 1, 0, -1.0, 0.9, None),
    (
        "three_right_two_missing_line_only_wrong",
        reasoning_only(
            "truth: total_distance: 2 m; displacement_distance: 1 m; rotation_angle: 30 deg\n"
            "answer: C"
        ),
        {},
        "B",
        0,
        -0.5,
        0.2,
        -0.03,
        (1, 1, -1, 1, -1),
    ),
    ("nothing", "I do not know.", {}, "B", 0, -1, -1.0, -0.2, None),
    ("empty", "", {}, "B", 0, -1, -1.0, -0.2, None),
    # --- total_distance bins (0.5, 4, 9) around gt 2.0 (bin 1)
    ("td_0.49", layout(total_distance="0.49"), {}, "B", 1, 1, 0.8, 1.18, (0, 1, 1, 1, 1)),
    ("td_0.5", layout(total_distance="0.5"), {}, "B", 1, 1, 1.0, 1.2, (1, 1, 1, 1, 1)),
    ("td_3.99", layout(total_distance="3.99"), {}, "B", 1, 1, 1.0, 1.2, None),
    ("td_4", layout(total_distance="4"), {}, "B", 1, 1, 0.8, 1.18, (0, 1, 1, 1, 1)),
    ("td_8.99", layout(total_distance="8.99"), {}, "B", 1, 1, 0.8, 1.18, None),
    ("td_9", layout(total_distance="9"), {}, "B", 1, 1, 0.6, 1.16, (-1, 1, 1, 1, 1)),
    ("td_neg2", layout(total_distance="-2"), {}, "B", 1, 1, 1.0, 1.2, None),
    ("td_neg9.5", layout(total_distance="-9.5"), {}, "B", 1, 1, 0.6, 1.16, None),
    (
        "gt_td_0.5_pred_0.49",
        layout(total_distance="0.49"),
        {"total_distance": 0.5},
        "B",
        1,
        1,
        0.8,
        1.18,
        None,
    ),
    (
        "gt_td_0.5_pred_0.5",
        layout(total_distance="0.5"),
        {"total_distance": 0.5},
        "B",
        1,
        1,
        1.0,
        1.2,
        None,
    ),
    (
        "gt_td_9_pred_9",
        layout(total_distance="9"),
        {"total_distance": 9.0},
        "B",
        1,
        1,
        1.0,
        1.2,
        None,
    ),
    (
        "gt_td_9_pred_8.999",
        layout(total_distance="8.999"),
        {"total_distance": 9.0},
        "B",
        1,
        1,
        0.8,
        1.18,
        None,
    ),
    (
        "gt_td_4_pred_0.4",
        layout(total_distance="0.4"),
        {"total_distance": 4.0},
        "B",
        1,
        1,
        0.6,
        1.16,
        None,
    ),
    # --- displacement_distance bins (0.5, 1.5, 3) around gt 1.0 (bin 1)
    ("dd_0.49", layout(displacement_distance="0.49"), {}, "B", 1, 1, 0.8, 1.18, (1, 0, 1, 1, 1)),
    ("dd_0.5", layout(displacement_distance="0.5"), {}, "B", 1, 1, 1.0, 1.2, None),
    ("dd_1.49", layout(displacement_distance="1.49"), {}, "B", 1, 1, 1.0, 1.2, None),
    ("dd_1.5", layout(displacement_distance="1.5"), {}, "B", 1, 1, 0.8, 1.18, None),
    ("dd_2.99", layout(displacement_distance="2.99"), {}, "B", 1, 1, 0.8, 1.18, None),
    ("dd_3", layout(displacement_distance="3"), {}, "B", 1, 1, 0.6, 1.16, (1, -1, 1, 1, 1)),
    (
        "gt_dd_3_pred_3",
        layout(displacement_distance="3"),
        {"displacement_distance": 3.0},
        "B",
        1,
        1,
        1.0,
        1.2,
        None,
    ),
    (
        "gt_dd_1.5_pred_1.4999",
        layout(displacement_distance="1.4999"),
        {"displacement_distance": 1.5},
        "B",
        1,
        1,
        0.8,
        1.18,
        None,
    ),
    # --- rotation_angle bins (15, 360, 600) around gt 30 (bin 1)
    ("rot_14.99", layout(rotation_angle="14.99"), {}, "B", 1, 1, 0.8, 1.18, (1, 1, 1, 0, 1)),
    ("rot_15", layout(rotation_angle="15"), {}, "B", 1, 1, 1.0, 1.2, None),
    ("rot_359.99", layout(rotation_angle="359.99"), {}, "B", 1, 1, 1.0, 1.2, None),
    ("rot_360", layout(rotation_angle="360"), {}, "B", 1, 1, 0.8, 1.18, None),
    ("rot_599.99", layout(rotation_angle="599.99"), {}, "B", 1, 1, 0.8, 1.18, None),
    ("rot_600", layout(rotation_angle="600"), {}, "B", 1, 1, 0.6, 1.16, (1, 1, 1, -1, 1)),
    ("rot_neg400", layout(rotation_angle="-400"), {}, "B", 1, 1, 0.8, 1.18, None),
    ("gt_rot_neg30", layout(), {"rotation_angle": -30.0}, "B", 1, 1, 1.0, 1.2, None),
    # --- average_speed bins (0.15, 0.4, 0.8) around gt 0.2 (bin 1)
    ("spd_0.149", layout(average_speed="0.149"), {}, "B", 1, 1, 0.8, 1.18, (1, 1, 1, 1, 0)),
    ("spd_0.15", layout(average_speed="0.15"), {}, "B", 1, 1, 1.0, 1.2, None),
    ("spd_0.399", layout(average_speed="0.399"), {}, "B", 1, 1, 1.0, 1.2, None),
    ("spd_0.4", layout(average_speed="0.4"), {}, "B", 1, 1, 0.8, 1.18, None),
    ("spd_0.8", layout(average_speed="0.8"), {}, "B", 1, 1, 0.6, 1.16, (1, 1, 1, 1, -1)),
    # --- displacement vector: magnitude (0.5, 1.5, 3) + direction (cos 0.866 / 0.5)
    (
        "vec_double_length",
        layout(displacement_vector="[0, 0, 2]"),
        {},
        "B",
        1,
        1,
        0.9,
        1.19,
        (1, 1, 0.5, 1, 1),
    ),
    (
        "vec_45deg",
        layout(displacement_vector="[1, 0, 1]"),
        {},
        "B",
        1,
        1,
        0.9,
        1.19,
        (1, 1, 0.5, 1, 1),
    ),
    (
        "vec_orthogonal",
        layout(displacement_vector="[0, 1, 0]"),
        {},
        "B",
        1,
        1,
        0.8,
        1.18,
        (1, 1, 0, 1, 1),
    ),
    (
        "vec_opposite",
        layout(displacement_vector="[0, 0, -1]"),
        {},
        "B",
        1,
        1,
        0.8,
        1.18,
        (1, 1, 0, 1, 1),
    ),
    (
        "vec_cos_0.86604",
        layout(displacement_vector="[0.5773, 0, 1]"),
        {},
        "B",
        1,
        1,
        1.0,
        1.2,
        (1, 1, 1, 1, 1),
    ),
    (
        "vec_cos_0.86597",
        layout(displacement_vector="[0.5775, 0, 1]"),
        {},
        "B",
        1,
        1,
        0.9,
        1.19,
        (1, 1, 0.5, 1, 1),
    ),
    (
        "vec_cos_0.50001",
        layout(displacement_vector="[1.7320, 0, 1]"),
        {"displacement_vector": [0.0, 0.0, 2.0]},
        "B",
        1,
        1,
        0.9,
        1.19,
        (1, 1, 0.5, 1, 1),
    ),
    (
        "vec_cos_0.49999",
        layout(displacement_vector="[1.7321, 0, 1]"),
        {"displacement_vector": [0.0, 0.0, 2.0]},
        "B",
        1,
        1,
        0.8,
        1.18,
        (1, 1, 0, 1, 1),
    ),
    ("vec_spacing", layout(displacement_vector="[ 0 ,0 , 1 ]"), {}, "B", 1, 1, 1.0, 1.2, None),
    # near-zero rule: either norm < 1e-6 -> direction +1 iff both norms < 0.5
    (
        "vec_zero_zero",
        layout(displacement_vector="[0, 0, 0]"),
        {"displacement_vector": [0.0, 0.0, 0.0]},
        "B",
        1,
        1,
        1.0,
        1.2,
        (1, 1, 1, 1, 1),
    ),
    (
        "vec_gt_zero_pred_small",
        layout(displacement_vector="[0.3, 0, 0]"),
        {"displacement_vector": [0.0, 0.0, 0.0]},
        "B",
        1,
        1,
        1.0,
        1.2,
        None,
    ),
    (
        "vec_gt_zero_pred_0.6",
        layout(displacement_vector="[0.6, 0, 0]"),
        {"displacement_vector": [0.0, 0.0, 0.0]},
        "B",
        1,
        1,
        0.7,
        1.17,
        (1, 1, -0.5, 1, 1),
    ),
    (
        "vec_pred_zero_gt_1",
        layout(displacement_vector="[0, 0, 0]"),
        {},
        "B",
        1,
        1,
        0.7,
        1.17,
        (1, 1, -0.5, 1, 1),
    ),
    (
        "vec_pred_zero_gt_small",
        layout(displacement_vector="[0, 0, 0]"),
        {"displacement_vector": [0.2, 0.0, 0.0]},
        "B",
        1,
        1,
        1.0,
        1.2,
        None,
    ),
    (
        "vec_pred_1e-7_gt_small",
        layout(displacement_vector="[0.0000001, 0, 0]"),
        {"displacement_vector": [0.2, 0.0, 0.0]},
        "B",
        1,
        1,
        1.0,
        1.2,
        None,
    ),
    (
        "vec_small_opposite",
        layout(displacement_vector="[-0.2, 0, 0]"),
        {"displacement_vector": [0.2, 0.0, 0.0]},
        "B",
        1,
        1,
        0.8,
        1.18,
        (1, 1, 0, 1, 1),
    ),
    (
        "vec_small_orthogonal",
        layout(displacement_vector="[0, 0.4, 0]"),
        {"displacement_vector": [0.4, 0.0, 0.0]},
        "B",
        1,
        1,
        0.8,
        1.18,
        None,
    ),
    (
        "vec_two_components",
        layout(displacement_vector="[1, 2]"),
        {},
        "B",
        1,
        1,
        0.6,
        1.16,
        (1, 1, -1, 1, 1),
    ),
    ("vec_leading_dot", layout(displacement_vector="[.5, 0, 1]"), {}, "B", 1, 1, 0.6, 1.16, None),
    # --- missing predicted fields -> -1 each
    ("missing_td", layout(total_distance=None), {}, "B", 1, 1, 0.6, 1.16, (-1, 1, 1, 1, 1)),
    ("missing_vec", layout(displacement_vector=None), {}, "B", 1, 1, 0.6, 1.16, (1, 1, -1, 1, 1)),
    (
        "missing_td_rot",
        layout(total_distance=None, rotation_angle=None),
        {},
        "B",
        1,
        1,
        0.2,
        1.12,
        None,
    ),
    (
        "reasoning_no_fields",
        reasoning_only("cot: hmm", "<answer>B</answer>"),
        {},
        "B",
        1,
        1,
        -1.0,
        1.0,
        (-1, -1, -1, -1, -1),
    ),
    (
        "empty_reasoning",
        "<reasoning></reasoning><answer>B</answer>",
        {},
        "B",
        1,
        1,
        -1.0,
        1.0,
        None,
    ),
    (
        "fields_outside_block",
        "<reasoning>cot: x</reasoning>\ntotal_distance: 2 m\n<answer>B</answer>",
        {},
        "B",
        1,
        1,
        -1.0,
        1.0,
        None,
    ),
    # --- number syntax [+-]?\d+(\.\d+)?
    ("td_leading_dot", layout(total_distance=".5"), {}, "B", 1, 1, 0.6, 1.16, (-1, 1, 1, 1, 1)),
    (
        "td_exponent_read_as_1",
        layout(total_distance="1e-3"),
        {"total_distance": 0.001},
        "B",
        1,
        1,
        0.8,
        1.18,
        (0, 1, 1, 1, 1),
    ),
    (
        "td_thousands_read_as_1",
        layout(total_distance="1,234"),
        {"total_distance": 1234.0},
        "B",
        1,
        1,
        0.6,
        1.16,
        (-1, 1, 1, 1, 1),
    ),
    ("td_plus_sign", layout(total_distance="+2"), {}, "B", 1, 1, 1.0, 1.2, None),
    ("td_trailing_dot", layout(total_distance="2."), {}, "B", 1, 1, 1.0, 1.2, None),
    (
        "td_huge_400_digits",
        layout(total_distance="9" * 400),
        {},
        "B",
        1,
        1,
        0.6,
        1.16,
        (-1, 1, 1, 1, 1),
    ),
    # --- wrong units are not checked by the lenient reward
    ("units_km", layout(units={"total_distance": "km"}), {}, "B", 1, 1, 1.0, 1.2, None),
    (
        "units_rad_kmh",
        layout(units={"rotation_angle": "rad", "average_speed": "km/h"}),
        {},
        "B",
        1,
        1,
        1.0,
        1.2,
        None,
    ),
    (
        "units_none",
        reasoning_only(
            "truth: total_distance: 2; displacement_distance: 1; "
            "displacement_vector: [0, 0, 1]; rotation_angle: 30; average_speed: 0.2",
            "<answer>B</answer>",
        ),
        {},
        "B",
        1,
        1,
        1.0,
        1.2,
        None,
    ),
    # --- case and spacing
    (
        "upper_case_fields",
        layout().upper().replace("<ANSWER>B</ANSWER>", "<answer>B</answer>"),
        {},
        "B",
        1,
        1,
        1.0,
        1.2,
        None,
    ),
    (
        "spaces_in_tags",
        "<  Reasoning >\ntotal_distance :2m\n</ REASONING>< answer > b </answer >",
        {
            "displacement_distance": None,
            "displacement_vector": None,
            "rotation_angle": None,
            "average_speed": None,
        },
        "B",
        1,
        1,
        1.0,
        1.2,
        (1, None, None, None, None),
    ),
    (
        "value_on_next_line",
        reasoning_only("total_distance:\n2", "<answer>B</answer>"),
        {
            "displacement_distance": None,
            "displacement_vector": None,
            "rotation_angle": None,
            "average_speed": None,
        },
        "B",
        1,
        1,
        1.0,
        1.2,
        None,
    ),
    (
        "no_word_boundary",
        reasoning_only("max_total_distance: 20 m; total_distance: 2 m", "<answer>B</answer>"),
        {
            "displacement_distance": None,
            "displacement_vector": None,
            "rotation_angle": None,
            "average_speed": None,
        },
        "B",
        1,
        1,
        -1.0,
        1.0,
        (-1, None, None, None, None),
    ),
    # --- extra text around the layout
    (
        "preamble_and_trailer",
        layout(pre="Let me think step by step.\n", post="\nThanks!"),
        {},
        "B",
        1,
        1,
        1.0,
        1.2,
        None,
    ),
    (
        "first_reasoning_block_wins",
        layout(total_distance="20") + layout(),
        {},
        "B",
        1,
        1,
        0.6,
        1.16,
        None,
    ),
    # --- answers and format
    ("wrong_letter", layout(letter="C"), {}, "B", 0, 1, 1.0, 0.2, None),
    ("inner_line_only", layout().split("<answer>")[0], {}, "B", 1, -0.5, 1.0, 1.05, None),
    ("outer_overrides_inner", layout(letter="B", outer="C"), {}, "B", 0, 1, 1.0, 0.2, None),
    ("gold_lower_case", "<answer>B</answer>", {}, "b", 1, 0, -1.0, 0.9, None),
    ("answer_tag_E", "<answer>E</answer>", {}, "B", 0, -1, -1.0, -0.2, None),
    (
        "two_tags_first_wins",
        "<answer>A</answer><answer>B</answer>",
        {},
        "B",
        0,
        0,
        -1.0,
        -0.1,
        None,
    ),
    (
        "unclosed_reasoning_line_answer",
        "<reasoning>\ntruth: total_distance: 2 m\nanswer: B",
        {},
        "B",
        1,
        -0.5,
        -1.0,
        0.85,
        None,
    ),
    ("answer_not_line_initial", "the answer: B", {}, "B", 0, -1, -1.0, -0.2, None),
    ("answer_line_leading_spaces", "  answer : b", {}, "B", 1, -0.5, -1.0, 0.85, None),
    ("answer_because", "answer: Because it moved", {}, "B", 0, -1, -1.0, -0.2, None),
    ("unclosed_answer_tag", "<answer>B", {}, "B", 0, -1, -1.0, -0.2, None),
    # --- ground truth presence (D1)
    ("no_gt_motion", layout(), None, "B", 1, 1, 0.0, 1.1, (None, None, None, None, None)),
    ("no_gt_no_reasoning", "<answer>B</answer>", None, "B", 1, 0, -1.0, 0.9, None),
    (
        "gt_two_fields_only",
        layout(displacement_distance="9", average_speed=None),
        {"displacement_distance": None, "displacement_vector": None, "average_speed": None},
        "B",
        1,
        1,
        1.0,
        1.2,
        (1, None, None, 1, None),
    ),
    (
        "gt_vector_malformed",
        layout(total_distance="9"),
        {"displacement_vector": [1.0, 2.0]},
        "B",
        1,
        1,
        0.5,
        1.15,
        (-1, 1, None, 1, 1),
    ),
    ("gt_missing_gold", layout(), {}, "", 0, 1, 1.0, 0.2, None),
]


def _truth(overrides, gold):
    if overrides is None:
        return {"ground_truth_answer": gold, "motion_truth": {}}
    return {"ground_truth_answer": gold, "motion_truth": {**GT_MOTION, **overrides}}


def test_table_is_large_and_unique():
    assert len(TABLE) >= 60
    assert len({row[0] for row in TABLE}) == len(TABLE)


@pytest.mark.parametrize("row", TABLE, ids=[r[0] for r in TABLE])
def test_reward_table(row):
    _, text, overrides, gold, r_ans, r_fmt, r_kin, r_total, fields = row
    scores = score_responses([text], [_truth(overrides, gold)])
    assert scores["answer"].item() == pytest.approx(r_ans, abs=1e-12)
    assert scores["format"].item() == pytest.approx(r_fmt, abs=1e-12)
    assert scores["kinematic"].item() == pytest.approx(r_kin, abs=1e-12)
    assert scores["overall"].item() == pytest.approx(r_total, abs=1e-12)
    if fields is not None:
        for f, want in zip(MOTION_FIELDS, fields):
            got = scores[f"kinematic_{f}"].item()
            if want is None:
                assert math.isnan(got), f
            else:
                assert got == want, f


def test_table_batched_equals_rowwise():
    """The whole table scored as one batch gives the per-row values (batching changes nothing)."""
    texts = [r[1] for r in TABLE]
    truths = [_truth(r[2], r[3]) for r in TABLE]
    batch = score_responses(texts, truths)
    assert batch["overall"].shape == (len(TABLE),)
    want = torch.tensor([r[7] for r in TABLE], dtype=torch.float64)
    torch.testing.assert_close(batch["overall"], want, atol=1e-12, rtol=0)
    assert set(batch) == {
        "overall",
        "answer",
        "format",
        "kinematic",
        *(f"kinematic_{f}" for f in MOTION_FIELDS),
    }


def test_truth_formats_rl_row_json_and_letter():
    text = layout()
    as_json = json.dumps(
        {"ground_truth_answer": "B", "question_type": "x", "motion_truth": GT_MOTION}
    )
    s = score_responses([text, text, text], [as_json, "B", _truth({}, "B")])
    assert s["overall"].tolist() == pytest.approx([1.2, 1.1, 1.2])  # bare letter: no motion truth


def test_parse_fields_units_cot():
    p = parse_response([layout(units={"rotation_angle": "rad"}), "x"])
    r = p.responses[0]
    assert r.cot == "the camera walks" and r.inner_answer == "B" and r.outer_answer == "B"
    assert r.units["rotation_angle"] == "rad" and r.units["average_speed"] == "m/s"
    assert r.truth_line.startswith("total_distance: 2 m;")
    torch.testing.assert_close(
        p.scalars[0], torch.tensor([2.0, 1.0, 30.0, 0.2], dtype=torch.float64)
    )
    assert p.vector_present.tolist() == [True, False]
    assert p.answer_index.tolist() == [1, -1]
    assert p.scalars.dtype == torch.float64 and p.scalars.shape == (2, 4)


@pytest.mark.parametrize(
    "text",
    ["", "\x00\xff\ufffd" * 50, "<reasoning>" * 2000, "</reasoning>" * 100 + "<answer>",
     "\n" * 20000 + "x", "<" + " " * 20000, "answer:" * 3000, None, b"<answer>B</answer>", 12345],
)  # fmt: skip
def test_parse_never_raises_on_hostile_input(text):
    p = parse_response([text])
    assert len(p) == 1


def test_parse_is_linear_on_long_whitespace():
    import time

    text = "\n" * 200_000 + "answer"
    t0 = time.perf_counter()
    parse_response([text, "<reasoning>" * 20_000 + "x" * 100_000])
    assert time.perf_counter() - t0 < 2.0


def test_bin_index_strict_threshold_and_abs():
    v = torch.tensor(
        [0.0, 0.4999999, 0.5, -0.5, 1.5, 2.9999, 3.0, float("inf")], dtype=torch.float64
    )
    assert bin_index(v, DISPLACEMENT_DISTANCE_BINS).tolist() == [0, 0, 1, 1, 2, 2, 3, 3]
    assert bin_index(torch.tensor([9.0]), TOTAL_DISTANCE_BINS).item() == 3


def test_vector_score_batched_shapes():
    gt = torch.zeros(4, 2, 3, dtype=torch.float64)
    gt[..., 2] = 1.0
    assert vector_score(gt, gt).shape == (4, 2)
    with pytest.raises(ValueError, match=r"\[\.\.\., 3\]"):
        vector_score(torch.zeros(2), torch.zeros(2))


def test_kinematic_reward_weights_and_bins():
    text = layout(total_distance="9")  # td scores -1, the rest +1
    truth = [_truth({}, "B")]
    assert KinematicReward()([text], truth)[0].item() == pytest.approx(0.6)
    # weight 0 drops the field (D1); weight 3 on td -> (3*-1 + 4) / 7
    assert KinematicReward(field_weights={"total_distance": 0})([text], truth)[0].item() == 1.0
    assert KinematicReward(field_weights={"total_distance": 3})([text], truth)[
        0
    ].item() == pytest.approx(1 / 7)
    # custom bins: td 9 and gt 2 in the same bin when the thresholds are (0.5, 10)
    custom = KinematicReward(bins={"total_distance": (0.5, 10.0)})
    assert custom([text], truth)[0].item() == 1.0
    assert custom.bins["displacement_distance"].tolist() == list(
        KINEMATIC_BINS["displacement_distance"]
    )
    with pytest.raises(ValueError, match="unknown field 'speed'"):
        KinematicReward(field_weights={"speed": 1})
    with pytest.raises(ValueError, match="ascending"):
        KinematicReward(bins={"total_distance": (4.0, 0.5)})


def test_kinematic_reward_tensor_api_and_device():
    parsed = parse_response([layout(), "<answer>B</answer>"])
    truth = MotionTruth.from_dicts([GT_MOTION, None])
    reward, fields = KinematicReward().to(torch.float64)(parsed, truth)
    assert reward.tolist() == [1.0, -1.0]
    assert reward.dtype == torch.float64 and set(fields) == set(MOTION_FIELDS)
    with pytest.raises(ValueError, match="shape"):
        MotionTruth(
            torch.zeros(2, 4),
            torch.zeros(2, 4, dtype=torch.bool),
            torch.zeros(2, 2),
            torch.zeros(2),
        )
    with pytest.raises(ValueError, match="2 parsed responses but 1"):
        KinematicReward()(parsed, MotionTruth.from_dicts([GT_MOTION]))


def test_composite_weights_base_gspo_and_custom_term():
    texts = [layout(total_distance="9"), "<answer>B</answer>"]
    truths = [_truth({}, "B")] * 2
    base = CompositeReward(weights={"kinematic": 0.0})  # Base GSPO: lambda = 0
    overall, parts = base(texts, truths)
    assert overall.tolist() == pytest.approx([1.1, 1.0])
    assert parts["kinematic"].tolist() == pytest.approx([0.6, -1.0])  # still logged

    def says_left(texts, batch):
        return torch.tensor([1.0 if "left" in t else 0.0 for t in texts])

    plus = CompositeReward(extra_terms={"left": says_left}, weights={"left": 0.5})
    overall, parts = plus([layout(cot="turns left"), layout()], truths)
    assert overall.tolist() == pytest.approx([1.7, 1.2])
    assert parts["left"].tolist() == [1.0, 0.0]
    with pytest.raises(ValueError, match="unknown term"):
        CompositeReward(weights={"nope": 1.0})
    with pytest.raises(ValueError, match="shape"):
        CompositeReward(terms={"bad": lambda t, b: torch.zeros(3)})(["a"], None)


def test_strict_format_reward():
    strict = FormatReward(strict=True)
    exact = layout()
    assert strict([exact]).item() == 1.0
    # wrong unit on rotation: two unit-dependent checks fail (unit + strict truth line) and not exact
    got = strict([layout(units={"rotation_angle": "rad"})]).item()
    assert got == pytest.approx(0.5 * 10 / 12)
    assert strict(["nothing"]).item() == 0.0
    # inner != outer letter: 11/12 checks pass and not exact
    assert strict([layout(letter="A", outer="B")]).item() == pytest.approx(0.5 * 11 / 12)


def test_answer_reward_letters():
    assert AnswerReward()(["<answer>d</answer>", "answer: a"], ["D", "B"]).tolist() == [1.0, 0.0]


def test_as_trl_reward_signature_and_columns():
    fn = as_trl_reward()
    logged = {}
    out = fn(
        prompts=["p", "p"],
        completions=[layout(), [{"role": "assistant", "content": "<answer>A</answer>"}]],
        completion_ids=[[1], [2]],
        answer=[json.dumps({"ground_truth_answer": "B", "motion_truth": GT_MOTION})] * 2,
        trainer_state=None,
        log_metric=lambda k, v: logged.__setitem__(k, v),
    )
    assert out == pytest.approx([1.2, -0.1])
    assert fn.__name__ == "kinematic_gspo"
    assert logged["kinematic_gspo/answer"] == pytest.approx(0.5)
    out = fn(prompts=["p"], completions=["<answer>B</answer>"], completion_ids=[[1]],
             ground_truth_answer=["B"], motion_truth=[GT_MOTION])  # fmt: skip
    assert out == pytest.approx([0.9])
    with pytest.raises(ValueError, match="'answer' column"):
        fn(prompts=["p"], completions=["x"], completion_ids=[[1]])


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.text(max_size=300), min_size=1, max_size=4), st.sampled_from(["A", "B", "", "Z"])
)
def test_property_never_raises_and_bounded(texts, gold):
    s = score_responses(texts, [_truth({}, gold)] * len(texts))
    assert s["overall"].shape == (len(texts),)
    assert bool(((s["overall"] >= -0.2 - 1e-12) & (s["overall"] <= 1.2 + 1e-12)).all())


_FRAG = st.sampled_from(
    ["<reasoning>", "</reasoning>", "<answer>", "</answer>", "answer:", "truth:", "\n", " ",
     "A", "B", "c", "[", "]", ",", "-", ".", "0", "1.5", "9", "600", "total_distance:",
     "displacement_vector:", "rotation_angle:", "average_speed:", "displacement_distance:", "m", "deg"]
)  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(st.lists(st.lists(_FRAG, max_size=40).map("".join), min_size=1, max_size=4))
def test_property_structured_fragments_bounded(texts):
    s = score_responses(texts, [_truth({}, "B")] * len(texts))
    assert bool(((s["overall"] >= -0.2 - 1e-12) & (s["overall"] <= 1.2 + 1e-12)).all())
    assert bool(((s["kinematic"] >= -1) & (s["kinematic"] <= 1)).all())


def test_motion_truth_from_fields_equals_from_dicts():
    dicts = [GT_MOTION, {"total_distance": 9.5}, {}]
    nan = float("nan")
    fields = {
        "total_distance": torch.tensor([2.0, 9.5, nan], dtype=torch.float64),
        "displacement_distance": torch.tensor([1.0, nan, nan], dtype=torch.float64),
        "displacement_vector": torch.tensor(
            [[0.0, 0.0, 1.0], [nan, 0.0, 0.0], [nan, nan, nan]], dtype=torch.float64
        ),
        "rotation_angle": torch.tensor([30.0, nan, nan], dtype=torch.float64),
        "average_speed": torch.tensor([0.2, nan, nan], dtype=torch.float64),  # float32 0.2 != 0.2,
    }
    a, b = MotionTruth.from_dicts(dicts), MotionTruth.from_fields(fields)
    for name in ("scalars", "scalar_present", "vector", "vector_present"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    texts = [layout(), layout(total_distance="9"), layout()]
    torch.testing.assert_close(KinematicReward()(texts, a)[0], KinematicReward()(texts, b)[0])
    masked = MotionTruth.from_fields(
        fields, present={"total_distance": torch.tensor([False, True, True])}
    )
    assert masked.scalar_present[:, 0].tolist() == [False, True, False]
    with pytest.raises(ValueError, match="unknown field"):
        MotionTruth.from_fields({"speed": torch.zeros(2)})
