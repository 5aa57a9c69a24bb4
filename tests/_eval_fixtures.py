"""A hand-made Dyn-3D benchmark in the on-disk format of benchmark.md §9 (for evaluation tests).

Three videos of one synthetic room (random coloured dots on the walls, rendered with OpenCV by
projecting them through known OpenCV-axis camera poses): ``rotation`` (270° yaw in place),
``translation`` (2 m straight, towards the front-right) and ``smooth`` (translation plus yaw).
Each gets 8 SE(3)-FPS-like keyframes plus a different uniform and flow set; per-video metadata;
questions of types B1, B2, B3, B7, B17, B18 with gold letters cycling A–D.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

W, H, FX = 320, 240, 200.0
K = np.array([[FX, 0, W / 2], [0, FX, H / 2], [0, 0, 1]])
NUM_FRAMES = 30
HALF = np.array([5.0, 1.6, 5.0])  # room half-extents (m); OpenCV world axes, y down
_PALETTE = np.random.default_rng(0).integers(20, 256, (4096, 3)).astype(np.float64)


def _texture(p: np.ndarray, face: np.ndarray) -> np.ndarray:
    """Procedural wall texture: random colour cells at two scales (rich in corners and blobs)."""
    out = np.zeros(p.shape[:-1] + (3,))
    for cell, weight in ((0.35, 0.6), (0.09, 0.4)):
        q = np.floor(p / cell).astype(np.int64)
        h = (q[..., 0] * 73856093) ^ (q[..., 1] * 19349663) ^ (q[..., 2] * 83492791) ^ (face * 2654435761)
        out += weight * _PALETTE[np.abs(h) % len(_PALETTE)]
    return out


def render(c2w: np.ndarray) -> np.ndarray:
    """Ray-cast the textured box room from camera-to-world pose ``c2w`` [4, 4] -> BGR uint8."""
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    d_cam = np.stack([(u - W / 2) / FX, (v - H / 2) / FX, np.ones_like(u)], -1)
    d = d_cam @ c2w[:3, :3].T
    o = c2w[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axes = (np.sign(d) * HALF - o) / d
    t_axes[~np.isfinite(t_axes) | (t_axes <= 0)] = np.inf
    face = np.argmin(t_axes, -1)
    t = np.take_along_axis(t_axes, face[..., None], -1)
    hit = o + t * d
    sign = np.take_along_axis(np.sign(d), face[..., None], -1)[..., 0] > 0
    img = _texture(hit, face + 3 * sign)
    return np.clip(img, 0, 255).astype(np.uint8)


def _yaw(deg: float) -> np.ndarray:
    a = math.radians(deg)
    # rotation about the camera y axis (down): positive yaw turns the view to the right
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def _poses(kind: str) -> list[np.ndarray]:
    out = []
    for i in range(NUM_FRAMES):
        s = i / (NUM_FRAMES - 1)
        T = np.eye(4)
        if kind == "rotation":
            T[:3, :3] = _yaw(270 * s)
        elif kind == "translation":
            T[:3, 3] = np.array([0.6, 0.0, 0.8]) * 2.0 * s
        else:  # smooth: straight-ish path and a 60 degree yaw
            T[:3, :3] = _yaw(60 * s)
            T[:3, 3] = np.array([1.0, 0.0, 0.3]) * 2.0 * s
        out.append(T)
    return out


MOTION = {"rotation": "pure rotation", "translation": "pure translation", "smooth": "translation plus rotation"}
SHAPE = {"rotation": "in place", "translation": "straight", "smooth": "straight"}
# option texts in the builder's format (dyn3d.bench.questions.bins)
ROT_BINS = ("less than 15 degrees", "15 degrees to under 360 degrees", "360 degrees to under 600 degrees",
            "600 degrees or more")
ROT_BIN = {"rotation": ROT_BINS[1], "translation": ROT_BINS[0], "smooth": ROT_BINS[1]}
DIST_BINS = ("less than 0.5 m", "0.5 m to under 1.5 m", "1.5 m to under 3 m", "3 m or more")
DIRECTION = {"translation": "Front-Right", "smooth": "Right"}


def _mcq(stem: str, correct: str, others: list[str], ordinal: int) -> tuple[str, list[str], str]:
    pos = ordinal % 4
    opts = list(others)
    opts.insert(pos, correct)
    letters = "ABCD"
    text = stem + "\n" + "\n".join(f"{letters[i]}. {o}" for i, o in enumerate(opts))
    return text, [f"{letters[i]}. {o}" for i, o in enumerate(opts)], letters[pos]


def make_benchmark(root: str | Path, scene: str = "scene0") -> Path:
    """Write ``questions.jsonl``, ``frames/`` and ``metadata/`` under ``root``; returns ``root``."""
    import cv2

    root = Path(root)
    rows = []
    ordinal = 0
    keyframes = [int(round(i * (NUM_FRAMES - 1) / 7)) for i in range(8)]
    uniform = [int(i * (NUM_FRAMES - 1) / 7 + 0.5) for i in range(8)]
    flow = sorted({min(NUM_FRAMES - 1, k + 1) for k in keyframes[:-1]} | {0})[:8]
    for traj in ("rotation", "translation", "smooth"):
        poses = _poses(traj)
        folder = root / "frames" / scene / f"video_{traj}"
        folder.mkdir(parents=True, exist_ok=True)
        for i in sorted(set(keyframes) | set(uniform) | set(flow)):
            cv2.imwrite(str(folder / f"frame_{i:04d}.jpg"), render(poses[i]))
        disp = poses[-1][:3, 3] - poses[0][:3, 3]
        centers = np.array([poses[k][:3, 3] for k in keyframes])
        dd = float(np.linalg.norm(np.diff(centers, axis=0), axis=1).mean())
        bucket = min((0.1, 0.5, 1.0, 2.0, 5.0), key=lambda b: abs(math.log(max(dd, 1e-6) / b)))
        meta = {
            "scene_id": scene,
            "trajectory_name": traj,
            "trajectory_type": traj,
            "num_frames": NUM_FRAMES,
            "fps": 10.0,
            "duration_s": NUM_FRAMES / 10.0,
            "width": W,
            "height": H,
            "intrinsics": {"fx": FX, "fy": FX, "cx": W / 2, "cy": H / 2},
            "camera_motion": {
                "displacement_distance": float(np.linalg.norm(disp)),
                "displacement_vector": disp.tolist(),
            },
            "keyframes": {"sampler": "se3fps", "k": 8, "indices": keyframes, "delta_d_m": dd,
                          "delta_d_bucket": bucket},
        }
        (root / "metadata" / scene).mkdir(parents=True, exist_ok=True)
        (root / "metadata" / scene / f"video_{traj}.meta.json").write_text(json.dumps(meta))
        dist = float(np.linalg.norm(disp))
        dist_bin = DIST_BINS[int(np.searchsorted([0.5, 1.5, 3.0], dist, side="right"))]
        items = [
            ("B17", "trajectory", "How did the camera move?", MOTION[traj],
             [m for m in (*MOTION.values(), "nearly static") if m != MOTION[traj]]),
            ("B18", "trajectory", "What is the shape of the camera trajectory?", SHAPE[traj],
             [s for s in ("in place", "straight", "closed loop", "curved") if s != SHAPE[traj]]),
            ("B3", "kinematic", "How much did the camera rotate in total?", ROT_BIN[traj],
             [b for b in ROT_BINS if b != ROT_BIN[traj]]),
            ("B1", "kinematic", "How far is the final camera position from the initial one?", dist_bin,
             [b for b in DIST_BINS if b != dist_bin]),
            ("B7", "spatial", "Where is the red chair relative to the camera at the first frame?",
             "Front-Left", ["Front-Right", "Rear-Left", "Rear-Right"]),
        ]
        if traj in DIRECTION:
            d = DIRECTION[traj]
            others = [x for x in ("Front", "Front-Right", "Right", "Rear-Right", "Rear", "Left") if x != d][:3]
            items.append(("B2", "kinematic", "In which direction did the camera move?", d, others))
        for type_id, dim, stem, correct, others in items:
            text, options, gold = _mcq(stem, correct, others, ordinal)
            rows.append({
                "id": f"{scene}_{traj}_{type_id}",
                "scene_id": scene,
                "trajectory_name": traj,
                "type_name": type_id,
                "type_id": type_id,
                "dimension": dim,
                "question": text,
                "options": options,
                "correct_answer": gold,
                "answer_text": correct,
                "is_trap": False,
                "keyframe_indices": keyframes,
                "sampler": "se3fps",
                "frame_sets": {"se3fps": keyframes, "uniform": uniform, "flow": flow},
                "delta_d_m": dd,
                "delta_d_bucket": bucket,
            })
            ordinal += 1
    with (root / "questions.jsonl").open("w") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")
    return root


def synthetic_rows(n: int, seed: int = 0) -> list[dict]:
    """``n`` frame-less question rows (types, dimensions, buckets, trajectories cycling)."""
    rng = np.random.default_rng(seed)
    rows = []
    types = [f"B{i}" for i in range(1, 20)]
    for i in range(n):
        t = types[i % len(types)]
        opts = [f"option {j} of {i}" for j in range(4)]
        gold = "ABCD"[int(rng.integers(0, 4))]
        rows.append({
            "id": f"q{i:05d}",
            "scene_id": f"s{i % 7}",
            "trajectory_name": ("fast", "smooth", "slow", "rotation", "translation")[i % 5],
            "type_name": t,
            "question": "Q?\n" + "\n".join(f"{'ABCD'[j]}. {o}" for j, o in enumerate(opts)),
            "correct_answer": gold,
            "delta_d_bucket": (0.1, 0.5, 1.0, 2.0, 5.0)[i % 5],
        })
    return rows


def write_rows(root: str | Path, rows: list[dict]) -> Path:
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    with (root / "questions.jsonl").open("w") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")
    return root


_CACHE: dict[str, Path] = {}


def cached_benchmark(tmp_path_factory) -> Path:
    """Build the hand-made benchmark once per test session."""
    if "bench" not in _CACHE:
        _CACHE["bench"] = make_benchmark(tmp_path_factory.mktemp("eval_bench"))
    return _CACHE["bench"]


class SlowRandom:
    """A seeded random baseline that sleeps per batch (for kill-and-resume tests)."""

    def __init__(self, delay: float = 0.05, seed: int = 0) -> None:
        from dyn3d.eval.baselines import RandomBaseline

        self.inner = RandomBaseline(seed=seed)
        self.delay = float(delay)

    def answer(self, queries):
        import time

        time.sleep(self.delay)
        return self.inner.answer(queries)
