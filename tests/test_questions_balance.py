"""Determinism (SHA-256-seeded, byte-identical JSONL) and answer-letter balance of the generators."""

from __future__ import annotations

import copy
import json
from collections import Counter

import _questions_fixtures as F

from dyn3d.bench.questions import BENCHMARK_TYPES, GenerationConfig, generate_scene_questions

BIG = GenerationConfig(max_per_video={t: 30 for t in (*BENCHMARK_TYPES, "AO")})


def _scene(sid: str) -> list[dict]:
    metas = []
    for traj in ("smooth", "translation"):
        m = copy.deepcopy(F.make_meta(traj))
        m["scene_id"] = sid
        metas.append(m)
    r = F.make_rotation_meta()
    r["scene_id"] = sid
    metas.append(r)
    return metas


def _jsonl(rows) -> bytes:
    return "".join(json.dumps(r, ensure_ascii=False) + "\n" for r in rows).encode()


def test_byte_identical_and_seeded():
    a = _jsonl(generate_scene_questions(_scene("s1"), BIG))
    b = _jsonl(generate_scene_questions(_scene("s1"), BIG))
    assert a == b
    c = _jsonl(generate_scene_questions(_scene("s1"), GenerationConfig(seed=1, max_per_video=BIG.max_per_video)))
    assert c != a  # another seed changes choices / option order, never the answers' truth
    ra = {r["id"]: r for r in generate_scene_questions(_scene("s1"), BIG)}
    for r in generate_scene_questions(_scene("s1"), GenerationConfig(seed=1, max_per_video=BIG.max_per_video)):
        if r["id"] in ra and r["type_id"] in ("B1", "B3", "B6", "B17", "B18", "B19"):
            assert r["answer_text"] == ra[r["id"]]["answer_text"]


def test_letters_balanced_over_dataset():
    rows = []
    for i in range(40):
        rows += generate_scene_questions(_scene(f"scene{i:03d}"), BIG)
    n = len(rows)
    assert n > 2000
    c = Counter(r["correct_answer"] for r in rows)
    for letter in "ABCD":
        assert abs(c[letter] / n - 0.25) <= 0.02, (letter, c[letter] / n)
    # within a scene: balanced to one question, and every type cycles A→B→C→D in generation order
    for sid in {r["scene_id"] for r in rows}:
        sc = [r for r in rows if r["scene_id"] == sid]
        cc = Counter(r["correct_answer"] for r in sc)
        assert max(cc.values()) - min(cc.values()) <= 1
    order = {"smooth": 0, "translation": 1, "rotation": 2}
    sc = sorted((r for r in rows if r["scene_id"] == "scene000"),
                key=lambda r: (r["type_id"], order[r["trajectory_name"]], r["id"]))
    for t in {r["type_id"] for r in sc}:
        letters = [r["correct_answer"] for r in sc if r["type_id"] == t]
        steps = {("ABCD".index(b) - "ABCD".index(a)) % 4 for a, b in zip(letters, letters[1:])}
        assert steps <= {1}, (t, letters)
    # each letter also holds each option kind: ordered bins are not always listed ascending
    b1 = [r for r in rows if r["type_id"] == "B1"]
    assert len({tuple(r["options"]) for r in b1}) > 1
