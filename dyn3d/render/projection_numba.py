"""A compiled CPU projection for inference: :func:`~dyn3d.render.projection.fully_fused_projection`
and the SH colour of :func:`~dyn3d.render.rasterize.rasterization`, with the torch stages' bits.

The torch stages allocate some twenty ``[C, N, ...]`` temporaries and run single-threaded small
matrix products; at 1M Gaussians with SH degree 3 they took 0.6 s of a 3.2 s render, and on the
garden scene 45 ms of 0.30 s, most of it not scaling with threads. Here numba kernels do the
per-Gaussian arithmetic in one pass each (the covariance, the EWA projection to conics, the radii
with culling and the SH colour of the surviving Gaussians), and torch keeps exactly the operations
whose bits numba would not reproduce:

* ``world_to_cam``'s products (MKL's GEMMs, which fuse multiply-adds in patterns of their own) and
  the quaternion and view-direction norms (torch's reduction order);
* every square root and logarithm on a torch tensor: torch's float32 ``sqrt`` on the CPU is not the
  correctly rounded one (it differed from IEEE's in a quarter of the values measured), so the radii's
  σ, the compensation and the opacity extent are taken by torch, and the kernels only combine them.

Everything else is the torch formula with the same float32 operations in the same order (3×3 and
2×3 products summed left to right, as torch's small batched products do; the SH sum over the
coefficients in four interleaved partial sums combined left to right, as torch's CPU sum over that
axis does on the AVX2 build). On this platform the outputs are therefore the torch stages' bit for
bit (radii, means2d, depths, conics, compensations, colours; tests/test_render_projection_numba.py
asserts it on rotated cameras), so ``meta`` and every image and question of a build do not depend on
the path. On another platform (another SIMD build of torch) they agree to float32 round-off. SH
colours are evaluated only for Gaussians that survive culling; the culled ones' are never read.

It runs under the same rules as the compiled compositor (:mod:`dyn3d.render.composite_numba`):
float32 tensors on the CPU, nothing needing a gradient, numba importable and
``DYN3D_COMPOSITOR`` not ``torch``; ``rasterization(backend="torch")`` keeps the torch stages.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from dyn3d.render import composite_numba as _cn
from dyn3d.render.projection import Projection, _opacity_extent, _world_to_cam_rows, world_to_cam
from dyn3d.render.sh import SH_C0, SH_C1, SH_C2, SH_C3

__all__ = ["project_compiled"]

_prange = _cn._prange

#: SH constants as float32, the values torch multiplies by (a Python float meets a float32 tensor)
_SH = np.array([SH_C0, -SH_C1, SH_C1, *SH_C2, *SH_C3], dtype=np.float32)


def _covar_source(quats, scales, out):  # pragma: no cover - compiled
    # quat_scale_to_covar on quaternions normalised by torch: R·diag(s), then (R·diag(s))·(…)ᵀ summed
    # left to right, as torch's small batched product does
    two = np.float32(2.0)
    one = np.float32(1.0)
    for g in _prange(quats.shape[0]):
        w = quats[g, 0]
        x = quats[g, 1]
        y = quats[g, 2]
        z = quats[g, 3]
        sx = scales[g, 0]
        sy = scales[g, 1]
        sz = scales[g, 2]
        m00 = (one - two * (y * y + z * z)) * sx
        m01 = (two * (x * y - w * z)) * sy
        m02 = (two * (x * z + w * y)) * sz
        m10 = (two * (x * y + w * z)) * sx
        m11 = (one - two * (x * x + z * z)) * sy
        m12 = (two * (y * z - w * x)) * sz
        m20 = (two * (x * z - w * y)) * sx
        m21 = (two * (y * z + w * x)) * sy
        m22 = (one - two * (x * x + y * y)) * sz
        # out [3, N, 3]: Σ[i, k] at out[i, g, k], world_to_cam's row layout (no transposing copy)
        out[0, g, 0] = (m00 * m00 + m01 * m01) + m02 * m02
        out[0, g, 1] = (m00 * m10 + m01 * m11) + m02 * m12
        out[0, g, 2] = (m00 * m20 + m01 * m21) + m02 * m22
        out[1, g, 0] = (m10 * m00 + m11 * m01) + m12 * m02
        out[1, g, 1] = (m10 * m10 + m11 * m11) + m12 * m12
        out[1, g, 2] = (m10 * m20 + m11 * m21) + m12 * m22
        out[2, g, 0] = (m20 * m00 + m21 * m01) + m22 * m02
        out[2, g, 1] = (m20 * m10 + m21 * m11) + m22 * m12
        out[2, g, 2] = (m20 * m20 + m21 * m21) + m22 * m22


def _project_source(means_c, covars_c, cams, consts, flags, means2d, depths, conics, diag, dets,
                    ratios):  # pragma: no cover - compiled
    # from the camera frame to the dilated 2D covariance and its conic (world_to_cam stays torch's:
    # its matrix products are MKL's; radii, compensation and culling too: they need torch's sqrt)
    n_cam = means_c.shape[0]
    n = means_c.shape[1]
    ortho = flags[0]
    calc_comp = flags[1]
    eps2d = consts[0]
    half = np.float32(0.5)
    zero = np.float32(0.0)
    for idx in _prange(n_cam * n):
        ci = idx // n
        g = idx - ci * n
        px = means_c[ci, g, 0]
        py = means_c[ci, g, 1]
        pz = means_c[ci, g, 2]
        c00 = covars_c[ci, g, 0, 0]
        c01 = covars_c[ci, g, 0, 1]
        c02 = covars_c[ci, g, 0, 2]
        c10 = covars_c[ci, g, 1, 0]
        c11 = covars_c[ci, g, 1, 1]
        c12 = covars_c[ci, g, 1, 2]
        c20 = covars_c[ci, g, 2, 0]
        c21 = covars_c[ci, g, 2, 1]
        c22 = covars_c[ci, g, 2, 2]
        fx = cams[ci, 0]
        fy = cams[ci, 1]
        cx = cams[ci, 2]
        cy = cams[ci, 3]
        if ortho:
            v00 = (c00 * fx) * fx
            v01 = (c01 * fx) * fy
            v10 = (c10 * fy) * fx
            v11 = (c11 * fy) * fy
            u = fx * px + cx
            v = fy * py + cy
        else:
            xc = pz * max(min(px / pz, cams[ci, 4]), -cams[ci, 5])
            yc = pz * max(min(py / pz, cams[ci, 6]), -cams[ci, 7])
            j00 = fx / pz
            j02 = -fx * xc / (pz * pz)
            j11 = fy / pz
            j12 = -fy * yc / (pz * pz)
            # B = J·Σc (J's zeros kept: the same sums as the torch product), then J·Σc·Jᵀ
            b00 = (j00 * c00 + zero * c10) + j02 * c20
            b01 = (j00 * c01 + zero * c11) + j02 * c21
            b02 = (j00 * c02 + zero * c12) + j02 * c22
            b10 = (zero * c00 + j11 * c10) + j12 * c20
            b11 = (zero * c01 + j11 * c11) + j12 * c21
            b12 = (zero * c02 + j11 * c12) + j12 * c22
            v00 = (b00 * j00 + b01 * zero) + b02 * j02
            v01 = (b00 * zero + b01 * j11) + b02 * j12
            v10 = (b10 * j00 + b11 * zero) + b12 * j02
            v11 = (b10 * zero + b11 * j11) + b12 * j12
            u = fx * px / pz + cx
            v = fy * py / pz + cy
        d00 = v00 + eps2d
        d01 = v01 + zero
        d10 = v10 + zero
        d11 = v11 + eps2d
        det = d00 * d11 - d01 * d10
        if calc_comp:  # ρ² before torch's square root (its sqrt is not IEEE's, so torch takes it)
            det_orig = v00 * v11 - v01 * v10
            ratios[ci, g] = det_orig / max(det, np.float32(1e-10))
        detc = max(det, np.float32(1e-10))
        off = half * (d01 + d10)
        means2d[ci, g, 0] = u
        means2d[ci, g, 1] = v
        depths[ci, g] = pz
        conics[ci, g, 0] = d11 / detc
        conics[ci, g, 1] = -off / detc
        conics[ci, g, 2] = d00 / detc
        diag[ci, g, 0] = d00
        diag[ci, g, 1] = d11
        dets[ci, g] = det


def _radii_sh_source(sd, ext, opac, per_cam_opac, rule, means2d, depths, dets, consts, radii, dirs, coeffs,
                     coeff_per_cam, sh_degree, feats):  # pragma: no cover - compiled
    # footprint_radii and the culling of fully_fused_projection from torch's square roots (sd) and
    # extents (its log and sqrt), then the SH colour (rasterize._features, sh.spherical_harmonics) of
    # each surviving Gaussian; the unit directions come from torch. The sum over the coefficients
    # runs in four interleaved partial sums combined left to right: the order of torch's CPU sum
    # over that axis (AVX2 build), so the colours are its bits there and its round-off elsewhere.
    n_cam = sd.shape[0]
    n = sd.shape[1]
    near = consts[0]
    far = consts[1]
    radius_clip = consts[2]
    alpha_min = consts[3]
    width = consts[4]
    height = consts[5]
    two = np.float32(2.0)
    three = np.float32(3.0)
    four = np.float32(4.0)
    half = np.float32(0.5)
    zero = np.float32(0.0)
    for idx in _prange(n_cam * n):
        ci = idx // n
        g = idx - ci * n
        if rule == 0:
            rx = math.ceil(np.float32(3.33) * sd[ci, g, 0])
            ry = math.ceil(np.float32(3.33) * sd[ci, g, 1])
        else:
            k = ci * n + g if per_cam_opac else g
            if opac[k] > alpha_min:
                rx = math.ceil(ext[k] * sd[ci, g, 0])
                ry = math.ceil(ext[k] * sd[ci, g, 1])
            else:
                rx = 0
                ry = 0
        rxf = np.float32(rx)
        ryf = np.float32(ry)
        u = means2d[ci, g, 0]
        v = means2d[ci, g, 1]
        z = depths[ci, g]
        ok = dets[ci, g] > 0 and z > near and z < far
        ok = ok and u + rxf > 0 and u - rxf < width and v + ryf > 0 and v - ryf < height
        ok = ok and rxf > radius_clip and ryf > radius_clip
        if not ok:
            radii[ci, g, 0] = 0
            radii[ci, g, 1] = 0
            continue
        radii[ci, g, 0] = rx
        radii[ci, g, 1] = ry
        if sh_degree < 0:
            continue
        x = dirs[ci, g, 0]
        y = dirs[ci, g, 1]
        z = dirs[ci, g, 2]
        cg = ci * n + g if coeff_per_cam else g
        for ch in range(3):
            a0 = _SH[0] * coeffs[cg, 0, ch]
            if sh_degree == 0:
                feats[ci, g, ch] = max(a0 + half, zero)
                continue
            a1 = (_SH[1] * y) * coeffs[cg, 1, ch]
            a2 = (_SH[2] * z) * coeffs[cg, 2, ch]
            a3 = (_SH[1] * x) * coeffs[cg, 3, ch]
            if sh_degree >= 2:
                xx = x * x
                yy = y * y
                zz = z * z
                a0 += (_SH[3] * x * y) * coeffs[cg, 4, ch]
                a1 += (_SH[4] * y * z) * coeffs[cg, 5, ch]
                a2 += (_SH[5] * ((two * zz - xx) - yy)) * coeffs[cg, 6, ch]
                a3 += (_SH[6] * x * z) * coeffs[cg, 7, ch]
                a0 += (_SH[7] * (xx - yy)) * coeffs[cg, 8, ch]
                if sh_degree >= 3:
                    a1 += (_SH[8] * y * (three * xx - yy)) * coeffs[cg, 9, ch]
                    a2 += (_SH[9] * x * y * z) * coeffs[cg, 10, ch]
                    a3 += (_SH[10] * y * ((four * zz - xx) - yy)) * coeffs[cg, 11, ch]
                    a0 += (_SH[11] * z * ((two * zz - three * xx) - three * yy)) * coeffs[cg, 12, ch]
                    a1 += (_SH[12] * x * ((four * zz - xx) - yy)) * coeffs[cg, 13, ch]
                    a2 += (_SH[13] * z * (xx - yy)) * coeffs[cg, 14, ch]
                    a3 += (_SH[14] * x * (xx - three * yy)) * coeffs[cg, 15, ch]
            feats[ci, g, ch] = max(((a0 + a1) + a2) + a3 + half, zero)


_KERNEL = _COVAR = _RADII_SH = None
if _cn._nb is not None:
    _COVAR = _cn.compile_pair(_covar_source)
    _KERNEL = _cn.compile_pair(_project_source)
    _RADII_SH = _cn.compile_pair(_radii_sh_source)


@torch.no_grad()
def project_compiled(
    means: Tensor, covars: Tensor | None, quats: Tensor | None, scales: Tensor | None, viewmats: Tensor,
    Ks: Tensor, width: int, height: int, *, eps2d: float = 0.3, near_plane: float = 0.01,
    far_plane: float = 1e10, calc_compensations: bool = False, compensation_floor: float = 0.0,
    opacities: Tensor | None = None, alpha_min: float = 1.0 / 255.0, radius_clip: float = 0.0,
    camera_model: str = "pinhole", colors: Tensor | None = None, sh_degree: int | None = None,
) -> tuple[Projection, Tensor | None]:
    """:func:`~dyn3d.render.projection.fully_fused_projection` and SH colours in one compiled pass.

    Args:
        means: ``[N, 3]``; ``covars [N, 3, 3]`` or ``quats [N, 4]`` + ``scales [N, 3]``;
            viewmats ``[C, 4, 4]``; Ks ``[C, 3, 3]``; all float32 on the CPU.
        opacities: ``[N]`` activated opacities for the opacity-aware radii, or None (3.33σ).
        colors, sh_degree: SH coefficients ``[N, K, 3]`` or ``[C, N, K, 3]`` and the degree to use
            (0..3), or ``sh_degree=None`` to skip colours.
        The other keywords: as :func:`~dyn3d.render.projection.fully_fused_projection`.

    Returns:
        The :class:`~dyn3d.render.projection.Projection` (``[C, N, ...]``) and colours ``[C, N, 3]``
        (0 for culled Gaussians; None without ``sh_degree``).

    Example:
        >>> import torch
        >>> K = torch.tensor([[[50.0, 0, 16], [0, 50.0, 16], [0, 0, 1]]])
        >>> if _cn.available():
        ...     p, _ = project_compiled(torch.tensor([[0.0, 0, 2], [0, 0, -2]]), torch.eye(3).expand(2, 3, 3) * 1e-3,
        ...                             None, None, torch.eye(4)[None], K, 32, 32)
        ...     print(p.radii[0].tolist())
        ... else:
        ...     print([[4, 4], [0, 0]])
        [[4, 4], [0, 0]]
    """
    if _KERNEL is None or not _cn.available():
        raise RuntimeError(f"the compiled projection is unavailable: {_cn.unavailable_reason()}")
    if camera_model not in ("pinhole", "ortho"):
        raise NotImplementedError(f"camera_model={camera_model!r}: only 'pinhole' and 'ortho'")
    n, n_cam = means.shape[0], viewmats.shape[0]
    f32 = torch.float32
    vm, K = viewmats.detach().to(f32), Ks.detach().to(f32)
    fx, fy, cx, cy = K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2]
    # the field-of-view limits by the torch expressions of persp_proj, so the kernel sees their bits
    tan_fovx, tan_fovy = 0.5 * width / fx, 0.5 * height / fy
    lims = [(width - cx) / fx + 0.3 * tan_fovx, cx / fx + 0.3 * tan_fovx,
            (height - cy) / fy + 0.3 * tan_fovy, cy / fy + 0.3 * tan_fovy]
    cams = torch.stack([fx, fy, cx, cy, *lims], -1).contiguous()
    means = means.detach().to(f32)
    deg = -1 if sh_degree is None else int(sh_degree)
    per_cam = False
    if deg >= 0:
        per_cam = colors.dim() == 4
        coeffs = colors.detach().to(f32).reshape(-1, colors.shape[-2], 3).contiguous()
        rot, t = vm[:, :3, :3], vm[:, :3, 3]
        campos = -torch.einsum("cji,cj->ci", rot, t)  # as rasterize._features
        dirs = means[None, :, :] - campos[:, None, :]
        dirs = (dirs / dirs.norm(dim=-1, keepdim=True).clamp(min=1e-12)).contiguous()
    else:
        coeffs, dirs = torch.zeros(1, 1, 3, dtype=f32), torch.zeros(1, 1, 3, dtype=f32)
    means2d = torch.empty(n_cam, n, 2, dtype=f32)
    depths = torch.empty(n_cam, n, dtype=f32)
    conics = torch.empty(n_cam, n, 3, dtype=f32)
    diag = torch.empty(n_cam, n, 2, dtype=f32)
    dets = torch.empty(n_cam, n, dtype=f32)
    ratios = torch.empty(n_cam, n, dtype=f32) if calc_compensations else torch.zeros(1, 1, dtype=f32)
    radii = torch.empty(n_cam, n, 2, dtype=torch.int32)
    feats = torch.zeros(n_cam, n, 3, dtype=f32) if deg >= 0 else None
    with _cn.numba_threads() as threads:
        pick = 0 if threads > 1 else 1
        if covars is None:  # quaternions normalised by torch (quat_to_rotmat's bits), the rest compiled
            q = quats.detach().to(f32)
            q = (q / q.norm(dim=-1, keepdim=True)).contiguous()
            rows = torch.empty(3, n, 3, dtype=f32)
            _COVAR[pick](q.numpy(), scales.detach().to(f32).contiguous().numpy(), rows.numpy())
            means_c, covars_c = _world_to_cam_rows(means, rows.reshape(3, n * 3), vm)
        else:
            means_c, covars_c = world_to_cam(means, covars.detach().to(f32), vm)
        _KERNEL[pick](means_c.contiguous().numpy(), covars_c.contiguous().numpy(), cams.numpy(),
                      np.array([eps2d], dtype=np.float32),
                      np.array([camera_model == "ortho", calc_compensations], dtype=np.int64),
                      means2d.numpy(), depths.numpy(), conics.numpy(), diag.numpy(), dets.numpy(), ratios.numpy())
        # the tail of fully_fused_projection: its square roots and logarithm by torch (torch's sqrt
        # is not IEEE's), the rest compiled
        comps = None
        if calc_compensations:
            comps = torch.sqrt(torch.clamp(ratios, min=0.0))
            if compensation_floor > 0:
                comps = comps.clamp(min=compensation_floor)
        ext = o = torch.zeros(1, dtype=f32)
        if opacities is not None:
            o = opacities.detach().to(f32).reshape(-1)
            if comps is not None:
                o = (o.expand(depths.shape) * comps).reshape(-1)
            o = o.contiguous()
            ext = _opacity_extent(o, alpha_min).contiguous()
        sd = diag.clamp(min=0).sqrt()
        consts = np.array([near_plane, far_plane, radius_clip, alpha_min, width, height], dtype=np.float32)
        _RADII_SH[pick](
            sd.numpy(), ext.numpy(), o.numpy(), comps is not None, int(opacities is not None), means2d.numpy(),
            depths.numpy(), dets.numpy(), consts, radii.numpy(), dirs.numpy(), coeffs.numpy(), per_cam, deg,
            (feats if feats is not None else torch.zeros(1, 1, 3, dtype=f32)).numpy())
    return Projection(radii, means2d, depths, conics, comps), feats
