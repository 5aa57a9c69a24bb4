"""Inputs that used to give silently wrong results (or a traceback) are refused with one message.

Each case names the file, the field and the value: log-scales whose ``exp`` overflows and empty
PLYs (black frames, rc 0), camera paths with a bad fov / size / rate / camera type or strings
for numbers, pose and transform files with strings for numbers, and question rows whose
``question`` or ``options`` have the wrong type.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dyn3d.cli import main
from dyn3d.io.ply import GaussianPly, write_gaussian_ply


def _ply(path: Path, n: int = 2, log_scale: float = -3.0) -> Path:
    if n == 0:  # write_gaussian_ply needs rows; a header-only file is what an empty export looks like
        props = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
                 "rot_0", "rot_1", "rot_2", "rot_3"]
        head = ["ply", "format binary_little_endian 1.0", "element vertex 0",
                *[f"property float {q}" for q in props], "end_header"]
        path.write_bytes(("\n".join(head) + "\n").encode())
        return path
    g = GaussianPly(np.zeros((n, 3), np.float32), np.tile(np.float32([1, 0, 0, 0]), (n, 1)),
                    np.full((n, 3), log_scale, np.float32), np.zeros(n, np.float32), np.zeros((n, 1, 3), np.float32))
    return write_gaussian_ply(path, g)


# ---------------------------------------------------------------------- Gaussians


def test_overflowing_log_scales_are_refused(tmp_path):
    from dyn3d.render import GaussianScene

    ok = GaussianScene.from_ply(_ply(tmp_path / "ok.ply", log_scale=80.0))  # exp(80) fits float32
    assert ok.num_gaussians == 2 and bool(ok.scales.isfinite().all())
    p = _ply(tmp_path / "big.ply", log_scale=100.0)
    import torch

    assert not bool(torch.exp(torch.tensor(100.0)).isfinite())  # what the old load rendered with
    with pytest.raises(ValueError, match=r"big\.ply: property 'scale_\*' .* = 100 in 2 Gaussian\(s\): exp overflows"):
        GaussianScene.from_ply(p)
    with pytest.raises(ValueError, match="exp overflows torch.float16"):
        GaussianScene.from_ply(_ply(tmp_path / "half.ply", log_scale=12.0), dtype=torch.float16)


def test_zero_gaussians_are_refused(tmp_path, capsys):
    from dyn3d.geometry import save_camera_path
    from dyn3d.render import GaussianScene

    p = _ply(tmp_path / "empty.ply", n=0)
    with pytest.raises(ValueError, match=r"empty\.ply: the PLY holds zero Gaussians"):
        GaussianScene.from_ply(p)
    import torch

    cam = tmp_path / "cam.json"
    save_camera_path(cam, torch.eye(4, dtype=torch.float64)[None].repeat(2, 1, 1), width=8, height=6,
                     fov_deg=60.0, fps=2)
    rc = main(["scene", "render", str(p), "--camera-path", str(cam), "--out", str(tmp_path / "o.mp4")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "zero Gaussians" in err[0]
    assert not (tmp_path / "o.mp4").exists()


# ---------------------------------------------------------------------- camera paths


def _camera_path(tmp_path: Path, **changes) -> Path:
    obj = {"camera_type": "perspective", "render_width": 8, "render_height": 6, "seconds": 1.0, "fps": 2.0,
           "camera_path": [{"camera_to_world": np.eye(4).reshape(-1).tolist(), "fov": 60.0, "aspect": 8 / 6}] * 2}
    frame_changes = changes.pop("frame", {})
    obj.update(changes)
    obj["camera_path"] = [{**f, **frame_changes} for f in obj["camera_path"]]
    for k in [k for k, v in obj.items() if v is None]:
        del obj[k]
    p = tmp_path / "camera_path.json"
    p.write_text(json.dumps(obj))
    return p


@pytest.mark.parametrize(
    "changes,pattern",
    [
        ({"frame": {"fov": 0.0}}, r"camera_path\[0\]\.fov' = 0.0: must be > 0"),
        ({"frame": {"fov": -10}}, r"camera_path\[0\]\.fov' = -10: must be > 0"),
        ({"frame": {"fov": 180}}, r"camera_path\[0\]\.fov' = 180: must be < 180"),
        ({"frame": {"fov": "60"}}, r"camera_path\[0\]\.fov' = '60': expected a number"),
        ({"frame": {"camera_to_world": ["1"] * 16}}, r"camera_path\[0\]\.camera_to_world must be 16 numbers"),
        ({"frame": {"aspect": 0}}, r"camera_path\[0\]\.aspect' = 0: must be > 0"),
        ({"render_width": 0}, r"field 'render_width' = 0: must be > 0"),
        ({"render_height": -6}, r"field 'render_height' = -6: must be > 0"),
        ({"render_width": "8"}, r"field 'render_width' = '8': expected an integer"),
        ({"render_width": 8.5}, r"field 'render_width' = 8.5: expected an integer"),
        ({"render_width": True}, r"field 'render_width' = True: expected an integer"),
        ({"fps": 0}, r"field 'fps' = 0: must be > 0"),
        ({"fps": "30"}, r"field 'fps' = '30': expected a number"),
        ({"seconds": 0, "fps": None}, r"field 'seconds' = 0 and no 'fps'"),
        ({"seconds": -1}, r"field 'seconds' = -1: must be >= 0"),
        ({"camera_type": "fisheye"}, r"field 'camera_type' = 'fisheye': only a pinhole camera"),
        ({"camera_type": "equirectangular"}, r"'camera_type' = 'equirectangular'"),
        ({"default_fov": "wide", "frame": {"fov": None}}, r"field 'default_fov' = 'wide': expected a number"),
    ],
)
def test_camera_path_values_are_checked(tmp_path, changes, pattern):
    from dyn3d.geometry import load_camera_path

    p = _camera_path(tmp_path, **changes)
    with pytest.raises(ValueError, match=r"camera_path\.json: .*" + pattern):
        load_camera_path(p)


def test_camera_path_top_level_must_be_an_object(tmp_path):
    from dyn3d.geometry import load_camera_path

    p = tmp_path / "c.json"
    p.write_text("[1, 2]")
    with pytest.raises(ValueError, match=r"c\.json: the top level must be a JSON object, got list"):
        load_camera_path(p)


def test_valid_camera_path_still_loads(tmp_path):
    from dyn3d.geometry import load_camera_path

    cam = load_camera_path(_camera_path(tmp_path, seconds=0))  # seconds 0 is fine with an fps
    assert (cam["width"], cam["height"], cam["fps"], cam["camera_type"]) == (8, 6, 2.0, "perspective")
    assert cam["fov_deg"].tolist() == [60.0, 60.0]


def test_render_cli_refuses_fisheye_in_one_line(tmp_path, capsys):
    p = _camera_path(tmp_path, camera_type="fisheye")
    rc = main(["scene", "render", str(_ply(tmp_path / "s.ply")), "--camera-path", str(p),
               "--out", str(tmp_path / "o.mp4")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "'camera_type' = 'fisheye'" in err[0]


# ---------------------------------------------------------------------- pose and transform files


def test_pose_file_strings_and_top_level(tmp_path):
    from dyn3d.io.poses import read_poses_json

    p = tmp_path / "video_fast.json"
    p.write_text(json.dumps({"frames": [{"camera_to_world": [["1", 0, 0, 0]] * 4}]}))
    with pytest.raises(ValueError, match=r"video_fast\.json: frames\[0\]\.camera_to_world: expected numbers"):
        read_poses_json(p)
    p.write_text("[]")
    with pytest.raises(ValueError, match="top level must be a JSON object"):
        read_poses_json(p)


def test_dataparser_transform_strings(tmp_path):
    from dyn3d.render.nerfstudio import read_dataparser_transforms

    p = tmp_path / "dataparser_transforms.json"
    p.write_text(json.dumps({"transform": [["1", "0", "0", "0"]] * 3, "scale": 1.0}))
    with pytest.raises(ValueError, match=r"dataparser_transforms\.json: 'transform': expected numbers"):
        read_dataparser_transforms(p)
    p.write_text(json.dumps({"transform": np.eye(4)[:3].tolist(), "scale": True}))
    with pytest.raises(ValueError, match="'scale' must be a positive number, got True"):
        read_dataparser_transforms(p)


def test_capture_transforms_strings_are_not_numbers():
    from dyn3d.scenes.scannetpp.files import float_array

    assert float_array(["1"] * 16, 16) is None and float_array([True] * 3, 3) is None
    assert float_array(list(range(16)), 16).shape == (16,)


# ---------------------------------------------------------------------- question rows


@pytest.mark.parametrize(
    "row,pattern",
    [
        ({"question": ["Q?"]}, r"field 'question' = \['Q\?'\]: expected a string"),
        ({"question": 3}, r"field 'question' = 3: expected a string"),
        ({"options": None}, r"field 'options' = None: expected a non-empty list of strings"),
        ({"options": []}, r"field 'options' = \[\]"),
        ({"options": "A. a"}, r"field 'options' = 'A. a'"),
        ({"options": ["A. a", 2]}, r"field 'options' = \['A. a', 2\]"),
    ],
)
def test_question_rows_are_typed(tmp_path, row, pattern):
    from dyn3d.eval.questions import load_questions

    q = {"id": 1, "scene_id": "s", "trajectory_name": "fast", "type_name": "B1", "question": "Q?\nA. a\nB. b",
         "correct_answer": "A", **row}
    p = tmp_path / "questions.jsonl"
    p.write_text(json.dumps({**q, "id": 0, "question": "ok\nA. a\nB. b", "options": ["A. a", "B. b"]}) + "\n"
                 + json.dumps(q) + "\n")
    with pytest.raises(ValueError, match=r"questions\.jsonl: line 2: " + pattern):
        load_questions(p)


# ---------------------------------------------------------------------- build QC of rendered frames


def test_render_problems_names_each_bad_frame():
    from dyn3d.bench.qc import render_problems

    assert render_problems([0, 1], [0.5, 0.0011], [True, True]) == []
    assert render_problems([3, 4, 7], [0.0009, float("nan"), 0.9], [True, True, False]) == [
        "frame 3 is entirely background (max alpha 0.0009 < 0.001)",
        "frame 4 has non-finite colour or depth",
        "frame 7 has non-finite colour or depth",
    ]


@pytest.mark.slow
def test_build_fails_a_scene_whose_every_video_shows_only_background(tmp_path):
    # one such video alone is left out and the others build: tests/test_build_qc_video.py
    import _build_fixtures as BF

    from dyn3d.bench.build import build

    (room,) = BF.make_rooms(tmp_path / "rooms", seeds=(0,), num_gaussians=400)

    def trajectories(scene, cfg):
        t = BF.short_trajectories(scene, cfg)
        for c2w in t.values():  # 10 km ahead of each view: the room is behind every camera
            c2w[:, :3, 3] += 1e4 * c2w[:, :3, 2]
        return t

    rep = build([room], tmp_path / "out", BF.tiny_config(), trajectory_fn=trajectories, progress=False,
                merge_outputs=False)
    msg = rep.failed[room.name]
    assert msg.startswith("QCError: QC failed for every video of synth_00000: smooth: frame "), msg
    assert "; rotation: frame " in msg and "entirely background (max alpha 0 < 0.001)" in msg
    assert not (tmp_path / "out" / "scenes" / room.name / "questions.jsonl").exists()
    assert not (tmp_path / "out" / "scenes" / room.name / "DONE.json").exists()


@pytest.mark.parametrize("flags,pattern", [
    (["--fps", "0"], "BuildConfig.fps = 0.0: must be > 0"),
    (["--fps", "-2"], "BuildConfig.fps = -2.0: must be > 0"),
    (["--width", "0", "--height", "32"], "resolution 0x32 too small"),
])
def test_build_cli_refuses_non_positive_rate_and_size(tmp_path, capsys, flags, pattern):
    rooms = tmp_path / "rooms"
    rooms.mkdir()
    rc = main(["bench", "build", "--scenes", str(rooms), "--out", str(tmp_path / "o"), *flags])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and pattern in err[0], err
