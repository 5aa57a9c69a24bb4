"""Top-down pictures of camera trajectories (matplotlib, Agg backend; no display needed)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["plot_trajectories"]


def plot_trajectories(
    trajectories: Mapping[str, Any],
    path: str | Path,
    *,
    keyframes: Mapping[str, Sequence[int]] | None = None,
    scene_min: Any = None,
    scene_max: Any = None,
    arrow_every: int = 15,
    title: str | None = None,
) -> Path:
    """Save a top-down (world x–y) PNG of camera trajectories with view directions and keyframes.

    Args:
        trajectories: ``{name: c2w [N, 4, 4]}`` (tensors or arrays; OpenCV camera axes, z-up world).
        path: output PNG file.
        keyframes: optional ``{name: indices}`` drawn as filled markers.
        scene_min, scene_max: optional scene bounds, drawn as a rectangle.
        arrow_every: draw the optical axis of every n-th frame.
        title: figure title.

    Returns:
        the written path.

    Example:
        >>> import tempfile, os
        >>> from dyn3d.geometry import rotation_in_place
        >>> f = plot_trajectories({"rotation": rotation_in_place([0.0, 0.0, 1.0])},
        ...                       os.path.join(tempfile.mkdtemp(), "t.png"))
        >>> f.stat().st_size > 0
        True
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if not trajectories:
        raise ValueError("trajectories: nothing to plot")
    fig, ax = plt.subplots(figsize=(6.4, 5.6), dpi=120)
    if scene_min is not None and scene_max is not None:
        lo = np.asarray(scene_min, dtype=np.float64).reshape(3)
        hi = np.asarray(scene_max, dtype=np.float64).reshape(3)
        ax.add_patch(plt.Rectangle(lo[:2], *(hi[:2] - lo[:2]), fill=False, ls="--", color="0.5", label="scene"))
    for i, (name, c2w) in enumerate(trajectories.items()):
        M = np.asarray(c2w.detach().cpu() if hasattr(c2w, "detach") else c2w, dtype=np.float64)
        if M.ndim != 3 or M.shape[1:] != (4, 4):
            raise ValueError(f"trajectories[{name!r}]: expected [N, 4, 4], got {M.shape}")
        color = f"C{i % 10}"
        t = M[:, :3, 3]
        ax.plot(t[:, 0], t[:, 1], "-", color=color, lw=1.5, label=f"{name} ({len(M)} frames)")
        ax.plot(t[:1, 0], t[:1, 1], "o", color=color, ms=6, mfc="white")
        step = max(1, int(arrow_every))
        z = M[::step, :3, 2]
        ax.quiver(t[::step, 0], t[::step, 1], z[:, 0], z[:, 1], color=color, angles="xy", scale_units="xy",
                  scale=4.0, width=0.003, alpha=0.7)  # fmt: skip
        if keyframes and name in keyframes:
            k = np.asarray(list(keyframes[name]), dtype=int)
            ax.plot(t[k, 0], t[k, 1], "D", color=color, ms=5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("world x (m)")
    ax.set_ylabel("world y (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    ax.set_title(title or "camera trajectories (top view; ○ start, ◆ keyframes, arrows = optical axis)", fontsize=8)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out
