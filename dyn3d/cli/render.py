"""``dyn3d scene render``: render a 3DGS PLY or splatfacto run along a camera path (CPU or GPU)."""

from __future__ import annotations

import argparse

GROUP = "scene"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "render",
        help="render a .ply or splatfacto run along a nerfstudio camera_path.json to mp4/PNGs",
        description="Render SCENE (a 3DGS .ply, or a splatfacto run directory with config.yml, "
        "dataparser_transforms.json and splat.ply) from the poses of a nerfstudio "
        "camera_path.json (in the scene's normalised frame, as nerfstudio writes it).",
    )
    p.add_argument("scene", metavar="SCENE", help="a .ply file or a splatfacto run directory")
    p.add_argument("--camera-path", required=True, metavar="JSON", help="nerfstudio camera_path.json")
    p.add_argument("--out", required=True, metavar="MP4", help="output video (.mp4)")
    p.add_argument("--frames", type=int, nargs="+", default=None, metavar="I",
                   help="render only these frame indices (default: all)")  # fmt: skip
    p.add_argument("--png-dir", default=None, metavar="DIR", help="also write frame_%%04d.png here")
    p.add_argument("--alpha-max", type=float, default=0.999, help="0.999 (gsplat 1.x, default) or 0.99")
    p.add_argument("--device", default="cpu", help="torch device (default: cpu)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import math
    from pathlib import Path

    import torch

    from dyn3d.geometry import load_camera_path
    from dyn3d.render import GaussianScene, render_video

    src = Path(args.scene)
    scene = GaussianScene.from_nerfstudio(src) if src.is_dir() else GaussianScene.from_ply(src)
    scene = scene.to(args.device)
    w2n = scene.world_to_normalized.detach().double().cpu()
    s = scene.normalization_scale
    cam = load_camera_path(args.camera_path, transform=(w2n[:3] / s).numpy(), scale=s)
    width, height = cam["width"], cam["height"]
    fov = cam["fov_deg"].double()  # nerfstudio's fov is vertical
    fy = 0.5 * height / torch.tan(torch.deg2rad(fov) / 2)
    K = torch.zeros(len(fy), 3, 3, dtype=torch.float64)
    K[:, 0, 0], K[:, 1, 1] = fy, fy
    K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = width / 2, height / 2, 1.0
    if not torch.isfinite(K).all() or math.isnan(float(fov.min())):
        raise ValueError(f"{args.camera_path}: every frame needs a finite 'fov' (or 'default_fov')")
    written = []

    def save(i: int, frame: object) -> None:  # each frame as it is rendered: none is held
        written.append(i)
        if args.png_dir:
            from PIL import Image

            Image.fromarray(frame).save(Path(args.png_dir) / f"frame_{i:04d}.png")

    if args.png_dir:
        Path(args.png_dir).mkdir(parents=True, exist_ok=True)
    render_video(scene, cam["c2w"], K, width, height, args.out, frame_indices=args.frames,
                 fps=cam["fps"], alpha_max=args.alpha_max, return_frames=False, on_frame=save)
    print(f"{args.out}: {len(written)} frames at {width}x{height}")
    return 0
