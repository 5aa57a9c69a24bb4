"""The embedded synthetic room: same loader as real scenes, render checks, determinism."""

from __future__ import annotations

import hashlib
import json
from collections import Counter

import numpy as np
import pytest
import torch

from dyn3d.geometry import inverse
from dyn3d.scenes import DEFAULT_BACKGROUND_LABELS, load_scene
from dyn3d.scenes.synthetic import CATEGORIES, build_room, make_room

SEED = 11


@pytest.fixture(scope="module")
def room_dir(tmp_path_factory):
    return make_room(SEED, tmp_path_factory.mktemp("rooms"))


@pytest.fixture(scope="module")
def scene(room_dir):
    return load_scene(room_dir)


def _digest(root) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}  # fmt: skip


def test_layout_is_the_scannetpp_plus_splatfacto_layout(room_dir):
    for rel in ("scans/mesh_aligned_0.05.ply", "scans/segments_anno.json", "scans/segments.json",
                "dslr/nerfstudio/transforms.json", "splatfacto/splat.ply",
                "splatfacto/dataparser_transforms.json", "splatfacto/config.yml"):  # fmt: skip
        assert (room_dir / rel).is_file(), rel
    tf = json.loads((room_dir / "dslr/nerfstudio/transforms.json").read_text())
    assert {"fl_x", "fl_y", "cx", "cy", "w", "h", "frames", "test_frames"} <= set(tf)
    assert sum(f["is_bad"] for f in tf["frames"]) == 2
    dp = json.loads((room_dir / "splatfacto/dataparser_transforms.json").read_text())
    assert np.asarray(dp["transform"]).shape == (3, 4) and 0 < dp["scale"] < 1


def test_loader_reads_the_room(scene, room_dir):
    facts = json.loads((room_dir / "synthetic_room.json").read_text())
    assert scene.scene_id == f"synth_{SEED:05d}"
    assert 8 <= len(scene.objects) <= 15
    assert dict(scene.skipped) == {"background": 6, "is_bad frame": 2}  # floor, ceiling, 4 walls
    labels = Counter(o.label for o in scene.objects)
    assert set(labels) <= set(CATEGORIES) and not set(labels) & set(DEFAULT_BACKGROUND_LABELS)
    assert max(labels.values()) == 2 and len(labels) >= 6  # distinct categories, some twice
    assert scene.capture_c2w.shape == (62, 4, 4)
    size = np.asarray(facts["room_size"])
    assert ((size[:2] >= 4.0) & (size[:2] <= 8.0)).all()
    np.testing.assert_allclose(scene.bounds[1] - scene.bounds[0], size, atol=1e-5)
    assert scene.splat_run == room_dir / "splatfacto"


def _inside(points: np.ndarray, obj) -> np.ndarray:
    local = (points - obj.centroid) @ obj.rotation
    return (np.abs(local) <= obj.axes_lengths / 2 + 1e-9).all(-1)


def test_objects_rest_on_the_floor_inside_the_room_without_overlap(scene):
    lo, hi = scene.bounds
    g = np.linspace(-0.5, 0.5, 7)
    unit = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    for a in scene.objects:
        assert abs(a.min[2] - lo[2]) < 1e-5, (a.label, a.min)
        assert (a.min >= lo - 1e-6).all() and (a.max <= hi + 1e-6).all()
        pts = a.centroid + (unit * a.axes_lengths) @ a.rotation.T
        for b in scene.objects:
            if b is not a:
                assert not _inside(pts, b).any(), (a.label, b.label)
        # the box axes are orthonormal and not always in (width, depth, height) order
        np.testing.assert_allclose(a.rotation.T @ a.rotation, np.eye(3), atol=1e-5)  # 6-decimal file
    assert any(abs(o.rotation[2, 2]) < 0.5 for o in scene.objects)


def test_capture_ring_is_free_of_furniture(scene):
    centres = scene.capture_c2w[:, :3, 3]
    for obj in scene.objects:
        local = (centres - obj.centroid) @ obj.rotation
        excess = np.clip(np.abs(local) - obj.axes_lengths / 2, 0, None)
        assert np.linalg.norm(excess, axis=1).min() > 0.3, obj.label


def test_seeds_differ_and_are_valid():
    sizes = set()
    for seed in range(12):
        room = build_room(seed)
        assert 8 <= len(room.objects) <= 15
        assert max(Counter(o.label for o in room.objects).values()) == 2  # an ambiguous label
        sizes.add(tuple(np.round(room.size, 3)))
    assert len(sizes) == 12
    with pytest.raises(ValueError, match="seed"):
        build_room(-1)


@pytest.mark.slow
def test_same_seed_byte_identical_other_seed_different(tmp_path, room_dir):
    again = make_room(SEED, tmp_path / "a")
    assert _digest(again) == _digest(room_dir)
    other = make_room(SEED + 1, tmp_path / "b")
    d_other = _digest(other)
    assert set(d_other) == set(_digest(room_dir))
    same = {k for k, v in _digest(room_dir).items() if d_other[k] == v}
    assert same == {"splatfacto/config.yml", "dslr/train_test_lists.json"}  # settings, image names


# ------------------------------------------------------------------------------------------ render


def _segment_objects(room_dir) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """Object id of every mesh vertex (0 = room shell) from segments.json + segments_anno.json."""
    seg = np.asarray(json.loads((room_dir / "scans/segments.json").read_text())["segIndices"])
    anno = json.loads((room_dir / "scans/segments_anno.json").read_text())["segGroups"]
    seg_to_obj = np.zeros(seg.max() + 1, dtype=np.int64)
    for g in anno:
        if g["label"] not in DEFAULT_BACKGROUND_LABELS:
            seg_to_obj[g["segments"]] = g["objectId"]
    facts = json.loads((room_dir / "synthetic_room.json").read_text())
    return seg_to_obj[seg], {o["object_id"]: np.asarray(o["colour"]) for o in facts["objects"]}


def _ray_cast(mesh, c2w: np.ndarray, K: np.ndarray, w: int, h: int):
    """trimesh ray cast through the pixel centres: camera-z depth [H, W] (nan: miss) and faces."""
    jj, ii = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    d_cam = np.stack([(jj - K[0, 2]) / K[0, 0], (ii - K[1, 2]) / K[1, 1], np.ones_like(jj)], -1).reshape(-1, 3)
    d_world = d_cam @ c2w[:3, :3].T
    origins = np.repeat(c2w[None, :3, 3], len(d_world), 0)
    locs, ray_idx, tri_idx = mesh.ray.intersects_location(origins, d_world, multiple_hits=False)
    depth = np.full(h * w, np.nan)
    faces = np.full(h * w, -1)
    depth[ray_idx] = (locs - c2w[:3, 3]) @ c2w[:3, 2]
    faces[ray_idx] = tri_idx
    return depth.reshape(h, w), faces.reshape(h, w)


def _matches(rgb: np.ndarray, base: np.ndarray) -> np.ndarray:
    """Pixels whose colour is the object's base colour times a shading/texture factor."""
    f = rgb @ base / (base @ base)
    resid = np.linalg.norm(rgb - f[..., None] * base, axis=-1)
    return (resid < 0.08) & (f > 0.25) & (f < 1.35)


@pytest.mark.slow
def test_render_depth_and_object_colours(scene, room_dir):
    w, h = 96, 64
    intr = scene.intrinsics.scaled(w, h)
    K = intr.K
    gaussians = scene.load_gaussians()
    mesh = scene.mesh
    vert_obj, colours = _segment_objects(room_dir)
    face_to_obj = vert_obj[np.asarray(mesh.faces)[:, 0]]
    poses = scene.capture_c2w[::16]  # 4 views around the ring
    assert len(poses) == 4
    checked = 0
    for c2w in poses:
        with torch.no_grad():
            img, alpha, _ = gaussians.render(inverse(torch.as_tensor(c2w))[None].float(),
                                             torch.as_tensor(K).float(), w, h, render_mode="RGB+ED")  # fmt: skip
        rgb, ed, a = img[0, ..., :3].numpy(), img[0, ..., 3].numpy(), alpha[0, ..., 0].numpy()
        depth, faces = _ray_cast(mesh, c2w, K, w, h)
        covered = np.isfinite(depth) & (a > 0.5)
        assert covered.mean() > 0.95  # a closed room: every ray hits, every pixel is covered
        rel = np.abs(ed[covered] - depth[covered]) / depth[covered]
        assert np.median(rel) < 0.05, np.median(rel)
        hit_obj = np.where(faces >= 0, face_to_obj[np.clip(faces, 0, None)], 0)
        w2c = np.linalg.inv(c2w)
        for obj in scene.objects:
            n_hit = int((hit_obj == obj.object_id).sum())
            if n_hit < 12:  # not visible (occluded or out of view) by the ray cast
                continue
            cam = obj.corners @ w2c[:3, :3].T + w2c[:3, 3]
            front = cam[:, 2] > 0.05
            if front.sum() < 8:
                x0, y0, x1, y1 = 0, 0, w, h  # box straddles the camera plane: whole image
            else:
                uv = cam[:, :2] / cam[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
                x0, y0 = np.clip(np.floor(uv.min(0)).astype(int), 0, [w, h])
                x1, y1 = np.clip(np.ceil(uv.max(0)).astype(int), 0, [w, h])
            box = _matches(rgb[y0:y1, x0:x1], colours[obj.object_id])
            assert box.sum() >= max(4, 0.3 * n_hit), (obj.label, int(box.sum()), n_hit)
            # and the colour is really where the mesh says the object is
            mine = hit_obj == obj.object_id
            assert _matches(rgb[mine], colours[obj.object_id]).mean() > 0.5, obj.label
            checked += 1
    assert checked >= 4


def test_cli_scene_make_and_inspect(tmp_path, capsys):
    from dyn3d.cli import main

    assert main(["scene", "make", "--seed", "3", "4", "--out", str(tmp_path), "--num-gaussians", "2000"]) == 0
    out = capsys.readouterr().out
    assert "synth_00003" in out and "synth_00004" in out
    assert main(["scene", "inspect", str(tmp_path / "synth_00003"), "--preview", str(tmp_path / "p.png")]) == 0
    out = capsys.readouterr().out
    assert "objects:" in out and "skipped: background=6, is_bad frame=2" in out
    assert (tmp_path / "p.png").stat().st_size > 10_000
    assert main(["scene", "inspect", str(tmp_path / "missing")]) == 1
    assert "scene directory not found" in capsys.readouterr().out


@pytest.mark.parametrize("seed", [0, 4])
def test_counterfactual_trajectories_clear_the_furniture(tmp_path, seed):
    """The five paper trajectories of a room stay inside it, away from every object, and see them."""
    from dyn3d.bench.metadata import build_metadata
    from dyn3d.geometry import se3_fps
    from dyn3d.geometry.trajectory import counterfactual_trajectories

    s = load_scene(make_room(seed, tmp_path, num_gaussians=2000))
    trajs = counterfactual_trajectories(s.capture_c2w, s.bounds[0], s.bounds[1],
                                        vertices=np.asarray(s.mesh.vertices))  # fmt: skip
    K = s.intrinsics.scaled(160, 107).K
    seen: set[int] = set()
    for name, c2w in trajs.items():
        p = c2w[:, :3, 3].numpy()
        assert ((p > s.bounds[0] + 0.2) & (p < s.bounds[1] - 0.2)).all(), name
        for o in s.objects:
            excess = np.clip(np.abs((p - o.centroid) @ o.rotation) - o.axes_lengths / 2, 0, None)
            assert np.linalg.norm(excess, axis=1).min() > 0.3, (name, o.label)
        meta = build_metadata(s, name, c2w, fps=30, width=160, height=107, K=K,
                              keyframe_indices=se3_fps(c2w, 8).tolist())  # fmt: skip
        seen |= {o["object_id"] for o in meta["objects"] if o["visible_frames"]}
    assert seen == {o.object_id for o in s.objects}


def test_registration_check_passes_and_catches_a_wrong_transform(scene):
    from dyn3d.scenes import REGISTRATION_TOLERANCE_M, registration_error

    gaussians = scene.load_gaussians()
    assert registration_error(scene, gaussians, num_surface_points=100_000) < 0.5 * REGISTRATION_TOLERANCE_M
    with torch.no_grad():  # a 15 cm error in the dataparser translation
        gaussians.world_to_normalized[:3, 3] += 0.15 * gaussians.normalization_scale
    assert registration_error(scene, gaussians, num_surface_points=100_000) > 2 * REGISTRATION_TOLERANCE_M


def test_make_room_is_atomic_and_rejects_bad_arguments(tmp_path, monkeypatch):
    import dyn3d.scenes.synthetic.writer as writer

    def boom(*args, **kwargs):
        raise RuntimeError("interrupted")

    monkeypatch.setattr(writer, "_write_room", boom)
    with pytest.raises(RuntimeError, match="interrupted"):
        make_room(1, tmp_path)
    assert list(tmp_path.iterdir()) == []  # nothing half-written is left behind
    monkeypatch.undo()
    with pytest.raises(ValueError, match="num_gaussians"):
        make_room(1, tmp_path, num_gaussians=10)
    with pytest.raises(ValueError, match="seed"):
        make_room("a", tmp_path)


@pytest.mark.slow
def test_texture_gives_trackable_features(scene):
    """OpenCV corners + pyramidal LK on two renders 5 cm apart follow the parallax of the depth."""
    cv2 = pytest.importorskip("cv2")
    w, h = 160, 107
    K = scene.intrinsics.scaled(w, h).K
    gaussians = scene.load_gaussians()
    for i in (0, 31):
        c2w = scene.capture_c2w[i]
        moved = c2w.copy()
        moved[:3, 3] += 0.05 * c2w[:3, 0]  # 5 cm to the camera's right
        with torch.no_grad():
            img, _, _ = gaussians.render(inverse(torch.as_tensor(np.stack([c2w, moved]))).float(),
                                         torch.as_tensor(K).float(), w, h, render_mode="RGB+ED")  # fmt: skip
        grey = [cv2.cvtColor((x[..., :3].clamp(0, 1).numpy() * 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)
                for x in img]  # fmt: skip
        p0 = cv2.goodFeaturesToTrack(grey[0], 200, 0.01, 5)
        assert p0 is not None and len(p0) >= 40
        p1, status, _ = cv2.calcOpticalFlowPyrLK(grey[0], grey[1], p0, None)
        ok = status[:, 0] == 1
        assert ok.mean() > 0.8
        flow = (p1 - p0)[ok, 0]
        uv = np.clip(np.round(p0[ok, 0]).astype(int), 0, [w - 1, h - 1])
        depth = img[0, ..., 3].numpy()[uv[:, 1], uv[:, 0]]
        expected = -K[0, 0] * 0.05 / depth  # pure sideways translation: du = −fx·b/Z, dv = 0
        assert np.median(np.abs(flow[:, 0] - expected) / np.abs(expected)) < 0.25
        assert np.median(np.abs(flow[:, 1])) < 0.3


# ------------------------------------------------------------------------------------------ kinds


def _quad_distance(points_xy: np.ndarray, obj) -> np.ndarray:
    """Horizontal distance of points [P, 2] to an (upright) object box: the points at its centre height."""
    p = np.concatenate([points_xy, np.full((len(points_xy), 1), obj.centroid[2])], 1)
    excess = np.clip(np.abs((p - obj.centroid) @ obj.rotation) - obj.axes_lengths / 2, 0, None)
    return np.linalg.norm(excess, axis=1)


@pytest.mark.slow
@pytest.mark.parametrize("kind, seed", [("apartment", 1), ("corridor", 2), ("hall", 3)])
def test_larger_kinds_span_the_paper_range(tmp_path, kind, seed):
    """Apartments, corridors and halls: their size, free capture walk, and Δd reaching 2 m / 5 m."""
    from dyn3d.bench.metadata import build_metadata
    from dyn3d.geometry import se3_fps
    from dyn3d.geometry.trajectory import counterfactual_trajectories
    from dyn3d.scenes.synthetic import room_scene_id
    from dyn3d.spec import delta_d_bucket

    root = make_room(seed, tmp_path, kind=kind, num_gaussians=2000)
    assert root.name == room_scene_id(seed, kind) == f"synth_{kind}_{seed:05d}"
    s = load_scene(root)
    facts = json.loads((root / "synthetic_room.json").read_text())
    assert facts["kind"] == kind and len(s.objects) >= 8
    extent = s.bounds[1] - s.bounds[0]
    lo, hi = {"apartment": (10.5, 16.5), "corridor": (12.0, 28.0), "hall": (15.0, 25.0)}[kind]
    assert lo <= extent[0] <= hi, extent
    walls = [g for g in json.loads((root / "scans/segments_anno.json").read_text())["segGroups"] if g["label"] == "wall"]
    if kind == "apartment":  # doorways: each room's wall toward the corridor is cut, with a lintel over the gap
        assert sum(g["obb"]["min"][2] > 2.0 for g in walls) == 2
    # the capture walk keeps its clearance from every piece of furniture
    cams = s.capture_c2w[:, :3, 3]
    for o in s.objects:
        assert _quad_distance(cams[:, :2], o).min() > 0.35, o.label
    trajs = counterfactual_trajectories(s.capture_c2w, s.bounds[0], s.bounds[1], vertices=np.asarray(s.mesh.vertices),
                                        info=(info := {}))  # fmt: skip
    assert info["infeasible"] == {}  # all five types fit
    K = s.intrinsics.scaled(160, 107).K
    dd = {}
    for name in ("smooth", "translation"):
        kf = se3_fps(trajs[name], 8).tolist()
        dd[name] = build_metadata(s, name, trajs[name], fps=30, width=160, height=107, K=K,
                                  keyframe_indices=kf)["keyframes"]["delta_d_m"]  # fmt: skip
    # keyframe spacing of metres, as in the paper's ScanNet++ scenes (a room gives about 1 m)
    assert delta_d_bucket(dd["smooth"]) == {"apartment": 2.0, "corridor": 2.0, "hall": 5.0}[kind], dd
    assert dd["translation"] > 0.5


@pytest.mark.slow
def test_kind_mix_determinism_and_bad_kind(tmp_path):
    from dyn3d.scenes.synthetic import DEFAULT_KIND_MIX, KINDS, default_kind, make_synthetic_scenes

    assert set(DEFAULT_KIND_MIX) == set(KINDS) and [default_kind(s) for s in range(12)].count("hall") == 3
    a = make_synthetic_scenes(4, tmp_path / "a", num_gaussians=1000)
    assert [p.name for p in a] == ["synth_00000", "synth_apartment_00001", "synth_corridor_00002", "synth_hall_00003"]
    b = make_synthetic_scenes(4, tmp_path / "b", num_gaussians=1000)
    for x, y in zip(a, b, strict=True):
        assert _digest(x) == _digest(y), x.name  # same seed and kind: byte-identical
    # the same seed as another kind is another scene; a room keeps its old id and bytes
    hall0 = make_room(0, tmp_path / "c", kind="hall", num_gaussians=1000)
    assert _digest(hall0)["scans/segments_anno.json"] != _digest(a[0])["scans/segments_anno.json"]
    assert "kind" not in json.loads((a[0] / "synthetic_room.json").read_text())
    again = make_synthetic_scenes(4, tmp_path / "a", num_gaussians=1000)  # existing scenes are kept
    assert again == a
    from dyn3d.cli import main

    assert main(["scene", "make", "--seed", "5", "--kind", "corridor", "--out", str(tmp_path / "d"),
                 "--num-gaussians", "1000"]) == 0  # fmt: skip
    assert json.loads((tmp_path / "d" / "synth_corridor_00005" / "synthetic_room.json").read_text())["kind"] == "corridor"
    with pytest.raises(ValueError, match="kind"):
        make_room(0, tmp_path, kind="castle")
    with pytest.raises(ValueError, match="kind"):
        build_room(0, kind="castle")
