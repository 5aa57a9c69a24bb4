"""The Gaussians of an embedded room: surface samples written in nerfstudio's normalised frame."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from dyn3d.scenes.synthetic.textures import object_colour, plane_colour
from dyn3d.spec import SH_C0

if TYPE_CHECKING:  # pragma: no cover
    from dyn3d.render import GaussianScene
    from dyn3d.scenes.synthetic.room import Room

__all__ = [
    "NORMAL_SIGMA_M",
    "SIGMA_FACTOR",
    "nerfstudio_normalisation",
    "room_gaussians",
    "surface_gaussians",
]

#: Tangential σ of a surface Gaussian relative to the sampling spacing (normal σ: NORMAL_SIGMA_M).
#: 0.7 closes the gaps of the jittered grid (alpha ≈ 1 on surfaces) without smearing the texture.
SIGMA_FACTOR = 0.7
NORMAL_SIGMA_M = 0.004


def _tangent_frames(normals: np.ndarray) -> np.ndarray:
    """Rotation matrices [N, 3, 3] with columns (t1, t2, n), det +1."""
    helper = np.where(np.abs(normals[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    t1 = np.cross(helper, normals)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(normals, t1)
    return np.stack([t1, t2, normals], axis=2)


def _matrix_to_wxyz(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    xyzw = Rotation.from_matrix(R).as_quat()
    return np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)


def surface_gaussians(room: Room, num_gaussians: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Means, colours, normals and tangential spacing of Gaussians on every surface (world frame)."""
    plane_area = sum(p.size[0] * p.size[1] for p in room.planes)
    object_area = 0.0
    for obj in room.objects:
        for m, _ in obj.parts:
            object_area += float(m.area)
    h = math.sqrt((plane_area + object_area) / num_gaussians)
    room.gaussian_spacing = h
    means, cols, normals, spacing = [], [], [], []
    for plane in room.planes:
        n1, n2 = max(1, round(plane.size[0] / h)), max(1, round(plane.size[1] / h))
        du, dv = plane.size[0] / n1, plane.size[1] / n2
        uu, vv = np.meshgrid(np.arange(n1) + 0.5, np.arange(n2) + 0.5, indexing="ij")
        u = (uu.reshape(-1) + rng.uniform(-0.3, 0.3, uu.size)) * du
        v = (vv.reshape(-1) + rng.uniform(-0.3, 0.3, vv.size)) * dv
        p = plane.origin[None] + u[:, None] * plane.e1[None] + v[:, None] * plane.e2[None]
        means.append(p)
        cols.append(plane_colour(plane, p, room.noise))
        normals.append(np.repeat(plane.normal[None], len(p), 0))
        spacing.append(np.full(len(p), max(du, dv)))
    for obj in room.objects:
        for m, factor in obj.parts:
            tri = np.asarray(m.triangles)
            fn = np.asarray(m.face_normals)
            area = np.asarray(m.area_faces)
            keep = ~((fn[:, 2] < -0.99) & (tri[:, :, 2].max(1) < room.origin[2] + 1e-6))  # bottoms on the floor
            tri, fn, area = tri[keep], fn[keep], area[keep]
            # area-stratified: every face gets floor(area/h² + U) samples (unbiased count)
            counts = np.floor(area / h**2 + rng.random(len(area))).astype(np.int64)
            counts = np.maximum(counts, (area > 0.25 * h * h).astype(np.int64))
            fi = np.repeat(np.arange(len(area)), counts)
            r1, r2 = rng.random(len(fi)), rng.random(len(fi))
            s = np.sqrt(r1)
            bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
            p = np.einsum("nk,nkd->nd", bary, tri[fi])
            nrm = fn[fi]
            means.append(p)
            cols.append(object_colour(obj, p, nrm, factor))
            normals.append(nrm)
            spacing.append(np.full(len(p), h))
    return {
        "means": np.concatenate(means),
        "colours": np.concatenate(cols),
        "normals": np.concatenate(normals),
        "spacing": np.concatenate(spacing),
    }


def nerfstudio_normalisation(c2w_opencv: np.ndarray) -> tuple[np.ndarray, float]:
    """``(transform [3, 4], scale)`` as nerfstudio's dataparser computes them (up / poses / auto-scale).

    orientation_method "up": rotate the mean camera up vector (OpenGL +y column) onto +z;
    center_method "poses": subtract the mean camera position; auto_scale_poses: scale so that the
    largest absolute translation coordinate is 1.
    """
    up = -c2w_opencv[:, :3, 1].mean(0)  # OpenGL +y = −(OpenCV y)
    up = up / np.linalg.norm(up)
    # rotation taking `up` to +z (Rodrigues on the cross product)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(up, z)
    c = float(up @ z)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    R = np.eye(3) + vx + vx @ vx * (1.0 / (1.0 + c))
    t = -R @ c2w_opencv[:, :3, 3].mean(0)
    transform = np.concatenate([R, t[:, None]], axis=1)
    moved = c2w_opencv[:, :3, 3] @ R.T + t
    scale = 1.0 / float(np.abs(moved).max())
    return transform, scale


def room_gaussians(room: Room, num_gaussians: int) -> GaussianScene:
    """The splatfacto run of ``room``: about ``num_gaussians`` flat Gaussians on every surface.

    Means and rotations are in nerfstudio's normalised frame, ``world_to_normalized`` holds the
    dataparser transform (:func:`nerfstudio_normalisation` of the usable capture poses); colours
    are degree-0 SH. Seeded by ``room.seed`` (its own stream, independent of the layout's); sets
    ``room.gaussian_spacing``.
    """
    import torch

    from dyn3d.render import GaussianScene

    seed = room.seed
    g_rng = np.random.Generator(np.random.PCG64([int(seed), 1]))
    g = surface_gaussians(room, num_gaussians, g_rng)
    transform, scale = nerfstudio_normalisation(room.capture_c2w[~room.capture_bad])
    R, t = transform[:, :3], transform[:, 3]
    means_ns = scale * (g["means"] @ R.T + t[None])
    frames_w = _tangent_frames(g["normals"])
    quats = _matrix_to_wxyz(np.einsum("ij,njk->nik", R, frames_w))
    sigma_t = SIGMA_FACTOR * g["spacing"]
    log_scales = np.log(np.stack([sigma_t, sigma_t, np.full_like(sigma_t, NORMAL_SIGMA_M)], 1) * scale)
    n = len(means_ns)
    logit_opacity = np.full(n, math.log(0.97 / 0.03))
    sh = ((g["colours"] - 0.5) / SH_C0)[:, None, :]
    w2n = np.eye(4)
    w2n[:3, :3], w2n[:3, 3] = scale * R, scale * t
    return GaussianScene(
        torch.as_tensor(means_ns, dtype=torch.float32),
        torch.as_tensor(quats, dtype=torch.float32),
        torch.as_tensor(log_scales, dtype=torch.float32),
        torch.as_tensor(logit_opacity, dtype=torch.float32),
        torch.as_tensor(sh, dtype=torch.float32),
        world_to_normalized=torch.as_tensor(w2n, dtype=torch.float64),
        background=torch.tensor([0.0, 0.0, 0.0]),
    )
