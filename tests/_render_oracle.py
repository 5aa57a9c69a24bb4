"""Float64 brute-force reference renderer for the rasterizer tests (spec §2-§10, written from the rule).

Independent of dyn3d.render: numpy float64, no tiles, no binning, one global depth sort per camera
and the sequential per-pixel compositing rule applied Gaussian by Gaussian to all pixels at once.
"""

from __future__ import annotations

import numpy as np

C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = [1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792,
      0.5462742152960396]
C3 = [-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
      -0.4570457994644658, 1.445305721320277, -0.5900435899266435]


def rotmat(q: np.ndarray) -> np.ndarray:
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


def sh_basis(d: np.ndarray, deg: int) -> np.ndarray:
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


def render_reference(means, quats, scales, opacities, colors, viewmat, K, width, height, *,
                     sh_degree=None, render_mode="RGB", rasterize_mode="classic", background=None,
                     alpha_max=0.999, alpha_min=1 / 255, t_min=1e-4, near=0.01, far=1e10, eps2d=0.3,
                     stats=None):
    """One camera. Returns (colors [H, W, X], alpha [H, W, 1]) in float64.

    ``stats`` (a dict) receives ``stopped``: the number of pixels that hit the T ≤ t_min stop.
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
