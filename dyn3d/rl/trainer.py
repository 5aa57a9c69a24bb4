"""`KinematicGSPO`: GSPO / GSPO-token training of a VLM with the kinematic reward (``rl.md`` §3–§5).

A small subclass of the trainer engine (:class:`~dyn3d.rl.engine.BaseTrainer`: runtime, policy,
LoRA, optimiser, checkpoints, logging, callbacks). What is GSPO's own: the reference policy, the
reward, the sampler and the loss; each training unit is one rollout
(:func:`~dyn3d.rl.rollout.collect_rollout`) followed by its optimiser steps
(:func:`~dyn3d.rl.update.optimise_rollout`). With LoRA the reference policy is the same model with
the adapter disabled.

Example (the tiny offline model; a few seconds on a CPU)::

    from dyn3d.models.tiny import build_tiny_vlm
    from dyn3d.rl import GSPOConfig, KinematicGSPO

    cfg = GSPOConfig(model_name_or_path=str(build_tiny_vlm("/tmp/tiny")), train_file="rl_train.jsonl",
                     output_dir="/tmp/run", dtype="float32", max_steps=2, max_new_tokens=16,
                     num_prompts_per_rollout=2, warmup_steps=0)
    KinematicGSPO(cfg).train()
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

from dyn3d.rl.callbacks import call_callbacks
from dyn3d.rl.config import GSPOConfig
from dyn3d.rl.data import RLDataset
from dyn3d.rl.engine import BaseTrainer
from dyn3d.rl.gspo import PolicyLoss, gspo_loss
from dyn3d.rl.optim import Optimizers
from dyn3d.rl.rewards import AnswerReward, CompositeReward, FormatReward, KinematicReward
from dyn3d.rl.rollout import collect_rollout
from dyn3d.rl.sampler import HFGenerateSampler, Sampler, eos_token_ids, multimodal_token_ids
from dyn3d.rl.update import optimise_rollout

__all__ = ["KinematicGSPO", "default_reward"]


def default_reward(config: GSPOConfig) -> CompositeReward:
    """R = answer_weight·R_ans + format_weight·R_fmt + kinematic_weight·R_kin from ``config``."""
    return CompositeReward(
        {
            "answer": AnswerReward(),
            "format": FormatReward(strict=config.strict_format),
            "kinematic": KinematicReward(field_weights=config.field_weights),
        },
        {
            "answer": config.answer_weight,
            "format": config.format_weight,
            "kinematic": config.kinematic_weight,
        },
    )


class KinematicGSPO(BaseTrainer):
    """Kinematic-GSPO trainer.

    Args:
        config: :class:`~dyn3d.rl.config.GSPOConfig`.
        policy, model, processor, optimizers, callbacks, accelerator: as
            :class:`~dyn3d.rl.engine.BaseTrainer`.
        train_dataset: an :class:`~dyn3d.rl.data.RLDataset` (or anything indexable returning rows with
            ``prompt``, ``images``, ``answer``/``ground_truth_answer``, ``motion_truth``); default:
            ``config.train_file``.
        reward: a :class:`~dyn3d.rl.rewards.CompositeReward` or any callable
            ``(texts, batch) -> Tensor[B]`` or ``(Tensor[B], breakdown)``; default: R_ans + γ·R_fmt +
            λ·R_kin from the config. ``batch`` holds every column of the dataset rows (first
            ``ground_truth_answer``, ``motion_truth``, ``answer``, ``sample_id``, ``prompt``), one
            entry per response.
        sampler: a :class:`~dyn3d.rl.sampler.Sampler`; default :class:`HFGenerateSampler`.
        ref_model: reference policy when ``use_lora=False`` (default: a frozen copy).
        loss: any callable with :func:`~dyn3d.rl.gspo.gspo_loss`'s signature
            (:class:`~dyn3d.rl.gspo.PolicyLoss`); default :func:`gspo_loss`.

    After :meth:`train`, ``history`` holds one metrics dict per optimiser step and ``consumed`` the
    sample ids this process trained on, in order.
    """

    tracker_project = "dyn3d_gspo"
    progress_desc = "Kinematic-GSPO"
    seed_per_process = True

    def __init__(
        self,
        config: GSPOConfig,
        *,
        policy: Any = None,
        model: Any = None,
        processor: Any = None,
        train_dataset: Any = None,
        reward: Callable[..., Any] | None = None,
        sampler: Sampler | None = None,
        ref_model: Any = None,
        loss: PolicyLoss | None = None,
        optimizers: Optimizers | None = None,
        callbacks: Sequence[Any] | None = None,
        accelerator: Any = None,
    ) -> None:
        if loss is not None and not callable(loss):
            raise ValueError(f"KinematicGSPO: loss must be callable, got {type(loss).__name__}")
        self.reward: Callable[..., Any] = reward if reward is not None else default_reward(config)
        self.sampler: Sampler = sampler if sampler is not None else HFGenerateSampler()
        self.loss: PolicyLoss = loss if loss is not None else gspo_loss
        self.ref_model = ref_model
        self.consumed: list[Any] = []
        super().__init__(
            config,
            policy=policy,
            model=model,
            processor=processor,
            train_dataset=train_dataset,
            optimizers=optimizers,
            callbacks=callbacks,
            accelerator=accelerator,
        )

    # ------------------------------------------------------------------ engine hooks

    def _check_world_size(self) -> None:
        cfg = self.config
        if cfg.num_prompts_per_rollout % self.world:
            raise ValueError(
                f"GSPOConfig.num_prompts_per_rollout = {cfg.num_prompts_per_rollout}: must be a multiple "
                f"of the number of processes ({self.world})"
            )
        self.local_prompts = cfg.num_prompts_per_rollout // self.world
        n_local = self.local_prompts * cfg.num_generations
        if n_local % cfg.mini_batches_per_rollout:
            raise ValueError(
                f"GSPOConfig.mini_batches_per_rollout = {cfg.mini_batches_per_rollout}: must divide the "
                f"{n_local} responses each process holds per rollout"
            )
        self.micro_per_mini = math.ceil(
            (n_local // cfg.mini_batches_per_rollout) / cfg.micro_batch_size
        )

    def _reset_logs(self, resume_step: int) -> None:
        from dyn3d.rl.tracking import truncate_jsonl

        # rollouts logged after the checkpoint (or by an earlier run) would be duplicated
        truncate_jsonl(
            self.output_dir / "logs" / "rollouts.jsonl",
            lambda row: int(row.get("step", -1)) < resume_step,
        )

    def _load_dataset(self, train_dataset: Any) -> Any:
        cfg = self.config
        if train_dataset is None:
            if not cfg.train_file:
                raise ValueError("GSPOConfig.train_file is empty and no train_dataset was given")
            train_dataset = RLDataset(
                cfg.train_file,
                project_root=cfg.project_root,
                max_images_per_prompt=cfg.max_images_per_prompt,
            )
        if len(train_dataset) == 0:
            raise ValueError("KinematicGSPO: the training dataset is empty")
        return train_dataset

    def _setup(self, model: Any) -> None:
        if self.config.beta != 0.0 and not self._is_peft:
            import copy

            if self.ref_model is None:
                self.ref_model = copy.deepcopy(model)
            self.ref_model.requires_grad_(False).eval()
        else:
            self.ref_model = None

    def _accumulation_steps(self) -> int:
        return self.micro_per_mini

    def _warmup_steps(self) -> int:
        return self.config.warmup_steps

    def _after_prepare(self) -> None:
        if self.ref_model is not None:
            self.ref_model.to(self.accelerator.device)
        self.suppress_ids = (
            multimodal_token_ids(self._unwrapped, self.processor)
            if self.config.suppress_multimodal_tokens
            else ()
        )
        self.eos_ids = eos_token_ids(self._unwrapped, self.processor)

    def _progress_postfix(self, metrics: Mapping[str, float]) -> dict[str, str]:
        return {
            "reward": f"{metrics.get('reward', float('nan')):.3f}",
            "loss": f"{metrics['loss']:.4f}",
        }

    def _training_steps(self) -> Iterator[dict[str, float]]:
        """Sample one rollout and yield the metrics of each optimiser step taken on it."""
        rollout = collect_rollout(self)
        call_callbacks(self.callbacks, "on_rollout", self, rollout)
        yield from optimise_rollout(self, rollout)
