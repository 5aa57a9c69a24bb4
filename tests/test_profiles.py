"""Build profiles (issue 12): named caps and keep rates (``paper``, the default), ``balanced`` (no
answer text above 40 % of a stem's questions of one type), ``all``; the plan without rendering
(``--plan-only``) against a real build; and the stem-keyed text prior of ``stats.md``."""

from __future__ import annotations

import json
from collections import Counter, defaultdict

import _build_fixtures as BF
import _questions_fixtures as F
import numpy as np
import pytest

from dyn3d.bench.build import BuildConfig, build
from dyn3d.bench.profiles import (
    PROFILES,
    balance_rows,
    get_profile,
    scene_frames,
    scene_translation_view,
)
from dyn3d.bench.questions import BENCHMARK_TYPES, GenerationConfig, generate_questions
from dyn3d.bench.stem_prior import prior_report
from dyn3d.cli import main
from dyn3d.io.jsonl import read_jsonl


def test_unknown_profile_is_one_line(tmp_path, capsys):
    with pytest.raises(ValueError, match=r"^--profile: unknown profile 'fair' \(known: paper, balanced, all\)$"):
        BuildConfig(profile="fair")
    rc = main(["bench", "build", "--synthetic", "1", "--out", str(tmp_path / "o"), "--profile", "fair", "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and "unknown profile 'fair'" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "o" / "rooms").exists()  # refused before any scene was made


def test_paper_rates_reproduce_the_papers_counts():
    from dyn3d.bench.profiles import PAPER_FIT_GENERATED

    p = get_profile("paper")
    assert BuildConfig().profile == "paper"  # the default
    # rates × what the 167-scene plan generates = the paper's counts (§4.3)
    assert round(PAPER_FIT_GENERATED["B4"] * p.keep_rate["B4"]) == 147
    assert round(PAPER_FIT_GENERATED["B5"] * p.keep_rate["B5"]) == 21
    assert round(PAPER_FIT_GENERATED["B18"] * p.keep_rate["B18"]) == 579 and "B17" not in p.keep_rate
    assert round(PAPER_FIT_GENERATED["kinematic"] * p.keep_rate["B1"]) + 168 == 3023  # five types plus the traps
    assert round(PAPER_FIT_GENERATED["spatial"] * p.keep_rate["B16"]) == 11626


def test_keep_rates_are_seeded_per_question():
    full = GenerationConfig(types=BENCHMARK_TYPES, max_per_video={t: 1000 for t in BENCHMARK_TYPES})
    half = GenerationConfig(types=BENCHMARK_TYPES, max_per_video=full.max_per_video, keep_rate={"B12": 0.5, "B1": 0.0})
    a = {r["id"]: r for r in generate_questions(F.make_meta(), full)}
    b = {r["id"]: r for r in generate_questions(F.make_meta(), half)}
    assert set(b) <= set(a) and not any(r["type_id"] == "B1" for r in b.values())
    n12 = sum(1 for r in a.values() if r["type_id"] == "B12")
    k12 = sum(1 for r in b.values() if r["type_id"] == "B12")
    assert 0 < k12 < n12 and set(b) == {r["id"] for r in generate_questions(F.make_meta(), half)}
    assert all(b[i]["answer_text"] == a[i]["answer_text"] for i in b)


def test_balance_rows_caps_every_stem_group():
    rng = np.random.default_rng(0)
    rows = [{"id": f"q{i}", "type_id": t, "question": s, "options": [], "answer_text": str(rng.choice(4, p=p))}
            for i, (t, s, p) in enumerate([("B6", f"lasts {rng.integers(2)} s", (0.7, 0.1, 0.1, 0.1))] * 200
                                          + [("B17", "how?", (1.0, 0, 0, 0))] * 30 + [("B3", "rot?", (0.4, 0.3, 0.2, 0.1))] * 50)]
    kept, dropped = balance_rows(rows, 0.4)
    assert sum(dropped.values()) == len(rows) - len(kept) and dropped["B17"] == 30  # one answer only: all go
    for key in (lambda r: r["question"], lambda r: "lasts # s" if r["question"].startswith("lasts") else r["question"]):
        groups = defaultdict(Counter)
        for r in kept:
            groups[(r["type_id"], key(r))][r["answer_text"]] += 1
        for c in groups.values():
            assert max(c.values()) <= 0.4 * sum(c.values()) + 1e-9
    assert balance_rows(rows, 0.4) == (kept, dropped)  # deterministic


def test_balanced_durations_do_not_name_the_trajectory():
    prof = get_profile("balanced")
    frames = [scene_frames(prof, f"scene_{i}") for i in range(60)]
    fast, slow = {f["fast"] for f in frames}, {f["slow"] for f in frames}
    assert len(fast) > 30 and max(fast) > min(slow)  # the ranges overlap: 12 s may be fast or slow
    assert scene_frames(get_profile("paper"), "scene_0") is None and set(PROFILES) == {"paper", "balanced", "all"}


def test_balanced_translation_looks_along_every_sector():
    """The balanced profile's translation video looks sideways or back (B2 then is not always
    "Front"); the motion itself, the stable view and the paper profile's forward view are unchanged."""
    import math

    from dyn3d.bench.questions.base import azimuth_deg, direction_label, direction_margin_deg
    from dyn3d.geometry import counterfactual_trajectories, heading_of, trajectory_stats

    views = Counter(round(math.degrees(scene_translation_view(get_profile("balanced"), f"s{i}"))) for i in range(400))
    assert set(views) == {0, 45, 90, 135, 180, 225, 270, 315} and min(views.values()) > 30
    assert scene_translation_view(get_profile("paper"), "s0") == 0.0 == scene_translation_view(get_profile("all"), "s0")
    a = np.linspace(0, np.pi, 60)
    cap = np.tile(np.eye(4), (60, 1, 1))
    from dyn3d.geometry.trajectory.counterfactual import heading_rotation

    cap[:, :3, :3] = heading_rotation(a).numpy()
    cap[:, :3, 3] = np.stack([2 + np.cos(a), 2 + np.sin(a), np.full(60, 1.4)], -1)
    fwd = counterfactual_trajectories(cap, [0, 0, 0], [4, 4, 2.8])["translation"].numpy()
    labels = set()
    for deg in range(0, 360, 45):
        tr = counterfactual_trajectories(cap, [0, 0, 0], [4, 4, 2.8], translation_view_offset=math.radians(deg))
        tr = tr["translation"].numpy()
        np.testing.assert_allclose(tr[:, :3, 3], fwd[:, :3, 3], atol=1e-12)  # the same motion
        assert np.allclose(tr[:, :3, :3], tr[:1, :3, :3])  # a stable view
        st = trajectory_stats(tr).as_motion_truth()
        assert st["rotation_angle"] < 1e-6
        turn = math.degrees(heading_of(tr[0, :3, :3]) - heading_of(fwd[0, :3, :3])) % 360
        assert abs(turn - deg) < 1e-6 or abs(turn - deg) > 359.999
        d = np.linalg.inv(tr[0]) @ np.append(tr[-1, :3, 3], 1.0)  # the end in the first camera's frame
        phi = azimuth_deg(float(d[0]), float(d[2]))
        assert direction_margin_deg(phi, "8") == pytest.approx(22.5)  # a sector centre: far from its edges
        labels.add(direction_label(phi, "8"))
    assert len(labels) == 8
    with pytest.raises(ValueError, match="view_offset must be finite"):
        counterfactual_trajectories(cap, [0, 0, 0], [4, 4, 2.8], translation_view_offset=float("nan"))


@pytest.mark.slow
def test_balanced_profile_leaves_the_text_prior_at_most_45_percent(tmp_path):
    """Issue 12's target: on the 12 scenes of ``--synthetic 12`` (seeds 0–11) with ``--profile
    balanced``, the held-out stem-keyed text prior scores at most 45 % on every kinematic and
    trajectory type with at least 10 questions. docs/benchmarks.md has it on four other room sets."""
    from dyn3d.bench.plan import plan_questions
    from dyn3d.scenes.synthetic import make_synthetic_scenes

    scenes = make_synthetic_scenes(12, tmp_path / "rooms", num_gaussians=100)
    plan = plan_questions(scenes, BuildConfig(profile="balanced"), progress=False)
    prior = plan["stats"]["text_prior"]["by_type"]
    judged = {t: v for t, v in prior.items()
              if t in ("B1", "B2", "B3", "B4", "B5", "B6", "B19", "B17", "B18") and v["n"] >= 10}
    assert {"B2", "B3", "B6", "B17", "B19"} <= set(judged)
    assert all(v["accuracy"] <= 45.0 for v in judged.values()), judged
    # the translation videos' B2 answers are no longer all "Front"
    tr = {r["answer_text"] for r in plan["rows"] if r["type_id"] == "B2" and r["trajectory_name"] == "translation"}
    assert len(tr) >= 3, tr


def test_text_prior_report_is_held_out():
    from dyn3d.bench.stem_prior import split_scenes

    def row(sid, ans, stem="How fast?"):
        return {"id": f"{sid}:{ans}", "scene_id": sid, "type_id": "B6", "dimension": "kinematic", "answer_text": ans,
                "question": f"{stem}\nA. slow\nB. fast", "options": ["A. slow", "B. fast"]}

    fit, test = split_scenes(["s1", "s2", "s3", "s4"])
    # fit scenes answer "fast"; of the held-out ones, one is "fast" and one "slow": the prior gets 50 %
    rows = [row(s, "fast") for s in fit] + [row(test[0], "fast"), row(test[1], "slow")]
    rep = prior_report(rows)
    assert (rep["fit_scenes"], rep["test_scenes"]) == (2, 2)
    assert rep["by_type"]["B6"] == {"n": 2, "accuracy": 50.0, "chance": 50.0}
    # fitted on the held-out answers instead, it would be wrong: the fit half decides
    rows = [row(s, "slow") for s in fit] + [row(test[0], "fast"), row(test[1], "fast")]
    assert prior_report(rows)["by_dimension"]["kinematic"]["accuracy"] == 0.0


@pytest.mark.slow
def test_plan_matches_the_rendered_build(tmp_path):
    root = tmp_path / "rooms"
    BF.make_rooms(root, seeds=(0,))
    cfg = BF.tiny_config(frame_sets=("se3fps",), profile="all")
    rep = build([root], tmp_path / "b", cfg, trajectory_fn=BF.short_trajectories, progress=False)
    from dyn3d.bench.plan import plan_questions, write_plan

    plan = plan_questions([root], cfg, trajectory_fn=BF.short_trajectories, progress=False)
    built = {r["id"]: r["answer_text"] for r in read_jsonl(tmp_path / "b" / "questions.jsonl")}
    planned = {r["id"]: r["answer_text"] for r in plan["rows"]}

    def no_b16(d):
        return {k: v for k, v in d.items() if ":B16:" not in k}

    # all but B16 is the build's; B16 comes from mesh depths instead of the splat's rendered depth
    # (an estimate: docs/benchmarks.md compares the two on rendered scenes)
    assert rep.built and no_b16(built) == no_b16(planned)
    plain = plan_questions([root], cfg, trajectory_fn=BF.short_trajectories, progress=False, plan_b16=False)
    assert {r["id"]: r["answer_text"] for r in plain["rows"]} == no_b16(planned)
    write_plan(plan, tmp_path / "p")
    assert json.loads((tmp_path / "p" / "plan.json").read_text())["num_questions"] == len(planned)
    assert "question plan" in (tmp_path / "p" / "plan.md").read_text()
