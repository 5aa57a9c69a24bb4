"""Answer parser: rule order, precedence conflicts, free-form mapping (D4), three-line layout."""

import pytest

from dyn3d.eval.answer_parser import (
    map_free_form,
    normalize_free_form,
    option_letters,
    parse_answer,
    three_line_valid,
)

# (response, expected letter, expected rule)
CASES = [
    # rule 1: answer tags
    ("<answer>B</answer>", "B", 1),
    ("<answer> c </answer>", "C", 1),
    ("<ANSWER>d</ANSWER>", "D", 1),
    ("<answer>\nA\n</answer>", "A", 1),
    ("Reasoning says D. <answer>B</answer> final A", "B", 1),  # tag beats a later letter
    ("Answer: C <answer>A</answer>", "A", 1),  # tag beats an earlier keyword
    ("<answer>A</answer><answer>B</answer>", "A", 1),  # first tag
    ("<answer>pure rotation</answer> B", "B", 4),  # non-letter tag falls through
    ("<answer>E</answer>", None, 6),
    # rule 2: answer / option keyword
    ("Answer: B", "B", 2),
    ("Answer: b", "B", 2),  # lower-case letter
    ("answer:c", "C", 2),
    ("ANSWER - D", "D", 4),  # '-' is not a colon: rule 2 misses, rule 4 picks D
    ("Answer：A", "A", 2),  # full-width colon
    ("答案 Answer： d", "D", 2),
    ("Option B is right", "B", 2),
    ("option a seems plausible, but C", "A", 2),  # known quirk: "option a" fires rule 2
    ("The correct option: C.", "C", 2),
    ("My answer is B", "B", 4),  # 'is' breaks the keyword pattern
    ("answer B, not A", "B", 2),  # first keyword wins over the later letter
    ("answers: D", "D", 4),  # 'answers' is not followed by a letter
    ("optional: A", "A", 4),
    ("Answer: Bed", None, 6),  # no word boundary after the 'B' of 'Bed', and no standalone letter
    ("The answer: A) chair", "A", 2),
    ("Final Answer:\tC", "C", 2),
    # rule 3: the whole reply is one letter
    ("A", "A", 3),
    ("  D \n", "D", 3),
    ("C", "C", 3),
    ("b", None, 6),  # case-sensitive; lower-case alone is not a letter
    # rule 4: last standalone capital letter
    ("I think B.", "B", 4),
    ("B or C", "C", 4),
    ("A, B, C and D are options; I pick B", "B", 4),
    ("(C)", "C", 4),
    ("It is a cat. A", "A", 4),  # trailing article "A" (known quirk)
    ("D) pure rotation", "D", 4),
    ("A-D", "D", 4),
    ("The camera rotates in place, so: C.", "C", 4),
    ("Bbb Ccc", None, 6),
    # rule 6: nothing
    ("", None, 6),
    ("   ", None, 6),
    ("none of these", None, 6),
    ("E", None, 6),
    ("the camera moves forward", None, 6),
    ("abcd", None, 6),
]


@pytest.mark.parametrize("response,letter,rule", CASES)
def test_parser_table(response, letter, rule):
    got = parse_answer(response)
    assert (got.letter, got.rule) == (letter, rule), response


def test_table_is_large_enough():
    assert len(CASES) >= 40


def test_none_response():
    assert parse_answer(None) == (None, 6)


# --- free-form mapping (rule 5, D4) -------------------------------------------------------------

VSI_OPTIONS = ["A. chair", "B. bed", "C. table lamp", "D. side table"]


def test_bed_matches_option_bed_d4():
    assert normalize_free_form("bed") == "bed"  # the authors' regex would give "ed"
    assert parse_answer("bed", VSI_OPTIONS) == ("B", 5)


def test_unprefixed_chair_keeps_positional_letter_d4():
    opts = ["desk", "chair", "sofa", "bed"]
    assert option_letters(opts) == ["A", "B", "C", "D"]  # the authors would assign 'chair' to C
    assert map_free_form("chair", opts) == "B"


def test_non_unique_containment_is_none():
    assert map_free_form("table", VSI_OPTIONS) is None
    assert parse_answer("table", VSI_OPTIONS) == (None, 6)


def test_unique_containment():
    assert map_free_form("it is the side table", VSI_OPTIONS) == "D"


def test_prefixed_response_and_tags():
    assert map_free_form("<answer>(b) Bed</answer>", VSI_OPTIONS) == "B"
    assert normalize_free_form("c: Table-Lamp!!") == "table-lamp"
    assert normalize_free_form("d、 sofa") == "sofa"


def test_free_form_only_after_letter_rules():
    assert parse_answer("A bed", VSI_OPTIONS) == ("A", 4)
    assert parse_answer("bed", None) == (None, 6)
    assert map_free_form("", VSI_OPTIONS) is None


def test_three_line_valid():
    ok = (
        "<reasoning>\ntruth: total_distance: 1.0 m; rotation_angle: 3 deg\ncot: moved ahead\n"
        "answer: C\n</reasoning>\n<answer>C</answer>"
    )
    assert three_line_valid(ok)
    assert not three_line_valid(ok.replace("<answer>C</answer>", "<answer>D</answer>"))
    assert not three_line_valid(ok.replace("cot: moved ahead\n", ""))
    assert not three_line_valid("")
