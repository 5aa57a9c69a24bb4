"""dyn3d.render: differentiable 3D Gaussian Splatting rasterizer in pure torch (CPU and CUDA).

gsplat 1.5.3 semantics and argument names; exact front-to-back compositing (ALPHA_MAX 0.999 by
default, 0.99 selectable); per-tile padded scan with a bounded memory budget; nerfstudio splatfacto
scene IO; video rendering. See ``docs/rasterizer.md``.

Layer L2 (``docs/architecture.md``): imports :mod:`dyn3d.spec`, :mod:`dyn3d.io` and
:mod:`dyn3d.geometry` only. The PLY format lives in :mod:`dyn3d.io.ply`; its reader and writer are
re-exported here. :mod:`dyn3d.render.reference` is the float64 brute-force twin of
:func:`rasterization` (not imported here), the exactness reference of the tests.
"""

from dyn3d.io.ply import GaussianPly, read_gaussian_ply, write_gaussian_ply
from dyn3d.render.composite import composite_slice, rasterize_to_pixels
from dyn3d.render.projection import (
    Projection,
    covars2d_to_conics,
    dilate_covars2d,
    footprint_radii,
    fully_fused_projection,
    ortho_proj,
    persp_proj,
    quat_scale_to_covar,
    quat_to_rotmat,
    world_to_cam,
)
from dyn3d.render.rasterize import RENDER_MODES, GaussianRasterizer, rasterization
from dyn3d.render.scene import GaussianScene
from dyn3d.render.sh import num_sh_bases, rgb_to_sh, sh_bases, sh_to_rgb, spherical_harmonics
from dyn3d.render.tile_binning import isect_offset_encode, isect_tiles, tile_grid
from dyn3d.render.video import frames_to_uint8, render_video

__all__ = [
    "RENDER_MODES",
    "GaussianPly",
    "GaussianRasterizer",
    "GaussianScene",
    "Projection",
    "composite_slice",
    "covars2d_to_conics",
    "dilate_covars2d",
    "footprint_radii",
    "frames_to_uint8",
    "fully_fused_projection",
    "isect_offset_encode",
    "isect_tiles",
    "num_sh_bases",
    "ortho_proj",
    "persp_proj",
    "quat_scale_to_covar",
    "quat_to_rotmat",
    "rasterization",
    "rasterize_to_pixels",
    "read_gaussian_ply",
    "render_video",
    "rgb_to_sh",
    "sh_bases",
    "sh_to_rgb",
    "spherical_harmonics",
    "tile_grid",
    "world_to_cam",
    "write_gaussian_ply",
]
