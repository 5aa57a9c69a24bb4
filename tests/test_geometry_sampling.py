"""Keyframe samplers: SE(3)-FPS against a brute-force per-pair reference, uniform, flow proxy."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

from dyn3d.geometry import (
    BUILTIN_SAMPLERS,
    FlowSampler,
    FrameSampler,
    SE3FPSSampler,
    UniformSampler,
    flow_candidates,
    flow_fps,
    opencv_to_opengl,
    pairwise_distance_percentile,
    se3_fps,
    uniform_frames,
)
from dyn3d.geometry.sampling import percentile as percentile_mod
from dyn3d.spec import FRAME_SETS

# ------------------------------------------------------------------ the reference, from the formula


def _reference_parts(c2w, alpha):
    t, R = c2w[:, :3, 3], c2w[:, :3, :3]
    d_max = np.percentile(pdist(t), 95) + 1e-6

    def dist(i, j):
        theta = math.acos(min(1.0, max(-1.0, (np.trace(R[i].T @ R[j]) - 1) / 2)))
        return alpha * min(np.linalg.norm(t[i] - t[j]) / d_max, 1.0) + (1 - alpha) * theta / math.pi

    return dist


def reference_se3_fps(c2w, k=8, alpha=0.7, follow=None, tol=0.0):
    """Per-pair transcription of spec geometry.md §7 (numpy float64, python loops).

    With ``follow`` (another implementation's picks in selection order), the greedy loop replays
    them instead, checking at each step that the pick is the lowest-index maximiser up to ``tol``.
    Two float64 implementations can legitimately differ by that much: arccos near 1 turns one ulp of
    the trace into ~2e-8 rad, so a duplicated frame's distance is 0 in one summation order and ~1e-9
    in another.
    """
    c2w = np.asarray(c2w, dtype=np.float64)
    n = len(c2w)
    if n == 0:
        return []
    if k <= 1:
        return [0]
    if n <= k:
        return list(range(n))
    if k == 2:
        return [0, n - 1]
    dist = _reference_parts(c2w, alpha)
    selected = [0, n - 1]
    min_dist = [min(dist(i, 0), dist(i, n - 1)) for i in range(n)]
    min_dist[0] = min_dist[n - 1] = -math.inf
    step = 0
    while len(selected) < k:
        j = max(range(n), key=lambda i: (min_dist[i], -i))  # ties to the lowest index
        if follow is not None:
            pick = follow[step]
            assert min_dist[pick] >= min_dist[j] - tol, (step, pick, j, min_dist[j] - min_dist[pick])
            assert all(min_dist[i] <= min_dist[pick] + tol for i in range(pick)), (step, pick, j)
            j = pick
        step += 1
        selected.append(j)
        for i in range(n):
            min_dist[i] = min(min_dist[i], dist(i, j))
        min_dist[j] = -math.inf
    return sorted(selected)


def selection_order(c2w, k):
    """Greedy picks in order, from the public API: the k-set extends the (k−1)-set by one frame."""
    order, prev = [], set(se3_fps(c2w, 2).tolist())
    for kk in range(3, k + 1):
        cur = set(se3_fps(c2w, kk).tolist())
        (new,) = cur - prev
        order.append(new)
        prev = cur
    return order


CUBE_GROUP = [m for m in Rotation.create_group("O").as_matrix().round()]  # 24 exact rotations


def random_trajectory(rng, n):
    """Mixed generator: smooth walks, duplicated frames, static spans, exact-tie grids."""
    kind = int(rng.integers(0, 5))
    if kind == 0:  # smooth random walk
        t = np.cumsum(rng.normal(size=(n, 3)) * rng.uniform(0.01, 0.3), 0)
        R = Rotation.from_rotvec(np.cumsum(rng.normal(size=(n, 3)) * 0.05, 0)).as_matrix()
    elif kind == 1:  # duplicates: frames repeated from a small pool
        pool = max(1, n // 3)
        idx = rng.integers(0, pool, size=n)
        t = (rng.normal(size=(pool, 3)))[idx]
        R = Rotation.random(pool, random_state=int(rng.integers(1 << 30))).as_matrix()[idx]
    elif kind == 2:  # rotation in place: D_max = 1e-6, translation term 0
        t = np.tile(rng.normal(size=3), (n, 1))
        R = Rotation.from_euler("z", np.linspace(0, rng.uniform(0, 720), n)[:, None], degrees=True).as_matrix()
    elif kind == 3:  # integer grid + 90° rotations: many exact ties
        t = rng.integers(-2, 3, size=(n, 3)).astype(np.float64)
        R = np.stack([CUBE_GROUP[i] for i in rng.integers(0, 24, size=n)])
    else:  # static camera: every distance is 0
        t = np.tile(rng.normal(size=3), (n, 1))
        R = np.tile(Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix(), (n, 1, 1))
    M = np.tile(np.eye(4), (n, 1, 1))
    M[:, :3, :3] = R
    M[:, :3, 3] = t
    return M, kind


def _cases():
    rng = np.random.default_rng(2024)
    cases = []
    for c in range(500):
        if c < 440:
            n = int(rng.integers(0, 40))
        elif c < 490:
            n = int(rng.integers(40, 300))
        else:
            n = int(rng.integers(300, 901))
        k = int(rng.integers(0, 14)) if c % 7 else int(rng.integers(n, n + 3))
        M, kind = random_trajectory(rng, max(n, 1))
        cases.append((M[:n], k, kind))
    return cases


@pytest.mark.slow
def test_se3_fps_matches_reference_on_500_random_trajectories():
    # static cameras and integer grids with 90° rotations: every tie is exact in both implementations
    exact_kinds = {3, 4}
    mismatches, near_ties = [], 0
    for i, (M, k, kind) in enumerate(_cases()):
        c2w = torch.tensor(M)
        ours = se3_fps(c2w, k).tolist()
        ref = reference_se3_fps(M, k)
        if ours == ref:
            continue
        if kind in exact_kinds or len(M) <= k or k <= 2:
            mismatches.append((i, len(M), k, kind, ours, ref))
            continue
        # otherwise only a floating-point near-tie may separate the two: replay our picks
        assert reference_se3_fps(M, k, follow=selection_order(c2w, k), tol=1e-8) == ours, i
        near_ties += 1
    assert not mismatches, mismatches[:3]
    assert near_ties < 60, near_ties  # duplicates and in-place spins create mathematical ties


def _is_greedy_outcome(c2w, k, picks, alpha=0.7, tol=1e-8):
    """Whether ``picks`` is what the spec's greedy loop can return when ties within ``tol`` may go
    either way: at every step some remaining pick is a maximiser up to ``tol``."""
    c2w = np.asarray(c2w, dtype=np.float64)
    n = len(c2w)
    dist = _reference_parts(c2w, alpha)
    selected, rest = [0, n - 1], set(picks) - {0, n - 1}
    if len(rest) != k - 2:
        return False
    min_dist = [min(dist(i, 0), dist(i, n - 1)) for i in range(n)]
    for j in selected:
        min_dist[j] = -math.inf
    while rest:
        best = max(min_dist)
        ok = [p for p in rest if min_dist[p] >= best - tol]
        if not ok:
            return False
        j = max(ok, key=lambda p: min_dist[p])
        rest.discard(j)
        selected.append(j)
        for i in range(n):
            min_dist[i] = min(min_dist[i], dist(i, j))
        min_dist[j] = -math.inf
    return True


def test_torch_path_matches_numpy_path(monkeypatch):
    # the torch path (used on CUDA) run on CPU selects what the numpy fast path selects; the two sum
    # in different orders (scipy's pdist blocks vs torch), so on a float64 near-tie (frames equally
    # far from the selected set up to ~1e-9, as on an evenly spaced path) either pick is right, and
    # then each path's picks must be a greedy outcome of the spec's per-pair reference within that margin
    cases = _cases()[:120] + _cases()[490:493]
    fast = [se3_fps(torch.tensor(M), k).tolist() for M, k, _ in cases]
    monkeypatch.setattr(percentile_mod, "_CPU_NUMPY", False)
    slow = [se3_fps(torch.tensor(M), k).tolist() for M, k, _ in cases]
    differ = []
    for i, ((M, k, kind), f, s) in enumerate(zip(cases, fast, slow)):
        if f == s:
            continue
        assert kind not in {3, 4} and len(M) > k > 2, (i, kind, f, s)  # exact ties never differ
        assert _is_greedy_outcome(M, k, f) and _is_greedy_outcome(M, k, s), (i, f, s)
        differ.append(i)
    assert len(differ) <= 6, differ  # near-ties are rare; many differences would be a real bug


# ------------------------------------------------------------------ edge cases and properties


def poses(n, seed=0):
    rng = np.random.default_rng(seed)
    return torch.tensor(random_trajectory(rng, n)[0]) if n else torch.zeros(0, 4, 4, dtype=torch.float64)


def walk(n, seed=0):
    rng = np.random.default_rng(seed)
    M = np.tile(np.eye(4), (n, 1, 1))
    M[:, :3, 3] = np.cumsum(rng.normal(size=(n, 3)) * 0.1, 0)
    M[:, :3, :3] = Rotation.from_rotvec(np.cumsum(rng.normal(size=(n, 3)) * 0.05, 0)).as_matrix()
    return torch.tensor(M)


@pytest.mark.parametrize(
    "n,k,expected",
    [
        (0, 8, []),
        (0, 0, []),
        (1, 8, [0]),
        (5, 0, [0]),
        (5, 1, [0]),
        (2, 8, [0, 1]),
        (8, 8, list(range(8))),
        (3, 8, [0, 1, 2]),
        (10, 2, [0, 9]),
    ],
)
def test_edge_cases(n, k, expected):
    out = se3_fps(walk(n) if n else torch.zeros(0, 4, 4, dtype=torch.float64), k)
    assert out.dtype == torch.long
    assert out.tolist() == expected


def test_static_video_ties_go_to_lowest_index():
    c2w = torch.eye(4, dtype=torch.float64).repeat(30, 1, 1)
    assert se3_fps(c2w, 8).tolist() == [0, 1, 2, 3, 4, 5, 6, 29]


def test_output_is_ascending_unique_and_keeps_endpoints():
    out = se3_fps(walk(200, 3), 8).tolist()
    assert out == sorted(set(out)) and len(out) == 8 and out[0] == 0 and out[-1] == 199


def test_invariant_to_similarity_transform_and_axis_flip():
    c2w = walk(300, 4)
    base = se3_fps(c2w).tolist()
    S = torch.eye(4, dtype=torch.float64)
    S[:3, :3] = torch.tensor(Rotation.random(random_state=5).as_matrix())
    S[:3, 3] = torch.tensor([3.0, -2.0, 7.0])
    moved = S @ c2w
    assert se3_fps(moved).tolist() == base
    scaled = c2w.clone()
    scaled[:, :3, 3] *= 2.5
    assert se3_fps(scaled).tolist() == base
    assert se3_fps(opencv_to_opengl(c2w)).tolist() == base


def test_float32_and_numpy_inputs_give_the_float64_answer():
    c2w = walk(120, 6)
    assert se3_fps(c2w.numpy()).tolist() == se3_fps(c2w).tolist()
    # float32 input is upcast; the answer is that of the float32 values seen in float64
    assert se3_fps(c2w.float()).tolist() == reference_se3_fps(c2w.float().double().numpy())


def test_max_mode():
    c2w = walk(100, 7)
    out = se3_fps(c2w, 5, d_max_mode="max").tolist()
    assert len(out) == 5 and out[0] == 0 and out[-1] == 99


@pytest.mark.parametrize(
    "bad,k,match",
    [
        ("nan", 8, "NaN"),
        ("scaled", 8, "orthonormal"),
        ("shape", 8, "shape"),
        ("ok", -1, "k must be >= 0"),
        ("ok", 2.5, "integer"),
    ],
)
def test_bad_inputs(bad, k, match):
    c2w = walk(20)
    if bad == "nan":
        c2w[5, 0, 0] = float("nan")
    elif bad == "scaled":
        c2w[7, :3, :3] *= 1.5
    elif bad == "shape":
        c2w = c2w[:, :3, :]
    with pytest.raises(ValueError, match=match):
        se3_fps(c2w, k)
    with pytest.raises(ValueError, match="alpha"):
        se3_fps(walk(20), 8, alpha=1.5)


# ------------------------------------------------------------------ the D_max percentile


@pytest.mark.parametrize("numpy_path", [True, False])
@pytest.mark.parametrize("n", [2, 3, 17, 250])
@pytest.mark.parametrize("q", [0.0, 37.5, 95.0, 100.0])
def test_percentile_matches_numpy(n, q, numpy_path, monkeypatch):
    monkeypatch.setattr(percentile_mod, "_CPU_NUMPY", numpy_path)
    t = torch.tensor(np.random.default_rng(n).normal(size=(n, 3)))
    assert pairwise_distance_percentile(t, q) == np.percentile(pdist(t.numpy()), q)


@pytest.mark.parametrize("numpy_path", [True, False])
def test_percentile_blocked_and_refined_paths_are_exact(monkeypatch, numpy_path):
    # force many small blocks and a tiny collection cap so the histogram refinement runs
    monkeypatch.setattr(percentile_mod, "_SELECT_CAP", 50)
    monkeypatch.setattr(percentile_mod, "_CPU_NUMPY", numpy_path)
    rng = np.random.default_rng(9)
    for pts in (
        rng.normal(size=(300, 3)),
        rng.integers(0, 3, size=(300, 3)).astype(float),  # massive duplicates
        np.zeros((200, 3)),  # all equal
        np.concatenate([np.zeros((150, 3)), rng.normal(size=(10, 3)) * 1e-9]),  # clustered values
    ):
        t = torch.tensor(pts)
        got = pairwise_distance_percentile(t, 95.0, block_elements=1000)
        assert got == np.percentile(pdist(pts), 95.0)


# ------------------------------------------------------------------ uniform


def test_uniform_formula():
    for n in range(0, 60):
        for k in range(0, 12):
            out = uniform_frames(n, k).tolist()
            if n == 0:
                ref = []
            elif k <= 1:
                ref = [0]
            elif n <= k:
                ref = list(range(n))
            else:
                ref = sorted({math.floor(i * (n - 1) / (k - 1) + 0.5) for i in range(k)})
            assert out == ref, (n, k)
    assert uniform_frames(900, 32)[-1] == 899
    with pytest.raises(ValueError):
        uniform_frames(10, -1)
    with pytest.raises(ValueError):
        uniform_frames(-3, 4)


# ------------------------------------------------------------------ flow proxy


def _moving_texture(n, speeds, h=96, w=128, seed=0):
    rng = np.random.default_rng(seed)
    import cv2

    base = cv2.GaussianBlur((rng.random((h, 4 * w)) * 255).astype(np.uint8), (5, 5), 1.5)
    x = np.concatenate([[0], np.cumsum(speeds)]).astype(int)[:n]
    return [cv2.cvtColor(np.ascontiguousarray(base[:, xi : xi + w]), cv2.COLOR_GRAY2BGR) for xi in x]


def test_flow_fps_prefers_frames_where_the_image_moves():
    # still for 20 frames, then a fast pan for 10 frames, then still for 20: the middle keyframes
    # must come from the pan, not the static stretches
    speeds = [0] * 19 + [4] * 10 + [0] * 20
    video = _moving_texture(50, speeds)
    out = flow_fps(video, k=5).tolist()
    assert out[0] == 0 and out[-1] == 49 and len(out) == 5
    assert all(18 <= i <= 30 for i in out[1:-1]), out


def test_flow_fps_video_file_and_candidates(tmp_path):
    import cv2

    video = _moving_texture(30, [2] * 29)
    path = tmp_path / "v.avi"
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (128, 96))
    for f in video:
        wr.write(f)
    wr.release()
    from_file = flow_fps(path, k=4).tolist()
    assert len(from_file) == 4 and from_file[0] == 0 and from_file[-1] == 29
    assert flow_candidates(200, 1, 96)[-1] == 199
    assert len(flow_candidates(200, 1, 96)) == 96
    assert flow_candidates(0) == [] and FlowSampler().candidates(200) == flow_candidates(200)
    assert flow_fps(video, k=1).tolist() == [0]
    assert flow_fps(video[:3], k=8).tolist() == [0, 1, 2]
    assert flow_fps([], k=8).tolist() == []
    with pytest.raises(ValueError):
        flow_fps(video, k=-2)
    with pytest.raises(ValueError, match="cannot open"):
        flow_fps(tmp_path / "missing.mp4", k=4)


# ------------------------------------------------------------------ the protocol


def test_samplers_share_the_protocol():
    c2w = walk(90, 8)
    video = _moving_texture(90, [1] * 89)
    assert tuple(BUILTIN_SAMPLERS) == FRAME_SETS
    for name, s in BUILTIN_SAMPLERS.items():
        assert isinstance(s, FrameSampler) and s.name == name
        out = s(c2w, 8, frames=video)
        assert isinstance(out, list) and all(type(i) is int for i in out)
        assert out == sorted(set(out)) and out[0] == 0 and out[-1] == 89
        assert set(out) <= set(s.candidates(90))
    assert SE3FPSSampler()(c2w, 8) == se3_fps(c2w).tolist()
    assert SE3FPSSampler(alpha=0.2)(c2w, 8) == se3_fps(c2w, 8, 0.2).tolist()
    assert UniformSampler()(c2w, 8) == uniform_frames(90, 8).tolist()
    assert FlowSampler()(c2w, 8, frames=video) == flow_fps(video, 8).tolist()
    assert SE3FPSSampler().candidates(5) == UniformSampler().candidates(5) == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="poses"):
        SE3FPSSampler()(None, 8)
    with pytest.raises(ValueError, match="frames"):
        FlowSampler()(c2w, 8)


def test_flow_fps_reads_a_frame_folder(tmp_path):
    import cv2

    video = _moving_texture(20, [2] * 19)
    for i, f in enumerate(video):
        cv2.imwrite(str(tmp_path / f"frame_{i:04d}.png"), f)  # lossless: the same pixels as in memory
    assert flow_fps(tmp_path, k=5).tolist() == flow_fps(video, k=5).tolist()
    with pytest.raises(ValueError, match="holds 20 frames"):
        flow_fps(tmp_path, k=5, num_frames=30)


@pytest.mark.parametrize("numpy_path", [True, False])
def test_percentile_above_the_single_block_size(monkeypatch, numpy_path):
    # N = 2100: more than one default block on both paths (no N×N matrix is built)
    monkeypatch.setattr(percentile_mod, "_CPU_NUMPY", numpy_path)
    t = np.cumsum(np.random.default_rng(11).normal(size=(2100, 3)), 0)
    assert pairwise_distance_percentile(torch.tensor(t), 95.0) == np.percentile(pdist(t), 95.0)
