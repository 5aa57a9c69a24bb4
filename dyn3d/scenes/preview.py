"""A PNG preview of a scene: top-down map (room, object boxes, capture poses) and rendered views."""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dyn3d.io.atomic import atomic_write_bytes
from dyn3d.scenes.scannetpp import Scene, SceneObject

__all__ = ["save_scene_preview"]


def _footprint(obj: SceneObject) -> np.ndarray:
    """The 4 floor-plane corners of a box's horizontal cross-section, in drawing order."""
    # the box axis closest to vertical is dropped; the other two span the footprint
    vertical = int(np.argmax(np.abs(obj.rotation[2])))
    a, b = [i for i in range(3) if i != vertical]
    ha = obj.rotation[:2, a] * obj.axes_lengths[a] / 2
    hb = obj.rotation[:2, b] * obj.axes_lengths[b] / 2
    c = obj.centroid[:2]
    return np.stack([c - ha - hb, c + ha - hb, c + ha + hb, c - ha + hb, c - ha - hb])


def save_scene_preview(
    scene: Scene,
    path: str | Path,
    *,
    num_views: int = 4,
    width: int = 256,
    trajectories: dict[str, np.ndarray] | None = None,
) -> Path:
    """Write a PNG: a top-down map plus ``num_views`` renders from capture poses (if Gaussians exist).

    Args:
        scene: a loaded scene.
        path: output PNG path.
        num_views: capture views rendered with :meth:`Scene.load_gaussians` (0: map only).
        width: render width in pixels (height follows the capture aspect ratio).
        trajectories: optional ``{name: c2w [N, 4, 4]}`` drawn on the map.

    Returns:
        ``path``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    views: list[np.ndarray] = []
    picks: Sequence[int] = []
    if num_views > 0 and scene.splat_run is not None:
        import torch

        from dyn3d.geometry import inverse

        height = max(1, round(width * scene.intrinsics.height / scene.intrinsics.width))
        K = torch.as_tensor(scene.intrinsics.scaled(width, height).K, dtype=torch.float32)
        gaussians = scene.load_gaussians()
        m = len(scene.capture_c2w)
        picks = sorted({int(round(i * (m - 1) / max(1, num_views - 1))) for i in range(num_views)})
        with torch.no_grad():
            for i in picks:
                vm = inverse(torch.as_tensor(scene.capture_c2w[i]))[None].float()
                img, _, _ = gaussians.render(vm, K, width, height)
                views.append(img[0, ..., :3].clamp(0, 1).numpy())
    cols = 1 + len(views)
    fig, axes = plt.subplots(1, cols, figsize=(4.2 * cols, 4.2), squeeze=False)
    ax = axes[0, 0]
    lo, hi = scene.bounds
    ax.add_patch(plt.Rectangle(lo[:2], *(hi - lo)[:2], fill=False, color="k", lw=1.5))
    for obj in scene.objects:
        fp = _footprint(obj)
        ax.plot(fp[:, 0], fp[:, 1], "-", color="tab:blue", lw=1)
        ax.text(*obj.centroid[:2], f"{obj.label}\n#{obj.object_id}", fontsize=6, ha="center", va="center")
    cam = scene.capture_c2w
    ax.plot(cam[:, 0, 3], cam[:, 1, 3], ".", color="tab:gray", ms=3, label="captures")
    ax.quiver(cam[:, 0, 3], cam[:, 1, 3], cam[:, 0, 2], cam[:, 1, 2], color="tab:gray",
              scale=25, width=0.003)  # fmt: skip
    for i in picks:
        ax.annotate(str(i), cam[i, :2, 3], fontsize=7, color="tab:red")
    for name, c2w in (trajectories or {}).items():
        c2w = np.asarray(c2w)
        ax.plot(c2w[:, 0, 3], c2w[:, 1, 3], "-", lw=1.2, label=name)
    ax.set_aspect("equal")
    ax.set_title(f"{scene.scene_id}: {len(scene.objects)} objects", fontsize=9)
    ax.legend(fontsize=6, loc="upper right")
    for k, (img, i) in enumerate(zip(views, picks)):
        axes[0, k + 1].imshow(img)
        axes[0, k + 1].set_title(f"capture {i}", fontsize=9)
        axes[0, k + 1].axis("off")
    fig.tight_layout()
    path = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=110, format=path.suffix[1:].lower() or None)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
