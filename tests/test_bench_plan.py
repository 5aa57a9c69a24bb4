"""The question plan at scale (issue 12): mesh-depth B16, the paper-profile targets of ``stats.md`` /
``plan.md``, and the ``paper`` profile's shares on a cheap, representative plan of the default mix."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dyn3d.bench.plan import mesh_depths, plan_questions, write_plan
from dyn3d.bench.profiles import PAPER_COUNTS, PAPER_FIT_GENERATED, get_profile, paper_keep_rates
from dyn3d.bench.stats import paper_targets


def test_mesh_depths_match_an_analytic_box():
    import trimesh

    box = trimesh.creation.box(extents=(2.0, 4.0, 6.0))  # x in [-1, 1], y in [-2, 2], z in [-3, 3]
    rng = np.random.default_rng(0)
    # from inside (two-sided: the walls are seen from within), random directions: the exit distance
    # of a ray from a point in an axis-aligned box, by the slab formula
    o = rng.uniform(-0.5, 0.5, size=(40, 3))
    d = rng.normal(size=(40, 3))
    half = np.array([1.0, 2.0, 3.0])
    with np.errstate(divide="ignore"):
        exit_t = np.min(np.where(d > 0, (half - o) / d, (-half - o) / d), axis=1)
    got = mesh_depths(box.vertices, box.faces, o, d)
    np.testing.assert_allclose(got, exit_t, rtol=1e-9, atol=1e-9)
    # from outside: the near face, scaled directions (t is in units of the direction), and misses
    o2 = np.array([[0.0, 0.0, -10.0], [0.0, 0.0, -10.0], [5.0, 0.0, -10.0], [0.0, 0.0, -10.0]])
    d2 = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    np.testing.assert_allclose(mesh_depths(box.vertices, box.faces, o2, d2), [7.0, 3.5, np.inf, np.inf])


def test_paper_keep_rates_turn_the_fitted_plan_into_the_papers_counts():
    rates = paper_keep_rates(PAPER_FIT_GENERATED)
    assert get_profile("paper").keep_rate == rates
    # each group's expected count at the paper's scale is the paper's count (to the rounding of a rate)
    group = {"kinematic": "B1", "spatial": "B7", "B4": "B4", "B5": "B5", "B17": "B17", "B18": "B18"}
    for key, t in group.items():
        assert abs(rates.get(t, 1.0) * PAPER_FIT_GENERATED[key] - PAPER_COUNTS[key]) < 1.0, key
    assert "B17" not in rates  # B17 on every video it is generated for (835 of 835)
    assert "B18" not in paper_keep_rates({**PAPER_FIT_GENERATED, "B18": 0})  # never generated: rate 1
    assert all(get_profile("paper").max_per_video[f"B{i}"] == 2 for i in range(7, 17))
    assert get_profile("balanced").max_per_video == get_profile("all").max_per_video  # only paper's changed


def test_paper_targets_scale_counts_to_the_build():
    # a build of 1 / 5 of the paper's videos with exactly the paper's proportions meets every target
    s = {"num_questions": 3213, "num_videos": 167, "by_dimension": {"kinematic": 605, "spatial": 2325, "trajectory": 283},
         "traps": {"B4": 29, "B5": 4}, "by_type": {"B17": 167, "B18": 116}, "by_trajectory": {"fast": 582, "slow": 695}}
    got = {t["item"]: t for t in paper_targets(s)}
    assert all(t["met"] for t in got.values()), [t for t in got.values() if not t["met"]]
    assert got["traps B4"]["scaled"] == pytest.approx(147 / 5) and got["spatial %"]["paper"] == 72.4
    # 3 points off in two shares and 16–20 % off in two counts are misses; 4 % off (spatial) is not
    s2 = {**s, "by_dimension": {"kinematic": 700, "spatial": 2230, "trajectory": 283}, "traps": {"B4": 35, "B5": 4}}
    miss = {t["item"] for t in paper_targets(s2) if not t["met"]}
    assert miss == {"kinematic", "kinematic %", "spatial %", "traps B4"}


@pytest.mark.slow
def test_paper_profile_meets_the_papers_shares_on_12_scenes(tmp_path):
    """The default profile's plan on the 12 scenes of ``--synthetic 12`` (seeds 0–11, the default mix):
    the three dimension shares within ±2 points, and the counts scaled to its 60 videos within ±15 %
    (questions, dimensions, B4, B17, B18, the least and most questions per trajectory type). B5 (21 in
    835 videos, 1.5 expected here) is too rare to judge at this scale; docs/benchmarks.md records the
    167-scene plan, where it is checked."""
    from dyn3d.scenes.synthetic import make_synthetic_scenes

    # a plan reads meshes, annotations and poses only: the fewest Gaussians make the scenes cheap
    scenes = make_synthetic_scenes(12, tmp_path / "rooms", num_gaussians=100)
    plan = plan_questions(scenes, progress=False)
    st = plan["stats"]
    assert st["profile"] == "paper" and st["num_videos"] == 60 and st["b16_from_mesh"]
    assert st["by_type"].get("B16", 0) > 0  # the plan has B16 now (mesh depths)
    targets = {t["item"]: t for t in st["paper_targets"]}
    judged = [k for k in targets if k != "traps B5"]
    assert all(targets[k]["met"] for k in judged), {k: (targets[k]["value"], targets[k]["scaled"]) for k in judged
                                                    if not targets[k]["met"]}
    write_plan(plan, tmp_path / "p")
    md = (tmp_path / "p" / "plan.md").read_text()
    assert "B16 from mesh depths" in md and "Against the paper's proportions" in md
    assert json.loads((tmp_path / "p" / "plan.json").read_text())["paper_targets"] == json.loads(
        json.dumps(st["paper_targets"]))
    # the paper's spatial share needs the profile's caps: without the second question of B12–B15
    # (the default caps) the same plan's spatial share is well outside the tolerance
    from dyn3d.bench.stats import compute_stats

    capped = [r for r in plan["rows"] if not (r["type_id"] in ("B12", "B13", "B14", "B15") and r["id"].endswith(":01"))]
    assert len(capped) < len(plan["rows"])
    spatial = {t["item"]: t for t in compute_stats(capped)["paper_targets"]}["spatial %"]
    assert not spatial["met"] and spatial["value"] < spatial["paper"]
