"""The embedded setting: procedural rooms built into a small benchmark, and the tiny offline VLM.

No download: the rooms come from :mod:`dyn3d.scenes` (embedded synthetic rooms), the build is
:func:`dyn3d.bench.build.build`, and the tiny random-init VLM is written once by
:func:`dyn3d.models.tiny.build_tiny_vlm` and then loaded through the real ``from_pretrained`` path.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = [
    "BASELINES",
    "embedded_build_config",
    "prepare_embedded_benchmark",
    "prepare_tiny_vlm",
    "tiny_model_options",
]

#: Baselines of the embedded setting, in report order.
BASELINES: tuple[str, ...] = ("random", "prior", "geometry", "oracle")


def embedded_build_config(quick: bool = False, device: str | None = None) -> Any:
    """The :class:`~dyn3d.bench.build.BuildConfig` of the embedded setting.

    Full: the builder's defaults for embedded rooms — the paper's frame counts (150 / 450 / 900 /
    120 / 120 at 30 fps), k = 8, all three frame sets, 324×216 renders. Quick: 96×64 renders and a fifth of the frames at a fifth of the frame rate (6 fps), so
    every video keeps the paper's duration and speeds (a 30-frame "fast" video at 30 fps would
    move at ~6 m/s and its speed questions would be filtered as out of range).
    """
    import torch

    from dyn3d.bench.build import BuildConfig

    # the render device does not enter the build digest: a CPU and a GPU build resume each other
    dev = device or ("cuda" if torch.cuda.is_available() else "cpu")
    if not quick:
        return BuildConfig(device=dev)
    frames = {"fast": 30, "smooth": 90, "slow": 180, "rotation": 24, "translation": 24}
    return BuildConfig(width=96, height=64, fps=6.0, flow_max_side=96, trajectory_kwargs={"frames": frames},
                       device=dev)


def prepare_embedded_benchmark(
    root: str | Path,
    *,
    quick: bool = False,
    num_rooms: int | None = None,
    num_gaussians: int | None = None,
    progress: bool = True,
) -> Path:
    """Make the embedded rooms and build the benchmark from them (resumable); returns the build dir.

    Layout: ``root/rooms/synth_%05d`` (scenes), ``root/bench`` (the build, merged, with
    ``split.json``, ``questions_train.jsonl`` / ``questions_eval.jsonl`` and ``instruct/``). Rooms
    already written and scenes already built are skipped.

    Args:
        root: workspace folder.
        quick: the small build of :func:`embedded_build_config`.
        num_rooms: rooms (seeds 0..n-1); default 3 (quick: 2). At least 2, so that a training and a
            held-out evaluation room exist.
        num_gaussians: Gaussians per room (default 20,000; quick 4,000).
    """
    from dyn3d.bench.build import build
    from dyn3d.bench.export import export_instruct
    from dyn3d.scenes.synthetic import make_room, room_scene_id

    n = num_rooms if num_rooms is not None else (2 if quick else 3)
    if n < 2:
        raise ValueError(f"num_rooms must be >= 2 (one training and one evaluation room), got {n}")
    ng = num_gaussians if num_gaussians is not None else (4000 if quick else 20_000)
    root = Path(root)
    rooms = root / "rooms"
    dirs = []
    for seed in range(n):
        d = rooms / room_scene_id(seed)
        if not (d / "synthetic_room.json").is_file():
            make_room(seed, rooms, num_gaussians=ng)
        dirs.append(d)
    bench = root / "bench"
    report = build(dirs, bench, embedded_build_config(quick), progress=progress)
    if report.failed:
        raise RuntimeError(f"{bench}: scenes failed to build: {report.failed}")
    if not (bench / "instruct" / "rl_train.jsonl").is_file() or report.built:
        export_instruct(bench)
    return bench


def prepare_tiny_vlm(root: str | Path, arch: str = "qwen2_5_vl", seed: int = 0) -> Path:
    """Write the tiny offline VLM once to ``root/models/tiny_<arch>`` (written to a temporary sibling
    and renamed, so an interrupted run never leaves half a checkpoint); returns its directory."""
    from dyn3d.models.tiny import ensure_tiny_vlm

    return ensure_tiny_vlm(Path(root) / "models" / f"tiny_{arch}", arch, seed)


def tiny_model_options() -> dict[str, Any]:
    """Evaluation options of the tiny VLM: float32 (on the default device: ``cuda:$LOCAL_RANK`` when
    present, else CPU), a 56×56 pixel budget per frame (the tiny vision tower sees a handful of
    patches) and 16 new tokens (a random model never stops early).

    Example:
        >>> tiny_model_options()["max_pixels"]
        3136
    """
    from dyn3d.models.tiny import tiny_eval_options  # one home: the ``tiny`` model spec uses it too

    return tiny_eval_options()
