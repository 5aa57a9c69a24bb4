"""ScanNet++ loader: a hand-built fixture with known boxes, poses and defects."""

from __future__ import annotations

import json
import logging
import shutil

import numpy as np
import pytest
from _scenes_fixtures import (
    CAPTURE_CV,
    CHAIR,
    EXPECTED_SKIPS,
    INTRINSICS,
    MESH_BOUNDS,
    TABLE,
    write_fixture,
)

from dyn3d.scenes.scannetpp import (
    DEFAULT_BACKGROUND_LABELS,
    SceneFormatError,
    find_splatfacto_run,
    load_scene,
    load_scenes,
    obb_from_annotation,
)


@pytest.fixture()
def scene_dir(tmp_path):
    return write_fixture(tmp_path)


def test_background_list_has_the_papers_23_entries():
    assert len(DEFAULT_BACKGROUND_LABELS) == 23
    assert len(set(DEFAULT_BACKGROUND_LABELS)) == 23
    assert {"wall", "floor", "ceiling"} <= set(DEFAULT_BACKGROUND_LABELS)
    assert all(s == s.strip().lower() for s in DEFAULT_BACKGROUND_LABELS)


def test_objects_match_hand_values(scene_dir):
    scene = load_scene(scene_dir)
    assert scene.scene_id == "fixture0001"
    assert [o.object_id for o in scene.objects] == [1, 5]
    chair, table = scene.objects
    assert chair.label == "chair" and table.label == "Table"  # stripped, case kept
    for obj, ref in ((chair, CHAIR), (table, TABLE)):
        np.testing.assert_allclose(obj.centroid, ref["centroid"], atol=1e-12)
        np.testing.assert_allclose(obj.axes_lengths, ref["axes_lengths"], atol=1e-12)
        np.testing.assert_allclose(obj.rotation, ref["rotation"], atol=1e-12)
        np.testing.assert_allclose(obj.min, np.subtract(ref["centroid"], ref["half"]), atol=1e-12)
        np.testing.assert_allclose(obj.max, np.add(ref["centroid"], ref["half"]), atol=1e-12)
        assert obj.corners.shape == (8, 3)
        np.testing.assert_allclose(obj.corners.mean(0), ref["centroid"], atol=1e-12)


def test_row_wise_axes_are_transposed(scene_dir):
    table = load_scene(scene_dir).object(5)
    # axis 0 (2.0 m) is world z: the 2 m extent must be vertical, not along y (column reading)
    np.testing.assert_allclose(table.rotation[:, 0], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(table.max - table.min, [0.6, 0.4, 2.0], atol=1e-12)


def test_skips_are_counted_logged_and_do_not_kill_the_scene(scene_dir, caplog):
    with caplog.at_level(logging.WARNING, logger="dyn3d.scenes.scannetpp"):
        scene = load_scene(scene_dir)
    assert dict(scene.skipped) == EXPECTED_SKIPS
    text = caplog.text
    assert "segments_anno.json" in text and "objectId=11" in text and "not finite" in text
    assert "objectId=12" in text and "degenerate" in text
    assert "objectId=13" in text and "not reproduced" in text
    assert "frames[3].transform_matrix" in text
    assert any("duplicate object id" in d for d in scene.skipped_details)


def test_capture_poses_are_opencv_and_drop_is_bad(scene_dir):
    scene = load_scene(scene_dir)
    assert scene.capture_names == ["DSC00001.JPG", "DSC00003.JPG", "DSC00005.JPG"]
    np.testing.assert_allclose(scene.capture_c2w, np.stack(CAPTURE_CV), atol=1e-12)
    # an OpenCV camera looks along its +z column: capture 0 looks along world +x
    np.testing.assert_allclose(scene.capture_c2w[0, :3, 2], [1.0, 0.0, 0.0], atol=1e-12)
    intr = scene.intrinsics
    assert (intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height) == (
        INTRINSICS["fl_x"], INTRINSICS["fl_y"], INTRINSICS["cx"], INTRINSICS["cy"],
        INTRINSICS["w"], INTRINSICS["h"],
    )  # fmt: skip
    half = intr.scaled(64, 48)
    assert (half.fx, half.cx, half.width) == (50.0, 32.0, 64)


def test_bounds_and_lazy_mesh(scene_dir):
    scene = load_scene(scene_dir)
    np.testing.assert_allclose(scene.bounds, MESH_BOUNDS)
    np.testing.assert_allclose(scene.center, [2.0, 1.5, 1.25])
    assert scene._mesh is None
    assert len(scene.mesh.faces) == 12


def test_mesh_bounds_read_ascii_through_trimesh_and_refuse_a_truncated_mesh(scene_dir):
    import trimesh

    mesh = scene_dir / "scans" / "mesh_aligned_0.05.ply"
    # ascii is outside dyn3d.io.ply's reader (UnsupportedPlyError): trimesh reads it instead
    mesh.write_bytes(trimesh.creation.box(bounds=MESH_BOUNDS).export(file_type="ply", encoding="ascii"))
    np.testing.assert_allclose(load_scene(scene_dir).bounds, MESH_BOUNDS)
    binary = trimesh.creation.box(bounds=MESH_BOUNDS).export(file_type="ply")
    mesh.write_bytes(binary[: binary.index(b"end_header") + 11 + 20])  # 20 bytes of 8 vertices
    with pytest.raises(SceneFormatError, match=r"mesh_aligned_0.05.ply: truncated"):
        load_scene(scene_dir)


def test_label_vocabulary_and_custom_background(scene_dir):
    scene = load_scene(scene_dir, labels={"chair"})
    assert [o.label for o in scene.objects] == ["chair"]
    assert scene.skipped["unknown label"] == 7  # table, lamp, book, sofa, "", cup, bag
    scene = load_scene(scene_dir, background_labels=("chair",))
    # the wall is an object now, and the cup no longer collides with the chair's id
    assert [(o.object_id, o.label) for o in scene.objects] == [(1, "cup"), (5, "Table"), (9, "Wall")]


def test_undistorted_intrinsics_preferred(scene_dir):
    path = scene_dir / "dslr" / "nerfstudio" / "transforms_undistorted.json"
    data = json.loads((scene_dir / "dslr" / "nerfstudio" / "transforms.json").read_text())
    data.update(fl_x=90.0, fl_y=91.0)
    path.write_text(json.dumps(data))
    scene = load_scene(scene_dir)
    assert (scene.intrinsics.fx, scene.intrinsics.fy) == (90.0, 91.0)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: (d / "scans" / "segments_anno.json").unlink(), "segments_anno.json: file not found"),
        (lambda d: (d / "scans" / "segments_anno.json").write_text("{not json"), "not valid JSON"),
        (lambda d: (d / "scans" / "segments_anno.json").write_text('{"groups": []}'), "'segGroups' missing"),
        (lambda d: (d / "dslr" / "nerfstudio" / "transforms.json").unlink(), "transforms.json: file not found"),
        (lambda d: (d / "scans" / "mesh_aligned_0.05.ply").write_bytes(b"not a ply"), "mesh_aligned_0.05.ply"),
    ],
)
def test_scene_level_defects_raise_named_errors(scene_dir, mutate, message):
    mutate(scene_dir)
    with pytest.raises(SceneFormatError, match=message.replace("(", r"\(")):
        load_scene(scene_dir)


def test_intrinsics_defect_names_field_and_value(scene_dir):
    path = scene_dir / "dslr" / "nerfstudio" / "transforms.json"
    data = json.loads(path.read_text())
    data["fl_x"] = "wide"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"transforms.json: field 'fl_x' must be a positive number, got 'wide'"):
        load_scene(scene_dir)


def test_all_frames_bad_is_an_error(scene_dir):
    path = scene_dir / "dslr" / "nerfstudio" / "transforms.json"
    data = json.loads(path.read_text())
    for f in data["frames"]:
        f["is_bad"] = True
    path.write_text(json.dumps(data))
    with pytest.raises(SceneFormatError, match="no usable frames"):
        load_scene(scene_dir)


def test_load_scenes_reports_and_skips_bad_scenes(tmp_path):
    good = write_fixture(tmp_path, "scene_a")
    bad = write_fixture(tmp_path, "scene_b")
    (bad / "scans" / "segments_anno.json").write_text("[")
    missing = tmp_path / "scene_c"
    scenes, failures = load_scenes([good, bad, missing])
    assert [s.scene_id for s in scenes] == ["scene_a"]
    assert set(failures) == {str(bad), str(missing)}
    assert "not valid JSON" in failures[str(bad)]
    assert "scene directory not found" in failures[str(missing)]


def test_splatfacto_run_discovery(scene_dir):
    assert find_splatfacto_run(scene_dir) is None
    assert load_scene(scene_dir).splat_run is None
    with pytest.raises(SceneFormatError, match="no splatfacto run"):
        load_scene(scene_dir).load_gaussians()
    old = scene_dir / "outputs" / "exp" / "splatfacto" / "2024-01-01_000000"
    new = scene_dir / "outputs" / "exp" / "splatfacto" / "2024-05-01_000000"
    for run in (old, new):
        run.mkdir(parents=True)
        (run / "dataparser_transforms.json").write_text('{"transform": [], "scale": 1.0}')
    assert find_splatfacto_run(scene_dir) == new
    shutil.copytree(new, scene_dir / "splatfacto")
    assert find_splatfacto_run(scene_dir) == scene_dir / "splatfacto"


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("centroid", [0.0, 1.0], "obb.centroid must be 3 numbers"),
        ("axesLengths", [1.0, 20.0, 1.0], "degenerate"),
        ("normalizedAxes", [1, 0, 0, 0, 1, 0, 0, 0, 2], "not orthonormal"),
        ("normalizedAxes", [1, 0, 0, 0, 1, 0, 0, 0, -1], "reflection"),
        ("min", [0.0, 0.0, 0.1], "obb.min .* is not reproduced"),
    ],
)
def test_obb_defects(field, value, message):
    obb = {"centroid": [0.5, 0.5, 0.5], "axesLengths": [1.0, 1.0, 1.0],
           "normalizedAxes": [1, 0, 0, 0, 1, 0, 0, 0, 1], "min": [0, 0, 0], "max": [1, 1, 1]}  # fmt: skip
    obb_from_annotation(obb)
    obb[field] = value
    with pytest.raises(ValueError, match=message):
        obb_from_annotation(obb)


def test_three_by_four_transform_matrix_accepted(scene_dir):
    path = scene_dir / "dslr" / "nerfstudio" / "transforms.json"
    data = json.loads(path.read_text())
    data["frames"][0]["transform_matrix"] = data["frames"][0]["transform_matrix"][:3]
    path.write_text(json.dumps(data))
    np.testing.assert_allclose(load_scene(scene_dir).capture_c2w[0], CAPTURE_CV[0], atol=1e-12)
