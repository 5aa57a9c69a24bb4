"""A gsplat ``simple_trainer`` capture: ``ckpts/ckpt_<step>_rank<r>.pt`` beside its COLMAP ``sparse/0``.

* The checkpoint is ``{"step": int, "splats": state_dict}`` with ``means [N, 3]``, ``quats [N, 4]``
  (w, x, y, z), ``scales [N, 3]`` (log), ``opacities [N]`` (logit), ``sh0 [N, 1, 3]``, ``shN [N, K-1, 3]``;
  it is read with ``torch.load(weights_only=True)`` (tensors only, no code). The largest step wins;
  the ranks of that step are concatenated (a distributed run splits the Gaussians across ranks).
* The cameras come from ``sparse/0`` (:mod:`~dyn3d.scenes.captures.colmap`). ``simple_trainer``
  trains in a normalised frame (``normalize_world_space``, on by default) that it does not save, so
  the reader rebuilds gsplat's published normalisation from the COLMAP cameras and points — a
  similarity from the cameras (mean up, median focus point, median distance) then the principal axes
  of the points, with and without the later "up side down" flip — and keeps the candidate under
  which the COLMAP points sit on the checkpoint's Gaussians (smallest median nearest-neighbour
  distance). ``cfg.yml`` (written by ``simple_trainer``), when present, gives ``sh_degree``,
  ``normalize_world_space`` and ``antialiased``.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from dyn3d.io.ply import GaussianPly
from dyn3d.scenes.captures.colmap import ColmapModel, read_colmap_model
from dyn3d.scenes.captures.raw import RawCapture, check_sh_degree, finite_or_raise, sorted_by_name
from dyn3d.scenes.captures.similarity import apply_to_points, rotation_between
from dyn3d.scenes.scannetpp.capture import CaptureIntrinsics
from dyn3d.scenes.scannetpp.files import SceneFormatError

__all__ = ["gsplat_input_files", "gsplat_normalizations", "is_gsplat", "latest_checkpoints", "read_gsplat", "sparse_dir"]

#: Largest median distance (as a fraction of the Gaussians' robust extent) from a COLMAP point to the
#: nearest Gaussian under the chosen normalisation; beyond it the checkpoint and sparse/0 disagree.
ALIGN_TOLERANCE = 0.05


def is_gsplat(root: Path) -> bool:
    """True when ``root`` has ``ckpts/ckpt_*.pt``."""
    return any((root / "ckpts").glob("ckpt_*.pt"))


def sparse_dir(root: Path) -> Path:
    """``sparse/0`` (or ``sparse`` when it holds the model directly)."""
    for cand in (root / "sparse" / "0", root / "sparse"):
        if any((cand / f"cameras{e}").is_file() for e in (".bin", ".txt")):
            return cand
    raise SceneFormatError(f"{root / 'sparse' / '0'}: no COLMAP model (cameras.bin/.txt); a gsplat "
                           "checkpoint needs the sparse/0 it was trained from")


def latest_checkpoints(root: Path) -> tuple[int, list[Path]]:
    """``(step, files)``: every rank's checkpoint of the largest step in ``root/ckpts``."""
    by_step: dict[int, list[Path]] = {}
    for p in (root / "ckpts").glob("ckpt_*.pt"):
        m = re.fullmatch(r"ckpt_(\d+)(?:_rank(\d+))?\.pt", p.name)
        if m:
            by_step.setdefault(int(m.group(1)), []).append(p)
    if not by_step:
        raise SceneFormatError(f"{root / 'ckpts'}: no ckpt_<step>[_rank<r>].pt")
    step = max(by_step)
    return step, sorted(by_step[step])


def gsplat_input_files(root: Path) -> list[Path]:
    """The files a gsplat capture is read from (those that exist), without reading them."""
    files: list[Path] = []
    try:
        sdir = sparse_dir(root)
        binary = (sdir / "cameras.bin").is_file() and (sdir / "images.bin").is_file()
        files += [p for n in ("cameras", "images", "points3D") if (p := sdir / f"{n}{'.bin' if binary else '.txt'}").is_file()]
    except SceneFormatError:
        pass
    try:
        files += latest_checkpoints(root)[1]
    except SceneFormatError:
        pass
    return files + ([root / "cfg.yml"] if (root / "cfg.yml").is_file() else [])


def _load_splats(files: list[Path]) -> GaussianPly:
    import torch

    parts: dict[str, list[np.ndarray]] = {}
    for f in files:
        try:
            ck = torch.load(f, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001 - torch raises many types for bad files
            raise SceneFormatError(f"{f}: cannot read checkpoint ({type(exc).__name__}: {exc})") from None
        splats = ck.get("splats") if isinstance(ck, dict) else None
        if not isinstance(splats, dict):
            raise SceneFormatError(f"{f}: no 'splats' state dict (a gsplat simple_trainer checkpoint)")
        if "sh0" not in splats and ("features" in splats or "colors" in splats):
            raise SceneFormatError(f"{f}: appearance-embedding checkpoints (features/colors) are not supported")
        for key in ("means", "quats", "scales", "opacities", "sh0"):
            if key not in splats:
                raise SceneFormatError(f"{f}: field 'splats.{key}' missing")
        for key, v in splats.items():
            parts.setdefault(key, []).append(finite_or_raise(v.detach().float().numpy(), f, f"splats.{key}"))
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    n = len(cat["means"])
    sh0 = cat["sh0"].reshape(n, 1, 3)
    shn = cat["shN"].reshape(n, -1, 3) if "shN" in cat else np.zeros((n, 0, 3), np.float32)
    k = 1 + shn.shape[1]
    if int(round(k ** 0.5)) ** 2 != k or k > 16:
        raise SceneFormatError(f"{files[0]}: field 'splats.shN' has {k - 1} bases per channel, not (d+1)²-1 for d in 0..3")
    return GaussianPly(cat["means"].reshape(n, 3), cat["quats"].reshape(n, 4), cat["scales"].reshape(n, 3),
                       cat["opacities"].reshape(n), np.concatenate([sh0, shn], 1))


def _cameras_similarity(c2w: np.ndarray) -> np.ndarray:
    """gsplat's published camera normalisation: the mean camera up rotated onto (0, −1, 0), the
    median of the optical axes' closest points to the origin moved to the origin, then scaled by
    the inverse median camera distance."""
    R, t = c2w[:, :3, :3], c2w[:, :3, 3]
    up = (R @ np.array([0.0, -1.0, 0.0])).mean(0)
    R_align = rotation_between(up / np.linalg.norm(up), np.array([0.0, -1.0, 0.0]))
    R = R_align @ R
    t = t @ R_align.T
    fwd = R[:, :, 2]
    nearest = t + np.sum(fwd * -t, axis=-1, keepdims=True) * fwd
    shift = -np.median(nearest, axis=0)
    S = np.eye(4)
    S[:3, :3], S[:3, 3] = R_align, shift
    S[:3, :] /= np.median(np.linalg.norm(t + shift, axis=-1))
    return S


def _principal_axes(points: np.ndarray) -> np.ndarray:
    centre = np.median(points, axis=0)
    vals, vecs = np.linalg.eigh(np.cov(points - centre, rowvar=False))
    vecs = vecs[:, vals.argsort()[::-1]]
    if np.linalg.det(vecs) < 0:
        vecs[:, 0] *= -1
    S = np.eye(4)
    S[:3, :3], S[:3, 3] = vecs.T, -vecs.T @ centre
    return S


def gsplat_normalizations(model: ColmapModel, c2w: np.ndarray) -> dict[str, np.ndarray]:
    """The candidate COLMAP-to-checkpoint similarities, by name: ``identity`` (normalisation off),
    ``cameras+pca`` and ``cameras+pca+flip`` (gsplat's later "up side down" fix)."""
    out = {"identity": np.eye(4)}
    T1 = _cameras_similarity(c2w)
    out["cameras"] = T1
    if len(model.points) >= 3:
        pts = apply_to_points(T1, model.points)
        T21 = _principal_axes(pts) @ T1
        out["cameras+pca"] = T21
        z = apply_to_points(T21, model.points)[:, 2]
        if np.median(z) > np.mean(z):
            out["cameras+pca+flip"] = np.diag([1.0, -1.0, -1.0, 1.0]) @ T21
    return out


def _read_cfg(root: Path) -> dict[str, Any]:
    from dyn3d.render.nerfstudio import load_config_yaml

    path = root / "cfg.yml"
    if not path.is_file():
        return {}
    try:
        return load_config_yaml(path)
    except ValueError as exc:
        raise SceneFormatError(str(exc)) from None


def read_gsplat(root: Path) -> RawCapture:
    """Read a gsplat ``simple_trainer`` capture (checkpoint + COLMAP model).

    Raises:
        SceneFormatError: no checkpoint or COLMAP model, malformed or non-finite tensors, a SH degree
            other than cfg.yml's, or no normalisation under which the COLMAP points meet the Gaussians.
    """
    from scipy.spatial import cKDTree

    sdir = sparse_dir(root)
    model = read_colmap_model(sdir)
    c2w, names = sorted_by_name(model.camera_to_world(), model.image_names)
    cam_ids = dict(zip(model.image_names, model.camera_ids))
    used = [cam_ids[n] for n in names]
    main = max(set(used), key=lambda c: (used.count(c), -c))
    cam = model.cameras[main]
    fx, fy, cx, cy = cam.pinhole
    intr = CaptureIntrinsics(fx, fy, cx, cy, cam.width, cam.height, cam.model, str(sdir))
    notes = [f"{sdir}: camera {main} ({cam.model}) used for all images"] if len(set(used)) > 1 else []
    if any(abs(d) > 0 for d in cam.distortion):
        notes.append(f"{sdir}: camera {main} has distortion {cam.distortion}; rendered as a pinhole")
    step, ckpts = latest_checkpoints(root)
    splats = _load_splats(ckpts)
    cfg = _read_cfg(root)
    declared = cfg.get("sh_degree")
    check_sh_degree(ckpts[0], splats.sh_degree, declared if isinstance(declared, int) else None, "cfg.yml (sh_degree)")
    cands = gsplat_normalizations(model, c2w)
    if cfg.get("normalize_world_space") is False:
        cands = {"identity": cands["identity"]}
    if len(model.points) == 0:
        raise SceneFormatError(f"{sdir}: points3D missing or empty: the checkpoint's normalisation cannot be recovered")
    means = splats.means.astype(np.float64)
    lo, hi = np.percentile(means, [2, 98], axis=0)
    extent = float(np.linalg.norm(hi - lo)) or 1.0
    tree = cKDTree(means)
    rng = np.random.Generator(np.random.PCG64(0))
    pts = model.points if len(model.points) <= 4000 else model.points[rng.choice(len(model.points), 4000, replace=False)]
    errs = {k: float(np.median(tree.query(apply_to_points(T, pts))[0])) / extent for k, T in cands.items()}
    best = min(errs, key=lambda k: (errs[k], k))
    if errs[best] > ALIGN_TOLERANCE:
        raise SceneFormatError(
            f"{ckpts[0]}: the checkpoint's Gaussians do not line up with {sdir} under any of gsplat's "
            f"normalisations (best {best}: median point distance {errs[best]:.3f} of the extent > {ALIGN_TOLERANCE})")
    notes.append(f"checkpoint step {step} ({len(ckpts)} rank file(s)); normalisation {best} "
                 f"(median point distance {errs[best]:.4f} of the extent)")
    mode = "antialiased" if cfg.get("antialiased") is True else "classic"
    bg = None
    files = gsplat_input_files(root)
    return RawCapture("gsplat", root, c2w, names, intr, splats, cands[best], mode, bg,
                      declared if isinstance(declared, int) else None, files, notes)

