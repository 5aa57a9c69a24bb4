"""Real spherical harmonics colour, degrees 0-3 (spec §9).

The basis is written term by term (spec §9 table); gsplat evaluates the same functions in Sloan's
factored form. Directions are world-frame viewing directions (Gaussian centre minus camera centre).
"""

from __future__ import annotations

import torch
from torch import Tensor

from dyn3d.spec import SH_C0

__all__ = ["SH_C0", "num_sh_bases", "rgb_to_sh", "sh_bases", "sh_to_rgb", "spherical_harmonics"]

SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792,
         0.5462742152960396)  # fmt: skip
SH_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
         -0.4570457994644658, 1.445305721320277, -0.5900435899266435)  # fmt: skip


def num_sh_bases(degree: int) -> int:
    """Number of coefficients K = (degree + 1)² of an SH expansion.

    Example:
        >>> num_sh_bases(3)
        16
    """
    if degree not in (0, 1, 2, 3):
        raise ValueError(f"sh degree must be 0..3, got {degree}")
    return (degree + 1) ** 2


def sh_bases(degree: int, dirs: Tensor) -> Tensor:
    """Evaluate the real SH basis up to ``degree`` for unit directions.

    Args:
        degree: 0..3.
        dirs: ``[..., 3]`` unit directions (x, y, z).

    Returns:
        ``[..., (degree + 1)²]`` basis values in the order of spec §9.

    Example:
        >>> import torch
        >>> sh_bases(1, torch.tensor([0.0, 0.0, 1.0]))
        tensor([0.2821, -0.0000, 0.4886, -0.0000])
    """
    k = num_sh_bases(degree)
    if dirs.shape[-1] != 3:
        raise ValueError(f"dirs: expected [..., 3], got {tuple(dirs.shape)}")
    x, y, z = dirs.unbind(-1)
    out = [torch.full_like(x, SH_C0)]
    if degree >= 1:
        out += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree >= 2:
        xx, yy, zz = x * x, y * y, z * z
        out += [
            SH_C2[0] * x * y, SH_C2[1] * y * z, SH_C2[2] * (2 * zz - xx - yy),
            SH_C2[3] * x * z, SH_C2[4] * (xx - yy),
        ]  # fmt: skip
    if degree >= 3:
        out += [
            SH_C3[0] * y * (3 * xx - yy), SH_C3[1] * x * y * z,
            SH_C3[2] * y * (4 * zz - xx - yy), SH_C3[3] * z * (2 * zz - 3 * xx - 3 * yy),
            SH_C3[4] * x * (4 * zz - xx - yy), SH_C3[5] * z * (xx - yy),
            SH_C3[6] * x * (xx - 3 * yy),
        ]  # fmt: skip
    res = torch.stack(out, -1)
    assert res.shape[-1] == k
    return res


def spherical_harmonics(degrees_to_use: int, dirs: Tensor, coeffs: Tensor) -> Tensor:
    """SH colour Σ_k basis_k(d)·coef_k per channel (no +0.5 offset, no clamp).

    Uses only the first (degrees_to_use + 1)² coefficients; directions are normalised inside.

    Args:
        degrees_to_use: 0..3, at most the stored degree.
        dirs: ``[..., 3]`` viewing directions (need not be unit).
        coeffs: ``[..., K, D]`` coefficients (band 0 = DC), K ≥ (degrees_to_use + 1)².

    Returns:
        ``[..., D]`` colours.

    Example:
        >>> import torch
        >>> spherical_harmonics(0, torch.tensor([[0.0, 0.0, 2.0]]), torch.ones(1, 1, 3))
        tensor([[0.2821, 0.2821, 0.2821]])
    """
    k = num_sh_bases(degrees_to_use)
    if coeffs.shape[-2] < k:
        raise ValueError(f"coeffs: need at least {k} SH coefficients for degree {degrees_to_use}, "
                         f"got shape {tuple(coeffs.shape)}")
    dirs = dirs / dirs.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    bases = sh_bases(degrees_to_use, dirs)  # [..., k]
    return (bases[..., None] * coeffs[..., :k, :]).sum(-2)


def rgb_to_sh(rgb: Tensor) -> Tensor:
    """DC coefficient reproducing ``rgb`` at degree 0: (rgb − 0.5) / C0.

    Example:
        >>> import torch
        >>> sh_to_rgb(rgb_to_sh(torch.tensor([0.25])))
        tensor([0.2500])
    """
    return (rgb - 0.5) / SH_C0


def sh_to_rgb(sh_dc: Tensor) -> Tensor:
    """Colour of a DC coefficient: 0.5 + C0·f_dc (inverse of :func:`rgb_to_sh`)."""
    return sh_dc * SH_C0 + 0.5
