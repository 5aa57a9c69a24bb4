"""Capture readers (INRIA, nerfstudio, gsplat + COLMAP): poses, intrinsics, splat frame, scale, checks.

An embedded room is written in each layout by independent writers (tests/_captures_fixtures.py) in a
non-metric, tilted capture frame; the readers must give back the room's cameras and Gaussians up to
the yaw and offset dyn3d's capture world is free to choose, and refuse every bad capture in one line.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from _captures_fixtures import (
    METRES_PER_UNIT,
    capture_frame,
    garden_splat,
    move_poses,
    write_colmap,
    write_inria,
    write_room_captures,
)

from dyn3d.scenes import load_scene, make_room
from dyn3d.scenes.captures import (
    CaptureOptions,
    MissingScaleError,
    detect_layout,
    load_capture,
    read_colmap_model,
    view_coverage,
)
from dyn3d.scenes.captures.similarity import apply_to_poses
from dyn3d.scenes.scannetpp import SceneFormatError

pytestmark = pytest.mark.usefixtures("one_thread")
GARDEN = Path(__file__).resolve().parents[2] / "shared" / "data" / "test_garden.npz"
LAYOUT_OF = {"inria": "inria", "nerfstudio": "nerfstudio", "gsplat": "gsplat", "gsplat_text": "gsplat"}


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    root = tmp_path_factory.mktemp("captures")
    room_dir = make_room(0, root / "rooms", num_gaussians=1500)
    return load_scene(room_dir), write_room_captures(room_dir, root / "caps")


def true_up() -> tuple[float, float, float]:
    u = capture_frame()[:3, :3] @ np.array([0.0, 0.0, 1.0])
    return tuple(u / np.linalg.norm(u))


def metric(path: Path, **kw) -> object:
    return load_capture(path, CaptureOptions(metres_per_unit=METRES_PER_UNIT, up=true_up(), **kw))


def test_layouts_are_detected(room, tmp_path):
    _, caps = room
    assert {k: detect_layout(p) for k, p in caps.items()} == LAYOUT_OF
    assert detect_layout(tmp_path) is None
    with pytest.raises(SceneFormatError, match="not a capture"):
        load_capture(tmp_path, CaptureOptions(metres_per_unit=1.0))
    (tmp_path / "cameras.json").write_text("[]")
    (tmp_path / "splat.ply").write_text("")
    with pytest.raises(SceneFormatError, match="several capture layouts"):
        detect_layout(tmp_path)


@pytest.mark.parametrize("layout", list(LAYOUT_OF))
def test_cameras_and_splat_round_trip(room, layout):
    """World = native world moved by a rigid yaw + offset: same metric cameras, intrinsics, Gaussians."""
    native, caps = room
    sc = metric(caps[layout])
    A = sc.capture_to_world @ capture_frame()  # native metric world -> this capture's world
    assert np.cbrt(np.linalg.det(A[:3, :3])) == pytest.approx(1.0, abs=1e-9)
    assert A[:3, :3] @ np.array([0.0, 0, 1]) == pytest.approx([0, 0, 1], abs=1e-9)  # up is up
    np.testing.assert_allclose(sc.capture_c2w, apply_to_poses(A, native.capture_c2w), atol=1e-6)
    assert (sc.intrinsics.fx, sc.intrinsics.cx, sc.intrinsics.width) == pytest.approx(
        (native.intrinsics.fx, native.intrinsics.cx, native.intrinsics.width))
    assert sc.world["metres_per_unit"] == pytest.approx(METRES_PER_UNIT)
    assert sc.objects == [] and "B7" in sc.skipped_types and "B1" not in sc.skipped_types
    # the renderer sees the same room from the same camera: world_to_splat is right
    g_cap, g_nat = sc.load_gaussians(), native.load_gaussians()
    K = torch.as_tensor(native.intrinsics.scaled(24, 16).K, dtype=torch.float32)
    vm_n = torch.linalg.inv(torch.as_tensor(native.capture_c2w[5])).float()
    vm_c = torch.linalg.inv(torch.as_tensor(sc.capture_c2w[5])).float()
    img_n, _, _ = g_nat.render(vm_n, K, 24, 16, render_mode="RGB+ED")
    img_c, _, _ = g_cap.render(vm_c, K, 24, 16, render_mode="RGB+ED")
    assert (img_c - img_n).abs().max().item() < 2e-3  # colour and metric depth


def test_scale_from_a_known_distance(room):
    native, caps = room
    d = float(np.linalg.norm(native.capture_c2w[0, :3, 3] - native.capture_c2w[20, :3, 3]))
    for layout, a in (("inria", "frame_00000"), ("nerfstudio", "frame_00000")):  # stem of images/frame_00000.png
        sc = load_capture(caps[layout], CaptureOptions(known_distance=(a, "frame_00020", d)))
        assert sc.world["metres_per_unit"] == pytest.approx(METRES_PER_UNIT, rel=1e-9)
        assert "--known-distance" in sc.world["scale_source"]
    with pytest.raises(SceneFormatError, match="'nope' is not a camera of this capture"):
        load_capture(caps["inria"], CaptureOptions(known_distance=("nope", "frame_00020", d)))


def test_no_scale_is_refused_naming_the_flags(room):
    _, caps = room
    for p in caps.values():
        with pytest.raises(MissingScaleError) as e:
            load_capture(p)
        assert "--metres-per-unit" in str(e.value) and "--known-distance" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ValueError, match="not both"):
        CaptureOptions(metres_per_unit=1.0, known_distance=("a", "b", 1.0))


def test_up_from_the_cameras_mean_up(room):
    _, caps = room
    sc = load_capture(caps["nerfstudio"], CaptureOptions(metres_per_unit=METRES_PER_UNIT))
    angle = math.degrees(math.acos(float(np.clip(np.dot(sc.world["up_capture"], true_up()), -1, 1))))
    assert angle < 6.0  # the cameras look 8-25° down: their mean up leans a few degrees off the true one
    assert sc.world["up_source"] == "the cameras' mean up vector"
    assert abs(sc.bounds[0, 2]) < 0.3  # the floor estimate puts the floor near z = 0


def test_rotation_centre_is_a_capture_camera_in_free_space(room):
    _, caps = room
    sc = metric(caps["inria"])
    dist = np.linalg.norm(sc.capture_c2w[:, :3, 3] - sc.center, axis=1)
    assert dist.min() == 0.0
    assert sc.world["rotation_centre_clearance_m"] >= 0.2


def test_colmap_binary_and_text_agree(room):
    _, caps = room
    b = read_colmap_model(caps["gsplat"] / "sparse" / "0")
    t = read_colmap_model(caps["gsplat_text"] / "sparse" / "0")
    assert b.image_names == t.image_names and b.cameras == t.cameras
    np.testing.assert_allclose(b.camera_to_world(), t.camera_to_world(), atol=1e-12)
    np.testing.assert_allclose(b.points, t.points, atol=1e-12)


def test_truncated_colmap_names_the_file(room, tmp_path):
    _, caps = room
    src = caps["gsplat"] / "sparse" / "0"
    dst = tmp_path / "sparse"
    dst.mkdir()
    for f in src.iterdir():
        (dst / f.name).write_bytes(f.read_bytes())
    (dst / "images.bin").write_bytes((src / "images.bin").read_bytes()[:-9])
    with pytest.raises(SceneFormatError, match=r"images\.bin: truncated"):
        read_colmap_model(dst)


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_bad_captures_fail_in_one_line(room, tmp_path):
    native, caps = room
    opts = CaptureOptions(metres_per_unit=METRES_PER_UNIT)
    cases = {}
    p = _copy(caps["inria"], tmp_path / "no_cams")
    (p / "cameras.json").unlink()
    cases["no_cams"] = (p, r"cameras\.json: file not found")
    p = _copy(caps["inria"], tmp_path / "sh")
    (p / "cfg_args").write_text("Namespace(sh_degree=3, white_background=False)")
    cases["sh"] = (p, "SH degree 0 .* cfg_args declares sh_degree=3")
    p = _copy(caps["inria"], tmp_path / "nan")
    cams = json.loads((p / "cameras.json").read_text())
    cams[3]["position"][1] = float("nan")
    (p / "cameras.json").write_text(json.dumps(cams))
    cases["nan"] = (p, "non-finite")
    p = _copy(caps["inria"], tmp_path / "away")
    cams = json.loads((p / "cameras.json").read_text())
    for c in cams:  # the cameras moved 200 units away from the splat
        c["position"] = (np.asarray(c["position"]) + [200.0, 0, 0]).tolist()
    (p / "cameras.json").write_text(json.dumps(cams))
    cases["away"] = (p, "cameras look outside the splat")
    p = _copy(caps["gsplat"], tmp_path / "ckpt_frame")
    ck = torch.load(next((p / "ckpts").glob("*.pt")), weights_only=True)
    ck["splats"]["means"] = ck["splats"]["means"] * 3.0 + 5.0
    torch.save(ck, next((p / "ckpts").glob("*.pt")))
    cases["ckpt_frame"] = (p, "do not line up")
    p = _copy(caps["nerfstudio"], tmp_path / "ns_no_dp")
    (p / "dataparser_transforms.json").unlink()
    cases["ns_no_dp"] = (p, r"dataparser_transforms\.json: file not found")
    for name, (path, pattern) in cases.items():
        with pytest.raises(SceneFormatError, match=pattern) as e:
            load_capture(path, opts)
        assert "\n" not in str(e.value), name


def test_trajectory_leaving_the_support_is_named(room):
    _, caps = room
    sc = metric(caps["inria"])
    inside = np.asarray(sc.capture_c2w[:20])
    outside = inside.copy()
    outside[:, :3, 3] += np.array([0.0, 0.0, 40.0])  # 40 m above the room, looking sideways into nothing
    got = sc.trajectory_problems({"inside": inside, "outside": outside}, k=4)
    assert list(got) == ["outside"] and "leaves the splat's support" in got["outside"]


def test_view_coverage_counts_cells():
    from dyn3d.scenes.scannetpp import CaptureIntrinsics

    intr = CaptureIntrinsics(40, 40, 40, 30, 80, 60)
    left = np.stack(np.meshgrid(np.linspace(-2, -0.05, 30), np.linspace(-2, 2, 30), [2.0]), -1).reshape(-1, 3)
    assert view_coverage(np.eye(4), intr, left) == pytest.approx(0.5)


@pytest.mark.skipif(not GARDEN.is_file(), reason="../shared/data/test_garden.npz not present")
def test_garden_as_an_inria_capture(tmp_path):
    """gsplat's garden points (attributes seeded as gsplat's tests do) and its three cameras."""
    from dyn3d.geometry import counterfactual_trajectories

    g, c2w, Ks, W, H = garden_splat(GARDEN)
    names = ["cam0", "cam1", "cam2"]
    K = Ks[0].copy()
    K[0, 2], K[1, 2] = W / 2, H / 2  # the INRIA layout has a centred principal point
    write_inria(tmp_path / "garden", g, c2w, names, K, W, H)
    d01 = float(np.linalg.norm(c2w[0, :3, 3] - c2w[1, :3, 3]))
    sc = load_capture(tmp_path / "garden", CaptureOptions(known_distance=("cam0", "cam1", 2.0)))
    assert sc.world["metres_per_unit"] == pytest.approx(2.0 / d01)
    moved = np.linalg.norm(sc.capture_c2w[0, :3, 3] - sc.capture_c2w[1, :3, 3])
    assert moved == pytest.approx(2.0)
    gs = sc.load_gaussians()
    Kt = torch.as_tensor(sc.intrinsics.scaled(81, 52).K, dtype=torch.float32)
    _, alpha, _ = gs.render(torch.linalg.inv(torch.as_tensor(sc.capture_c2w)).float(), Kt, 81, 52)
    assert (alpha > 0.5).float().mean().item() > 0.5  # every camera looks at the garden
    trajs = counterfactual_trajectories(sc.capture_c2w, *sc.bounds, num_clusters=3,
                                        frames={"fast": 20, "smooth": 30, "slow": 40, "rotation": 40, "translation": 20},
                                        **sc.trajectory_defaults())
    assert set(trajs) == {"fast", "smooth", "slow", "rotation", "translation"}
    np.testing.assert_allclose(trajs["rotation"][0, :3, 3].numpy(), sc.center + [0, 0, 0.1])
    assert sc.world["rotation_centre_camera"] in names


def test_move_poses_matches_library():
    S = capture_frame()
    c2w = np.tile(np.eye(4), (2, 1, 1))
    c2w[1, :3, 3] = [1.0, 2.0, 3.0]
    np.testing.assert_allclose(move_poses(S, c2w), apply_to_poses(S, c2w), atol=1e-12)


def test_colmap_text_with_distortion_reads_pinhole_part(tmp_path):
    c2w = np.tile(np.eye(4), (2, 1, 1))
    c2w[1, :3, 3] = [0.5, 0.0, 0.0]
    write_colmap(tmp_path, c2w, ["a.png", "b.png"], np.array([[100.0, 0, 50], [0, 90, 40], [0, 0, 1]]), 100, 80,
                 np.zeros((3, 3)), binary=False)
    m = read_colmap_model(tmp_path)
    assert m.cameras[1].pinhole == (100.0, 90.0, 50.0, 40.0)
    np.testing.assert_allclose(m.camera_to_world(), c2w, atol=1e-12)


def test_rebuild_digest_follows_the_capture_files(room, tmp_path):
    from dyn3d.scenes.captures import capture_input_files, capture_inputs_digest, write_capture_spec

    _, caps = room
    src = _copy(caps["gsplat"], tmp_path / "cap")
    names = sorted(p.name for p in capture_input_files(src))
    assert names == ["cameras.bin", "ckpt_6999_rank0.pt", "images.bin", "points3D.bin"]
    spec = write_capture_spec(src, tmp_path / "specs", CaptureOptions(metres_per_unit=METRES_PER_UNIT))
    a = capture_inputs_digest(spec)
    assert capture_inputs_digest(spec) == a
    ck = next((src / "ckpts").glob("*.pt"))
    ck.write_bytes(ck.read_bytes() + b"\0")
    b = capture_inputs_digest(spec)
    write_capture_spec(src, tmp_path / "specs", CaptureOptions(metres_per_unit=0.5))  # another scale
    assert len({a, b, capture_inputs_digest(spec)}) == 3


def test_scene_inspect_prints_a_capture(room, capsys):
    from dyn3d.cli import main

    _, caps = room
    assert main(["scene", "inspect", str(caps["nerfstudio"])]) == 0
    out = capsys.readouterr().out
    assert "nerfstudio capture" in out and "62 (images/frame_00000.png" in out and "metric scale: not given" in out
    assert main(["scene", "inspect", str(caps["gsplat_text"]), "--metres-per-unit", str(METRES_PER_UNIT)]) == 0
    out = capsys.readouterr().out
    assert "normalisation cameras+pca" in out and "0.37 m per unit" in out and "rotation centre" in out
    assert main(["scene", "inspect", str(caps["inria"]), "--known-distance", "frame_00000", "nope", "1"]) == 1
    assert "FAILED" in capsys.readouterr().out
