"""Checkpoint files of the trainer engine: layout, atomic commit, rotation, discovery, RNG states.

A checkpoint directory ``checkpoint-<step>/`` holds ``adapter/`` (PEFT, safetensors),
``optimizer.pt`` (``optimizer_<rank>.pt`` per process when the optimiser state is sharded),
``scheduler.pt``, ``rng_state_<rank>.pt`` and ``trainer_state.json``.

Under FSDP2 the adapter is gathered into one full file on the main process (small for LoRA, and
what ``from_pretrained`` / ``merge_adapter`` read), while each rank writes only its own shard of the
optimiser state (:func:`local_optimizer_state`: the DTensors' local tensors, plain tensors that
``weights_only`` loads); resume wraps them back into DTensors on the same mesh
(:func:`load_local_optimizer_state`) and scatters the full adapter into the sharded parameters
(:func:`load_full_model_state`). The shards only fit the same number of processes, which
:func:`verify_checkpoint` checks first. Everything ``.pt`` holds only
tensors and plain Python values, so it is read with ``torch.load(weights_only=True)``: no arbitrary
pickle is ever executed.

A checkpoint is written into a hidden staging folder ``.checkpoint-<step>.partial/``. Once every
process has written its files, the main process fsyncs each of them and writes ``manifest.json``
last (:func:`write_manifest`: the size and SHA-256 of every file, the step and the world size); the
folder is then renamed to ``checkpoint-<step>/`` (:func:`commit_checkpoint`) and the parent folder
fsynced. So a crash mid-save never leaves a ``checkpoint-*`` folder that resume would pick up
half-written.

``trainer_state.json`` is no longer the only completeness marker: :func:`verify_checkpoint` checks
the manifest (every file present with its size and hash, one ``rng_state_<rank>.pt`` per process of
its world size) and raises :class:`CheckpointError` naming the checkpoint and the file.
``resume_from="latest"`` (:func:`find_latest_checkpoint`) takes the newest checkpoint that passes,
warning about each newer one it skips by name.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from dyn3d.io.atomic import atomic_write_text
from dyn3d.io.paths import resolve_inside

__all__ = [
    "CHECKPOINT_PREFIX",
    "TRAINER_STATE",
    "MANIFEST",
    "CheckpointError",
    "write_manifest",
    "verify_checkpoint",
    "checkpoint_dir",
    "staging_dir",
    "commit_checkpoint",
    "rotate_checkpoints",
    "write_trainer_state",
    "read_trainer_state",
    "find_latest_checkpoint",
    "rng_state",
    "set_rng_state",
    "local_optimizer_state",
    "load_local_optimizer_state",
    "load_full_model_state",
    "load_tensors",
]

CHECKPOINT_PREFIX = "checkpoint-"
TRAINER_STATE = "trainer_state.json"
MANIFEST = "manifest.json"
MANIFEST_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint folder is incomplete, truncated or from another world size (message names it)."""


def load_tensors(path: str | Path) -> Any:
    """``torch.load(path, weights_only=True)`` on the CPU; a refused pickle is one line naming it.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "s.pt"
        >>> torch.save({"step": torch.tensor(3)}, p); load_tensors(p)["step"].item()
        3
    """
    from dyn3d.models.loading import refused_pickle

    with refused_pickle(path):
        return torch.load(path, map_location="cpu", weights_only=True)


def checkpoint_dir(output_dir: str | Path, step: int) -> Path:
    """``output_dir/checkpoint-<step>``."""
    return Path(output_dir) / f"{CHECKPOINT_PREFIX}{step}"


def staging_dir(output_dir: str | Path, step: int) -> Path:
    """The hidden folder a checkpoint is written into before :func:`commit_checkpoint`."""
    return Path(output_dir) / f".{CHECKPOINT_PREFIX}{step}.partial"


def commit_checkpoint(staging: Path, final: Path) -> Path:
    """Rename the complete ``staging`` folder to ``final``; an older ``final`` is replaced.

    Example:
        >>> import tempfile, pathlib
        >>> root = pathlib.Path(tempfile.mkdtemp())
        >>> s = staging_dir(root, 3); s.mkdir(); _ = (s / TRAINER_STATE).write_text("{}")
        >>> commit_checkpoint(s, checkpoint_dir(root, 3)).name, s.exists()
        ('checkpoint-3', False)
    """
    old = final.with_name(f".{final.name}.old")
    if final.exists():
        shutil.rmtree(old, ignore_errors=True)
        os.replace(final, old)
    os.replace(staging, final)
    _fsync_dir(final.parent)  # the rename itself survives a power loss
    shutil.rmtree(old, ignore_errors=True)
    return final


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory descriptors
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def _digest(path: Path, *, fsync: bool = False) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
        if fsync:
            os.fsync(f.fileno())
    return h.hexdigest()


def _files(ckpt: Path) -> list[Path]:
    return sorted(p for p in ckpt.rglob("*") if p.is_file() and p.name != MANIFEST)


def write_manifest(ckpt: str | Path, *, step: int, world_size: int) -> Path:
    """Fsync every file of ``ckpt`` and write ``manifest.json`` (sizes, SHA-256, step, world size).

    Called last, after every process has written its files and before :func:`commit_checkpoint`.

    Example:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> _ = (d / TRAINER_STATE).write_text("{}"); _ = (d / "rng_state_0.pt").write_bytes(b"x")
        >>> _ = write_manifest(d, step=1, world_size=1); verify_checkpoint(d)["files"]["rng_state_0.pt"]["size"]
        1
    """
    ckpt = Path(ckpt)
    files = {}
    for p in _files(ckpt):
        files[p.relative_to(ckpt).as_posix()] = {
            "size": p.stat().st_size,
            "sha256": _digest(p, fsync=True),
        }
    for d in {p.parent for p in ckpt.rglob("*") if p.is_file()} | {ckpt}:
        _fsync_dir(d)
    manifest = {
        "version": MANIFEST_VERSION,
        "step": int(step),
        "world_size": int(world_size),
        "files": files,
    }
    return atomic_write_text(ckpt / MANIFEST, json.dumps(manifest, indent=1) + "\n")


def verify_checkpoint(ckpt: str | Path, world_size: int | None = None) -> dict[str, Any]:
    """Check ``ckpt`` against its manifest; returns the manifest.

    Every listed file must exist with its size and SHA-256, ``trainer_state.json`` and one
    ``rng_state_<rank>.pt`` per process must be listed, and (when given) ``world_size`` must match.

    Raises:
        CheckpointError: naming the checkpoint and the first file (or field) that is wrong.
    """
    ckpt = Path(ckpt)
    mpath = ckpt / MANIFEST
    if not mpath.is_file():
        raise CheckpointError(
            f"{ckpt}: incomplete checkpoint: no {MANIFEST} (written last when a save completes)"
        )
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
        files = manifest["files"]
        written_by = int(manifest["world_size"])
    except (ValueError, KeyError, TypeError) as err:
        raise CheckpointError(f"{mpath}: not a valid checkpoint manifest ({err})") from err
    required = [TRAINER_STATE, *(f"rng_state_{r}.pt" for r in range(written_by))]
    for name in required:
        if name not in files:
            raise CheckpointError(f"{ckpt}: incomplete checkpoint: {name} is not in its {MANIFEST}")
    for name, entry in files.items():
        # a manifest names its files: none may resolve outside the checkpoint (a link, a "..")
        p = resolve_inside(ckpt, str(name), source=str(mpath), field=f"files.{name}")
        if not p.is_file():
            raise CheckpointError(f"{ckpt}: incomplete checkpoint: {name} is missing")
        size = p.stat().st_size
        if size != entry.get("size"):
            raise CheckpointError(
                f"{ckpt}: truncated checkpoint: {name} is {size} bytes, its {MANIFEST} says {entry.get('size')}"
            )
        if _digest(p) != entry.get("sha256"):
            raise CheckpointError(
                f"{ckpt}: corrupt checkpoint: {name} does not match its SHA-256 in {MANIFEST}"
            )
    if world_size is not None and written_by != int(world_size):
        raise CheckpointError(
            f"{ckpt}: written by {written_by} processes, resuming with {world_size} "
            "would change the data split and sampling streams"
        )
    return manifest


def _step_of(p: Path) -> int:
    tail = p.name[len(CHECKPOINT_PREFIX) :]
    return int(tail) if tail.isdigit() else -1


def rotate_checkpoints(output_dir: str | Path, limit: int | None, keep: Path) -> list[Path]:
    """Delete the oldest ``checkpoint-*`` folders so that ``limit`` remain, ``keep`` among them.

    Returns the deleted folders (none when ``limit`` is None).
    """
    if not limit:
        return []
    others = sorted(
        (p for p in Path(output_dir).glob(f"{CHECKPOINT_PREFIX}*") if p.is_dir() and p != keep),
        key=_step_of,
    )
    doomed = others[: max(0, len(others) - limit + 1)]
    for old in doomed:
        shutil.rmtree(old, ignore_errors=True)
    return doomed


def write_trainer_state(ckpt: Path, state: Mapping[str, Any]) -> Path:
    """Write ``trainer_state.json`` (indent 2, values JSON cannot hold as strings) atomically."""
    text = json.dumps(dict(state), indent=2, default=str) + "\n"
    return atomic_write_text(Path(ckpt) / TRAINER_STATE, text)


def read_trainer_state(ckpt: str | Path) -> dict[str, Any]:
    """The ``trainer_state.json`` of checkpoint ``ckpt``."""
    return json.loads((Path(ckpt) / TRAINER_STATE).read_text())


def find_latest_checkpoint(output_dir: str | Path, world_size: int | None = None) -> Path | None:
    """The newest complete checkpoint under ``output_dir`` (:func:`verify_checkpoint`), or None.

    A newer checkpoint that fails verification is skipped with a warning naming it and what is
    wrong.

    Raises:
        CheckpointError: there are checkpoints, but none is complete.
    """
    root = Path(output_dir)
    if not root.is_dir():
        return None
    found = sorted(
        (
            p
            for p in root.iterdir()
            if p.is_dir() and p.name.startswith(CHECKPOINT_PREFIX) and _step_of(p) >= 0
        ),
        key=_step_of,
        reverse=True,
    )
    skipped = []
    for p in found:
        try:
            verify_checkpoint(p, world_size)
        except CheckpointError as err:
            skipped.append(str(err))
            warnings.warn(f"skipping {p.name}: {err}", stacklevel=2)
            continue
        return p
    if skipped:
        raise CheckpointError(
            f"{root}: no complete checkpoint to resume from; " + "; ".join(skipped)
        )
    return None


def rng_state() -> dict[str, Any]:
    """Python, NumPy, torch (and CUDA) RNG states as tensors and plain values."""
    import numpy as np

    np_state = np.random.get_state()
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": [
            np_state[0],
            torch.from_numpy(np_state[1].copy()),
            int(np_state[2]),
            int(np_state[3]),
            float(np_state[4]),
        ],
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restore what :func:`rng_state` captured."""
    import numpy as np

    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    np.random.set_state((n[0], n[1].numpy().astype(np.uint32), n[2], n[3], n[4]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


# ---------------------------------------------------------------------------------------- FSDP2


def _is_dtensor(x: Any) -> bool:
    try:
        from torch.distributed.tensor import DTensor
    except ImportError:  # pragma: no cover - torch without distributed
        return False
    return isinstance(x, DTensor)


def local_optimizer_state(state_dict: Mapping[str, Any]) -> dict[str, Any]:
    """``optimizer.state_dict()`` with every DTensor replaced by this rank's local shard.

    Plain tensors stay as they are, so the result loads with ``torch.load(weights_only=True)``.

    Example:
        >>> import torch
        >>> opt = torch.optim.AdamW([torch.nn.Parameter(torch.ones(2))])
        >>> local_optimizer_state(opt.state_dict())["param_groups"][0]["params"]
        [0]
    """
    state = {
        k: {n: (v.to_local().clone() if _is_dtensor(v) else v) for n, v in s.items()}
        for k, s in state_dict["state"].items()
    }
    return {**state_dict, "state": state}


def load_local_optimizer_state(optimizer: Any, state_dict: Mapping[str, Any], where: str) -> None:
    """Load what :func:`local_optimizer_state` saved into ``optimizer`` (sharded parameters).

    A state tensor shaped like its parameter's local shard becomes a DTensor on that parameter's
    mesh and placements again; scalars (AdamW's ``step``) stay plain.

    Raises:
        CheckpointError: a state tensor does not match its parameter's shard (``where`` names the
            file).
    """
    params = [p for g in optimizer.param_groups for p in g["params"]]
    state: dict[Any, dict[str, Any]] = {}
    for k, s in state_dict["state"].items():
        p = params[int(k)]
        out = {}
        for n, v in s.items():
            if _is_dtensor(p) and isinstance(v, torch.Tensor) and v.dim() > 0:
                from torch.distributed.tensor import DTensor

                local = p.to_local()
                if v.shape != local.shape:
                    raise CheckpointError(
                        f"{where}: state {n!r} of parameter {k} has shape {tuple(v.shape)}, this "
                        f"rank's shard is {tuple(local.shape)}"
                    )
                v = DTensor.from_local(
                    v.to(local.device),
                    p.device_mesh,
                    p.placements,
                    run_check=False,
                    shape=p.shape,
                    stride=p.stride(),
                )
            out[n] = v
        state[k] = out
    optimizer.load_state_dict({**state_dict, "state": state})


def load_full_model_state(model: Any, full: Mapping[str, torch.Tensor], where: str) -> None:
    """Copy full (unsharded) tensors into ``model``'s parameters, sharded (DTensor) or not.

    Keys are the model's parameter names or PEFT's adapter names (``lora_A.weight`` for the
    model's ``lora_A.default.weight``, as ``save_pretrained`` writes them).

    Raises:
        CheckpointError: a key matches no parameter, or a shape differs (``where`` names the file).
    """
    params = dict(model.named_parameters())
    by_peft_name = {n.replace(".default.", "."): n for n in params}
    with torch.no_grad():
        for key, value in full.items():
            name = key if key in params else by_peft_name.get(key)
            if name is None:
                raise CheckpointError(f"{where}: {key} matches no parameter of the model")
            p = params[name]
            if tuple(value.shape) != tuple(p.shape):
                raise CheckpointError(
                    f"{where}: {key} has shape {tuple(value.shape)}, the model's is {tuple(p.shape)}"
                )
            if _is_dtensor(p):
                from torch.distributed.tensor import distribute_tensor

                local = p.to_local()
                value = distribute_tensor(
                    value.to(local.device, local.dtype),
                    p.device_mesh,
                    p.placements,
                    src_data_rank=None,  # cut locally, no scatter
                )
                local.copy_(value.to_local())
            else:
                p.copy_(value.to(p.device, p.dtype))
