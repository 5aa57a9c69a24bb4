"""``dyn3d scene render`` end to end: splatfacto run + nerfstudio camera_path.json -> mp4 and PNGs."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _render_fixtures import single_thread
from PIL import Image

from dyn3d.cli import main
from dyn3d.geometry import save_camera_path
from dyn3d.render import GaussianScene
from dyn3d.render.projection import quat_to_rotmat
from dyn3d.render.video import frames_to_uint8

_single_thread = pytest.fixture(autouse=True)(single_thread)


def test_scene_render_cli_matches_library(tmp_path):
    g = torch.Generator().manual_seed(0)
    n = 60
    w2n = torch.eye(4, dtype=torch.float64)
    w2n[:3, :3] = 0.5 * quat_to_rotmat(torch.tensor([0.9, 0.1, -0.2, 0.3], dtype=torch.float64))
    w2n[:3, 3] = torch.tensor([0.1, 0.2, -0.3], dtype=torch.float64)
    means_metric = torch.cat([torch.rand(n, 2, generator=g, dtype=torch.float64) * 2 - 1,
                              torch.rand(n, 1, generator=g, dtype=torch.float64) * 2 + 3], 1)
    means_ns = means_metric @ w2n[:3, :3].T + w2n[:3, 3]
    scene = GaussianScene(means_ns.float(), torch.randn(n, 4, generator=g), torch.full((n, 3), -2.5),
                          torch.randn(n, generator=g), torch.randn(n, 1, 3, generator=g) * 0.5,
                          world_to_normalized=w2n.float(), background=torch.tensor([1.0, 1.0, 1.0]))
    run = scene.to_nerfstudio(tmp_path / "run")
    c2w = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
    c2w[:, 0, 3] = torch.tensor([-0.1, 0.0, 0.1], dtype=torch.float64)
    width, height, fov = 32, 24, 60.0
    s = float(np.cbrt(np.linalg.det(w2n[:3, :3].numpy())))
    save_camera_path(tmp_path / "camera_path.json", c2w, width=width, height=height, fov_deg=fov,
                     transform=(w2n[:3] / s).numpy(), scale=s)
    out = tmp_path / "v.mp4"
    assert main(["scene", "render", str(run), "--camera-path", str(tmp_path / "camera_path.json"),
                 "--out", str(out), "--frames", "2", "0", "--png-dir", str(tmp_path / "png")]) == 0
    assert out.stat().st_size > 0
    png = np.asarray(Image.open(tmp_path / "png" / "frame_0002.png"))
    fy = 0.5 * height / math.tan(math.radians(fov) / 2)
    K = torch.tensor([[fy, 0, width / 2], [0, fy, height / 2], [0, 0, 1]])
    loaded = GaussianScene.from_nerfstudio(run)
    with torch.no_grad():
        img, alpha, _ = loaded.render(torch.linalg.inv(c2w[2]).float(), K, width, height)
    assert alpha.max() > 0.2
    ref = frames_to_uint8(img[0])
    assert np.abs(png.astype(int) - ref.astype(int)).max() <= 1
