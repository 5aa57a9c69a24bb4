"""Counterfactual trajectories, re-timing and trajectory files."""

import json
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from dyn3d.geometry import (
    TRAJECTORY_FRAMES,
    chordal_mean,
    counterfactual_trajectories,
    heading_of,
    heading_rotation,
    kmeans,
    load_camera_path,
    load_poses_json,
    motion_type,
    retime,
    rotation_in_place,
    save_camera_path,
    save_poses_json,
    smooth_path,
    trajectory_shape,
    trajectory_stats,
    translation,
    validate_poses,
)
from dyn3d.geometry.trajectory import rotation_total_deg

F64 = torch.float64


def room_walk(n=240, seed=0):
    """A capture that walks an ellipse around a 6 x 4 m room at eye height, looking inward-ish."""
    rng = np.random.default_rng(seed)
    a = np.linspace(0, 1.6 * math.pi, n)
    t = np.stack([3 + 2.0 * np.cos(a), 2 + 1.2 * np.sin(a), 1.5 + 0.05 * np.sin(3 * a)], -1)
    t += rng.normal(size=t.shape) * 0.02
    yaw = a + math.pi * 0.8 + rng.normal(size=n) * 0.05
    R = heading_rotation(torch.tensor(yaw)).numpy()
    tilt = Rotation.from_rotvec(np.stack([rng.normal(size=n) * 0.05, np.zeros(n), np.zeros(n)], -1)).as_matrix()
    R = R @ tilt  # small pitch jitter in the camera frame
    M = np.tile(np.eye(4), (n, 1, 1))
    M[:, :3, :3] = R
    M[:, :3, 3] = t
    return M


SCENE_MIN = np.array([0.0, 0.0, 0.0])
SCENE_MAX = np.array([6.0, 4.0, 2.8])


# ------------------------------------------------------------------ building blocks


def test_kmeans_deterministic_and_correct_on_separated_blobs():
    rng = np.random.default_rng(1)
    centres = np.array([[0, 0, 0], [5, 0, 0], [0, 5, 0], [0, 0, 5]], float)
    X = np.concatenate([c + rng.normal(size=(30, 3)) * 0.1 for c in centres])
    C, lab = kmeans(X, 4)
    C2, lab2 = kmeans(X, 4)
    np.testing.assert_array_equal(C, C2)
    np.testing.assert_array_equal(lab, lab2)
    # each true blob is one cluster
    for b in range(4):
        assert len(set(lab[30 * b : 30 * (b + 1)])) == 1
    for c in range(4):
        np.testing.assert_allclose(C[c], X[lab == c].mean(0))
    # K clipped to the number of distinct points
    C, lab = kmeans(np.zeros((5, 3)), 8)
    assert len(C) == 1


def test_chordal_mean_matches_scipy_mean():
    R = Rotation.from_rotvec(np.random.default_rng(2).normal(size=(20, 3)) * 0.3)
    np.testing.assert_allclose(chordal_mean(R.as_matrix()), R.mean().as_matrix(), atol=1e-10)


def test_smooth_path_interpolates_ordered_key_poses():
    cap = room_walk()
    p = smooth_path(cap)
    assert p.num_clusters == 8
    np.testing.assert_allclose(p.positions(p.key_u), p.key_positions, atol=1e-12)
    np.testing.assert_allclose(p.rotations(p.key_u), p.key_rotations, atol=1e-10)
    # ordered by median capture index: the walk's start cluster first, its end cluster last
    med = [np.median(np.nonzero(p.labels == c)[0]) for c in range(p.num_clusters)]
    assert med == sorted(med)
    assert p.key_u[0] == 0.0 and p.key_u[-1] == 1.0


def test_shared_path_fast_smooth_slow():
    p = smooth_path(room_walk())
    videos = {name: retime(p, TRAJECTORY_FRAMES[name]) for name in ("fast", "smooth", "slow")}
    stats = {k: trajectory_stats(v, fps=30) for k, v in videos.items()}
    assert {k: v.shape[0] for k, v in videos.items()} == {"fast": 150, "smooth": 450, "slow": 900}
    assert {k: s.duration.item() for k, s in stats.items()} == {"fast": 5.0, "smooth": 15.0, "slow": 30.0}
    for v in videos.values():
        validate_poses(v, atol=1e-9)
        assert torch.equal(v[0], videos["slow"][0]) and torch.equal(v[-1], videos["slow"][-1])
    # one spatial path: every frame of every video lies on the same spline (arc-length positions)
    for v in videos.values():
        n = v.shape[0]
        s = p.length * np.arange(n) / (n - 1)
        np.testing.assert_allclose(v[:, :3, 3].numpy(), p.positions(p.u_at_arclength(s)), atol=1e-12)
    # constant speed along the path
    for v in videos.values():
        steps = torch.linalg.vector_norm(v[1:, :3, 3] - v[:-1, :3, 3], dim=-1)
        assert (steps.std() / steps.mean()).item() < 2e-3
    # path length: the frames' polyline approaches the shared arc length S from below by the chord
    # discretisation only (spec geometry.md §6: < 0.1 %)
    L = {k: s.path_length.item() for k, s in stats.items()}
    for k in L:
        assert 0 < p.length - L[k] < 1e-3 * p.length
    # the chord defect is c/(N-1)^2 for one curve: Richardson extrapolation from any two videos must
    # land on the same length, the shared spline's, to 1e-6
    def extrapolate(a, b):
        na, nb = (TRAJECTORY_FRAMES[a] - 1) ** 2, (TRAJECTORY_FRAMES[b] - 1) ** 2
        return (L[b] * nb - L[a] * na) / (nb - na)

    for a, b in (("fast", "slow"), ("fast", "smooth"), ("smooth", "slow")):
        assert abs(extrapolate(a, b) - p.length) < 1e-6 * p.length
    sp = {k: s.average_speed.item() for k, s in stats.items()}
    assert sp["fast"] / sp["slow"] == pytest.approx(6.0, rel=1e-3)
    assert sp["smooth"] / sp["slow"] == pytest.approx(2.0, rel=1e-3)
    # same displacement and (to discretisation) the same accumulated rotation
    np.testing.assert_allclose(stats["fast"].displacement_vector.numpy(), stats["slow"].displacement_vector.numpy())
    assert stats["fast"].rotation_angle.item() == pytest.approx(stats["slow"].rotation_angle.item(), rel=1e-3)


def test_retimed_straight_path_lengths_equal_to_1e_6_and_speeds_6_2_1():
    # on a straight path the chord defect vanishes: the three path lengths agree to 1e-6 exactly
    n = 100
    cap = np.tile(np.eye(4), (n, 1, 1))
    cap[:, :3, :3] = heading_rotation(torch.linspace(0.0, 0.5, n, dtype=F64)).numpy()
    cap[:, :3, 3] = np.stack([np.linspace(0, 3, n), np.linspace(0, 1, n), np.full(n, 1.4)], -1)
    p = smooth_path(cap)
    st = {k: trajectory_stats(retime(p, TRAJECTORY_FRAMES[k])) for k in ("fast", "smooth", "slow")}
    Ls = [s.path_length.item() for s in st.values()]
    assert max(Ls) - min(Ls) < 1e-6
    assert Ls[0] == pytest.approx(p.length, abs=1e-9)
    v = [s.average_speed.item() for s in st.values()]
    assert v[0] / v[2] == pytest.approx(6.0, abs=1e-6) and v[1] / v[2] == pytest.approx(2.0, abs=1e-6)


def test_retime_pose_tensor_polyline():
    a = np.linspace(0, math.pi, 60)
    c2w = torch.tensor(np.tile(np.eye(4), (60, 1, 1)))
    c2w[:, :3, :3] = heading_rotation(torch.tensor(a))
    c2w[:, :3, 3] = torch.tensor(np.stack([np.cos(a), np.sin(a), np.zeros(60)], -1))
    out = retime(c2w, 200)
    assert out.shape == (200, 4, 4)
    torch.testing.assert_close(out[0], c2w[0])
    torch.testing.assert_close(out[-1], c2w[-1])
    steps = torch.linalg.vector_norm(out[1:, :3, 3] - out[:-1, :3, 3], dim=-1)
    assert (steps.max() - steps.min()).item() < 1e-3 * steps.mean().item()  # constant speed up to corners
    spin = rotation_in_place([0.0, 0.0, 0.0], num_frames=30)
    out = retime(spin, 60)  # no translation: uniform in frame index
    assert trajectory_stats(out).rotation_angle.item() == pytest.approx(360.0 * 29 / 30, abs=1e-6)
    with pytest.raises(ValueError):
        retime(c2w, 0)


# ------------------------------------------------------------------ rotation / translation


def test_rotation_in_place_expected_statistics():
    c = np.array([3.0, 2.0, 1.4])
    rot = rotation_in_place(c, yaw0=0.7)
    assert rot.shape == (120, 4, 4)
    assert torch.equal(rot[:, :3, 3], torch.tensor(c + [0, 0, 0.1]).expand(120, 3))  # exactly constant
    st = trajectory_stats(rot)
    mt = st.as_motion_truth()
    assert mt["rotation_angle"] == 357.0  # 120 steps of 3°: one step short of the full turn
    assert mt["total_distance"] == 0.0 and mt["displacement_distance"] == 0.0 and mt["average_speed"] == 0.0
    assert motion_type(st) == "rotation" and trajectory_shape(st) == "in_place"
    # counter-clockwise from above, horizontal optical axis, no roll
    z = rot[:, :3, 2]
    assert torch.all(z[:, 2].abs() < 1e-15)
    headings = np.unwrap([heading_of(R) for R in rot[:, :3, :3].numpy()])
    assert np.all(np.diff(headings) > 0)
    assert headings[0] == pytest.approx(0.7)
    assert torch.all(rot[:, :3, 1] == torch.tensor([0.0, 0.0, -1.0], dtype=F64))
    torch.testing.assert_close(torch.linalg.det(rot[:, :3, :3]), torch.ones(120, dtype=F64))


def test_rotation_first_and_last_views_differ_and_stay_off_the_bin_edges():
    from dyn3d.spec import ROTATION_ANGLE_BINS, ROTATION_BIN_MARGIN_DEG

    for n in (12, 120, 300):
        rot = rotation_in_place([0.0, 0.0, 1.0], num_frames=n, yaw0=-0.4)
        step = 360.0 / n
        # the last view is one step short of the first (the old /(N-1) spacing repeated it)
        first, last = heading_of(rot[0, :3, :3]), heading_of(rot[-1, :3, :3])
        gap = math.degrees((first - last) % (2 * math.pi))
        assert gap == pytest.approx(step, abs=1e-9)
        total = trajectory_stats(rot).rotation_angle.item()
        assert abs(total - 360.0) <= step + 1e-9  # "a 360° rotation" to within one frame step
        assert min(abs(total - e) for e in ROTATION_ANGLE_BINS) >= ROTATION_BIN_MARGIN_DEG
        assert total == pytest.approx(rotation_total_deg(n), abs=1e-9)
    with pytest.raises(ValueError, match="bin edge"):
        rotation_in_place([0.0, 0.0, 1.0], num_frames=720)  # 0.5° short of 360°: inside the margin


def test_translation_expected_statistics():
    rng = np.random.default_rng(3)
    verts = rng.uniform(SCENE_MIN, SCENE_MAX, size=(5000, 3))
    start = np.array([0.8, 0.9, 1.5])
    centre = (SCENE_MIN + SCENE_MAX) / 2
    tr = translation(start, centre, verts)
    d = (centre - start)[:2]
    d = np.array([*(d / np.linalg.norm(d)), 0.0])
    depth = (verts @ d).max() - (verts @ d).min()
    st = trajectory_stats(tr)
    assert st.path_length.item() == pytest.approx(0.35 * depth, rel=1e-12)
    assert st.displacement.item() == pytest.approx(0.35 * depth, rel=1e-12)
    assert st.rotation_angle.item() == 0.0
    assert st.average_speed.item() == pytest.approx(0.35 * depth / 4.0, rel=1e-12)
    np.testing.assert_allclose(tr[0, :3, 2].numpy(), d, atol=1e-15)  # looks where it goes
    # displacement in the first camera's frame is straight ahead (D8): +z
    np.testing.assert_allclose(st.displacement_vector.numpy(), [0, 0, 0.35 * depth], atol=1e-12)
    assert motion_type(st) == "translation" and trajectory_shape(st) == "straight"
    # fallback heading when the start is above the centre
    tr = translation(centre + [0.05, 0, 0], centre, verts, fallback_heading=math.pi / 2)
    np.testing.assert_allclose(tr[0, :3, 2].numpy(), [0, 1, 0], atol=1e-15)


# ------------------------------------------------------------------ the five together


def test_counterfactual_trajectories_contract_and_determinism(tmp_path):
    cap = room_walk()
    a = counterfactual_trajectories(cap, SCENE_MIN, SCENE_MAX, fps=30, seed=0)
    b = counterfactual_trajectories(torch.tensor(cap), SCENE_MIN, SCENE_MAX, fps=30, seed=0)
    assert list(a) == ["fast", "smooth", "slow", "rotation", "translation"]
    for k in a:
        assert a[k].dtype == F64 and a[k].shape == (TRAJECTORY_FRAMES[k], 4, 4)
        assert torch.equal(a[k], b[k])
        validate_poses(a[k], atol=1e-9)
    centre = (SCENE_MIN + SCENE_MAX) / 2
    np.testing.assert_array_equal(a["rotation"][0, :3, 3].numpy(), centre + [0, 0, 0.1])
    assert torch.equal(a["translation"][0, :3, 3], a["fast"][0, :3, 3])
    assert heading_of(a["rotation"][0, :3, :3]) == pytest.approx(heading_of(a["fast"][0, :3, :3]))
    # bit-identical pose files
    for run, trajs in (("1", a), ("2", b)):
        for k, v in trajs.items():
            save_poses_json(tmp_path / run / f"video_{k}.json", v, trajectory_type=k, width=64, height=48)
    for k in a:
        assert (tmp_path / "1" / f"video_{k}.json").read_bytes() == (tmp_path / "2" / f"video_{k}.json").read_bytes()


def test_bad_inputs():
    cap = room_walk()
    bad = cap.copy()
    bad[10, 0, 0] = np.nan
    with pytest.raises(ValueError):
        counterfactual_trajectories(bad, SCENE_MIN, SCENE_MAX)
    bad = cap.copy()
    bad[10, :3, :3] *= 1.2
    with pytest.raises(ValueError, match=r"capture_c2w\[10\]"):
        smooth_path(bad)
    with pytest.raises(ValueError):
        counterfactual_trajectories(cap, SCENE_MAX, SCENE_MIN)
    with pytest.raises(ValueError):
        smooth_path(cap[:, :3])
    with pytest.raises(ValueError):
        rotation_in_place([0.0, 0.0], num_frames=10)


# ------------------------------------------------------------------ files


def test_poses_json_layout_and_bit_exact_roundtrip(tmp_path):
    c2w = retime(smooth_path(room_walk()), 37)
    f = tmp_path / "video_fast.json"
    save_poses_json(f, c2w, fps=30, width=1752, height=1168, intrinsics={"fx": 1.0, "fy": 2.0, "cx": 3.0, "cy": 4.0},
                    trajectory_type="fast", generator={"name": "t", "version": "0", "params": {}})  # fmt: skip
    data = json.loads(f.read_text())
    assert [len(fr["camera_to_world"]) for fr in data["frames"]] == [4] * 37
    assert data["frame"] == "scannetpp_world" and data["camera_axes"] == "opencv" and data["units"] == "m"
    back = load_poses_json(f)
    assert torch.equal(back["c2w"], c2w)
    data["frames"][3]["camera_to_world"] = [[1, 0, 0]]
    f.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"frames\[3\]"):
        load_poses_json(f)
    with pytest.raises(ValueError, match="overwrite"):
        save_poses_json(tmp_path / "x.json", c2w, extra={"fps": 1})


def test_camera_path_roundtrip_with_dataparser_transform(tmp_path):
    c2w = retime(smooth_path(room_walk()), 20)
    A = Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_matrix()
    T = np.concatenate([A, [[0.1], [-0.2], [0.3]]], 1)
    f = tmp_path / "camera_path.json"
    obj = save_camera_path(f, c2w, width=1752, height=1168, fy=1000.0, fps=30, transform=T, scale=0.25)
    assert obj["render_width"] == 1752 and obj["seconds"] == pytest.approx(20 / 30)
    fov = obj["camera_path"][0]["fov"]
    assert (1168 / 2) / math.tan(math.radians(fov) / 2) == pytest.approx(1000.0)
    # the stored matrix is the OpenGL pose moved into the normalised frame, row-major
    m = np.asarray(obj["camera_path"][5]["camera_to_world"]).reshape(4, 4)
    gl = c2w[5].numpy() @ np.diag([1, -1, -1, 1])
    ref = T @ gl
    ref[:, 3] *= 0.25
    np.testing.assert_allclose(m[:3], ref, atol=1e-12)
    back = load_camera_path(f, transform=T, scale=0.25)
    torch.testing.assert_close(back["c2w"], c2w, atol=1e-12, rtol=0)
    assert back["width"] == 1752 and back["fps"] == 30.0
    bad = json.loads(f.read_text())
    del bad["render_height"]
    f.write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="render_height"):
        load_camera_path(f)
    with pytest.raises(ValueError, match="exactly one"):
        save_camera_path(tmp_path / "y.json", c2w, width=10, height=10)


def _room_vertices(step=0.1):
    g = [np.arange(lo, hi + 1e-9, step) for lo, hi in zip(SCENE_MIN, SCENE_MAX, strict=True)]
    pts = []
    for axis in range(3):
        for val in (SCENE_MIN[axis], SCENE_MAX[axis]):
            others = [g[i] for i in range(3) if i != axis]
            a, b = np.meshgrid(*others, indexing="ij")
            face = np.zeros((a.size, 3))
            face[:, [i for i in range(3) if i != axis]] = np.stack([a.ravel(), b.ravel()], -1)
            face[:, axis] = val
            pts.append(face)
    return np.concatenate(pts)


def test_clearance_checks_with_mesh_vertices():
    cap = room_walk()
    walls = _room_vertices()
    info: dict = {}
    a = counterfactual_trajectories(cap, SCENE_MIN, SCENE_MAX, vertices=walls, info=info)
    assert info["num_clusters"] == 8 and info["translation_start_fraction"] == 0.0
    assert info["path_clearance_m"] >= 0.2 and info["translation_clearance_m"] >= 0.2
    assert info["depth_source"] == "vertices"
    # the translation depth now comes from the vertices: the same room, so the same length
    b = counterfactual_trajectories(cap, SCENE_MIN, SCENE_MAX)
    L = lambda c2w: trajectory_stats(c2w).path_length.item()  # noqa: E731
    assert L(a["translation"]) == pytest.approx(L(b["translation"]), rel=1e-2)
    # a pillar in the middle of the straight segment forces a later start on the smooth path
    mid = a["translation"][60, :3, 3].numpy()
    pillar = np.stack([np.full(30, mid[0]), np.full(30, mid[1]), np.linspace(0, 2.8, 30)], -1)
    info2: dict = {}
    c = counterfactual_trajectories(cap, SCENE_MIN, SCENE_MAX, vertices=np.concatenate([walls, pillar]), info=info2)
    assert info2["translation_start_fraction"] > 0.0
    d = np.linalg.norm(c["translation"][:, None, :3, 3].numpy() - pillar[None], axis=-1).min()
    assert d >= info2["translation_clearance_m"] - 1e-12 and info2["translation_clearance_m"] >= 0.2
    assert torch.equal(c["fast"], a["fast"])  # the smooth path itself was clear


def test_degenerate_captures():
    # one camera position (rotating in place): the path is that pose, every timing repeats it
    cap = np.tile(np.eye(4), (10, 1, 1))
    cap[:, :3, :3] = heading_rotation(torch.linspace(0, 1, 10, dtype=F64)).numpy()
    p = smooth_path(cap)
    assert p.length == 0.0
    out = retime(p, 5)
    assert torch.equal(out[0], out[-1])
    trajs = counterfactual_trajectories(cap, SCENE_MIN, SCENE_MAX)
    assert trajectory_stats(trajs["slow"]).path_length.item() == 0.0
    # two positions only
    cap2 = np.tile(np.eye(4), (6, 1, 1))
    cap2[3:, 0, 3] = 1.0
    p2 = smooth_path(cap2)
    assert p2.num_clusters == 2 and p2.length == pytest.approx(1.0)


def test_plot_trajectories_png(tmp_path):
    from PIL import Image

    from dyn3d.geometry import se3_fps
    from dyn3d.plots import plot_trajectories

    trajs = counterfactual_trajectories(room_walk(), SCENE_MIN, SCENE_MAX)
    keys = {k: se3_fps(v).tolist() for k, v in trajs.items()}
    f = plot_trajectories(trajs, tmp_path / "top.png", keyframes=keys, scene_min=SCENE_MIN, scene_max=SCENE_MAX)
    im = Image.open(f)
    assert im.format == "PNG" and im.size[0] > 300
    colours = np.unique(np.asarray(im.convert("RGB")).reshape(-1, 3), axis=0)
    assert len(colours) > 20  # five coloured trajectories, not a blank canvas
    with pytest.raises(ValueError):
        plot_trajectories({}, tmp_path / "x.png")


def test_qc_rejects_the_old_rotation_spacing_and_accepts_the_new():
    from dyn3d.bench.qc import VideoEvidence, rotation_video_problems, verify_questions

    def evidence(c2w):
        return VideoEvidence(np.asarray(c2w), 30.0, 240, 160, 150.0, 150.0, 120.0, 80.0, [])

    assert rotation_video_problems(evidence(rotation_in_place([0.0, 0.0, 1.0]))) == []
    # the old spacing yaw0 + 2π·i/(N−1): the last frame repeats the first, and 360° sits on the edge
    i = torch.arange(120, dtype=F64)
    old = rotation_in_place([0.0, 0.0, 1.0]).clone()
    old[:, :3, :3] = heading_rotation(2 * math.pi * i / 119)
    problems = rotation_video_problems(evidence(old))
    assert any("same" in p for p in problems) and any("bin edge" in p for p in problems)
    half = rotation_in_place([0.0, 0.0, 1.0]).clone()
    half[:, :3, :3] = heading_rotation(math.pi * i / 120)  # 178.5°: not a full turn
    assert any("not 360°" in p for p in rotation_video_problems(evidence(half)))
    # verify_questions reports the video once, under scene:trajectory, before any row check
    rep = verify_questions([{"id": "s:rotation:B3:00", "scene_id": "s", "trajectory_name": "rotation",
                             "trajectory_type": "rotation"}], evidence(old))
    assert rep.failures[0][0] == "s:rotation" and not rep.passed
