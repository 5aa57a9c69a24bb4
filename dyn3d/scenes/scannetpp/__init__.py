"""Read a ScanNet++ scene directory (plus a splatfacto run) into one metric world.

A scene directory holds, as users download it from ScanNet++ and train it with nerfstudio::

    <scene_dir>/
      scans/mesh_aligned_0.05.ply            aligned mesh, metric, z up
      scans/segments_anno.json               segGroups with oriented boxes (obb)
      dslr/nerfstudio/transforms.json        OpenGL camera-to-world poses, is_bad flags
      dslr/nerfstudio/transforms_undistorted.json   (optional) pinhole intrinsics, preferred
      splatfacto/ | outputs/<exp>/splatfacto/<timestamp>/   the splatfacto run (optional)

:func:`load_scene` returns a :class:`Scene` whose objects, capture poses and mesh bounds live in the
ScanNet++ world (metres, z up, OpenCV camera axes for poses); the Gaussians of the splatfacto run are
loaded on demand with :meth:`Scene.load_gaussians` and carry their ``dataparser_transforms.json``
so that :meth:`dyn3d.render.GaussianScene.render` takes metric world-to-camera matrices.

Malformed input never passes silently: a scene-level defect (missing file, unreadable JSON, wrong
field types) raises :class:`SceneFormatError` (a ``ValueError``) naming the file, field and value; an
object-level defect (NaN or degenerate box, min/max not reproduced, unknown label, duplicate id) and
a bad capture frame are skipped, logged and counted in :attr:`Scene.skipped`. :func:`load_scenes`
loads many scenes and reports (never raises for) the ones that fail. Skips are logged under the
``dyn3d.scenes.scannetpp`` logger.

Modules: :mod:`~dyn3d.scenes.scannetpp.files` (file names, :class:`SceneFormatError`, the splatfacto
run), :mod:`~dyn3d.scenes.scannetpp.objects` (labels, :class:`SceneObject`, boxes),
:mod:`~dyn3d.scenes.scannetpp.capture` (intrinsics, poses), :mod:`~dyn3d.scenes.scannetpp.loader`
(:class:`Scene`, :func:`load_scene`, :func:`registration_error`).
"""

from dyn3d.scenes.scannetpp.capture import CaptureIntrinsics
from dyn3d.scenes.scannetpp.files import (
    MESH_FILE,
    SEGMENTS_ANNO_FILE,
    TRANSFORMS_FILE,
    TRANSFORMS_UNDISTORTED_FILE,
    SceneFormatError,
    find_splatfacto_run,
)
from dyn3d.scenes.scannetpp.loader import (
    REGISTRATION_TOLERANCE_M,
    Scene,
    load_scene,
    load_scenes,
    registration_error,
)
from dyn3d.scenes.scannetpp.objects import (
    BACKGROUND_LABELS,
    BOOKKEEPING_LABELS,
    DEFAULT_BACKGROUND_LABELS,
    SceneObject,
    obb_from_annotation,
    object_labels,
)

__all__ = [
    "BACKGROUND_LABELS",
    "BOOKKEEPING_LABELS",
    "DEFAULT_BACKGROUND_LABELS",
    "CaptureIntrinsics",
    "MESH_FILE",
    "SEGMENTS_ANNO_FILE",
    "TRANSFORMS_FILE",
    "TRANSFORMS_UNDISTORTED_FILE",
    "REGISTRATION_TOLERANCE_M",
    "Scene",
    "SceneFormatError",
    "SceneObject",
    "find_splatfacto_run",
    "load_scene",
    "load_scenes",
    "obb_from_annotation",
    "object_labels",
    "registration_error",
]
