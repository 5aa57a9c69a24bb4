"""Geometry baseline: monocular VO against the known poses of the hand-made benchmark."""

from pathlib import Path

import numpy as np
import pytest
from _eval_fixtures import K, _poses, cached_benchmark, render
from scipy.spatial.transform import Rotation

from dyn3d.eval import evaluate, read_results
from dyn3d.eval.baselines.visual_odometry import SECTORS_8, monocular_vo, relative_motion, sector_8


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    return cached_benchmark(tmp_path_factory)


def _frames(bench, traj):
    return sorted((bench / "frames" / "scene0" / f"video_{traj}").glob("*.jpg"))


@pytest.mark.parametrize("traj", ["rotation", "smooth"])
def test_pair_rotation_matches_ground_truth(traj):
    poses = _poses(traj)
    i, j = 0, 4
    pm = relative_motion(render(poses[i]), render(poses[j]), K)
    R_gt = poses[j][:3, :3].T @ poses[i][:3, :3]  # camera i -> camera j
    err = Rotation.from_matrix(pm.R @ R_gt.T).magnitude()
    assert np.degrees(err) < 1.0
    assert pm.translating == (traj == "smooth")
    if pm.translating:
        c_gt = poses[i][:3, :3].T @ (poses[j][:3, 3] - poses[i][:3, 3])  # centre j in camera i
        c_est = -pm.R.T @ pm.t
        cos = c_est @ c_gt / np.linalg.norm(c_gt)
        assert cos > 0.95


@pytest.mark.slow
def test_vo_on_keyframes(bench):
    rows = {}
    for traj in ("rotation", "translation", "smooth"):
        idx = [0, 4, 8, 12, 17, 21, 25, 29]
        frames = [bench / "frames" / "scene0" / f"video_{traj}" / f"frame_{i:04d}.jpg" for i in idx]
        rows[traj] = monocular_vo(frames, K)
    rot, tra, smo = rows["rotation"], rows["translation"], rows["smooth"]
    assert abs(rot.rotation_deg - 270) < 5 and not rot.translates
    assert tra.rotation_deg < 15 and tra.translates
    assert SECTORS_8[sector_8(tra.displacement)] == "front-right"
    assert smo.translates and smo.rotates and SECTORS_8[sector_8(smo.displacement)] == "right"


def test_identical_frames_are_static(bench):
    f = _frames(bench, "rotation")[0]
    vo = monocular_vo([f, f, f], K)
    assert vo.rotation_deg < 0.5 and not vo.translates


@pytest.mark.slow
def test_geometry_baseline_answers_what_pixels_tell(bench, tmp_path):
    s = evaluate(bench, "geometry", tmp_path / "g", progress=False, plots=False)
    rows = read_results(tmp_path / "g" / "results.jsonl")
    answerable = [r for r in rows if r["type_name"] in ("B2", "B3", "B17", "B18")]
    assert len(answerable) == 11
    assert all(r["is_correct"] for r in answerable), [
        (r["id"], r["raw_response"]) for r in answerable if not r["is_correct"]
    ]
    others = [r for r in rows if r["type_name"] not in ("B2", "B3", "B17", "B18")]
    assert others and all("abstain" in r["raw_response"] for r in others)
    assert s["parse_rate"] == 1.0
    # abstentions are seeded: a rerun answers identically
    (tmp_path / "ids.txt").write_text("\n".join(r["id"] for r in others))
    evaluate(bench, "geometry", tmp_path / "g2", progress=False, plots=False, sample_file=tmp_path / "ids.txt")
    again = {r["id"]: r["raw_response"] for r in read_results(tmp_path / "g2" / "results.jsonl")}
    assert again == {r["id"]: r["raw_response"] for r in others}


def _fake(pairs_valid, rotation_deg, translating=False):
    from dyn3d.eval.baselines.visual_odometry import PairMotion, VOResult

    pairs = [PairMotion(np.eye(3), np.zeros(3), translating, 0.0, 50, valid=v) for v in pairs_valid]
    valid = [p for p in pairs if p.valid]
    return VOResult(pairs=pairs, rotation_deg=rotation_deg, centers=np.zeros((len(pairs) + 1, 3)),
                    translating_fraction=float(translating) if valid else 0.0, valid_pairs=len(valid))


B3_OPTIONS = ("less than 15 degrees", "15 degrees to under 360 degrees",
              "360 degrees to under 600 degrees", "600 degrees or more")


@pytest.mark.parametrize(
    "valid,deg,expect",
    [
        ([True] * 7, 200.0, "B"),            # all pairs matched: the bin of the sum
        ([True] * 5 + [False] * 2, 262.0, None),  # a lower bound inside a bounded bin: abstain
        ([True] * 5 + [False] * 2, 700.0, "D"),   # a lower bound in the open top bin is enough
        ([True] * 2 + [False] * 5, 700.0, None),  # most pairs failed: abstain
    ],
)
def test_rotation_amount_with_failed_pairs(valid, deg, expect):
    from dyn3d.eval.baselines import GeometryBaseline
    from dyn3d.models.base import Query

    g = GeometryBaseline()
    q = Query("q", (Path("a.jpg"), Path("b.jpg")), "", options=B3_OPTIONS, row={"type_id": "B3"})
    g.estimate = lambda _q: _fake(valid, deg)
    resp = g.answer([q])[0]
    if expect is None:
        assert "abstain" in resp
    else:
        assert resp.endswith(f"Answer: {expect}") and "abstain" not in resp
