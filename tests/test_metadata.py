"""Per-video metadata: visibility, directions, distances and statistics against hand values."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from _scenes_fixtures import cv_pose, write_fixture

from dyn3d.bench.metadata import (
    METADATA_FIELDS,
    SCHEMA_VERSION,
    MetadataFormatError,
    build_metadata,
    delta_d_bucket,
    load_metadata,
    metadata_path,
    run_lengths,
    save_metadata,
)
from dyn3d.scenes.scannetpp import (
    CaptureIntrinsics,
    Scene,
    SceneObject,
    load_scene,
    obb_from_annotation,
)

K = [[100.0, 0.0, 50.0], [0.0, 100.0, 50.0], [0.0, 0.0, 1.0]]
W = H = 100


def _obj(object_id: int, label: str, centroid, lengths) -> SceneObject:
    c, l, R, corners, lo, hi = obb_from_annotation(
        {"centroid": centroid, "axesLengths": lengths, "normalizedAxes": [1, 0, 0, 0, 1, 0, 0, 0, 1]}
    )
    return SceneObject(object_id, label, c, l, R, corners, lo, hi)


@pytest.fixture()
def scene() -> Scene:
    objects = [
        _obj(3, "box", [0.0, 5.0, 1.0], [1.0, 1.0, 1.0]),  # A
        _obj(8, "lamp", [3.0, -0.5, 1.0], [0.4, 0.4, 0.4]),  # B
        _obj(9, "plant", [-2.0, -2.0, 1.0], [0.4, 0.4, 0.4]),  # C
    ]
    return Scene("hand", Path("."), objects, np.eye(4)[None], ["x"],
                 CaptureIntrinsics(100, 100, 50, 50, W, H), np.array([[-5.0, -5, 0], [5, 8, 3]]))  # fmt: skip


# Cameras all look along world +y (heading 90°) from hand-placed centres. Box A spans
# x ∈ [−0.5, 0.5], y ∈ [4.5, 5.5], z ∈ [0.5, 1.5]; with fx = 100, cx = 50 and W = 100 a corner at
# camera depth 5.5 is inside for camera x ∈ (−3.25, 3.25], hence the hand verdicts below.
CENTRES = [
    ([0.0, 0.0, 1.0], True), ([1.0, 0.0, 1.0], True), ([2.0, 0.0, 1.0], True),
    ([3.0, 0.0, 1.0], True), ([3.2, 0.0, 1.0], True), ([3.3, 0.0, 1.0], False),
    ([4.0, 0.0, 1.0], False), ([-3.2, 0.0, 1.0], True), ([-3.3, 0.0, 1.0], False),
    ([0.0, 4.4, 1.0], True),   # near corners at depth 0.1 fall outside, far ones (1.1) inside
    ([0.0, 5.0, 1.0], False),  # inside the box: corners at depth ±0.5 project outside the image
    ([0.0, 5.46, 1.0], False),  # corners at depth 0.04 < 0.05 m and behind
    ([0.0, 6.0, 1.0], False),  # the box is behind the camera
]  # fmt: skip
KEYFRAMES = [0, 1, 9]


@pytest.fixture()
def c2w() -> np.ndarray:
    return np.stack([cv_pose(p, 90.0) for p, _ in CENTRES])


@pytest.fixture()
def meta(scene, c2w) -> dict:
    return build_metadata(scene, "smooth", c2w, fps=30, width=W, height=H, K=K,
                          keyframe_indices=KEYFRAMES, keyframe_depths={0: np.full((H, W), 4.0)})  # fmt: skip


def test_fields_exactly_as_the_spec(meta):
    assert list(meta) == [*METADATA_FIELDS, "camera_to_world"]
    assert meta["schema_version"] == SCHEMA_VERSION
    assert set(meta["camera_motion"]) == {
        "total_distance", "displacement_distance", "displacement_vector_world",
        "displacement_vector", "rotation_angle", "average_speed", "start_position", "end_position",
    }  # fmt: skip
    assert set(meta["keyframes"]) == {"sampler", "k", "alpha", "indices", "delta_d_m", "delta_d_bucket"}
    obj = meta["objects"][0]
    assert set(obj) == {"object_id", "label", "centroid", "obb", "visible_frames", "per_keyframe"}
    assert set(obj["obb"]) == {"axes_lengths", "rotation", "corners", "min", "max"}
    assert set(obj["per_keyframe"][0]) >= {
        "frame_index", "visible", "cam_xyz", "distance_centroid_m", "distance_closest_m",
        "direction_8", "direction_4",
    }  # fmt: skip
    assert meta["intrinsics"] == {"fx": 100.0, "fy": 100.0, "cx": 50.0, "cy": 50.0}
    assert (meta["num_frames"], meta["fps"], meta["width"], meta["height"]) == (13, 30.0, W, H)
    assert meta["duration_s"] == round(13 / 30, 6)
    assert meta["trajectory_type"] == "smooth"
    assert meta["poses_file"] == "video_smooth.json"


def test_visibility_matches_the_hand_count(meta):
    hand = [v for _, v in CENTRES]
    assert meta["objects"][0]["visible_frames"] == run_lengths(hand) == [[0, 4], [7, 7], [9, 9]]
    assert [p["visible"] for p in meta["objects"][0]["per_keyframe"]] == [True, True, True]


def test_directions_and_distances_match_hand_values(meta):
    a, b, c = meta["objects"]
    k0, k1, k9 = a["per_keyframe"]
    assert k0["cam_xyz"] == pytest.approx([0.0, 0.0, 5.0], abs=1e-9)
    assert (k0["direction_8"], k0["direction_4"]) == ("Front", "Front-Right")  # φ = 0
    assert (k0["distance_centroid_m"], k0["distance_closest_m"]) == pytest.approx((5.0, 4.5))
    assert k1["cam_xyz"] == pytest.approx([-1.0, 0.0, 5.0], abs=1e-9)
    assert (k1["direction_8"], k1["direction_4"]) == ("Front", "Front-Left")  # φ = −11.3°
    assert k1["azimuth_deg"] == pytest.approx(math.degrees(math.atan2(-1, 5)), abs=1e-6)
    assert k1["distance_centroid_m"] == pytest.approx(math.sqrt(26), abs=1e-6)
    assert k1["distance_closest_m"] == pytest.approx(math.sqrt(20.5), abs=1e-6)
    assert (k9["distance_centroid_m"], k9["distance_closest_m"]) == pytest.approx((0.6, 0.1))
    b0 = b["per_keyframe"][0]  # (3, −0.5) seen from (0, 0) facing +y: x = 3, z = −0.5
    assert (b0["direction_8"], b0["direction_4"]) == ("Right", "Rear-Right")  # φ = 99.5°
    assert b0["distance_centroid_m"] == pytest.approx(math.sqrt(9.25), abs=1e-6)
    assert b0["distance_closest_m"] == pytest.approx(math.sqrt(2.8**2 + 0.3**2), abs=1e-6)
    assert not b0["visible"]
    c0 = c["per_keyframe"][0]  # (−2, −2): φ = −135°
    assert (c0["direction_8"], c0["direction_4"]) == ("Rear-Left", "Rear-Left")
    # rendered depth at the projected centroid; null for a centroid behind the camera
    assert k0["rendered_depth_m"] == 4.0 and b0["rendered_depth_m"] is None
    assert "rendered_depth_m" not in k1


def test_inter_object_distances(meta):
    d = meta["inter_object_distances"]
    assert d["object_ids"] == [3, 8, 9]
    hand = [[0.0, math.sqrt(39.25), math.sqrt(53.0)], [math.sqrt(39.25), 0.0, math.sqrt(27.25)],
            [math.sqrt(53.0), math.sqrt(27.25), 0.0]]  # fmt: skip
    np.testing.assert_allclose(d["centroid_m"], hand, atol=1e-6)


def test_camera_motion_and_keyframes(meta, c2w):
    cm = meta["camera_motion"]
    hand_path = 1 + 1 + 1 + 0.2 + 0.1 + 0.7 + 7.2 + 0.1 + 5.5 + 0.6 + 0.46 + 0.54
    assert cm["total_distance"] == pytest.approx(hand_path, abs=1e-6)
    assert cm["displacement_distance"] == pytest.approx(6.0)
    assert cm["displacement_vector_world"] == pytest.approx([0.0, 6.0, 0.0], abs=1e-9)
    assert cm["displacement_vector"] == pytest.approx([0.0, 0.0, 6.0], abs=1e-9)  # forward (D8)
    assert cm["rotation_angle"] == pytest.approx(0.0, abs=1e-6)
    assert cm["average_speed"] == pytest.approx(hand_path / (13 / 30), abs=1e-5)
    assert cm["start_position"] == [0.0, 0.0, 1.0] and cm["end_position"] == [0.0, 6.0, 1.0]
    kf = meta["keyframes"]
    assert kf["indices"] == KEYFRAMES and kf["k"] == 3 and kf["sampler"] == "se3fps"
    assert kf["delta_d_m"] == pytest.approx((1.0 + math.sqrt(1 + 4.4**2)) / 2, abs=1e-6)
    assert kf["delta_d_bucket"] == 2.0
    np.testing.assert_array_equal(np.asarray(meta["camera_to_world"]), c2w)


def test_delta_d_bucket_edges():
    assert [delta_d_bucket(v) for v in (0.0, 0.22, 0.2237, 0.5, 0.7072, 1.41, 1.4143, 3.16, 3.17, 9.0)] == [
        0.1, 0.1, 0.5, 0.5, 1.0, 1.0, 2.0, 2.0, 5.0, 5.0,
    ]  # fmt: skip
    assert delta_d_bucket(math.sqrt(0.1 * 0.5)) == 0.5  # on the edge → the higher bucket
    with pytest.raises(ValueError, match="delta_d"):
        delta_d_bucket(float("nan"))


def test_save_load_round_trip(tmp_path, meta):
    path = metadata_path(tmp_path, "hand", "smooth")
    assert path == tmp_path / "hand" / "video_smooth.meta.json"
    save_metadata(path, meta)
    first = path.read_bytes()
    loaded = load_metadata(path)
    assert loaded == json.loads(json.dumps(meta))
    save_metadata(path, loaded)
    assert path.read_bytes() == first


def test_unknown_version_and_bad_files_refused(tmp_path, meta):
    path = tmp_path / "m.json"
    path.write_text(json.dumps({**meta, "schema_version": 99}))
    with pytest.raises(MetadataFormatError, match=r"m.json: unsupported schema_version 99; this dyn3d reads schema_version 1"):
        load_metadata(path)
    path.write_text(json.dumps({k: v for k, v in meta.items() if k != "schema_version"}))
    with pytest.raises(MetadataFormatError, match="'schema_version' missing"):
        load_metadata(path)
    path.write_text(json.dumps({k: v for k, v in meta.items() if k != "keyframes"}))
    with pytest.raises(MetadataFormatError, match="field 'keyframes' missing"):
        load_metadata(path)
    path.write_text("{")
    with pytest.raises(MetadataFormatError, match="not valid JSON"):
        load_metadata(path)
    with pytest.raises(MetadataFormatError, match="file not found"):
        load_metadata(tmp_path / "nope.json")


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"keyframe_indices": [0, 0, 3]}, "keyframe_indices"),
        ({"keyframe_indices": [0, 13]}, "keyframe_indices"),
        ({"fps": 0}, "fps"),
        ({"width": 0}, "width"),
        ({"K": [[1, 0], [0, 1]]}, "K:"),
        ({"trajectory_name": "patrol"}, "trajectory_type is required"),
    ],
)
def test_bad_arguments(scene, c2w, kwargs, message):
    args = {"trajectory_name": "smooth", "fps": 30, "width": W, "height": H, "K": K, "keyframe_indices": [0, 2]}
    args.update(kwargs)
    name = args.pop("trajectory_name")
    with pytest.raises(ValueError, match=message):
        build_metadata(scene, name, c2w, **args)


def test_bad_poses_rejected(scene, c2w):
    c2w = c2w.copy()
    c2w[4, 0, 0] = np.nan
    with pytest.raises(ValueError, match=r"c2w\[4\]"):
        build_metadata(scene, "fast", c2w, fps=30, width=W, height=H, K=K, keyframe_indices=[0, 1])


def test_metadata_from_the_scannetpp_fixture(tmp_path):
    """The loader's boxes flow into the metadata unchanged (incl. the row-wise transpose)."""
    s = load_scene(write_fixture(tmp_path))
    c2w = np.stack([cv_pose([1.0, -2.0, 1.0], 90.0), cv_pose([1.0, -1.0, 1.0], 90.0)])
    meta = build_metadata(s, "custom", c2w, fps=30, width=W, height=H, K={"fx": 100, "fy": 100, "cx": 50, "cy": 50},
                          keyframe_indices=[0, 1], trajectory_type="rig")  # fmt: skip
    table = next(o for o in meta["objects"] if o["object_id"] == 5)
    np.testing.assert_allclose(table["obb"]["rotation"], [[0, 1, 0], [0, 0, 1], [1, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(np.subtract(table["obb"]["max"], table["obb"]["min"]), [0.6, 0.4, 2.0], atol=1e-9)
    # table centre (1, 0.5, 1) seen from (1, −2, 1) looking +y: straight ahead at 2.5 m
    assert table["per_keyframe"][0]["cam_xyz"] == pytest.approx([0.0, 0.0, 2.5], abs=1e-9)
    assert table["per_keyframe"][0]["distance_closest_m"] == pytest.approx(2.3)
    assert meta["trajectory_type"] == "rig"


def test_scene_without_objects_and_float32_poses(scene, c2w):
    empty = Scene("empty", Path("."), [], scene.capture_c2w, ["x"], scene.intrinsics, scene.bounds)
    meta = build_metadata(empty, "rotation", c2w.astype(np.float32), fps=30, width=W, height=H, K=K,
                          keyframe_indices=[0, 12], include_poses=False)  # fmt: skip
    assert meta["objects"] == [] and meta["inter_object_distances"] == {"object_ids": [], "centroid_m": []}
    assert "camera_to_world" not in meta
    assert meta["camera_motion"]["displacement_distance"] == pytest.approx(6.0, abs=1e-5)


def test_depth_map_of_the_wrong_size_is_refused(scene, c2w):
    with pytest.raises(ValueError, match=r"depth map has shape \(10, 10\)"):
        build_metadata(scene, "smooth", c2w, fps=30, width=W, height=H, K=K, keyframe_indices=[0],
                       keyframe_depths={0: np.ones((10, 10))})  # fmt: skip
