"""Classical monocular visual odometry on keyframes (OpenCV): the engine of the geometry baseline.

For each consecutive keyframe pair: SIFT features, ratio-test matches, then two models —

* **rotation only**: the rotation that best maps the bearing vectors of the frame-i points onto
  those of frame i+1 (Kabsch on RANSAC homography inliers); its median reprojection error in pixels
  measures the parallax a pure rotation cannot explain;
* **general motion**: the essential matrix (RANSAC) and ``cv2.recoverPose`` → rotation and unit
  translation direction.

A pair counts as translating when the rotation-only model leaves clearly more median residual than
the essential matrix (``ratio`` times its Sampson residual, and at least ``parallax_px``). Chaining
the pairs (unit step length for a translating pair, since monocular scale is unknown) gives the
accumulated rotation, the displacement direction in the first keyframe's camera frame (OpenCV
axes, D8) and a polyline for the trajectory shape. :class:`~dyn3d.eval.baselines.geometry.GeometryBaseline`
turns these into answers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dyn3d.spec import DIRECTIONS_8, MIN_ROTATION_DEG, SECTOR_WIDTH_DEG

__all__ = [
    "PairMotion",
    "VOResult",
    "default_intrinsics",
    "relative_motion",
    "monocular_vo",
    "sector_8",
    "SECTORS_8",
]

SIFT_CONTRAST = 0.005
MIN_MATCHES = 8
MIN_INLIERS = 12
FLOW_FRACTION = 0.03
#: The D7 sectors of :data:`dyn3d.spec.DIRECTIONS_8`, lower-cased: option texts are matched on them.
SECTORS_8: tuple[str, ...] = tuple(name.lower() for name in DIRECTIONS_8)


@dataclass(frozen=True)
class PairMotion:
    """Motion between two keyframes: ``R`` [3, 3] and unit ``t`` [3] with ``x_j = R x_i + t``
    (camera i to camera j coordinates); ``translating`` from the parallax test."""

    R: np.ndarray
    t: np.ndarray
    translating: bool
    parallax_px: float
    matches: int
    valid: bool = True


@dataclass
class VOResult:
    """Chained monocular VO over the keyframes.

    Attributes:
        pairs: one :class:`PairMotion` per consecutive keyframe pair.
        rotation_deg: accumulated rotation (sum of the pair geodesic angles), degrees.
        centers: [K, 3] camera centres in the first keyframe's frame, unit step per translating pair.
        translating_fraction: fraction of valid pairs that translate.
        valid_pairs: number of pairs with enough matches.
    """

    pairs: list[PairMotion] = field(default_factory=list)
    rotation_deg: float = 0.0
    centers: np.ndarray = field(default_factory=lambda: np.zeros((1, 3)))
    translating_fraction: float = 0.0
    valid_pairs: int = 0

    @property
    def translates(self) -> bool:
        return self.valid_pairs > 0 and self.translating_fraction >= 0.5

    @property
    def rotates(self) -> bool:
        return self.rotation_deg >= MIN_ROTATION_DEG

    @property
    def path_length(self) -> float:
        return float(np.linalg.norm(np.diff(self.centers, axis=0), axis=1).sum())

    @property
    def displacement(self) -> np.ndarray:
        return self.centers[-1] - self.centers[0]


def default_intrinsics(width: int, height: int, hfov_deg: float = 60.0) -> np.ndarray:
    """Pinhole K [3, 3] for an assumed horizontal field of view (used without metadata).

    Example:
        >>> float(default_intrinsics(640, 480)[0, 2])
        320.0
    """
    f = 0.5 * width / math.tan(math.radians(hfov_deg) / 2)
    return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]], dtype=np.float64)


def _rotation_angle_deg(R: np.ndarray) -> float:
    c = (np.trace(R) - 1.0) / 2.0
    s = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    return float(np.degrees(math.atan2(s, c)))


def _kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """R minimising sum ||b - R a||^2 for unit vectors a, b [N, 3]."""
    u, _, vt = np.linalg.svd(b.T @ a)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def relative_motion(
    img0: np.ndarray,
    img1: np.ndarray,
    K: np.ndarray,
    *,
    parallax_px: float | None = None,
    ratio: float = 3.0,
    min_matches: int = MIN_MATCHES,
    min_inliers: int = MIN_INLIERS,
) -> PairMotion:
    """Relative camera motion between two grayscale or BGR images.

    Args:
        img0, img1: images [H, W] or [H, W, 3] (uint8).
        K: intrinsics [3, 3].
        parallax_px: residual of the rotation-only model below which the pair never counts as
            translating; ``None`` = 0.2 % of the image diagonal (0.8 px at 320×240).
        ratio: the pair translates when the rotation-only residual exceeds ``ratio`` times the
            essential-matrix (Sampson) residual, and ``parallax_px``.
        min_matches: below this many ratio-test matches the pair is marked invalid.
        min_inliers: the pair is also invalid when neither model has this many inliers.
    """
    return _relative_from_features(
        _features(img0), _features(img1), K, img0.shape[:2], parallax_px, ratio, min_matches, min_inliers
    )


def _features(img: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """SIFT keypoint positions [N, 2] and descriptors [N, 128] of an image."""
    import cv2

    g = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    # A low contrast threshold (OpenCV's default is 0.04) keeps enough keypoints on the smooth,
    # low-texture surfaces of splat renders; the ratio test and RANSAC reject the weak ones.
    kp, desc = cv2.SIFT_create(nfeatures=1000, contrastThreshold=SIFT_CONTRAST).detectAndCompute(g, None)
    return np.float64([k.pt for k in kp]).reshape(-1, 2), desc


def _relative_from_features(
    f0: tuple[np.ndarray, np.ndarray | None],
    f1: tuple[np.ndarray, np.ndarray | None],
    K: np.ndarray,
    shape: tuple[int, int],
    parallax_px: float | None,
    ratio: float,
    min_matches: int,
    min_inliers: int = 12,
) -> PairMotion:
    import cv2

    h, w = shape
    thr = parallax_px if parallax_px is not None else 0.002 * math.hypot(w, h)
    invalid = PairMotion(np.eye(3), np.zeros(3), False, 0.0, 0, valid=False)
    cv2.setRNGSeed(0)  # RANSAC sampling: same frames, same answer
    (k0, d0), (k1, d1) = f0, f1
    if d0 is None or d1 is None or len(k0) < 2 or len(k1) < 2:
        return invalid
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(d0, d1, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < 0.75 * m[1].distance]
    if len(good) < min_matches:
        return invalid
    p0 = k0[[m.queryIdx for m in good]]
    p1 = k1[[m.trainIdx for m in good]]
    Kinv = np.linalg.inv(K)

    def bearings(p: np.ndarray) -> np.ndarray:
        v = np.c_[p, np.ones(len(p))] @ Kinv.T
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    b0, b1 = bearings(p0), bearings(p1)
    tau = max(2.0, 0.005 * math.hypot(w, h))  # inlier threshold, pixels
    R_rot, rot_err = _rotation_ransac(b0, b1, p1, K, tau)
    rot_inl = rot_err < tau
    # MAGSAC++ is markedly more accurate than plain RANSAC on short baselines (about 0.1 vs
    # 1-2 degrees of rotation error on the test renders).
    method = getattr(cv2, "USAC_MAGSAC", cv2.RANSAC)
    E, emask = cv2.findEssentialMat(p0, p1, K, method=method, prob=0.9999, threshold=1.0)
    if E is None or E.shape[0] < 3:
        if rot_inl.sum() < min_inliers:
            return invalid
        return PairMotion(R_rot, np.zeros(3), False, float(np.median(rot_err[rot_inl])), len(good))
    E = E[:3]  # several stacked solutions are possible; take the best-scored one
    e_err = _sampson_px(E, b0, b1, float(K[0, 0]))
    e_inl = e_err < tau
    if max(rot_inl.sum(), e_inl.sum()) < min_inliers:
        return invalid  # too few consistent matches for either model: no evidence either way
    # Model selection (GRIC-like: prefer the 3-DOF rotation when it explains the data about as well
    # as the 5-DOF essential matrix). On the points the essential matrix explains, a translating
    # camera leaves parallax that no rotation removes.
    on_e = e_inl if e_inl.any() else np.ones(len(p0), bool)
    residual = float(np.median(rot_err[on_e]))
    # The residual must also be a visible fraction of the image motion: small calibration errors
    # (principal point, rendering) leave a residual that grows with the rotation angle.
    flow = float(np.median(np.linalg.norm(p1[on_e] - p0[on_e], axis=1)))
    bar = max(thr, ratio * float(np.median(e_err[on_e])), FLOW_FRACTION * flow)
    translating = bool(rot_inl.sum() < 0.7 * e_inl.sum() and residual > bar)
    if not translating:
        return PairMotion(R_rot, np.zeros(3), False, residual, len(good))
    _, R, t, _ = cv2.recoverPose(E, p0, p1, K, mask=emask)
    t = t.ravel() / (np.linalg.norm(t) + 1e-12)
    return PairMotion(R, t, True, residual, len(good))


def _rotation_ransac(
    b0: np.ndarray, b1: np.ndarray, p1: np.ndarray, K: np.ndarray, tau: float, iters: int = 200
) -> tuple[np.ndarray, np.ndarray]:
    """Rotation-only model by 2-point RANSAC on bearings [N, 3], refined by Kabsch on its inliers.

    Returns the rotation [3, 3] and the reprojection error [N] (pixels) of every match.
    """
    def errors(R: np.ndarray) -> np.ndarray:
        q = (b0 @ R.T) @ K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = q[:, :2] / q[:, 2:3]
        err = np.linalg.norm(uv - p1, axis=1)
        err[~np.isfinite(err) | (q[:, 2] <= 0)] = np.inf
        return err

    rng = np.random.default_rng(0)  # deterministic: same frames, same answer
    n = len(b0)
    best_R, best_count = np.eye(3), -1
    for _ in range(iters if n > 2 else 1):
        idx = rng.choice(n, size=min(2, n), replace=False)
        R = _kabsch(b0[idx], b1[idx])
        count = int((errors(R) < tau).sum())
        if count > best_count:
            best_R, best_count = R, count
    inl = errors(best_R) < tau
    if inl.sum() >= 3:
        best_R = _kabsch(b0[inl], b1[inl])
    return best_R, errors(best_R)


def _sampson_px(E: np.ndarray, b0: np.ndarray, b1: np.ndarray, focal: float) -> np.ndarray:
    """Sampson distance [N] of normalised correspondences under E, scaled to pixels."""
    x0 = b0 / b0[:, 2:3]
    x1 = b1 / b1[:, 2:3]
    Ex0 = x0 @ E.T
    Etx1 = x1 @ E
    num = np.einsum("ij,ij->i", x1, Ex0) ** 2
    den = Ex0[:, 0] ** 2 + Ex0[:, 1] ** 2 + Etx1[:, 0] ** 2 + Etx1[:, 1] ** 2 + 1e-18
    return np.sqrt(num / den) * focal


def monocular_vo(frames: Sequence[str | Path | np.ndarray], K: np.ndarray | None = None) -> VOResult:
    """Chain :func:`relative_motion` over consecutive frames.

    Args:
        frames: image paths or arrays, temporal order.
        K: intrinsics [3, 3]; ``None`` = :func:`default_intrinsics` of the first frame.
    """
    import cv2

    imgs = []
    for f in frames:
        img = f if isinstance(f, np.ndarray) else cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise ValueError(f"monocular_vo: cannot read frame {f}")
        imgs.append(img)
    res = VOResult()
    if len(imgs) < 2:
        return res
    if K is None:
        K = default_intrinsics(imgs[0].shape[1], imgs[0].shape[0])
    R_w = np.eye(3)  # camera i -> first camera
    c = np.zeros(3)
    centers = [c.copy()]
    feats = [_features(img) for img in imgs]  # each frame's features serve two pairs
    for a, b in zip(feats[:-1], feats[1:]):
        pm = _relative_from_features(a, b, K, imgs[0].shape[:2], None, 3.0, MIN_MATCHES, MIN_INLIERS)
        res.pairs.append(pm)
        if pm.valid:
            res.rotation_deg += _rotation_angle_deg(pm.R)
            if pm.translating:
                c = c + R_w @ (-pm.R.T @ pm.t)
            R_w = R_w @ pm.R.T
        centers.append(c.copy())
    valid = [p for p in res.pairs if p.valid]
    res.valid_pairs = len(valid)
    res.translating_fraction = sum(p.translating for p in valid) / len(valid) if valid else 0.0
    res.centers = np.array(centers)
    return res


def sector_8(vec: np.ndarray) -> int:
    """D7 sector index of a camera-frame vector (x right, z forward; y ignored).

    Example:
        >>> SECTORS_8[sector_8(np.array([1.0, 0.0, 1.0]))]
        'front-right'
    """
    phi = math.degrees(math.atan2(float(vec[0]), float(vec[2])))
    return int(math.floor((phi + SECTOR_WIDTH_DEG / 2) / SECTOR_WIDTH_DEG)) % len(SECTORS_8)
