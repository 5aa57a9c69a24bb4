"""A compiled CPU projection for inference: :func:`~dyn3d.render.projection.fully_fused_projection`
and the SH colour of :func:`~dyn3d.render.rasterize.rasterization`, fused per (camera, Gaussian).

The torch stages allocate some twenty ``[C, N, ...]`` temporaries and run single-threaded small
matrix products; at 1M Gaussians with SH degree 3 they took 0.6 s of a 3.2 s render, and on the
garden scene 45 ms of 0.30 s, most of it not scaling with threads. Here one numba kernel reads each
Gaussian once and writes radii, means2d, depths, conics, compensations and colours.

Same results, to float32 round-off: every stage is the torch formula, in the same order of
float32 operations (3×3 products summed left to right), with the per-camera constants (the field of
view limits) and the per-Gaussian opacity extent ``sqrt(2·ln(o / alpha_min))`` computed by torch
itself. What can differ is the last bit of a few quantities where torch's kernels sum in another
order (its matrix products and norms), so a radius ``ceil(extent·σ)`` that lands within one
float32 ulp of an integer can come out one pixel apart; the compositor then evaluates one more or
one fewer tile of that Gaussian, where its α is already below ``alpha_min``, so images agree to
round-off (tests/test_render_projection_numba.py measures all of it on random scenes). SH colours
are evaluated only for Gaussians that survive culling; the culled ones' colours are never read.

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
from dyn3d.render.projection import Projection
from dyn3d.render.sh import SH_C0, SH_C1, SH_C2, SH_C3

__all__ = ["project_compiled"]

_prange = _cn._prange

#: SH constants as float32, the values torch multiplies by (a Python float meets a float32 tensor)
_SH = np.array([SH_C0, -SH_C1, SH_C1, *SH_C2, *SH_C3], dtype=np.float32)


def _project_source(means, quats, scales, covars, use_covars, cams, extents, opac, consts, flags, campos, coeffs,
                    coeff_per_cam, sh_degree, radii, means2d, depths, conics, comps, feats):  # pragma: no cover
    # cams [C, 13]: R (9), t (3) ... then intrinsics and limits in consts_c; see project_compiled
    n = means.shape[0]
    n_cam = cams.shape[0]
    ortho = flags[0]
    calc_comp = flags[1]
    radius_rule = flags[2]  # 0: 3.33σ, 1: extent given per Gaussian, 2: extent from o·ρ here
    eps2d = consts[0]
    near = consts[1]
    far = consts[2]
    alpha_min = consts[3]
    radius_clip = consts[4]
    comp_floor = consts[5]
    width = consts[6]
    height = consts[7]
    two = np.float32(2.0)
    one = np.float32(1.0)
    half = np.float32(0.5)
    zero = np.float32(0.0)
    for idx in _prange(n_cam * n):
        ci = idx // n
        g = idx - ci * n
        if use_covars:
            s00 = covars[g, 0, 0]
            s01 = covars[g, 0, 1]
            s02 = covars[g, 0, 2]
            s10 = covars[g, 1, 0]
            s11 = covars[g, 1, 1]
            s12 = covars[g, 1, 2]
            s20 = covars[g, 2, 0]
            s21 = covars[g, 2, 1]
            s22 = covars[g, 2, 2]
        else:
            w = quats[g, 0]
            x = quats[g, 1]
            y = quats[g, 2]
            z = quats[g, 3]
            nrm = np.float32(math.sqrt(((w * w + x * x) + y * y) + z * z))
            w = w / nrm
            x = x / nrm
            y = y / nrm
            z = z / nrm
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
            s00 = (m00 * m00 + m01 * m01) + m02 * m02
            s01 = (m00 * m10 + m01 * m11) + m02 * m12
            s02 = (m00 * m20 + m01 * m21) + m02 * m22
            s11 = (m10 * m10 + m11 * m11) + m12 * m12
            s12 = (m10 * m20 + m11 * m21) + m12 * m22
            s22 = (m20 * m20 + m21 * m21) + m22 * m22
            s10 = s01
            s20 = s02
            s21 = s12
        r00 = cams[ci, 0]
        r01 = cams[ci, 1]
        r02 = cams[ci, 2]
        r10 = cams[ci, 3]
        r11 = cams[ci, 4]
        r12 = cams[ci, 5]
        r20 = cams[ci, 6]
        r21 = cams[ci, 7]
        r22 = cams[ci, 8]
        mx = means[g, 0]
        my = means[g, 1]
        mz = means[g, 2]
        px = ((r00 * mx + r01 * my) + r02 * mz) + cams[ci, 9]
        py = ((r10 * mx + r11 * my) + r12 * mz) + cams[ci, 10]
        pz = ((r20 * mx + r21 * my) + r22 * mz) + cams[ci, 11]
        # A = R·Σ, then Σc = A·Rᵀ
        a00 = (r00 * s00 + r01 * s10) + r02 * s20
        a01 = (r00 * s01 + r01 * s11) + r02 * s21
        a02 = (r00 * s02 + r01 * s12) + r02 * s22
        a10 = (r10 * s00 + r11 * s10) + r12 * s20
        a11 = (r10 * s01 + r11 * s11) + r12 * s21
        a12 = (r10 * s02 + r11 * s12) + r12 * s22
        a20 = (r20 * s00 + r21 * s10) + r22 * s20
        a21 = (r20 * s01 + r21 * s11) + r22 * s21
        a22 = (r20 * s02 + r21 * s12) + r22 * s22
        c00 = (a00 * r00 + a01 * r01) + a02 * r02
        c01 = (a00 * r10 + a01 * r11) + a02 * r12
        c02 = (a00 * r20 + a01 * r21) + a02 * r22
        c10 = (a10 * r00 + a11 * r01) + a12 * r02
        c11 = (a10 * r10 + a11 * r11) + a12 * r12
        c12 = (a10 * r20 + a11 * r21) + a12 * r22
        c20 = (a20 * r00 + a21 * r01) + a22 * r02
        c21 = (a20 * r10 + a21 * r11) + a22 * r12
        c22 = (a20 * r20 + a21 * r21) + a22 * r22
        fx = cams[ci, 12]
        fy = cams[ci, 13]
        cx = cams[ci, 14]
        cy = cams[ci, 15]
        if ortho:
            v00 = (c00 * fx) * fx
            v01 = (c01 * fx) * fy
            v10 = (c10 * fy) * fx
            v11 = (c11 * fy) * fy
            u = fx * px + cx
            v = fy * py + cy
        else:
            xc = pz * max(min(px / pz, cams[ci, 16]), -cams[ci, 17])
            yc = pz * max(min(py / pz, cams[ci, 18]), -cams[ci, 19])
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
        rho = one
        if calc_comp:
            det_orig = v00 * v11 - v01 * v10
            rho = np.float32(math.sqrt(max(det_orig / max(det, np.float32(1e-10)), zero)))
            if comp_floor > 0:
                rho = max(rho, comp_floor)
            comps[ci, g] = rho
        detc = max(det, np.float32(1e-10))
        off = half * (d01 + d10)
        means2d[ci, g, 0] = u
        means2d[ci, g, 1] = v
        depths[ci, g] = pz
        conics[ci, g, 0] = d11 / detc
        conics[ci, g, 1] = -off / detc
        conics[ci, g, 2] = d00 / detc
        sdx = np.float32(math.sqrt(max(d00, zero)))
        sdy = np.float32(math.sqrt(max(d11, zero)))
        if radius_rule == 0:
            rx = math.ceil(np.float32(3.33) * sdx)
            ry = math.ceil(np.float32(3.33) * sdy)
        else:
            o = opac[g]
            if radius_rule == 1:
                ext = extents[g]
            else:
                o = o * rho
                ext = np.float32(min(np.float32(math.sqrt(two * np.float32(math.log(max(o / alpha_min, one))))),
                                     np.float32(3.33)) * np.float32(1.0001))
            if o > alpha_min:
                rx = math.ceil(ext * sdx)
                ry = math.ceil(ext * sdy)
            else:
                rx = 0
                ry = 0
        rxf = np.float32(rx)
        ryf = np.float32(ry)
        ok = det > 0 and pz > near and pz < far
        ok = ok and u + rxf > 0 and u - rxf < width and v + ryf > 0 and v - ryf < height
        ok = ok and rxf > radius_clip and ryf > radius_clip
        if not ok:
            radii[ci, g, 0] = 0
            radii[ci, g, 1] = 0
            continue
        radii[ci, g, 0] = np.int32(rx)
        radii[ci, g, 1] = np.int32(ry)
        if sh_degree < 0:
            continue
        # SH colour of the viewing direction (rasterize._features / sh.spherical_harmonics)
        dx = mx - campos[ci, 0]
        dy = my - campos[ci, 1]
        dz = mz - campos[ci, 2]
        dn = max(np.float32(math.sqrt((dx * dx + dy * dy) + dz * dz)), np.float32(1e-12))
        x = dx / dn
        y = dy / dn
        z = dz / dn
        cg = ci * n + g if coeff_per_cam else g
        for ch in range(3):
            acc = _SH[0] * coeffs[cg, 0, ch]
            if sh_degree >= 1:
                acc += (_SH[1] * y) * coeffs[cg, 1, ch]
                acc += (_SH[2] * z) * coeffs[cg, 2, ch]
                acc += (_SH[1] * x) * coeffs[cg, 3, ch]
            if sh_degree >= 2:
                xx = x * x
                yy = y * y
                zz = z * z
                acc += (_SH[3] * x * y) * coeffs[cg, 4, ch]
                acc += (_SH[4] * y * z) * coeffs[cg, 5, ch]
                acc += (_SH[5] * ((two * zz - xx) - yy)) * coeffs[cg, 6, ch]
                acc += (_SH[6] * x * z) * coeffs[cg, 7, ch]
                acc += (_SH[7] * (xx - yy)) * coeffs[cg, 8, ch]
            if sh_degree >= 3:
                three = np.float32(3.0)
                four = np.float32(4.0)
                acc += (_SH[8] * y * (three * xx - yy)) * coeffs[cg, 9, ch]
                acc += (_SH[9] * x * y * z) * coeffs[cg, 10, ch]
                acc += (_SH[10] * y * ((four * zz - xx) - yy)) * coeffs[cg, 11, ch]
                acc += (_SH[11] * z * ((two * zz - three * xx) - three * yy)) * coeffs[cg, 12, ch]
                acc += (_SH[12] * x * ((four * zz - xx) - yy)) * coeffs[cg, 13, ch]
                acc += (_SH[13] * z * (xx - yy)) * coeffs[cg, 14, ch]
                acc += (_SH[14] * x * (xx - three * yy)) * coeffs[cg, 15, ch]
            feats[ci, g, ch] = max(acc + half, zero)


_KERNEL = None
if _cn._nb is not None:
    _KERNEL = _cn.compile_pair(_project_source)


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
    cams = torch.cat([vm[:, :3, :3].reshape(n_cam, 9), vm[:, :3, 3], torch.stack([fx, fy, cx, cy, *lims], -1)], -1)
    radius_rule, extents = 0, torch.zeros(1, dtype=f32)
    opac = torch.zeros(1, dtype=f32)
    if opacities is not None:
        opac = opacities.detach().to(f32).reshape(-1).contiguous()
        if calc_compensations:
            radius_rule = 2
        else:  # footprint_radii's extent, by torch (its log), per Gaussian
            radius_rule = 1
            ratio = (opac / alpha_min).clamp(min=1.0)
            extents = torch.sqrt(2.0 * torch.log(ratio)).clamp(max=3.33) * (1.0 + 1e-4)
    use_covars = covars is not None
    empty33 = torch.zeros(1, 3, 3, dtype=f32)
    cov = covars.detach().to(f32).contiguous() if use_covars else empty33
    q = torch.zeros(1, 4, dtype=f32) if use_covars else quats.detach().to(f32).contiguous()
    s = torch.zeros(1, 3, dtype=f32) if use_covars else scales.detach().to(f32).contiguous()
    deg = -1 if sh_degree is None else int(sh_degree)
    per_cam = False
    if deg >= 0:
        per_cam = colors.dim() == 4
        coeffs = colors.detach().to(f32).reshape(-1, colors.shape[-2], 3).contiguous()
        rot, t = vm[:, :3, :3], vm[:, :3, 3]
        campos = (-torch.einsum("cji,cj->ci", rot, t)).contiguous()
    else:
        coeffs, campos = torch.zeros(1, 1, 3, dtype=f32), torch.zeros(1, 3, dtype=f32)
    consts = np.array([eps2d, near_plane, far_plane, alpha_min, radius_clip, compensation_floor, width, height],
                      dtype=np.float32)
    flags = np.array([camera_model == "ortho", calc_compensations, radius_rule], dtype=np.int64)
    radii = torch.empty(n_cam, n, 2, dtype=torch.int32)
    means2d = torch.empty(n_cam, n, 2, dtype=f32)
    depths = torch.empty(n_cam, n, dtype=f32)
    conics = torch.empty(n_cam, n, 3, dtype=f32)
    comps = torch.empty(n_cam, n, dtype=f32) if calc_compensations else torch.zeros(1, 1, dtype=f32)
    feats = torch.zeros(n_cam, n, 3, dtype=f32) if deg >= 0 else torch.zeros(1, 1, 3, dtype=f32)
    with _cn.numba_threads() as threads:
        _KERNEL[0 if threads > 1 else 1](
            means.detach().to(f32).contiguous().numpy(), q.numpy(), s.numpy(), cov.numpy(), use_covars,
            cams.contiguous().numpy(), extents.contiguous().numpy(), opac.numpy(), consts, flags, campos.numpy(),
            coeffs.numpy(), per_cam, deg, radii.numpy(), means2d.numpy(), depths.numpy(), conics.numpy(),
            comps.numpy(), feats.numpy())
    proj = Projection(radii, means2d, depths, conics, comps if calc_compensations else None)
    return proj, (feats if deg >= 0 else None)
