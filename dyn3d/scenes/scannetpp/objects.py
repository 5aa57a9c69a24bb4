"""ScanNet++ objects: the label lists, :class:`SceneObject` and the decoding of ``segGroups`` boxes."""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Collection, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dyn3d.scenes.scannetpp.files import SceneFormatError, float_array

__all__ = [
    "BACKGROUND_LABELS",
    "BOOKKEEPING_LABELS",
    "DEFAULT_BACKGROUND_LABELS",
    "SceneObject",
    "obb_from_annotation",
    "object_labels",
    "parse_objects",
]

logger = logging.getLogger(__name__)

#: The 23 non-interactive background categories dyn3d removes (benchmark.md §4.2). The paper
#: removes 23 categories but does not publish them; this list mirrors the count and is dyn3d's
#: provisional choice. Matching is on the lower-cased, stripped raw ScanNet++ label.
DEFAULT_BACKGROUND_LABELS: tuple[str, ...] = (
    "wall",
    "floor",
    "ceiling",
    "ceiling beam",
    "beam",
    "pillar",
    "column",
    "pipe",
    "doorframe",
    "door frame",
    "window frame",
    "window sill",
    "windowsill",
    "skirting board",
    "baseboard",
    "wall panel",
    "stairs",
    "staircase",
    "railing",
    "blinds",
    "curtain",
    "ceiling light",
    "cable",
)
BACKGROUND_LABELS = DEFAULT_BACKGROUND_LABELS

#: Annotator bookkeeping labels of ScanNet++ (not objects); always dropped, counted separately.
BOOKKEEPING_LABELS: tuple[str, ...] = ("remove", "split", "object", "unknown")

#: Valid range of every OBB axis length in metres (benchmark.md §4.2).
MIN_AXIS_LENGTH_M = 0.02
MAX_AXIS_LENGTH_M = 15.0
#: Tolerances of the OBB checks. The corners' axis-aligned bounds must reproduce the stored
#: min/max; ScanNet++ writes full float precision, 1 mm leaves room for re-serialised files.
OBB_MINMAX_ATOL_M = 1e-3
ORTHONORMAL_ATOL = 1e-4


@dataclass(frozen=True, eq=False)  # numpy fields: identity equality, hashable
class SceneObject:
    """One annotated object with its oriented box in the ScanNet++ world (metres).

    Attributes:
        object_id: ``objectId`` of the segGroup (instance id, unique in the scene).
        label: raw label, stripped (original case kept).
        centroid: box centre ``[3]``.
        axes_lengths: **full** extents along the box axes ``[3]``.
        rotation: ``[3, 3]`` with the box axes as **columns** (``normalizedAxes`` is stored
            row-wise, so this is ``reshape(3, 3).T``); orthonormal, det +1.
        corners: ``[8, 3]`` corners in :func:`dyn3d.geometry.box_corners` order.
        min: axis-aligned lower bound of the corners ``[3]``.
        max: axis-aligned upper bound of the corners ``[3]``.
    """

    object_id: int
    label: str
    centroid: np.ndarray
    axes_lengths: np.ndarray
    rotation: np.ndarray
    corners: np.ndarray
    min: np.ndarray
    max: np.ndarray

    @property
    def obb(self) -> dict[str, list]:
        """The box as plain lists (the metadata ``obb`` layout, benchmark.md §3.2)."""
        return {
            "axes_lengths": self.axes_lengths.tolist(),
            "rotation": self.rotation.tolist(),
            "corners": self.corners.tolist(),
            "min": self.min.tolist(),
            "max": self.max.tolist(),
        }


def obb_from_annotation(
    obb: dict[str, Any], *, check_minmax: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Decode a ScanNet++ ``obb`` dict into ``(centroid, axes_lengths, rotation, corners, min, max)``.

    ``normalizedAxes[3i:3i+3]`` is axis i (row-wise storage), so the rotation with the axes as
    columns is ``reshape(3, 3).T``. Checks: every field present and finite; axis lengths in
    [0.02, 15] m; axes orthonormal with det +1; the corners' bounds reproduce ``min``/``max``
    (when stored) — the check that catches a forgotten transpose.

    Raises:
        ValueError: naming the field and value of the first defect.

    Example:
        >>> c, l, R, corners, lo, hi = obb_from_annotation({
        ...     "centroid": [1.0, 2.0, 0.5], "axesLengths": [2.0, 1.0, 1.0],
        ...     "normalizedAxes": [0, 1, 0, -1, 0, 0, 0, 0, 1],
        ...     "min": [0.5, 1.0, 0.0], "max": [1.5, 3.0, 1.0]})
        >>> R[:, 0].tolist()  # axis 0 (length 2 m) points along world +y
        [0.0, 1.0, 0.0]
        >>> corners.shape
        (8, 3)
    """
    if not isinstance(obb, dict):
        raise ValueError(f"obb is not an object: {obb!r}")
    fields = {"centroid": 3, "axesLengths": 3, "normalizedAxes": 9}
    values: dict[str, np.ndarray] = {}
    for name, n in fields.items():
        if name not in obb:
            raise ValueError(f"obb.{name} missing")
        arr = float_array(obb[name], n)
        if arr is None:
            raise ValueError(f"obb.{name} must be {n} numbers, got {obb[name]!r}")
        if not np.isfinite(arr).all():
            raise ValueError(f"obb.{name} not finite: {arr.tolist()}")
        values[name] = arr
    centroid, lengths = values["centroid"], values["axesLengths"]
    bad = (lengths < MIN_AXIS_LENGTH_M) | (lengths > MAX_AXIS_LENGTH_M)
    if bad.any():
        raise ValueError(
            f"obb.axesLengths degenerate {lengths.tolist()} "
            f"(each must be in [{MIN_AXIS_LENGTH_M}, {MAX_AXIS_LENGTH_M}] m)"
        )
    rotation = values["normalizedAxes"].reshape(3, 3).T.copy()
    ortho = np.abs(rotation.T @ rotation - np.eye(3)).max()
    if ortho > ORTHONORMAL_ATOL:
        raise ValueError(
            f"obb.normalizedAxes not orthonormal (max |RᵀR − I| = {ortho:.3g}): "
            f"{values['normalizedAxes'].tolist()}"
        )
    det = float(np.linalg.det(rotation))
    if det < 0:
        raise ValueError(f"obb.normalizedAxes is a reflection (det {det:.3f}), expected det +1")
    corners = _box_corners(centroid, lengths, rotation)
    lo, hi = corners.min(0), corners.max(0)
    if check_minmax:
        for name, ref in (("min", lo), ("max", hi)):
            if name not in obb:
                continue
            stored = float_array(obb[name], 3)
            if stored is None or not np.isfinite(stored).all():
                raise ValueError(f"obb.{name} must be 3 finite numbers, got {obb[name]!r}")
            if not np.allclose(stored, ref, rtol=0.0, atol=OBB_MINMAX_ATOL_M):
                raise ValueError(
                    f"obb.{name} {stored.tolist()} is not reproduced by the box corners "
                    f"{ref.round(4).tolist()} (normalizedAxes must be stored row-wise)"
                )
    return centroid, lengths, rotation, corners, lo, hi


def _box_corners(centroid: np.ndarray, lengths: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    import torch

    from dyn3d.geometry import box_corners

    out = box_corners(
        torch.as_tensor(centroid, dtype=torch.float64),
        torch.as_tensor(lengths, dtype=torch.float64),
        torch.as_tensor(rotation, dtype=torch.float64),
    )
    return out.numpy().astype(np.float64)


def parse_objects(
    path: Path,
    data: Any,
    *,
    background_labels: Collection[str],
    labels: Collection[str] | None,
    skipped: Counter,
    details: list[str],
) -> list[SceneObject]:
    """The foreground objects of a parsed ``segments_anno.json`` (``data``), sorted by id.

    Background and bookkeeping labels are dropped; an object with a bad id, label or box is
    skipped, counted in ``skipped`` (reason → count), described in ``details`` and logged.

    Raises:
        SceneFormatError: ``segGroups`` is missing or not a list.
    """
    if not isinstance(data, dict) or "segGroups" not in data:
        raise SceneFormatError(f"{path}: field 'segGroups' missing (top-level keys: "
                               f"{sorted(data) if isinstance(data, dict) else type(data).__name__})")
    groups = data["segGroups"]
    if not isinstance(groups, list):
        raise SceneFormatError(f"{path}: field 'segGroups' must be a list, got {type(groups).__name__}")
    background = {s.strip().lower() for s in background_labels}
    bookkeeping = set(BOOKKEEPING_LABELS)
    allowed = None if labels is None else {s.strip().lower() for s in labels}

    def skip(reason: str, what: str) -> None:
        skipped[reason] += 1
        line = f"{path}: segGroups[{index}] {what}: skipped ({reason})"
        details.append(line)
        logger.warning(line)

    objects: dict[int, SceneObject] = {}
    for index, group in enumerate(groups):  # noqa: B007 - index is read by skip()
        if not isinstance(group, dict):
            skip("malformed group", f"is {type(group).__name__}")
            continue
        raw_id = group.get("objectId", group.get("id"))
        if isinstance(raw_id, bool) or not isinstance(raw_id, (int, float)) or (
            isinstance(raw_id, float) and not raw_id.is_integer()
        ):
            skip("bad object id", f"objectId={raw_id!r}")
            continue
        object_id = int(raw_id)
        label = group.get("label")
        if not isinstance(label, str) or not label.strip():
            skip("unknown label", f"objectId={object_id} label={label!r}")
            continue
        key = label.strip().lower()
        if key in background:
            skipped["background"] += 1
            continue
        if key in bookkeeping:
            skipped["bookkeeping label"] += 1
            continue
        if allowed is not None and key not in allowed:
            skip("unknown label", f"objectId={object_id} label={label!r}")
            continue
        if "obb" not in group:
            skip("missing obb", f"objectId={object_id} label={label!r}")
            continue
        try:
            centroid, lengths, rotation, corners, lo, hi = obb_from_annotation(group["obb"])
        except ValueError as exc:
            skip("bad obb", f"objectId={object_id} label={label!r}: {exc}")
            continue
        if object_id in objects:
            skip("duplicate object id", f"objectId={object_id} label={label!r}")
            continue
        objects[object_id] = SceneObject(
            object_id, label.strip(), centroid, lengths, rotation, corners, lo, hi
        )
    return [objects[k] for k in sorted(objects)]


def object_labels(objects: Sequence[SceneObject]) -> Counter:
    """Label → number of instances (lower-cased), for ambiguity filtering."""
    return Counter(o.label.lower() for o in objects)
