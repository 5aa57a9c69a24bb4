"""dyn3d.plots: every picture dyn3d draws for people (matplotlib, Agg backend; no display needed).

The apps layer (``docs/architecture.md``): the pictures of the demo, the table reports and the
docs. The library layers below compute; they never import matplotlib at module level and never
import this module.

* :func:`plot_trajectories` -- top-down view of any camera trajectories (``{name: c2w}``);
* :func:`plot_room_map` -- top-down map of a built room, its five trajectories and rendered views;
* :func:`plot_reward_curve` -- reward terms per optimiser step of a training run;
* :func:`plot_bars` -- grouped bar chart (accuracy per dimension, per sampler);
* :func:`plot_pilot` -- accuracy vs Δd per dimension, one line per model.

Every function writes one PNG atomically (:func:`dyn3d.io.atomic.atomic_write_bytes`) and returns
its path.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dyn3d.io.atomic import atomic_write_bytes
from dyn3d.spec import DELTA_D_BUCKETS, TRAJECTORY_NAMES

__all__ = ["plot_trajectories", "plot_room_map", "plot_reward_curve", "plot_reward_curves", "plot_bars", "plot_pilot"]


def _pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend, imported on first use (matplotlib is heavy)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save_png(fig: Any, path: str | Path) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically (the same bytes as ``fig.savefig(path)``), close it."""
    plt = _pyplot()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


# --------------------------------------------------------------------------------------------
# trajectories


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
        scene_min, scene_max: optional scene bounds ``[3]``, drawn as a rectangle.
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
    plt = _pyplot()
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
            plt.close(fig)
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
    fig.tight_layout()
    return _save_png(fig, path)


def plot_room_map(scene_dir: str | Path, bench: str | Path, path: str | Path, *, num_views: int = 2,
                  width: int = 320) -> Path:
    """Top-down map of a built room with its trajectories and ``num_views`` renders (PNG).

    The picture of the README and of the demo report. Unlike :func:`plot_trajectories` (any poses)
    it draws what a built benchmark knows about one room: its walls and object footprints, the
    trajectories of ``bench/videos/<scene>_hq/video_<traj>.json``, and first frames rendered from
    the scene's Gaussians. fast / smooth / slow share one path, so they are drawn with decreasing
    width and different dashes to stay visible; the rotation in place is a marker; each
    trajectory's start is a dot. The renders are the first frames of the ``fast`` and ``rotation``
    videos (or of the first videos found), ``width`` pixels wide.
    """
    import torch

    from dyn3d.geometry import inverse, load_poses_json
    from dyn3d.scenes import load_scene

    plt = _pyplot()
    scene = load_scene(scene_dir)
    trajs: dict[str, Any] = {}
    for p in sorted((Path(bench) / "videos" / f"{scene.scene_id}_hq").glob("video_*.json")):
        trajs[p.stem.removeprefix("video_")] = load_poses_json(p)["c2w"].numpy()
    if not trajs:
        raise ValueError(f"{bench}: no poses for scene {scene.scene_id} under videos/")
    order = list(TRAJECTORY_NAMES)
    names = sorted(trajs, key=lambda k: (order.index(k) if k in order else 9, k))
    style = {"fast": dict(lw=5.0, alpha=0.35, ls="-"), "smooth": dict(lw=2.5, ls="--"),
             "slow": dict(lw=1.2, ls=":"), "translation": dict(lw=2.0, ls="-")}
    views = [n for n in ("fast", "rotation") if n in trajs] or names
    views = views[:num_views]
    fig = plt.figure(figsize=(4.6 + 3.6 * len(views), 4.4), dpi=100)
    ax = fig.add_subplot(1, 1 + len(views), 1)
    lo, hi = scene.bounds
    ax.add_patch(plt.Rectangle(lo[:2], *(hi - lo)[:2], fill=False, color="k", lw=1.5))
    for obj in scene.objects:
        vertical = int(np.argmax(np.abs(obj.rotation[2])))
        a, b = [i for i in range(3) if i != vertical]
        ha = obj.rotation[:2, a] * obj.axes_lengths[a] / 2
        hb = obj.rotation[:2, b] * obj.axes_lengths[b] / 2
        c = obj.centroid[:2]
        fp = np.stack([c - ha - hb, c + ha - hb, c + ha + hb, c - ha + hb, c - ha - hb])
        ax.fill(fp[:, 0], fp[:, 1], color="tab:gray", alpha=0.25, lw=0)
        ax.text(*c, obj.label, fontsize=6, ha="center", va="center")
    colours = dict(zip(order, ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")))
    for name in names:
        xy = trajs[name][:, :2, 3]
        col = colours.get(name, "k")
        if np.ptp(xy, axis=0).max() < 0.05:  # in place: a marker with the heading sweep
            ax.plot(*xy[0], marker="*", ms=16, color=col, label=f"{name} (in place)", ls="none")
        else:
            ax.plot(xy[:, 0], xy[:, 1], color=col, label=name, **style.get(name, {}))
            ax.plot(*xy[0], "o", color=col, ms=4)
    ax.set_aspect("equal")
    ax.set_title(f"{scene.scene_id}: top-down, {len(names)} trajectories", fontsize=9)
    ax.legend(fontsize=7, loc="best", framealpha=0.8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if views and scene.splat_run is not None:
        height = max(1, round(width * scene.intrinsics.height / scene.intrinsics.width))
        K = torch.as_tensor(scene.intrinsics.scaled(width, height).K, dtype=torch.float32)
        gaussians = scene.load_gaussians()
        for j, name in enumerate(views):
            vm = inverse(torch.as_tensor(trajs[name][0]))[None].float()
            with torch.no_grad():
                img, _, _ = gaussians.render(vm, K, width, height)
            axv = fig.add_subplot(1, 1 + len(views), 2 + j)
            axv.imshow(img[0, ..., :3].clamp(0, 1).numpy())
            axv.set_title(f"{name}: first frame (rendered)", fontsize=9)
            axv.axis("off")
    fig.tight_layout()
    return _save_png(fig, path)


# --------------------------------------------------------------------------------------------
# training and evaluation curves


def plot_reward_curve(metrics_jsonl: str | Path, path: str | Path, title: str = "Kinematic-GSPO") -> Path:
    """Mean reward (and its answer / format / kinematic terms) per optimiser step (PNG).

    ``metrics_jsonl``: a trainer's ``logs/metrics.jsonl`` (:func:`dyn3d.rl.tracking.read_metrics`).
    """
    from dyn3d.rl.tracking import read_metrics

    rows = [r for r in read_metrics(metrics_jsonl) if "reward" in r]
    if not rows:
        raise ValueError(f"{metrics_jsonl}: no 'reward' entries")
    plt = _pyplot()
    steps = [r.get("step", i + 1) for i, r in enumerate(rows)]
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
    ax.plot(steps, [r["reward"] for r in rows], marker="o", lw=2, label="reward R")
    for (key, name), (ls, mk) in zip((("rewards/answer/mean", "R_ans"), ("rewards/format/mean", "R_fmt"),
                                      ("rewards/kinematic/mean", "R_kin")), _STYLES[1:]):
        ys = [r.get(key) for r in rows]
        if any(y is not None for y in ys):
            ax.plot(steps, [float("nan") if y is None else y for y in ys], linestyle=ls, marker=mk, markersize=4,
                    lw=1, label=name)
    _integer_steps(ax)
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("mean over the rollout")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save_png(fig, path)


def _integer_steps(ax: Any) -> None:
    """Integer ticks on the step axis (a 4-step run would otherwise show 1.5, 2.5, ...)."""
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))


#: Line styles and markers cycled by :func:`plot_reward_curves`, so curves stay apart in grey print.
_STYLES: tuple[tuple[str, str], ...] = (("-", "o"), ("--", "s"), (":", "^"), ("-.", "D"), ("-", "v"), ("--", "x"))


def plot_reward_curves(series: Mapping[str, tuple[Sequence[int], Sequence[float]]], path: str | Path, *,
                       title: str = "GSPO reward") -> Path:
    """Several reward curves in one PNG: ``{label: (steps, rewards)}``, one line style and marker each,
    integer steps, a legend.

    Example:
        >>> import tempfile, os
        >>> p = plot_reward_curves({"a": ([1, 2], [0.0, 0.5]), "b": ([1, 2], [0.1, 0.2])},
        ...                        os.path.join(tempfile.mkdtemp(), "r.png"))
        >>> p.read_bytes()[1:4] == b"PNG"
        True
    """
    if not series:
        raise ValueError(f"plot_reward_curves: no series for {path}")
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.8), dpi=110)
    for i, (label, (steps, ys)) in enumerate(series.items()):
        ls, mk = _STYLES[i % len(_STYLES)]
        ax.plot(list(steps), list(ys), linestyle=ls, marker=mk, markersize=3, lw=1.4, label=label)
    _integer_steps(ax)
    ax.set_xlabel("optimiser step")
    ax.set_ylabel("mean reward R over the rollout")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _save_png(fig, path)


def plot_bars(groups: Sequence[str], series: Mapping[str, Sequence[float | None]], path: str | Path, *,
              ylabel: str = "accuracy (%)", title: str = "", chance: float | None = 25.0,
              errors: Mapping[str, Sequence[tuple[float, float] | None]] | None = None) -> Path:
    """Grouped bar chart: one group per entry of ``groups``, one bar per ``series`` item (PNG).

    ``series``: ``{name: values}``, ``len(values) == len(groups)``; None is a missing bar.
    ``errors``: optional ``{name: [(lo, hi) or None per group]}`` drawn as error bars (e.g. a 95 %
    bootstrap CI, in the units of the values).

    Example:
        >>> import tempfile, os
        >>> p = plot_bars(["A", "B"], {"m": [50.0, None]}, os.path.join(tempfile.mkdtemp(), "b.png"))
        >>> p.read_bytes()[:4] == b"\\x89PNG"
        True
    """
    plt = _pyplot()
    n = max(1, len(series))
    width = 0.8 / n
    fig, ax = plt.subplots(figsize=(max(5.0, 1.1 * len(groups) * max(1, n) * 0.5 + 2), 3.8), dpi=110)
    for j, (name, vals) in enumerate(series.items()):
        xs = [i - 0.4 + width * (j + 0.5) for i in range(len(groups))]
        ax.bar(xs, [float("nan") if v is None else v for v in vals], width, label=name)
        ci = (errors or {}).get(name)
        if ci is not None:
            pts = [(x, v, e) for x, v, e in zip(xs, vals, ci) if v is not None and e is not None]
            if pts:
                ax.errorbar([x for x, _, _ in pts], [v for _, v, _ in pts],
                            yerr=[[max(0.0, v - e[0]) for _, v, e in pts], [max(0.0, e[1] - v) for _, v, e in pts]],
                            fmt="none", ecolor="black", elinewidth=0.8, capsize=2)
    if chance is not None:
        ax.axhline(chance, color="gray", ls="--", lw=1, label=f"chance ({chance:g} %)")
    ax.set_xticks(range(len(groups)), list(groups))
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 125)  # headroom for the legend above the 100 % bars
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, ncol=min(4, n + 1), loc="upper left")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return _save_png(fig, path)


def plot_pilot(summaries: Mapping[str, Mapping[str, Any]], path: str | Path,
               dimensions: Sequence[str] | None = None) -> Path:
    """Accuracy (%) vs Δd bucket, one panel per dimension, one line per model (PNG; paper Table 1).

    ``summaries``: ``{label: summary}`` in the layout of :func:`dyn3d.eval.report.summarize`
    (its ``pilot[dimension]["<bucket:g>"]`` accuracies, None for an empty cell).
    ``dimensions``: the panels; default the three question dimensions in report order.
    """
    from dyn3d.eval.report import DIMENSIONS

    dims = tuple(DIMENSIONS if dimensions is None else dimensions)
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(dims), figsize=(12, 3.6), dpi=110, sharey=True, squeeze=False)
    axes = axes[0]
    for ax, dim in zip(axes, dims, strict=True):
        for label, s in summaries.items():
            cells = s["pilot"][dim]
            xs = [b for b in DELTA_D_BUCKETS if cells[f"{b:g}"] is not None]
            ax.plot(xs, [100 * cells[f"{b:g}"] for b in xs], marker="o", label=label)
        ax.axhline(25, color="gray", ls="--", lw=1)
        ax.set_xscale("log")
        ax.set_xticks(DELTA_D_BUCKETS, [f"{b:g}" for b in DELTA_D_BUCKETS])
        ax.set_title(dim.capitalize())
        ax.set_xlabel("Δd (m)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("accuracy (%)")
    axes[0].set_ylim(0, 105)
    axes[-1].legend(fontsize=7)
    fig.tight_layout()
    return _save_png(fig, path)
