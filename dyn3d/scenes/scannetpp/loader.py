"""Load ScanNet++ scene folders into :class:`Scene` objects, and check a splatfacto run against the mesh."""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Collection, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dyn3d.io.paths import resolve_inside
from dyn3d.io.ply import UnsupportedPlyError, read_ply_vertices
from dyn3d.scenes.scannetpp.capture import (
    CaptureIntrinsics,
    parse_frames,
    parse_intrinsics,
    transforms_paths,
)
from dyn3d.scenes.scannetpp.files import (
    MESH_FILE,
    SEGMENTS_ANNO_FILE,
    TRANSFORMS_FILE,
    TRANSFORMS_UNDISTORTED_FILE,
    SceneFormatError,
    find_splatfacto_run,
    read_json,
)
from dyn3d.scenes.scannetpp.objects import DEFAULT_BACKGROUND_LABELS, SceneObject, parse_objects

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

    from dyn3d.render import GaussianScene

__all__ = ["REGISTRATION_TOLERANCE_M", "Scene", "load_scene", "load_scenes", "registration_error"]

logger = logging.getLogger(__name__)


@dataclass(eq=False)
class Scene:
    """A ScanNet++ scene in its metric world (z up, metres).

    Attributes:
        scene_id: folder name of the scene.
        root: the scene directory.
        objects: foreground objects (background and bookkeeping labels removed, bad boxes skipped),
            sorted by ``object_id``.
        capture_c2w: ``[M, 4, 4]`` float64 camera-to-world poses of the usable capture frames
            (``is_bad`` dropped), **OpenCV** axes, in file order (capture order for ScanNet++).
        capture_names: ``file_path`` of each pose in ``capture_c2w``.
        intrinsics: capture intrinsics (from ``transforms_undistorted.json`` when present).
        bounds: ``[2, 3]`` axis-aligned bounds of the mesh vertices (min, max).
        splat_run: the splatfacto run directory, or None when the scene has none.
        skipped: reason → count of skipped objects and frames (also logged).
        skipped_details: one line per skip, naming the file, the item and the value.
    """

    scene_id: str
    root: Path
    objects: list[SceneObject]
    capture_c2w: np.ndarray
    capture_names: list[str]
    intrinsics: CaptureIntrinsics
    bounds: np.ndarray
    splat_run: Path | None = None
    skipped: Counter = field(default_factory=Counter)
    skipped_details: list[str] = field(default_factory=list)
    _mesh: Any = field(default=None, repr=False)

    @property
    def mesh_path(self) -> Path:
        return self.root / MESH_FILE

    @property
    def mesh(self) -> trimesh.Trimesh:
        """The aligned mesh (loaded lazily with trimesh, then cached)."""
        if self._mesh is None:
            self._mesh = _load_mesh(self.mesh_path)
        return self._mesh

    @property
    def center(self) -> np.ndarray:
        """Centre of the mesh AABB ``[3]`` (the rotation trajectory's anchor, geometry.md §5.4)."""
        return 0.5 * (self.bounds[0] + self.bounds[1])

    def object(self, object_id: int) -> SceneObject:
        for obj in self.objects:
            if obj.object_id == object_id:
                return obj
        raise KeyError(f"scene {self.scene_id!r} has no object with object_id={object_id}")

    def load_gaussians(self, **kwargs: Any) -> GaussianScene:
        """The splatfacto run as a :class:`dyn3d.render.GaussianScene` (renders from metric poses).

        Keyword arguments go to :meth:`GaussianScene.from_nerfstudio`.
        """
        if self.splat_run is None:
            raise SceneFormatError(
                f"{self.root}: scene {self.scene_id!r} has no splatfacto run "
                "(looked for splatfacto/ and outputs/*/splatfacto/*/ with dataparser_transforms.json)"
            )
        from dyn3d.render import GaussianScene

        return GaussianScene.from_nerfstudio(self.splat_run, **kwargs)


def _load_mesh(path: Path) -> trimesh.Trimesh:
    import trimesh

    if not path.is_file():
        raise SceneFormatError(f"{path}: file not found")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for broken files
        raise SceneFormatError(f"{path}: cannot read mesh ({type(exc).__name__}: {exc})") from exc
    if len(mesh.vertices) == 0:
        raise SceneFormatError(f"{path}: mesh has no vertices")
    return mesh


def _mesh_bounds(path: Path) -> np.ndarray:
    """AABB of the mesh vertices ``[2, 3]``; reads only the vertex block when possible.

    Real ScanNet++ meshes have about a million vertices; the AABB needs only the vertex block,
    so :func:`dyn3d.io.ply.read_ply_vertices` reads it without building the trimesh object;
    trimesh reads the layouts it does not cover (ascii).
    """
    if not path.is_file():
        raise SceneFormatError(f"{path}: file not found")
    try:
        vertex = read_ply_vertices(path)
    except UnsupportedPlyError:
        verts = np.asarray(_load_mesh(path).vertices, dtype=np.float64)
    except ValueError as exc:
        raise SceneFormatError(str(exc)) from exc
    else:
        if not {"x", "y", "z"} <= set(vertex.dtype.names or ()):
            raise SceneFormatError(f"{path}: vertex element lacks x, y, z")
        verts = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1).astype(np.float64)
    if verts.shape[0] == 0 or not np.isfinite(verts).all():
        raise SceneFormatError(f"{path}: vertices are empty or not finite")
    return np.stack([verts.min(0), verts.max(0)]).astype(np.float64)


def _check_inside(root: Path, run: Path | None) -> None:
    """Every input a scene folder gives (annotations, poses, mesh, its own splatfacto run) must
    resolve inside it: a shared scene cannot make a build read, render or quote a file elsewhere.
    A link to another file of the folder is fine; an explicit ``splat_run`` is the caller's own."""
    where = f"scene {root}"
    for rel in (SEGMENTS_ANNO_FILE, TRANSFORMS_FILE, TRANSFORMS_UNDISTORTED_FILE, MESH_FILE):
        resolve_inside(root, rel, source=where, field="input file")
    if run is not None:
        rel_run = run.relative_to(root)
        resolve_inside(root, rel_run, source=where, field="splatfacto run")
        for f in sorted(run.rglob("*")):
            resolve_inside(root, f.relative_to(root), source=where, field="splatfacto run")


def load_scene(
    scene_dir: str | Path,
    *,
    background_labels: Collection[str] = DEFAULT_BACKGROUND_LABELS,
    labels: Collection[str] | None = None,
    splat_run: str | Path | None = None,
    include_test_frames: bool = False,
) -> Scene:
    """Load a ScanNet++-layout scene directory into one metric world.

    Args:
        scene_dir: ``<data_root>/data/<scene_id>`` (the folder name is the scene id).
        background_labels: labels (lower-cased, stripped) dropped as background; default: the 23 of
            :data:`DEFAULT_BACKGROUND_LABELS`.
        labels: optional vocabulary; when given, objects whose label is not in it are skipped as
            "unknown label". Empty or non-string labels are always skipped that way.
        splat_run: splatfacto run directory (default: :func:`find_splatfacto_run`).
        include_test_frames: also use ``test_frames`` as capture poses (default: ``frames`` only).

    Returns:
        The :class:`Scene`; objects sorted by id, capture poses in OpenCV axes.

    Raises:
        SceneFormatError: a required file is missing or malformed (names file, field, value).
    """
    root = Path(scene_dir)
    if not root.is_dir():
        raise SceneFormatError(f"{root}: scene directory not found")
    run = Path(splat_run) if splat_run is not None else find_splatfacto_run(root)
    _check_inside(root, run if splat_run is None else None)
    skipped: Counter = Counter()
    details: list[str] = []

    anno_path = root / SEGMENTS_ANNO_FILE
    objects = parse_objects(
        anno_path, read_json(anno_path), background_labels=background_labels, labels=labels,
        skipped=skipped, details=details,
    )  # fmt: skip

    poses_path, intr_path = transforms_paths(root)
    poses_data = read_json(poses_path)
    intr_data = poses_data if intr_path == poses_path else read_json(intr_path)
    intrinsics = parse_intrinsics(intr_path, intr_data)
    c2w, names = parse_frames(
        poses_path, poses_data, skipped=skipped, details=details,
        include_test_frames=include_test_frames,
    )  # fmt: skip

    bounds = _mesh_bounds(root / MESH_FILE)
    if run is not None and not (run / "dataparser_transforms.json").is_file():
        raise SceneFormatError(f"{run / 'dataparser_transforms.json'}: file not found")
    if not objects:
        logger.warning("%s: no foreground objects left after filtering (%s)", anno_path, dict(skipped))
    return Scene(root.name, root, objects, c2w, names, intrinsics, bounds, run, skipped, details)


def load_scenes(
    scene_dirs: Iterable[str | Path], **kwargs: Any
) -> tuple[list[Scene], dict[str, str]]:
    """Load several scenes; a scene that fails is reported, never fatal for the batch.

    Returns:
        ``(scenes, failures)`` with failures mapping the scene directory to the error message.
        Every failure is also logged.
    """
    scenes: list[Scene] = []
    failures: dict[str, str] = {}
    for d in scene_dirs:
        try:
            scenes.append(load_scene(d, **kwargs))
        except (ValueError, OSError) as exc:
            failures[str(d)] = f"{type(exc).__name__}: {exc}"
            logger.error("scene %s skipped: %s", d, exc)
    return scenes, failures


#: Registration check threshold (rasterizer.md §12.2): median metric distance from the Gaussian
#: means to the mesh surface.
REGISTRATION_TOLERANCE_M = 0.05


def registration_error(
    scene: Scene,
    gaussians: GaussianScene | None = None,
    *,
    num_gaussians: int = 4000,
    num_surface_points: int = 200_000,
    seed: int = 0,
) -> float:
    """Median distance (metres) from Gaussian means, mapped into the world, to the mesh surface.

    The check of rasterizer.md §12.2 that the splatfacto run and the mesh share one world (a wrong
    ``dataparser_transforms.json`` or a forgotten axis flip shows up as tens of centimetres). The
    means are mapped back with the inverse of the scene's ``world_to_normalized``; the surface is
    represented by ``num_surface_points`` area-uniform samples (KD-tree nearest neighbour), so the
    result is accurate to about the sample spacing (≈1 cm for a 150 m² room). Seeded, deterministic.

    Args:
        scene: the loaded scene (mesh read lazily).
        gaussians: its Gaussians (default: :meth:`Scene.load_gaussians`).
        num_gaussians: random subset of means used (all when the scene has fewer).
        num_surface_points: mesh surface samples.
        seed: seed of both subsets.

    Returns:
        The median distance in metres; compare with :data:`REGISTRATION_TOLERANCE_M`.
    """
    import torch
    import trimesh
    from scipy.spatial import cKDTree

    g = scene.load_gaussians() if gaussians is None else gaussians
    rng = np.random.Generator(np.random.PCG64(seed))
    means = g.means.detach().cpu().double().numpy()
    if len(means) == 0:
        raise ValueError(f"{scene.root}: the splatfacto run has no Gaussians")
    if len(means) > num_gaussians:
        means = means[rng.choice(len(means), num_gaussians, replace=False)]
    n2w = torch.linalg.inv(g.world_to_normalized.detach().cpu().double()).numpy()
    world = means @ n2w[:3, :3].T + n2w[:3, 3]
    surface, _ = trimesh.sample.sample_surface(scene.mesh, num_surface_points, seed=seed)
    dist, _ = cKDTree(np.asarray(surface)).query(world)
    return float(np.median(dist))
