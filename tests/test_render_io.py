"""GaussianScene, PLY and nerfstudio IO, metric-world rendering, empty scenes and render_video."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from _render_fixtures import single_thread

from dyn3d.io.ply import read_gaussian_ply
from dyn3d.render import GaussianScene, rasterization, render_video
from dyn3d.render.nerfstudio import SPLATFACTO_EVAL_GREY, load_config_yaml, read_splatfacto_settings
from dyn3d.render.projection import quat_to_rotmat
from dyn3d.spec import SH_C0

_single_thread = pytest.fixture(autouse=True)(single_thread)


def _scene(n=50, degree=3, seed=0, **kw) -> GaussianScene:
    g = torch.Generator().manual_seed(seed)
    means = torch.cat([torch.rand(n, 2, generator=g) * 2 - 1, torch.rand(n, 1, generator=g) * 2 + 2], 1)
    return GaussianScene(means, torch.randn(n, 4, generator=g), torch.rand(n, 3, generator=g) - 3.5,
                         torch.randn(n, generator=g), torch.randn(n, (degree + 1) ** 2, 3, generator=g) * 0.3,
                         **kw)


def _K(w=32, h=24):
    return torch.tensor([[0.9 * w, 0, w / 2], [0, 0.9 * w, h / 2], [0, 0, 1]])


# ------------------------------------------------------------------ PLY
@pytest.mark.parametrize("degree", [0, 1, 2, 3])
@pytest.mark.parametrize("normals", [False, True])
def test_ply_round_trip_bit_exact(tmp_path, degree, normals):
    s = _scene(40, degree)
    p = s.to_ply(tmp_path / "a.ply", normals=normals)
    s2 = GaussianScene.from_ply(p)
    assert s2.sh_degree == degree
    for name in ("means", "quats", "log_scales", "logit_opacities", "sh_coeffs"):
        assert torch.equal(getattr(s, name), getattr(s2, name)), name
    p2 = s2.to_ply(tmp_path / "b.ply", normals=normals)
    assert p.read_bytes() == p2.read_bytes()


def test_ply_layout_is_channel_major_and_by_name(tmp_path):
    s = _scene(3, 1)
    p = s.to_ply(tmp_path / "a.ply", normals=True)
    text = p.read_bytes().split(b"end_header")[0].decode()
    props = [ln.split()[-1] for ln in text.splitlines() if ln.startswith("property")]
    assert props[:9] == ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    assert props[-8:] == ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    rec = np.frombuffer(p.read_bytes().split(b"end_header\n", 1)[1], dtype=np.dtype([(n, "<f4") for n in props]))
    # f_rest_{c·(K−1) + (k−1)} = channel c of basis k
    sh = s.sh_coeffs.detach().numpy()
    assert rec["f_rest_0"][1] == sh[1, 1, 0] and rec["f_rest_3"][1] == sh[1, 1, 1]
    assert rec["f_rest_8"][2] == sh[2, 3, 2]


def _write_ply(path, names, data, fmt="binary_little_endian", types=None, count=None, extra=b""):
    types = types or ["float"] * len(names)
    hdr = ["ply", f"format {fmt} 1.0", f"element vertex {len(data) if count is None else count}"]
    hdr += [f"property {t} {n}" for t, n in zip(types, names)] + ["end_header"]
    dt = np.dtype([(n, {"float": "<f4", "uchar": "u1"}[t]) for t, n in zip(types, names)])
    rec = np.zeros(len(data), dt)
    for i, n in enumerate(names):
        rec[n] = data[:, i]
    path.write_bytes(("\n".join(hdr) + "\n").encode() + rec.tobytes() + extra)
    return path


BASE = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
        "rot_0", "rot_1", "rot_2", "rot_3"]


def test_ply_reads_properties_by_name_in_any_order(tmp_path):
    rng = np.random.default_rng(0)
    names = BASE[::-1]
    data = rng.normal(size=(5, len(names))).astype(np.float32)
    ply = read_gaussian_ply(_write_ply(tmp_path / "r.ply", names, data))
    assert np.array_equal(ply.means[:, 0], data[:, names.index("x")])
    assert np.array_equal(ply.quats[:, 3], data[:, names.index("rot_3")])
    assert ply.sh_degree == 0


def test_ply_uchar_rgb_variant(tmp_path):
    names = ["x", "y", "z", "red", "green", "blue", "opacity", "scale_0", "scale_1", "scale_2",
             "rot_0", "rot_1", "rot_2", "rot_3"]
    types = ["float"] * 3 + ["uchar"] * 3 + ["float"] * 8
    data = np.array([[0, 0, 2, 255, 0, 51, 0, -3, -3, -3, 1, 0, 0, 0]], np.float32)
    s = GaussianScene.from_ply(_write_ply(tmp_path / "c.ply", names, data, types=types))
    rgb = s.sh_coeffs[0, 0] * SH_C0 + 0.5
    assert torch.allclose(rgb, torch.tensor([1.0, 0.0, 0.2]), atol=1e-6)
    s2 = GaussianScene.from_ply(s.to_ply(tmp_path / "d.ply", color_mode="rgb"))
    assert torch.allclose(s2.sh_coeffs, s.sh_coeffs, atol=1e-6)


def test_ply_dc_is_logit(tmp_path):
    data = np.array([[0, 0, 2, 0.0, 2.0, -1.0, 0, -3, -3, -3, 1, 0, 0, 0]], np.float32)
    ply = read_gaussian_ply(_write_ply(tmp_path / "l.ply", BASE, data), dc_is_logit=True)
    rgb = ply.sh_coeffs[0, 0] * SH_C0 + 0.5
    assert np.allclose(rgb, 1 / (1 + np.exp(-np.array([0.0, 2.0, -1.0]))), atol=1e-6)


@pytest.mark.parametrize(("case", "needle"), [
    ("missing", "'scale_1'"),
    ("rest_count", "'f_rest_*' count 4"),
    ("truncated", "truncated"),
    ("wrong_count", "count 4 does not match"),
    ("nan", "'opacity' has 1 non-finite"),
    ("inf", "'y' has 1 non-finite"),
    ("ascii", "unsupported PLY format 'ascii'"),
    ("not_ply", "not a PLY"),
])
def test_malformed_ply_raises_value_error_naming_file_and_property(tmp_path, case, needle):
    rng = np.random.default_rng(1)
    names, data, kw, extra = list(BASE), rng.normal(size=(3, len(BASE))).astype(np.float32), {}, b""
    if case == "missing":
        names.remove("scale_1")
        data = data[:, :-1]
    elif case == "rest_count":
        names += [f"f_rest_{i}" for i in range(4)]
        data = np.concatenate([data, np.zeros((3, 4), np.float32)], 1)
    elif case == "truncated":
        kw["count"] = 5
    elif case == "wrong_count":
        kw["count"] = 2
        extra = b""
        data = np.concatenate([data, data[:1]])
        kw["count"] = 4
        data = np.concatenate([data, data[:1]])  # 5 rows written, header says 4
    elif case == "nan":
        data[1, names.index("opacity")] = np.nan
    elif case == "inf":
        data[2, names.index("y")] = np.inf
    elif case == "ascii":
        kw["fmt"] = "ascii"
    path = _write_ply(tmp_path / f"{case}.ply", names, data, extra=extra, **kw)
    if case == "truncated":
        path.write_bytes(path.read_bytes()[:-7])
    if case == "not_ply":
        path.write_bytes(b"hello world")
    with pytest.raises(ValueError) as err:
        GaussianScene.from_ply(path)
    assert str(path) in str(err.value) and needle in str(err.value), str(err.value)


# ------------------------------------------------------------------ nerfstudio
def _similarity(seed=0, scale=0.37):
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(4, generator=g, dtype=torch.float64)
    m = torch.eye(4, dtype=torch.float64)
    m[:3, :3] = scale * quat_to_rotmat(q)
    m[:3, 3] = torch.tensor([0.3, -1.2, 0.5], dtype=torch.float64)
    return m


@pytest.mark.parametrize("background", [None, (1.0, 1.0, 1.0), SPLATFACTO_EVAL_GREY, (0.2, 0.4, 0.6)])
def test_nerfstudio_round_trip(tmp_path, background):
    bg = None if background is None else torch.tensor(background)
    s = _scene(30, 3, world_to_normalized=_similarity().float(), rasterize_mode="antialiased", background=bg)
    run = s.to_nerfstudio(tmp_path / "run")
    assert {p.name for p in run.iterdir()} == {"splat.ply", "dataparser_transforms.json", "config.yml"}
    dp = json.loads((run / "dataparser_transforms.json").read_text())
    assert np.asarray(dp["transform"]).shape == (3, 4) and dp["scale"] == pytest.approx(0.37, rel=1e-6)
    s2 = GaussianScene.from_nerfstudio(run)
    assert s2.rasterize_mode == "antialiased" and s2.sh_degree == 3
    assert torch.equal(s2.means, s.means) and torch.equal(s2.sh_coeffs, s.sh_coeffs)
    assert torch.allclose(s2.world_to_normalized, s.world_to_normalized, atol=1e-6)
    want = (0.0, 0.0, 0.0) if background is None else background
    assert s2.background.tolist() == pytest.approx(list(want), abs=1e-6)


def test_config_yml_with_python_tags_is_read_safely(tmp_path):
    cfg = tmp_path / "config.yml"
    cfg.write_text(
        "!!python/object:nerfstudio.engine.trainer.TrainerConfig\n"
        "output_dir: !!python/object/apply:pathlib.PosixPath\n- outputs\n"
        "pipeline: !!python/object:nerfstudio.pipelines.base_pipeline.VanillaPipelineConfig\n"
        "  _target: !!python/name:nerfstudio.pipelines.base_pipeline.VanillaPipeline ''\n"
        "  model: !!python/object:nerfstudio.models.splatfacto.SplatfactoModelConfig\n"
        "    background_color: random\n"
        "    sh_degree: 2\n"
        "    rasterize_mode: antialiased\n"
        "    camera_optimizer: !!python/object:nerfstudio.cameras.camera_optimizers.CameraOptimizerConfig\n"
        "      mode: SO3xR3\n"
        "    tup: !!python/tuple [1, 2]\n"
    )
    raw = load_config_yaml(cfg)
    assert raw["output_dir"] == ["outputs"] and raw["pipeline"]["model"]["tup"] == [1, 2]
    st = read_splatfacto_settings(cfg)
    assert (st.rasterize_mode, st.sh_degree, st.background_rgb) == ("antialiased", 2, SPLATFACTO_EVAL_GREY)
    cfg.write_text("pipeline:\n  model:\n    rasterize_mode: fancy\n")
    with pytest.raises(ValueError, match="rasterize_mode"):
        read_splatfacto_settings(cfg)


def test_from_nerfstudio_truncates_to_config_sh_degree_and_reports_missing_files(tmp_path):
    run = _scene(10, 3).to_nerfstudio(tmp_path / "run")
    cfg = (run / "config.yml").read_text().replace("sh_degree: 3", "sh_degree: 1")
    (run / "config.yml").write_text(cfg)
    assert GaussianScene.from_nerfstudio(run).sh_degree == 1
    (run / "dataparser_transforms.json").unlink()
    with pytest.raises(ValueError, match="dataparser_transforms.json"):
        GaussianScene.from_nerfstudio(run)


def test_render_metric_cameras_equals_gaussians_moved_to_metric_world():
    """Moving the cameras into the normalised frame equals moving degree-0 Gaussians out of it."""
    w2n = _similarity(1, scale=0.25)
    s_norm = _scene(80, 0, seed=3, world_to_normalized=w2n.float())
    n2w = torch.linalg.inv(w2n)
    sc = 0.25
    rot = (n2w[:3, :3] * sc).float()  # rotation part of T⁻¹
    means_w = (s_norm.means.double() @ n2w[:3, :3].T + n2w[:3, 3]).float()
    # quaternion of rot ∘ R(q): multiply the rotation matrices, convert back through scipy-free path
    r_world = rot @ quat_to_rotmat(s_norm.quats.detach())
    from scipy.spatial.transform import Rotation

    xyzw = Rotation.from_matrix(r_world.double().numpy()).as_quat()
    quats_w = torch.from_numpy(np.concatenate([xyzw[:, 3:], xyzw[:, :3]], 1)).float()
    s_metric = GaussianScene(means_w, quats_w, s_norm.log_scales.detach() - math.log(sc),
                             s_norm.logit_opacities.detach(), s_norm.sh_coeffs.detach())
    vm = torch.eye(4)[None].repeat(2, 1, 1)
    vm[:, :3, 3] = torch.tensor([[0.0, 0.0, 0.0], [0.1, 0.2, -0.3]])
    # cameras in the metric world that look at the Gaussians: place them with n2w
    cam_c2w_norm = torch.eye(4).repeat(2, 1, 1)
    cam_c2w_norm[1, :3, 3] = torch.tensor([0.1, -0.1, 0.2])
    cam_c2w_metric = n2w.float() @ cam_c2w_norm
    cam_c2w_metric[:, :3, :3] /= torch.linalg.det(cam_c2w_metric[:, :3, :3])[:, None, None] ** (1 / 3)
    viewmats = torch.linalg.inv(cam_c2w_metric)
    K = _K()
    with torch.no_grad():
        a, aa, _ = s_norm.render(viewmats, K, 32, 24, render_mode="RGB+ED")
        b, ba, _ = s_metric.render(viewmats, K, 32, 24, render_mode="RGB+ED")
    assert aa.max() > 0.3
    assert (a[..., :3] - b[..., :3]).abs().max() < 1e-4 and (aa - ba).abs().max() < 1e-4
    mask = aa[..., 0] > 0.5
    assert (a[..., 3][mask] - b[..., 3][mask]).abs().max() < 1e-3  # metres in both
    assert b[..., 3][mask].min() > 4.0  # depths are metric (normalised ones are 4x smaller)


def test_empty_scene_renders_background():
    s = GaussianScene(torch.zeros(0, 3), torch.zeros(0, 4), torch.zeros(0, 3), torch.zeros(0),
                      torch.zeros(0, 1, 3), background=torch.tensor([0.2, 0.5, 0.9]))
    img, alpha, meta = s.render(torch.eye(4), _K(), 32, 24, render_mode="RGB+ED")
    assert meta["n_isects"] == 0 and alpha.abs().max() == 0
    assert torch.allclose(img[..., :3], torch.tensor([0.2, 0.5, 0.9]).expand(1, 24, 32, 3))
    assert img[..., 3].abs().max() == 0
    bg = torch.tensor([[1.0, 0.0, 0.5]])
    img, alpha, _ = rasterization(torch.zeros(0, 3), torch.zeros(0, 4), torch.zeros(0, 3), torch.zeros(0),
                                  torch.zeros(0, 3), torch.eye(4)[None], _K()[None], 32, 24, backgrounds=bg)
    assert torch.equal(img, bg.expand(1, 24, 32, 3).contiguous())


def test_all_gaussians_culled_renders_background():
    s = _scene(20, background=torch.tensor([0.1, 0.1, 0.1]))
    vm = torch.eye(4)
    vm[2, 3] = -10.0  # everything behind the camera
    img, alpha, meta = s.render(vm, _K(), 32, 24)
    assert meta["n_isects"] == 0 and torch.allclose(img, torch.full_like(img, 0.1))
    # a training step on such a view still works: the image stays attached to the graph
    (img.sum() + alpha.sum()).backward()
    assert s.means.grad is not None and s.means.grad.abs().max() == 0


def test_render_video_selected_frames_and_mp4(tmp_path):
    s = _scene(60, 1, background=torch.tensor([1.0, 1.0, 1.0]))
    n = 5
    c2w = torch.eye(4).repeat(n, 1, 1)
    c2w[:, 0, 3] = torch.linspace(-0.2, 0.2, n)
    frames = render_video(s, c2w, _K(), 32, 24, tmp_path / "v.mp4", frame_indices=[4, 0], progress=False)
    assert frames.shape == (2, 24, 32, 3) and frames.dtype == np.uint8
    full = render_video(s, c2w, _K(), 32, 24, progress=False, batch_size=2)
    assert np.array_equal(frames[0], full[4]) and np.array_equal(frames[1], full[0])
    assert (tmp_path / "v.mp4").stat().st_size > 0
    import cv2

    cap = cv2.VideoCapture(str(tmp_path / "v.mp4"))
    count = 0
    while cap.read()[0]:
        count += 1
    assert count == 2
    with pytest.raises(ValueError, match="out of range"):
        render_video(s, c2w, _K(), 32, 24, frame_indices=[7], progress=False)


def test_scene_is_a_module_with_stored_activations():
    s = _scene(10, 2)
    names = {n for n, _ in s.named_parameters()}
    assert names == {"means", "quats", "log_scales", "logit_opacities", "sh_coeffs"}
    assert torch.allclose(s.scales, s.log_scales.exp()) and torch.allclose(s.opacities, s.logit_opacities.sigmoid())
    img, _, _ = s.render(torch.eye(4), _K(), 32, 24)
    img.sum().backward()
    assert s.means.grad is not None and s.sh_coeffs.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="similarity"):
        _scene(5, world_to_normalized=torch.diag(torch.tensor([1.0, 2.0, 1.0, 1.0])))
