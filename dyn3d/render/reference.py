"""Float64 brute-force reference twin of :func:`dyn3d.render.rasterization` (spec §2-§10).

The exactness reference the rasterizer is tested against, shipped with the library as gsplat ships
``gsplat.cuda._torch_impl``, so a user who changes a stage can check it the same way the tests do.
It is written from the rule, independently of the tiled renderer: numpy float64, no tiles, no
binning, no memory budget, one global depth sort per camera and the sequential per-pixel
compositing rule applied Gaussian by Gaussian to all pixels at once. It is slow (a Python loop over
Gaussians) and meant for scenes of a few hundred Gaussians at a few thousand pixels.

Shape contract of :func:`render_reference` (one camera; N Gaussians; numpy arrays or CPU tensors
without gradient, any float dtype, converted to float64):

* ``means`` ``[N, 3]`` world positions; ``quats`` ``[N, 4]`` **w, x, y, z** (unnormalised accepted);
  ``scales`` ``[N, 3]`` and ``opacities`` ``[N]`` **activated**;
* ``colors`` ``[N, K, 3]`` SH coefficients (K ≥ (sh_degree + 1)²) when ``sh_degree`` is set, else
  ``[N, X]`` plain features;
* ``viewmat`` ``[4, 4]`` world→camera (OpenCV axes); ``K`` ``[3, 3]`` pixel intrinsics;
* returns ``(colors [H, W, X'], alpha [H, W, 1])`` float64, X' as for ``rasterization`` with one
  camera (3 for RGB, 1 for D/ED, 4 for RGB+D/RGB+ED).

The keyword arguments carry :func:`~dyn3d.render.rasterization`'s defaults under the spec's short
names (``near`` = ``near_plane``, ``far`` = ``far_plane``, ``background`` = one camera's entry of
``backgrounds``). The SH basis constants are derived here from their closed forms;
``tests/test_render_oracle.py`` checks them bit for bit against :mod:`dyn3d.render.sh` and
:data:`dyn3d.spec.SH_C0`.

Example:
    >>> import numpy as np
    >>> from dyn3d.render.reference import render_reference
    >>> img, alpha = render_reference(
    ...     means=[[0.0, 0.0, 2.0]], quats=[[1.0, 0, 0, 0]], scales=[[0.2, 0.2, 0.2]],
    ...     opacities=[0.9], colors=[[1.0, 0.5, 0.0]], viewmat=np.eye(4),
    ...     K=[[8.0, 0, 4], [0, 8.0, 4], [0, 0, 1]], width=8, height=8)
    >>> img.shape, alpha.shape, img.dtype
    ((8, 8, 3), (8, 8, 1), dtype('float64'))
    >>> bool(alpha[4, 4, 0] > alpha[0, 0, 0])  # the Gaussian's centre lies at pixel (4, 4)
    True
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["render_reference", "rotmat", "sh_basis", "C0", "C1", "C2", "C3"]

# Real SH basis constants, degrees 0-3, from their closed forms (the products are ordered so the
# float64 values equal the tabulated ones in dyn3d.render.sh bit for bit).
_SQRT_PI = math.sqrt(math.pi)
C0: float = 1 / (2 * _SQRT_PI)
C1: float = math.sqrt(3) / (2 * _SQRT_PI)
C2: tuple[float, ...] = (
    math.sqrt(15) / (2 * _SQRT_PI),
    -math.sqrt(15) / (2 * _SQRT_PI),
    math.sqrt(5) / (4 * _SQRT_PI),
    -math.sqrt(15) / (2 * _SQRT_PI),
    math.sqrt(15) / (4 * _SQRT_PI),
)
C3: tuple[float, ...] = (
    -0.25 * math.sqrt(35 / (2 * math.pi)),
    0.5 * math.sqrt(105 / math.pi),
    -0.25 * math.sqrt(21 / (2 * math.pi)),
    0.25 * math.sqrt(7 / math.pi),
    -0.25 * math.sqrt(21 / (2 * math.pi)),
    0.25 * math.sqrt(105 / math.pi),
    -0.25 * math.sqrt(35 / (2 * math.pi)),
)


def rotmat(q: np.ndarray) -> np.ndarray:
    """``[N, 4]`` w, x, y, z quaternions (normalised here) → ``[N, 3, 3]`` rotation matrices.

    Example:
        >>> rotmat(np.array([[2.0, 0, 0, 0]]))[0].tolist()
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    """
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


def sh_basis(d: np.ndarray, deg: int) -> np.ndarray:
    """Real SH basis of ``[N, 3]`` unit directions up to degree ``deg`` (0..3) → ``[N, (deg + 1)²]``.

    Example:
        >>> sh_basis(np.array([[0.0, 0.0, 1.0]]), 1).round(4).tolist()
        [[0.2821, -0.0, 0.4886, -0.0]]
    """
    x, y, z = d.T
    b = [np.full_like(x, C0)]
    if deg >= 1:
        b += [-C1 * y, C1 * z, -C1 * x]
    if deg >= 2:
        b += [C2[0] * x * y, C2[1] * y * z, C2[2] * (2 * z * z - x * x - y * y), C2[3] * x * z,
              C2[4] * (x * x - y * y)]
    if deg >= 3:
        b += [C3[0] * y * (3 * x * x - y * y), C3[1] * x * y * z,
              C3[2] * y * (4 * z * z - x * x - y * y), C3[3] * z * (2 * z * z - 3 * x * x - 3 * y * y),
              C3[4] * x * (4 * z * z - x * x - y * y), C3[5] * z * (x * x - y * y),
              C3[6] * x * (x * x - 3 * y * y)]
    return np.stack(b, -1)


def render_reference(
    means: ArrayLike,
    quats: ArrayLike,
    scales: ArrayLike,
    opacities: ArrayLike,
    colors: ArrayLike,
    viewmat: ArrayLike,
    K: ArrayLike,
    width: int,
    height: int,
    *,
    sh_degree: int | None = None,
    render_mode: str = "RGB",
    rasterize_mode: str = "classic",
    background: ArrayLike | None = None,
    alpha_max: float = 0.999,
    alpha_min: float = 1 / 255,
    t_min: float = 1e-4,
    near: float = 0.01,
    far: float = 1e10,
    eps2d: float = 0.3,
    stats: dict[str, Any] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Render one camera by the sequential rule; returns ``(colors [H, W, X], alpha [H, W, 1])``.

    Shapes and modes are those of the module docstring. ``stats`` (a dict) receives ``stopped``
    (added to any value already there): the number of pixels that hit the T ≤ ``t_min`` stop.
    """
    means, quats, scales = (np.asarray(a, np.float64) for a in (means, quats, scales))
    opac = np.asarray(opacities, np.float64)
    colors = np.asarray(colors, np.float64)
    viewmat, K = np.asarray(viewmat, np.float64), np.asarray(K, np.float64)
    R = rotmat(quats)
    cov = R @ np.einsum("ni,nji->nij", scales ** 2, R)  # R diag(s²) Rᵀ
    Rw, t = viewmat[:3, :3], viewmat[:3, 3]
    pc = means @ Rw.T + t
    covc = Rw @ cov @ Rw.T
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    x, y, z = pc.T
    tfx, tfy = 0.5 * width / fx, 0.5 * height / fy
    xc = z * np.clip(x / z, -(cx / fx + 0.3 * tfx), (width - cx) / fx + 0.3 * tfx)
    yc = z * np.clip(y / z, -(cy / fy + 0.3 * tfy), (height - cy) / fy + 0.3 * tfy)
    J = np.zeros((len(z), 2, 3))
    J[:, 0, 0], J[:, 0, 2] = fx / z, -fx * xc / z ** 2
    J[:, 1, 1], J[:, 1, 2] = fy / z, -fy * yc / z ** 2
    s2 = J @ covc @ J.transpose(0, 2, 1)
    det0 = s2[:, 0, 0] * s2[:, 1, 1] - s2[:, 0, 1] * s2[:, 1, 0]
    s2 = s2 + eps2d * np.eye(2)
    det = s2[:, 0, 0] * s2[:, 1, 1] - s2[:, 0, 1] * s2[:, 1, 0]
    o = opac.copy()
    if rasterize_mode == "antialiased":
        o = o * np.sqrt(np.clip(det0 / np.maximum(det, 1e-10), 0, None))
    detc = np.maximum(det, 1e-10)
    a, b, c = s2[:, 1, 1] / detc, -s2[:, 0, 1] / detc, s2[:, 0, 0] / detc
    u, v = fx * x / z + cx, fy * y / z + cy
    if sh_degree is None:
        feat = colors
    else:
        campos = -Rw.T @ t
        d = means - campos
        d = d / np.linalg.norm(d, axis=-1, keepdims=True)
        k = (sh_degree + 1) ** 2
        feat = np.maximum(np.einsum("nk,nkc->nc", sh_basis(d, sh_degree), colors[:, :k]) + 0.5, 0)
    depth_ch = render_mode in ("D", "ED", "RGB+D", "RGB+ED")
    if render_mode in ("D", "ED"):
        feat = z[:, None]
    elif depth_ch:
        feat = np.concatenate([feat, z[:, None]], 1)
    valid = (z > near) & (z < far) & (det > 0)
    order = [i for i in np.argsort(z, kind="stable") if valid[i]]
    jj, ii = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    T = np.ones((height, width))
    out = np.zeros((height, width, feat.shape[1]))
    alive = np.ones((height, width), bool)
    for g in order:
        dx, dy = u[g] - jj, v[g] - ii
        sigma = 0.5 * (a[g] * dx * dx + c[g] * dy * dy) + b[g] * dx * dy
        alpha = np.minimum(alpha_max, o[g] * np.exp(-sigma))
        use = alive & (sigma >= 0) & (alpha >= alpha_min)
        t_next = T * (1 - alpha)
        stop = use & (t_next <= t_min)
        alive &= ~stop
        add = use & ~stop
        out += np.where(add[..., None], feat[g] * (alpha * T)[..., None], 0)
        T = np.where(add, t_next, T)
    if stats is not None:
        stats["stopped"] = stats.get("stopped", 0) + int((~alive).sum())
    if background is not None:
        bg = np.asarray(background, np.float64)
        if depth_ch and render_mode not in ("D", "ED"):
            bg = np.concatenate([bg, [0.0]])
        if render_mode not in ("D", "ED"):
            out = out + T[..., None] * bg
    alpha_img = 1 - T
    if render_mode in ("ED", "RGB+ED"):
        out[..., -1] = out[..., -1] / np.maximum(alpha_img, 1e-10)
    return out, alpha_img[..., None]
