"""Captures written in the three layouts by writers independent of dyn3d's readers.

* PLYs with ``plyfile`` (not :mod:`dyn3d.io.ply`), in the INRIA property order;
* COLMAP ``sparse/0`` in COLMAP's documented binary and text formats, written here with ``struct``;
* ``cameras.json`` / ``cfg_args`` as the INRIA code writes them; ``transforms.json`` with nerfstudio's
  ``applied_transform`` and a ``dataparser_transforms.json``; a gsplat ``simple_trainer`` checkpoint.

The room's metric Gaussians are moved into a *capture frame* ``p_cap = k·Rc·p + tc`` (a non-metric
scale, a tilted up axis, an offset) before writing, so a reader that forgot the scale, the up
direction or a frame would not reproduce the native answers. The rooms are SH degree 0, so moving
their Gaussians is exact (no SH rotation).
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

#: metres per capture unit of the written captures (1 capture unit = 0.37 m)
METRES_PER_UNIT = 0.37
GL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass
class Splat:
    """Gaussians in one frame (stored activations; quats w, x, y, z)."""

    means: np.ndarray
    quats: np.ndarray
    log_scales: np.ndarray
    logit_opacities: np.ndarray
    sh: np.ndarray  # [N, K, 3]


def similarity(k: float, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    S = np.eye(4)
    S[:3, :3], S[:3, 3] = k * R, t
    return S


def capture_frame() -> np.ndarray:
    """The metric-world -> capture-units similarity of every written capture."""
    R = Rotation.from_rotvec(np.radians(35.0) * np.array([1.0, 2.0, 3.0]) / math.sqrt(14)).as_matrix()
    return similarity(1.0 / METRES_PER_UNIT, R, np.array([1.5, -2.0, 0.7]))


def move_splat(S: np.ndarray, g: Splat) -> Splat:
    s = float(np.cbrt(np.linalg.det(S[:3, :3])))
    R = S[:3, :3] / s
    q = g.quats / np.linalg.norm(g.quats, axis=1, keepdims=True)
    rq = (Rotation.from_matrix(R) * Rotation.from_quat(q[:, [1, 2, 3, 0]])).as_quat()[:, [3, 0, 1, 2]]
    return Splat(g.means @ S[:3, :3].T + S[:3, 3], rq, g.log_scales + math.log(s), g.logit_opacities, g.sh)


def move_poses(S: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    s = float(np.cbrt(np.linalg.det(S[:3, :3])))
    out = c2w.copy()
    out[:, :3, :3] = (S[:3, :3] / s) @ c2w[:, :3, :3]
    out[:, :3, 3] = c2w[:, :3, 3] @ S[:3, :3].T + S[:3, 3]
    return out


def room_world_splat(scene) -> Splat:
    """The room's Gaussians in its metric world (its splatfacto run holds them normalised)."""
    g = scene.load_gaussians()
    n2w = np.linalg.inv(g.world_to_normalized.double().numpy())
    ns = Splat(*(x.detach().double().numpy() for x in (g.means, g.quats, g.log_scales, g.logit_opacities, g.sh_coeffs)))
    return move_splat(n2w, ns)


def write_ply(path: Path, g: Splat, *, normals: bool = True) -> None:
    from plyfile import PlyData, PlyElement

    n, k = g.sh.shape[:2]
    cols = [("x", g.means[:, 0]), ("y", g.means[:, 1]), ("z", g.means[:, 2])]
    if normals:
        cols += [(c, np.zeros(n)) for c in ("nx", "ny", "nz")]
    cols += [(f"f_dc_{i}", g.sh[:, 0, i]) for i in range(3)]
    rest = g.sh[:, 1:, :].transpose(0, 2, 1).reshape(n, -1)
    cols += [(f"f_rest_{i}", rest[:, i]) for i in range(rest.shape[1])]
    cols += [("opacity", g.logit_opacities)] + [(f"scale_{i}", g.log_scales[:, i]) for i in range(3)]
    cols += [(f"rot_{i}", g.quats[:, i]) for i in range(4)]
    rec = np.empty(n, dtype=[(c, "f4") for c, _ in cols])
    for c, v in cols:
        rec[c] = v
    path.parent.mkdir(parents=True, exist_ok=True)
    PlyData([PlyElement.describe(rec, "vertex")], text=False).write(str(path))


# ---------------------------------------------------------------------------------------- INRIA
def write_inria(root: Path, g: Splat, c2w: np.ndarray, names: list[str], K: np.ndarray, w: int, h: int,
                *, sh_degree: int = 0, iteration: int = 7000) -> Path:
    write_ply(root / "point_cloud" / f"iteration_{iteration}" / "point_cloud.ply", g)
    cams = [{"id": i, "img_name": n, "width": w, "height": h, "position": c[:3, 3].tolist(),
             "rotation": c[:3, :3].tolist(), "fy": float(K[1, 1]), "fx": float(K[0, 0])}
            for i, (n, c) in enumerate(zip(names, c2w))]
    (root / "cameras.json").write_text(json.dumps(cams))
    (root / "cfg_args").write_text(f"Namespace(sh_degree={sh_degree}, source_path='/data/x', model_path='{root}', "
                                   "images='images', resolution=-1, white_background=False, data_device='cuda', eval=False)")
    return root


# ------------------------------------------------------------------------------------ nerfstudio
APPLIED = np.array([[0.0, 1, 0, 0], [1, 0, 0, 0], [0, 0, -1, 0]])  # ns-process-data's COLMAP axis swap


def write_nerfstudio(root: Path, g: Splat, c2w: np.ndarray, names: list[str], K: np.ndarray, w: int, h: int) -> Path:
    """Frames in ``applied_transform · capture``; dataparser capture -> ns; splat.ply in ns."""
    A = np.vstack([APPLIED, [0, 0, 0, 1]])
    frames = move_poses(A, c2w) @ GL
    R = Rotation.from_rotvec([0.1, -0.4, 0.2]).as_matrix()
    D = similarity(0.3, R, np.array([0.2, 0.1, -0.3]))  # capture -> ns
    root.mkdir(parents=True, exist_ok=True)
    (root / "transforms.json").write_text(json.dumps({
        "fl_x": float(K[0, 0]), "fl_y": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]), "w": w, "h": h,
        "camera_model": "PINHOLE", "applied_transform": APPLIED.tolist(),
        "frames": [{"file_path": f"images/{n}.png", "transform_matrix": f.tolist()} for n, f in zip(names, frames)]}))
    (root / "dataparser_transforms.json").write_text(json.dumps({"transform": (D[:3, :] / 0.3).tolist(), "scale": 0.3}))
    write_ply(root / "splat.ply", move_splat(D, g))
    return root


# --------------------------------------------------------------------------------------- COLMAP
def _qvec(R: np.ndarray) -> np.ndarray:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def write_colmap(sparse: Path, c2w: np.ndarray, names: list[str], K: np.ndarray, w: int, h: int,
                 points: np.ndarray, *, binary: bool = True) -> None:
    """COLMAP's documented format: one PINHOLE camera, the images (world-to-camera), the points."""
    sparse.mkdir(parents=True, exist_ok=True)
    fx, fy, cx, cy = (float(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
    w2c = [(c[:3, :3].T, -c[:3, :3].T @ c[:3, 3]) for c in c2w]
    if binary:
        (sparse / "cameras.bin").write_bytes(struct.pack("<QIiQQdddd", 1, 1, 1, w, h, fx, fy, cx, cy))
        buf = [struct.pack("<Q", len(names))]
        for i, (n, (R, t)) in enumerate(zip(names, w2c)):
            buf.append(struct.pack("<I4d3dI", i + 1, *_qvec(R), *t, 1) + n.encode() + b"\0")
            buf.append(struct.pack("<Q", 1) + struct.pack("<ddQ", 10.0, 20.0, 0))  # one 2-D point
        (sparse / "images.bin").write_bytes(b"".join(buf))
        buf = [struct.pack("<Q", len(points))]
        for j, p in enumerate(points):
            buf.append(struct.pack("<Q3d3Bd", j + 1, *p, 128, 128, 128, 0.5) + struct.pack("<Q", 2)
                       + struct.pack("<IIII", 1, 0, 2, 0))
        (sparse / "points3D.bin").write_bytes(b"".join(buf))
        return
    (sparse / "cameras.txt").write_text(f"# Camera list\n1 PINHOLE {w} {h} {fx!r} {fy!r} {cx!r} {cy!r}\n")
    lines = ["# Image list with two lines of data per image:"]
    for i, (n, (R, t)) in enumerate(zip(names, w2c)):
        lines.append(" ".join(str(v) for v in [i + 1, *(repr(float(v)) for v in _qvec(R)), *(repr(float(v)) for v in t), 1, n]))
        lines.append("")  # no 2-D points: an empty line, as COLMAP writes it
    (sparse / "images.txt").write_text("\n".join(lines) + "\n")
    (sparse / "points3D.txt").write_text("# 3D point list\n" + "".join(
        f"{j + 1} {float(p[0])!r} {float(p[1])!r} {float(p[2])!r} 128 128 128 0.5 1 0 2 0\n" for j, p in enumerate(points)))


def gsplat_normalization(c2w: np.ndarray, points: np.ndarray) -> np.ndarray:
    """gsplat ``simple_trainer``'s normalised frame (``normalize_world_space``), written here from
    gsplat's published steps and independently of dyn3d's reader: the mean camera up (−y) turned onto
    (0, −1, 0) by an axis-angle rotation; the median over cameras of the point of each optical axis
    closest to the origin moved to the origin; scaled by 1 / the median camera distance; then the
    points' principal axes (numpy ``eigh``, as gsplat; largest first, det +1) about their median; a
    half turn about x when the points' median height exceeds their mean."""
    up = (-c2w[:, :3, 1]).mean(0)
    up /= np.linalg.norm(up)
    target = np.array([0.0, -1.0, 0.0])
    axis = np.cross(up, target)
    R = Rotation.from_rotvec(axis / np.linalg.norm(axis) * math.acos(float(np.clip(up @ target, -1, 1)))).as_matrix()
    centres, fwd = c2w[:, :3, 3] @ R.T, (R @ c2w[:, :3, :3])[:, :, 2]
    focus = np.median([c - (c @ f) * f for c, f in zip(centres, fwd)], axis=0)
    k = 1.0 / np.median(np.linalg.norm(centres - focus, axis=1))
    T1 = similarity(k, R, -k * focus)
    p1 = points @ T1[:3, :3].T + T1[:3, 3]
    med = np.median(p1, axis=0)
    vals, vecs = np.linalg.eigh(np.cov((p1 - med).T))
    vecs = vecs[:, np.argsort(vals)[::-1]]
    if np.linalg.det(vecs) < 0:
        vecs[:, 0] = -vecs[:, 0]
    T2 = similarity(1.0, vecs.T, -vecs.T @ med)
    T = T2 @ T1
    z = (points @ T[:3, :3].T + T[:3, 3])[:, 2]
    return np.diag([1.0, -1.0, -1.0, 1.0]) @ T if np.median(z) > np.mean(z) else T


def write_gsplat(root: Path, g: Splat, c2w: np.ndarray, names: list[str], K: np.ndarray, w: int, h: int,
                 *, binary: bool = True, step: int = 6999) -> Path:
    """sparse/0 in the capture frame; the checkpoint's Gaussians in gsplat's normalised frame."""
    import torch

    rng = np.random.Generator(np.random.PCG64(5))
    pts = g.means[rng.choice(len(g.means), min(800, len(g.means)), replace=False)]
    write_colmap(root / "sparse" / "0", c2w, names, K, w, h, pts, binary=binary)
    gn = move_splat(gsplat_normalization(c2w, pts), g)
    splats = {"means": gn.means, "quats": gn.quats, "scales": gn.log_scales, "opacities": gn.logit_opacities,
              "sh0": gn.sh[:, :1], "shN": gn.sh[:, 1:]}
    (root / "ckpts").mkdir(parents=True, exist_ok=True)
    torch.save({"step": step, "splats": {k: torch.tensor(v, dtype=torch.float32) for k, v in splats.items()}},
               root / "ckpts" / f"ckpt_{step}_rank0.pt")
    return root


def write_room_captures(room_dir: Path, out: Path, *, layouts=("inria", "nerfstudio", "gsplat", "gsplat_text"),
                        names: dict[str, str] | None = None) -> dict[str, Path]:
    """The room of ``room_dir`` (a :func:`dyn3d.scenes.make_room` folder) as an INRIA, a nerfstudio and
    a gsplat capture (binary and text COLMAP), under ``out/<layout>/<name>`` (default name: the room's)."""
    from dyn3d.scenes import load_scene

    scene = load_scene(room_dir)
    C = capture_frame()
    g = move_splat(C, room_world_splat(scene))
    c2w = move_poses(C, scene.capture_c2w)
    cams = [f"frame_{i:05d}" for i in range(len(c2w))]
    K, w, h = scene.intrinsics.K, scene.intrinsics.width, scene.intrinsics.height
    folder = {k: out / k / (names or {}).get(k, room_dir.name) for k in layouts}
    writers = {
        "inria": lambda p: write_inria(p, g, c2w, cams, K, w, h),
        "nerfstudio": lambda p: write_nerfstudio(p, g, c2w, cams, K, w, h),
        "gsplat": lambda p: write_gsplat(p, g, c2w, cams, K, w, h),
        "gsplat_text": lambda p: write_gsplat(p, g, c2w, cams, K, w, h, binary=False),
    }
    return {k: writers[k](folder[k]) for k in layouts}


def garden_splat(path: Path, box: float = 2.0, max_points: int = 20_000) -> tuple[Splat, np.ndarray, np.ndarray, int, int]:
    """gsplat's test scene: points cropped to [-box, box]³ and attributes seeded as gsplat's tests do
    (random quats, scales in [1e-4, 0.02], opacities in [0, 1]); returns ``(splat, c2w, Ks, W, H)``."""
    d = np.load(path)
    means = d["means3d"].astype(np.float64)
    keep = np.all(np.abs(means) <= box, axis=1)
    means, colours = means[keep], d["colors"][keep]
    rng = np.random.Generator(np.random.PCG64(42))
    if len(means) > max_points:
        idx = np.sort(rng.choice(len(means), max_points, replace=False))
        means, colours = means[idx], colours[idx]
    n = len(means)
    quats = rng.normal(size=(n, 4))
    scales = rng.uniform(1e-4, 0.02, size=(n, 3))
    opac = np.clip(rng.uniform(0, 1, size=n), 1e-4, 1 - 1e-4)
    sh0 = ((colours / 255.0 - 0.5) / 0.28209479177387814)[:, None, :]
    g = Splat(means, quats, np.log(scales), np.log(opac / (1 - opac)), sh0)
    c2w = np.linalg.inv(d["viewmats"].astype(np.float64))
    return g, c2w, d["Ks"].astype(np.float64), int(d["width"]), int(d["height"])
