"""``GaussianScene``: a trainable 3DGS scene with PLY / nerfstudio IO and metric-world rendering."""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from dyn3d.io.ply import GaussianPly, read_gaussian_ply, write_gaussian_ply
from dyn3d.render.nerfstudio import (
    SPLATFACTO_EVAL_GREY,
    SplatfactoSettings,
    read_dataparser_transforms,
    read_splatfacto_settings,
    write_dataparser_transforms,
    write_splatfacto_config,
)
from dyn3d.render.rasterize import rasterization

__all__ = ["GaussianScene", "similarity_scale"]


def similarity_scale(world_to_normalized: Tensor, *, atol: float = 1e-4) -> float:
    """Scale s of a similarity ``[[s·R, t], [0, 1]]``; ValueError if it is not one.

    Example:
        >>> import torch
        >>> similarity_scale(torch.diag(torch.tensor([2.0, 2.0, 2.0, 1.0])))
        2.0
    """
    m = world_to_normalized.detach().double().cpu()
    if m.shape != (4, 4) or not torch.isfinite(m).all():
        raise ValueError(f"world_to_normalized: expected a finite 4x4 matrix, got {tuple(m.shape)}")
    if not torch.allclose(m[3], torch.tensor([0.0, 0, 0, 1], dtype=m.dtype)):
        raise ValueError(f"world_to_normalized: last row must be [0, 0, 0, 1], got {m[3].tolist()}")
    det = float(torch.linalg.det(m[:3, :3]))
    if det <= 0:
        raise ValueError(f"world_to_normalized: rotation part has determinant {det} (must be > 0)")
    s = det ** (1.0 / 3.0)
    r = m[:3, :3] / s
    if not torch.allclose(r @ r.T, torch.eye(3, dtype=m.dtype), atol=atol):
        raise ValueError("world_to_normalized: not a similarity (uniform scale times rotation)")
    return s


class GaussianScene(nn.Module):
    """3D Gaussians with parameters in their **stored** activations (splatfacto / Inria / PLY).

    The Gaussians live in nerfstudio's normalised frame; ``world_to_normalized`` (nerfstudio's
    dataparser transform including its scale, identity when None) maps the metric world (e.g.
    the ScanNet++ frame) into it. :meth:`render` takes metric-world cameras and returns depth in
    metres, so callers never handle the normalisation.

    Args:
        means: ``[N, 3]``. quats: ``[N, 4]`` w, x, y, z (unnormalised). log_scales: ``[N, 3]``.
        logit_opacities: ``[N]``. sh_coeffs: ``[N, (d+1)², 3]`` (band 0 = DC).
        world_to_normalized: ``[4, 4]`` similarity or None.
        rasterize_mode: ``"classic"`` or ``"antialiased"`` (how the scene was trained).
        background: ``[3]`` default render background or None (black).
        rasterizer: a callable (or a module with a ``rasterization`` attribute) with gsplat 1.5's
            ``rasterization`` signature; None = dyn3d's :func:`~dyn3d.render.rasterization`.
            Pass ``gsplat`` (the module) or ``gsplat.rasterization`` to render with gsplat's CUDA
            kernels unchanged; :meth:`render` only uses gsplat's argument names unless the caller
            adds dyn3d's own options.

    Example:
        >>> import torch
        >>> s = GaussianScene(torch.zeros(1, 3), torch.tensor([[1.0, 0, 0, 0]]), torch.full((1, 3), -2.0),
        ...                   torch.zeros(1), torch.zeros(1, 1, 3))
        >>> vm = torch.eye(4)[None].clone(); vm[0, 2, 3] = 2.0
        >>> K = torch.tensor([[20.0, 0, 8], [0, 20.0, 8], [0, 0, 1]])
        >>> img, alpha, _ = s.render(vm, K, 16, 16, render_mode="RGB+ED")
        >>> img.shape, round(img[0, 8, 8, 3].item(), 3)
        (torch.Size([1, 16, 16, 4]), 2.0)
    """

    def __init__(
        self,
        means: Tensor,
        quats: Tensor,
        log_scales: Tensor,
        logit_opacities: Tensor,
        sh_coeffs: Tensor,
        *,
        world_to_normalized: Tensor | None = None,
        rasterize_mode: str = "classic",
        background: Tensor | None = None,
        rasterizer: Callable[..., Any] | Any | None = None,
    ) -> None:
        super().__init__()
        n = means.shape[0]
        if means.shape != (n, 3) or quats.shape != (n, 4) or log_scales.shape != (n, 3):
            raise ValueError(f"means {tuple(means.shape)}, quats {tuple(quats.shape)}, log_scales "
                             f"{tuple(log_scales.shape)} must be [N, 3], [N, 4], [N, 3]")
        if logit_opacities.shape != (n,):
            raise ValueError(f"logit_opacities: expected [{n}], got {tuple(logit_opacities.shape)}")
        k = sh_coeffs.shape[1] if sh_coeffs.dim() == 3 else -1
        if sh_coeffs.dim() != 3 or sh_coeffs.shape[0] != n or sh_coeffs.shape[2] != 3 or \
                math.isqrt(k) ** 2 != k or not 1 <= k <= 16:
            raise ValueError(f"sh_coeffs: expected [N, (d+1)², 3] with d in 0..3, got {tuple(sh_coeffs.shape)}")
        if rasterize_mode not in ("classic", "antialiased"):
            raise ValueError(f"rasterize_mode must be 'classic' or 'antialiased', got {rasterize_mode!r}")
        dtype = means.dtype if means.is_floating_point() else torch.float32
        self.means = nn.Parameter(means.to(dtype))
        self.quats = nn.Parameter(quats.to(dtype))
        self.log_scales = nn.Parameter(log_scales.to(dtype))
        self.logit_opacities = nn.Parameter(logit_opacities.to(dtype))
        self.sh_coeffs = nn.Parameter(sh_coeffs.to(dtype))
        w2n = torch.eye(4, dtype=torch.float64) if world_to_normalized is None else world_to_normalized
        self._scale = similarity_scale(w2n)
        self.register_buffer("world_to_normalized", w2n.to(dtype=dtype, device=means.device).clone())
        self.rasterize_mode = rasterize_mode
        if background is not None:
            background = torch.as_tensor(background, dtype=dtype, device=means.device)
            if background.shape != (3,):
                raise ValueError(f"background: expected [3], got {tuple(background.shape)}")
        self.register_buffer("background", background)
        fn = rasterization if rasterizer is None else getattr(rasterizer, "rasterization", rasterizer)
        if not callable(fn):
            raise TypeError(f"rasterizer: expected a callable or a module with `rasterization`, "
                            f"got {type(rasterizer).__name__}")
        # object.__setattr__: a rasterizer module (no parameters) must not become a submodule, so
        # it never enters state_dict or .to() and a plain function is stored the same way.
        object.__setattr__(self, "_rasterize_fn", fn)

    @property
    def rasterizer(self) -> Callable[..., Any]:
        """The rendering function (dyn3d's ``rasterization`` unless another was given)."""
        return self._rasterize_fn

    # ---------------------------------------------------------------- properties
    @property
    def num_gaussians(self) -> int:
        return self.means.shape[0]

    def __len__(self) -> int:
        return self.num_gaussians

    @property
    def sh_degree(self) -> int:
        return math.isqrt(self.sh_coeffs.shape[1]) - 1

    @property
    def scales(self) -> Tensor:
        """Activated scales exp(log_scales) ``[N, 3]``."""
        return torch.exp(self.log_scales)

    @property
    def opacities(self) -> Tensor:
        """Activated opacities sigmoid(logit) ``[N]``."""
        return torch.sigmoid(self.logit_opacities)

    @property
    def normalization_scale(self) -> float:
        """nerfstudio's dataparser scale s (normalised units per metre)."""
        return self._scale

    def extra_repr(self) -> str:
        return (f"num_gaussians={self.num_gaussians}, sh_degree={self.sh_degree}, "
                f"rasterize_mode={self.rasterize_mode!r}, scale={self._scale:.6g}")

    # ---------------------------------------------------------------- cameras
    def normalized_viewmats(self, viewmats: Tensor) -> Tensor:
        """Metric-world world-to-camera ``[C, 4, 4]`` → the same cameras in the normalised frame.

        c2w_ns = [[R_T·R_c2w, A·centre], [0, 1]] with A = world_to_normalized = [[s·R_T, t], ...];
        nerfstudio's OpenGL axis flip multiplies on the right and commutes with it.
        """
        a = self.world_to_normalized.to(viewmats.dtype)
        rot_w2c, t_w2c = viewmats[..., :3, :3], viewmats[..., :3, 3:]
        centre = -rot_w2c.transpose(-1, -2) @ t_w2c  # [C, 3, 1]
        rot_c2w = a[:3, :3] @ rot_w2c.transpose(-1, -2) / self._scale
        centre_ns = a[:3, :3] @ centre + a[:3, 3:]
        rot = rot_c2w.transpose(-1, -2)
        top = torch.cat([rot, -rot @ centre_ns], -1)
        bottom = viewmats.new_tensor([0.0, 0.0, 0.0, 1.0]).expand(*viewmats.shape[:-2], 1, 4)
        return torch.cat([top, bottom], -2)

    # ---------------------------------------------------------------- rendering
    def render(
        self, viewmats: Tensor, Ks: Tensor, width: int, height: int, **options: Any
    ) -> tuple[Tensor, Tensor, dict[str, Any]]:
        """Render metric-world cameras; depth channels come back in metres.

        Args:
            viewmats: ``[C, 4, 4]`` (or ``[4, 4]``) world-to-camera, OpenCV axes, metric world.
            Ks: ``[C, 3, 3]`` (or ``[3, 3]``) intrinsics in pixels.
            **options: any :func:`~dyn3d.render.rasterization` keyword. Defaults: ``sh_degree`` =
                the scene's, ``rasterize_mode`` = the scene's, ``backgrounds`` = the scene's
                background, ``tile_size`` = 8 on CPU when N ≤ 2·W·H (faster there, same image),
                else 16. ``near_plane`` / ``far_plane`` given here are in **metres**; when left
                out splatfacto's 0.01 / 1e10 in normalised units apply.

        Returns:
            ``(render_colors [C, H, W, X], render_alphas [C, H, W, 1], meta)`` as
            :func:`~dyn3d.render.rasterization`, depth (D / ED channel) in metres.
        """
        if viewmats.dim() == 2:
            viewmats = viewmats[None]
        dtype, device = self.means.dtype, self.means.device
        viewmats = viewmats.to(dtype=dtype, device=device)
        Ks = Ks.to(dtype=dtype, device=device)
        if Ks.dim() == 2:
            Ks = Ks[None].expand(viewmats.shape[0], 3, 3)
        opts = dict(options)
        opts.setdefault("sh_degree", self.sh_degree)
        opts.setdefault("rasterize_mode", self.rasterize_mode)
        # On CPU 8-px tiles waste fewer Gaussian-pixel pairs (1.5-2.7x faster, same image) until
        # binning dominates: measured slower from ~7 Gaussians per pixel (1M at 448x300) on.
        small = self.num_gaussians <= 2 * int(width) * int(height)
        opts.setdefault("tile_size", 8 if device.type == "cpu" and small else 16)
        for key in ("near_plane", "far_plane"):
            if opts.get(key) is not None:
                opts[key] = float(opts[key]) * self._scale
            else:
                opts.pop(key, None)
        if opts.get("backgrounds") is None and self.background is not None:
            opts["backgrounds"] = self.background[None].expand(viewmats.shape[0], 3)
        colors, alphas, meta = self.rasterizer(
            self.means, self.quats, self.scales, self.opacities, self.sh_coeffs,
            self.normalized_viewmats(viewmats), Ks, width, height, **opts,
        )
        if opts.get("render_mode", "RGB") != "RGB" and self._scale != 1.0:
            colors = torch.cat([colors[..., :-1], colors[..., -1:] / self._scale], -1)
        meta["normalization_scale"] = self._scale
        return colors, alphas, meta

    # ---------------------------------------------------------------- PLY
    @classmethod
    def from_ply(
        cls, path: str | os.PathLike, *, dc_is_logit: bool = False, dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None, **kwargs: Any,
    ) -> GaussianScene:
        """Load a 3DGS PLY (see :mod:`dyn3d.io.ply`); ``kwargs`` go to the constructor.

        Raises:
            ValueError: the file holds zero Gaussians, or a log-scale whose ``exp`` overflows
                ``dtype`` (both rendered black frames without a word; refused rather than
                clamped, since no clamp value would give the scene its author meant).
        """
        ply = read_gaussian_ply(path, dc_is_logit=dc_is_logit)
        if len(ply.means) == 0:
            raise ValueError(f"{path}: the PLY holds zero Gaussians (nothing to render)")
        limit = math.log(torch.finfo(dtype).max)
        worst = float(np.max(ply.log_scales))
        if worst >= limit:
            bad = int((ply.log_scales >= limit).any(axis=1).sum())
            raise ValueError(
                f"{path}: property 'scale_*' (log-scales) = {worst:.6g} in {bad} Gaussian(s): exp "
                f"overflows {dtype} (needs < {limit:.4g}); the scene would render black"
            )

        def t(a: np.ndarray) -> Tensor:
            return torch.from_numpy(np.ascontiguousarray(a)).to(dtype=dtype, device=device)

        return cls(t(ply.means), t(ply.quats), t(ply.log_scales), t(ply.logit_opacities),
                   t(ply.sh_coeffs), **kwargs)

    def to_ply(self, path: str | os.PathLike, *, normals: bool = False, color_mode: str = "sh_coeffs") -> Path:
        """Write the Gaussians (normalised frame, stored activations) as a float32 3DGS PLY."""
        def a(x: Tensor) -> np.ndarray:
            return x.detach().cpu().to(torch.float32).numpy()

        ply = GaussianPly(a(self.means), a(self.quats), a(self.log_scales), a(self.logit_opacities),
                          a(self.sh_coeffs))
        return write_gaussian_ply(path, ply, normals=normals, color_mode=color_mode)

    # ---------------------------------------------------------------- nerfstudio
    @classmethod
    def from_nerfstudio(
        cls, run_dir: str | os.PathLike, *, ply_path: str | os.PathLike | None = None,
        dtype: torch.dtype = torch.float32, device: torch.device | str | None = None,
        rasterizer: Callable[..., Any] | Any | None = None,
    ) -> GaussianScene:
        """Load a splatfacto run: ``config.yml``, ``dataparser_transforms.json`` and the exported PLY.

        The PLY is ``ply_path`` if given, else ``run_dir/splat.ply``, else the single ``*.ply`` in
        ``run_dir``. ``rasterize_mode``, ``sh_degree`` (coefficients beyond it are dropped) and the
        eval background (random → splatfacto's grey) come from config.yml.
        """
        run_dir = Path(run_dir)
        for name in ("config.yml", "dataparser_transforms.json"):
            if not (run_dir / name).is_file():
                raise ValueError(f"{run_dir}: missing {name} (expected a splatfacto run directory)")
        settings = read_splatfacto_settings(run_dir / "config.yml")
        w2n = torch.from_numpy(read_dataparser_transforms(run_dir / "dataparser_transforms.json"))
        if ply_path is None:
            ply_path = run_dir / "splat.ply"
            if not ply_path.is_file():
                plys = sorted(run_dir.glob("*.ply"))
                if len(plys) != 1:
                    raise ValueError(f"{run_dir}: expected splat.ply or exactly one *.ply, found "
                                     f"{[p.name for p in plys]}")
                ply_path = plys[0]
        scene = cls.from_ply(
            ply_path, dtype=dtype, device=device, world_to_normalized=w2n.to(dtype),
            rasterize_mode=settings.rasterize_mode,
            background=torch.tensor(settings.background_rgb, dtype=dtype), rasterizer=rasterizer,
        )
        k = (settings.sh_degree + 1) ** 2
        if scene.sh_coeffs.shape[1] > k:
            scene.sh_coeffs = nn.Parameter(scene.sh_coeffs.data[:, :k].clone())
        return scene

    def to_nerfstudio(self, run_dir: str | os.PathLike) -> Path:
        """Write ``splat.ply`` (with normals), ``dataparser_transforms.json`` and ``config.yml``.

        The layout :meth:`from_nerfstudio` reads (and that ns-export plus a splatfacto run produce).
        The background must be None (written as black), white, black or splatfacto's eval grey
        (written as ``random``), or any other RGB triple (written as a list).
        """
        run_dir = Path(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        self.to_ply(run_dir / "splat.ply", normals=True)
        write_dataparser_transforms(run_dir / "dataparser_transforms.json",
                                    self.world_to_normalized.detach().cpu().double().numpy())
        bg: str | tuple[float, float, float] = "black"
        if self.background is not None:
            rgb = tuple(float(x) for x in self.background.detach().cpu())
            named = {(1.0, 1.0, 1.0): "white", (0.0, 0.0, 0.0): "black", SPLATFACTO_EVAL_GREY: "random"}
            bg = next((v for k, v in named.items() if np.allclose(k, rgb, atol=1e-6)), rgb)  # type: ignore[arg-type]
        write_splatfacto_config(run_dir / "config.yml",
                                SplatfactoSettings(self.rasterize_mode, self.sh_degree, bg))
        return run_dir
