"""The trainer engine: what Kinematic-GSPO and answer-only SFT share (``rl.md`` §3–§5).

(About 700 lines: the runtime, the launch checks, the checkpoint and resume bookkeeping that both trainers
share; splitting them would scatter one object's state over modules.)

:class:`BaseTrainer` owns the runtime and the bookkeeping; a trainer subclass says only what one
optimiser step is:

* **runtime**: ``accelerate`` (DDP, FSDP or DeepSpeed come from the user's accelerate config;
  CPU-only multi-process launches use gloo), seeds, the world-size checks;
* **policy**: a :class:`dyn3d.models.HFPolicy` (``policy=``, or ``model=`` + ``processor=``, or
  loaded from ``config.model_name_or_path``) whose ``.model`` becomes the trained (PEFT) model;
* **LoRA** on the language model (vision tower frozen), or full fine-tuning;
* **optimiser and scheduler**: AdamW and a warm-up + cosine/linear/constant schedule (``transformers.get_scheduler``) by default,
  or the user's ``optimizers=(optimizer, scheduler)``;
* **checkpoints** (:mod:`dyn3d.rl.checkpoint`): staged and renamed into place whole, sharded
  optimiser states per rank, ``save_total_limit``, bit-exact resume refused on another world size;
* **logging**: ``logs/metrics.jsonl`` (and TensorBoard when installed), tqdm, ``history``;
* **callbacks** (:mod:`dyn3d.rl.callbacks`): ``on_step``, ``on_rollout``, ``on_save``.

Subclass contract: set ``tracker_project`` and ``progress_desc``; implement
:meth:`BaseTrainer._load_dataset` and :meth:`BaseTrainer._training_steps` (a generator yielding the
metrics of each optimiser step it takes, already passed to :meth:`BaseTrainer._record`); optionally
override the other ``_``-hooks (world-size checks, extra setup, warm-up, accumulation steps).
"""

from __future__ import annotations

import contextlib
import functools
import os
import shutil
import weakref
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar

import torch
from torch import Tensor

from dyn3d.io.lock import exclusive_lock
from dyn3d.rl.callbacks import call_callbacks
from dyn3d.rl.checkpoint import (
    CheckpointError,
    checkpoint_dir,
    commit_checkpoint,
    find_latest_checkpoint,
    load_full_model_state,
    load_local_optimizer_state,
    load_tensors,
    local_optimizer_state,
    read_trainer_state,
    rng_state,
    rotate_checkpoints,
    set_rng_state,
    staging_dir,
    verify_checkpoint,
    write_manifest,
    write_trainer_state,
)
from dyn3d.rl.config import TrainerConfig
from dyn3d.rl.lora import attach_adapter
from dyn3d.rl.optim import Optimizers, build_optimizer, build_scheduler, check_optimizers

__all__ = [
    "BaseTrainer",
    "enable_cpu_fsdp",
    "init_distributed",
    "launcher_processes",
    "warn_single_cpu_launch",
    "load_policy",
    "shuffled_positions",
]


def init_distributed() -> None:
    """Initialise ``torch.distributed`` with gloo for CPU-only multi-process launches (torchrun)."""
    import torch.distributed as dist

    if (
        int(os.environ.get("WORLD_SIZE", "1")) > 1
        and dist.is_available()
        and not dist.is_initialized()
        and not torch.cuda.is_available()
    ):
        dist.init_process_group(backend="gloo")


def launcher_processes(cmdline: Sequence[str]) -> int | None:
    """The ``--num_processes`` (or ``--num-processes``) an ``accelerate launch`` command line asked
    for, or ``None``.

    Example:
        >>> launcher_processes(["accelerate", "launch", "--cpu", "--num_processes", "2", "x.py"])
        2
        >>> launcher_processes(["accelerate", "launch", "--num-processes=4", "x.py"]), launcher_processes(["python"])
        (4, None)
    """
    args = list(cmdline)
    if "launch" not in args:
        return None
    for i, a in enumerate(args[: args.index("launch") + 40]):
        for flag in ("--num_processes", "--num-processes"):
            value = a[len(flag) + 1 :] if a.startswith(flag + "=") else (args[i + 1] if a == flag and i + 1 < len(args) else None)
            if value is not None and value.isdigit():
                return int(value)
    return None


def warn_single_cpu_launch() -> str | None:
    """Warn (and return the message) when ``accelerate launch --cpu --num_processes N`` (N > 1) runs
    this as ONE process, as accelerate's CPU launcher does without saying so."""
    import warnings

    if os.environ.get("ACCELERATE_USE_CPU", "").lower() not in ("1", "true", "yes") or "WORLD_SIZE" in os.environ:
        return None
    try:
        with open(f"/proc/{os.getppid()}/cmdline", "rb") as fh:
            parent = [a.decode(errors="replace") for a in fh.read().split(b"\0") if a]
    except OSError:
        return None
    n = launcher_processes(parent)
    if n is None or n <= 1:
        return None
    msg = (f"accelerate launch --cpu --num_processes {n} started ONE process (accelerate's CPU launcher "
           "ignores --num_processes): this run trains on one process. For several CPU processes use "
           "`accelerate launch --config_file examples/configs/accelerate/cpu_two_processes.yaml ...` "
           "or `torchrun --nproc_per_node N -m dyn3d.cli ...`")
    warnings.warn(msg, RuntimeWarning, stacklevel=2)
    return msg


def enable_cpu_fsdp(accelerator: Any) -> bool:
    """Make a CPU multi-process ``Accelerator`` an FSDP one when the launch asked for FSDP.

    accelerate builds its FSDP plugin only for GPU-like devices: with ``use_cpu: true`` and
    ``distributed_type: FSDP`` it silently falls back to DDP (``MULTI_CPU``). This sets the plugin
    (read from the launch's ``FSDP_*`` environment) and the FSDP type before ``prepare``, so
    ``examples/configs/accelerate/cpu_fsdp2.yaml`` really shards; returns whether it did.
    """
    from accelerate.utils import DistributedType, FullyShardedDataParallelPlugin

    wants = os.environ.get("ACCELERATE_USE_FSDP", "false").lower() == "true"
    if not wants or accelerator.distributed_type != DistributedType.MULTI_CPU:
        return False
    from accelerate.state import PartialState

    accelerator.state.fsdp_plugin = FullyShardedDataParallelPlugin()
    accelerator.state.distributed_type = DistributedType.FSDP
    # every later AcceleratorState() copies PartialState's fields over its own: set both
    PartialState._shared_state["distributed_type"] = DistributedType.FSDP
    return True


def load_policy(
    config: TrainerConfig,
    policy: Any = None,
    model: Any = None,
    processor: Any = None,
    *,
    owner: str = "trainer",
) -> Any:
    """The policy a trainer trains: ``policy`` itself, ``model`` + ``processor`` wrapped in an
    :class:`~dyn3d.models.policy.HFPolicy`, or one loaded from ``config.model_name_or_path``
    (dtype, ``max_pixels``, ``image_processor_kwargs``, ``trust_remote_code`` from the config).

    Any :class:`~dyn3d.models.base.TrainablePolicy` serves as ``policy`` (checked here: a missing
    member is named at once, not in the first step).
    """
    from dyn3d.models.base import check_policy
    from dyn3d.models.policy import HFPolicy

    if policy is not None:
        if model is not None or processor is not None:
            raise ValueError(f"{owner}: pass either policy= or model= and processor=, not both")
        check_policy(policy, owner)
        return policy
    if model is not None:
        if processor is None:
            raise ValueError(f"{owner}: a processor is required when a model is given")
        return HFPolicy(model, processor, system_prompt=config.system_prompt)
    if not config.model_name_or_path:
        raise ValueError(
            f"{type(config).__name__}.model_name_or_path is empty and no model was given"
        )
    return HFPolicy.from_pretrained(
        config.model_name_or_path,
        dtype=None if config.dtype == "auto" else config.dtype,
        max_pixels=config.max_pixels,
        trust_remote_code=config.trust_remote_code,
        image_processor_kwargs=config.image_processor_kwargs,
        system_prompt=config.system_prompt,
    )


def shuffled_positions(n: int, seed: int, start: int, count: int) -> list[int]:
    """Indices ``0..n-1`` for global data positions ``[start, start + count)``: a fresh seeded
    permutation per pass over the data (``seed·1,000,003 + pass``), so a position alone fixes the
    sample and a checkpointed position resumes the same order.

    Example:
        >>> a = shuffled_positions(4, 1, 0, 8)
        >>> sorted(a[:4]) == sorted(a[4:]) == [0, 1, 2, 3], a[5:7] == shuffled_positions(4, 1, 5, 2)
        (True, True)
    """
    out: list[int] = []
    perms: dict[int, list[int]] = {}
    for pos in range(start, start + count):
        epoch, k = divmod(pos, n)
        if epoch not in perms:
            g = torch.Generator().manual_seed(seed * 1_000_003 + epoch)
            perms[epoch] = torch.randperm(n, generator=g).tolist()
        out.append(perms[epoch][k])
    return out


def _unlock_on_error(init: Callable[..., None]) -> Callable[..., None]:
    """``init`` that releases the output-folder lock it took when it raises.

    Without this a constructor that fails after locking (a bad ``resume_from``, a missing dataset,
    a model that does not load) left the folder locked for as long as the half-built trainer lived,
    and the exception's traceback keeps it alive: the user's next run on that folder, in this
    process or another, found it in use until a garbage collection.
    """

    @functools.wraps(init)
    def wrapped(self: Any, *args: Any, **kwargs: Any) -> None:
        try:
            init(self, *args, **kwargs)
        except BaseException:
            lock = self.__dict__.get("_lock")
            if lock is not None:
                lock.close()  # idempotent: nested subclass constructors may each get here
            raise

    return wrapped


class BaseTrainer:
    """Shared runtime, policy, LoRA, optimiser, checkpoints, logging and callbacks of dyn3d trainers.

    Args:
        config: a :class:`~dyn3d.rl.config.TrainerConfig` subclass.
        policy: an :class:`~dyn3d.models.policy.HFPolicy` (or any object with ``.model`` and
            ``.processor``); its ``.model`` is replaced by the trained (PEFT) model, so evaluating
            the same object after training sees the new weights; a given policy keeps its own
            processor settings (the config's ``max_pixels`` and ``image_processor_kwargs`` apply
            only when the trainer loads the model). Default: ``model`` + ``processor``, else loaded
            from ``config.model_name_or_path``.
        model, processor: a transformers VLM (optionally already a ``PeftModel``, used as is) and
            its processor, instead of ``policy``.
        train_dataset: the subclass's dataset (default: built from ``config.train_file``).
        optimizers: ``(optimizer, scheduler)``; each ``None`` (AdamW from the config; linear
            warm-up then ``config.lr_scheduler``), an instance, or a factory (``params ->
            optimizer``, ``optimizer -> scheduler``); see :mod:`dyn3d.rl.optim`.
        callbacks: objects with optional ``on_step``, ``on_rollout``, ``on_save`` (see
            :mod:`dyn3d.rl.callbacks`).
        accelerator: an ``accelerate.Accelerator`` (default: built here, with the jsonl tracker).

    After :meth:`train`, ``history`` holds one metrics dict per optimiser step.
    """

    #: accelerate tracker project name
    tracker_project: ClassVar[str] = "dyn3d"
    #: tqdm description
    progress_desc: ClassVar[str] = "training"
    #: reseed with ``seed + process index`` after setup (independent sampling streams per rank)
    seed_per_process: ClassVar[bool] = False
    #: log the last step even when it is not a multiple of ``logging_steps``
    log_last_step: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs: Any) -> None:
        # a subclass constructor may raise after ``super().__init__`` took the lock, too
        super().__init_subclass__(**kwargs)
        if "__init__" in cls.__dict__:
            cls.__init__ = _unlock_on_error(cls.__dict__["__init__"])  # type: ignore[method-assign]

    @_unlock_on_error
    def __init__(
        self,
        config: TrainerConfig,
        *,
        policy: Any = None,
        model: Any = None,
        processor: Any = None,
        train_dataset: Any = None,
        optimizers: Optimizers | None = None,
        callbacks: Sequence[Any] | None = None,
        accelerator: Any = None,
    ) -> None:
        from accelerate.utils import set_seed

        config.validate()
        self.config = cfg = config
        self.callbacks = list(callbacks or ())
        init_distributed()
        self.output_dir = Path(cfg.output_dir)
        # One run per output folder: a second one refuses before it touches logs or checkpoints.
        # Only the main process locks (the others share its folder); released after train(), or at
        # once when this constructor raises (_unlock_on_error).
        self._lock = contextlib.ExitStack()
        weakref.finalize(self, self._lock.close)
        if os.environ.get("RANK", "0") == "0":
            self._lock.enter_context(exclusive_lock(self.output_dir))
        self.resume_dir = self._resolve_resume(cfg.resume_from)
        resume_step = 0
        if self.resume_dir is not None:
            resume_step = int(read_trainer_state(self.resume_dir)["step"])
        self.accelerator = acc = (
            accelerator if accelerator is not None else self._build_accelerator(resume_step)
        )
        self.world = acc.num_processes
        self.rank = acc.process_index
        self._check_world_size()

        # identical LoRA initialisation on every rank
        set_seed(cfg.seed)
        self.policy = load_policy(cfg, policy, model, processor, owner=type(self).__name__)
        self.processor = self.policy.processor
        self.tokenizer = getattr(self.processor, "tokenizer", self.processor)
        self.pad_token_id = self.tokenizer.pad_token_id
        if self.pad_token_id is None:
            self.pad_token_id = self.tokenizer.eos_token_id
        model, self._is_peft = attach_adapter(self.policy.model, cfg)
        self.policy.model = model

        self.dataset = self._load_dataset(train_dataset)
        self.image_root = getattr(self.dataset, "project_root", None)
        self._setup(model)
        self.max_steps = self._total_steps()

        owner = type(self).__name__
        optimizer, scheduler = check_optimizers(optimizers, owner)
        optimizer = build_optimizer(model, cfg, optimizer, owner)
        acc.gradient_accumulation_steps = self._accumulation_steps()
        self.model, self.optimizer = acc.prepare(model, optimizer)
        self.policy.model = self._unwrapped
        self._after_prepare()
        # stepped by hand once per optimiser step (accelerate's wrapper would step it once per
        # process)
        self.scheduler = build_scheduler(
            getattr(self.optimizer, "optimizer", self.optimizer),
            scheduler,
            cfg.lr_scheduler,
            self._warmup_steps(),
            self.max_steps,
            owner,
        )

        self.step = 0
        self.data_position = 0
        self.history: list[dict[str, float]] = []
        if self.seed_per_process:
            set_seed(cfg.seed, device_specific=True)
        if self.resume_dir is not None:
            self._load_checkpoint(self.resume_dir)
        if acc.is_main_process:
            self.output_dir.mkdir(parents=True, exist_ok=True)
        acc.init_trackers(self.tracker_project, config=_flat_config(cfg.to_dict()))

    # ------------------------------------------------------------------ subclass hooks

    def _load_dataset(self, train_dataset: Any) -> Any:
        """The training dataset (``train_dataset`` or one read from ``config.train_file``)."""
        raise NotImplementedError

    def _training_steps(self) -> Iterator[dict[str, float]]:
        """Take the next optimiser step(s); yield each step's metrics after :meth:`_record`.

        A checkpoint may be written after the generator is exhausted (GSPO: one rollout; SFT: one
        step), never inside it.
        """
        raise NotImplementedError

    def _check_world_size(self) -> None:
        """Raise ``ValueError`` when the config cannot be split over ``self.world`` processes."""

    def _setup(self, model: Any) -> None:
        """Extra setup after the adapter and the dataset, before the optimiser is built."""

    def _after_prepare(self) -> None:
        """Extra setup after ``accelerator.prepare`` (the model is on its device)."""

    def _total_steps(self) -> int:
        return int(self.config.max_steps)  # type: ignore[arg-type]

    def _warmup_steps(self) -> int:
        return 0

    def _accumulation_steps(self) -> int:
        """Micro-batches per optimiser step on each process (accelerate's accumulation)."""
        return 1

    def _progress_postfix(self, metrics: Mapping[str, float]) -> dict[str, str]:
        return {"loss": f"{metrics['loss']:.4f}"}

    def _reset_logs(self, resume_step: int) -> None:
        """Main process, before the trackers open: drop log lines written after ``resume_step``."""

    def _on_train_end(self) -> None:
        """After the last step and the final save, before the trackers close (warnings, summaries)."""

    # ------------------------------------------------------------------ setup

    @property
    def _unwrapped(self) -> Any:
        return self.accelerator.unwrap_model(self.model)

    def _resolve_resume(self, resume_from: str | None) -> Path | None:
        if not resume_from:
            return None
        if resume_from == "latest":
            # the newest checkpoint that passes verify_checkpoint; newer broken ones are skipped
            # with a warning naming them
            return find_latest_checkpoint(self.config.output_dir)
        p = Path(resume_from)
        if not p.is_dir():
            raise ValueError(
                f"{type(self.config).__name__}.resume_from = {resume_from!r}: no such checkpoint directory"
            )
        try:
            verify_checkpoint(p)
        except CheckpointError as err:
            raise CheckpointError(
                f"{type(self.config).__name__}.resume_from = {resume_from!r}: {err}"
            ) from None
        return p

    def _build_accelerator(self, resume_step: int) -> Any:
        from accelerate import Accelerator, PartialState

        from dyn3d.rl.tracking import JsonlTracker

        warn_single_cpu_launch()
        trackers: list[Any] = []
        if "tensorboard" in self.config.log_with and _has_tensorboard():
            trackers.append("tensorboard")
        # the jsonl tracker touches files, so only the main process may build it
        # a launch config's `use_cpu: true` (ACCELERATE_USE_CPU) keeps a GPU machine on gloo/CPU
        cpu = not torch.cuda.is_available() or os.environ.get(
            "ACCELERATE_USE_CPU", "false"
        ).lower() in ("1", "true", "yes")
        state = PartialState(cpu=cpu)
        if state.is_main_process:
            self._reset_logs(resume_step)
            trackers.append(
                JsonlTracker(self.output_dir / "logs" / "metrics.jsonl", resume_step=resume_step)
            )
        acc = Accelerator(
            cpu=cpu,
            log_with=trackers or None,
            project_dir=str(self.output_dir),
        )
        enable_cpu_fsdp(acc)
        return acc

    # ------------------------------------------------------------------ training loop

    def _record(self, metrics: dict[str, float]) -> None:
        """Append ``metrics`` of step ``self.step`` to ``history`` and log them when due."""
        self.history.append(metrics)
        if self.step % self.config.logging_steps == 0 or (
            self.log_last_step and self.step == self.max_steps
        ):
            self.accelerator.log(metrics, step=self.step)

    def train(
        self, on_step: Callable[[int, dict[str, float]], Any] | None = None
    ) -> dict[str, Any]:
        """Run until ``max_steps`` optimiser steps; returns ``{"step", "metrics"}`` (last step's).

        ``on_step(step, metrics)`` is called after every optimiser step, after the callbacks'
        ``on_step``; either returning ``False`` stops training (GSPO finishes the rollout's
        steps first) and writes a checkpoint.
        """
        from tqdm.auto import tqdm

        cfg, acc = self.config, self.accelerator
        bar = tqdm(
            total=self.max_steps,
            initial=self.step,
            desc=self.progress_desc,
            disable=not (cfg.progress_bar and acc.is_local_main_process),
            dynamic_ncols=True,
        )
        last: dict[str, float] = {}
        last_saved = self.step
        stop = False
        while self.step < self.max_steps and not stop:
            for metrics in self._training_steps():
                last = metrics
                bar.update(1)
                bar.set_postfix(**self._progress_postfix(metrics))
                if not call_callbacks(self.callbacks, "on_step", self, self.step, metrics):
                    stop = True
                if on_step is not None and on_step(self.step, metrics) is False:
                    stop = True
            if (
                self.step // cfg.save_steps > last_saved // cfg.save_steps
                or self.step >= self.max_steps
                or stop
            ):
                self.save_checkpoint()
                last_saved = self.step
        bar.close()
        self.save_adapter(self.output_dir / "adapter")
        self._on_train_end()
        if acc.is_main_process:
            from dyn3d.rl.tracking import plot_metrics

            metrics_file = self.output_dir / "logs" / "metrics.jsonl"
            if metrics_file.is_file():
                plot_metrics(metrics_file, self.output_dir / "logs" / "metrics.png")
        # finish the trackers only: accelerate's end_training() would also destroy the process
        # group, and a second trainer in the same process (SFT then GSPO, a resumed run) then
        # hangs re-initialising it from torchrun's rendezvous store
        for tracker in acc.trackers:
            tracker.finish()
        self._lock.close()  # the output folder is free for the next run
        return {"step": self.step, "metrics": last}

    # ------------------------------------------------------------------ checkpoints

    def save_adapter(self, path: str | Path) -> None:
        """Save the trained adapter (PEFT layout, safetensors) — or the full model without LoRA."""
        acc = self.accelerator
        if self._fsdp2 and self._is_peft:
            self._save_sharded_adapter(Path(path))
            return
        state = self._full_state_dict() if self._fsdp2 else acc.get_state_dict(self.model)
        if acc.is_main_process:
            unwrapped = self._unwrapped
            if self._is_peft:
                # frozen embedding / lm_head weights stay out of the adapter file
                unwrapped.save_pretrained(
                    str(path),
                    state_dict=state,
                    safe_serialization=True,
                    save_embedding_layers=False,
                )
            else:
                unwrapped.save_pretrained(str(path), state_dict=state, safe_serialization=True)
                self.processor.save_pretrained(str(path))
        acc.wait_for_everyone()

    def _save_sharded_adapter(self, path: Path) -> None:
        """FSDP2 + LoRA: gather the adapter on every rank, write it (PEFT layout) on the main one.

        PEFT's ``save_pretrained`` gathers the adapter's shards itself (a collective), so called on
        the main process alone it waits forever for the other ranks; here every rank gathers the
        same entries in the same order and only the main process writes.
        """
        from peft import get_peft_model_state_dict
        from safetensors.torch import save_file

        acc, unwrapped = self.accelerator, self._unwrapped
        state = get_peft_model_state_dict(unwrapped, save_embedding_layers=False)
        if acc.is_main_process:
            path.mkdir(parents=True, exist_ok=True)
            unwrapped.peft_config[unwrapped.active_adapter].save_pretrained(str(path))
            tensors = {k: v.detach().cpu().contiguous() for k, v in state.items()}
            save_file(tensors, str(path / "adapter_model.safetensors"), metadata={"format": "pt"})
        acc.wait_for_everyone()

    def _full_state_dict(self) -> dict[str, Tensor]:
        """FSDP2 without LoRA, on every rank (each ``full_tensor`` is a collective): the full model."""
        from torch.distributed.tensor import DTensor

        out: dict[str, Tensor] = {}
        for key, value in self._unwrapped.state_dict().items():
            if isinstance(value, DTensor):
                value = value.full_tensor()
            out[key] = value.detach().cpu()
        return out

    @property
    def _fsdp2(self) -> bool:
        # from the model itself: sharded by fully_shard, whatever the accelerator reports
        try:
            from torch.distributed.fsdp import FSDPModule
        except ImportError:  # pragma: no cover
            return False
        return isinstance(self.model, FSDPModule)

    @property
    def _sharded_optimizer(self) -> bool:
        kind = str(self.accelerator.distributed_type).split(".")[-1]
        return self._fsdp2 or kind in ("FSDP", "DEEPSPEED")

    def _optimizer_file(self, ckpt: Path) -> Path:
        if self._sharded_optimizer:
            # each rank holds its own shard of the optimizer state
            return ckpt / f"optimizer_{self.rank}.pt"
        return ckpt / "optimizer.pt"

    def _trainer_state(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "data_position": self.data_position,
            "world_size": self.world,
            "config": self.config.to_dict(),
        }

    def save_checkpoint(self) -> Path:
        """Write ``output_dir/checkpoint-<step>`` (staged, then renamed whole); returns its path."""
        acc = self.accelerator
        final = checkpoint_dir(self.output_dir, self.step)
        staging = staging_dir(self.output_dir, self.step)
        if acc.is_main_process:
            if staging.exists():  # left by a run that crashed while saving
                shutil.rmtree(staging)
            staging.mkdir(parents=True)
        acc.wait_for_everyone()
        self.save_adapter(staging / "adapter")
        if self._sharded_optimizer:
            # FSDP2: this rank's shards as plain tensors (weights_only loads them)
            torch.save(
                local_optimizer_state(self.optimizer.state_dict()), self._optimizer_file(staging)
            )
        if acc.is_main_process:
            if not self._sharded_optimizer:
                torch.save(self.optimizer.state_dict(), self._optimizer_file(staging))
            torch.save(self.scheduler.state_dict(), staging / "scheduler.pt")
            write_trainer_state(staging, self._trainer_state())
        torch.save(rng_state(), staging / f"rng_state_{self.rank}.pt")
        acc.wait_for_everyone()
        if acc.is_main_process:
            # every file is flushed and listed with its hash; only then does the folder get its name
            write_manifest(staging, step=self.step, world_size=self.world)
            commit_checkpoint(staging, final)
            rotate_checkpoints(self.output_dir, self.config.save_total_limit, keep=final)
        acc.wait_for_everyone()
        call_callbacks(self.callbacks, "on_save", self, final)
        return final

    def _load_checkpoint(self, ckpt: Path) -> None:
        from safetensors.torch import load_file

        state = read_trainer_state(ckpt)
        # the files (again: a resume may come long after _resolve_resume) and the world size
        verify_checkpoint(ckpt, self.world)
        if int(state.get("world_size", self.world)) != self.world:
            raise ValueError(
                f"{ckpt}: written by {state.get('world_size')} processes, resuming with {self.world} "
                "would change the data split and sampling streams"
            )
        unwrapped = self._unwrapped
        if self._fsdp2:
            # sharded parameters: every rank cuts its shard of the full adapter (or model)
            full: dict[str, Tensor] = {}
            for f in sorted((ckpt / "adapter").glob("*.safetensors")):
                full.update(load_file(str(f)))
            load_full_model_state(unwrapped, full, str(ckpt / "adapter"))
        elif self._is_peft:
            from peft import set_peft_model_state_dict

            weights = load_file(str(ckpt / "adapter" / "adapter_model.safetensors"))
            res = set_peft_model_state_dict(unwrapped, weights)
            if getattr(res, "unexpected_keys", None):
                raise ValueError(f"{ckpt}: adapter has unexpected keys {res.unexpected_keys[:5]}")
        else:
            sd: dict[str, Tensor] = {}
            for f in sorted((ckpt / "adapter").glob("*.safetensors")):
                sd.update(load_file(str(f)))
            unwrapped.load_state_dict(sd, strict=False)
        opt_state = load_tensors(self._optimizer_file(ckpt))
        if self._fsdp2:
            load_local_optimizer_state(self.optimizer, opt_state, str(self._optimizer_file(ckpt)))
        else:
            self.optimizer.load_state_dict(opt_state)
        self.scheduler.load_state_dict(
            load_tensors(ckpt / "scheduler.pt")
        )
        # verify_checkpoint made sure one RNG file per process is there: a missing one is an error,
        # never a silently divergent resume
        rng_file = ckpt / f"rng_state_{self.rank}.pt"
        set_rng_state(load_tensors(rng_file))
        self.step = int(state["step"])
        self.data_position = int(state["data_position"])


def _has_tensorboard() -> bool:
    import importlib.util

    return (
        importlib.util.find_spec("tensorboard") is not None
        or importlib.util.find_spec("tensorboardX") is not None
    )


def _flat_config(d: Mapping[str, Any]) -> dict[str, Any]:
    import json

    out: dict[str, Any] = {}
    for k, v in d.items():
        out[k] = v if isinstance(v, int | float | str | bool) or v is None else json.dumps(v)
    return out
