"""`KinematicGSPO`: GSPO / GSPO-token training of a VLM with the kinematic reward (``rl.md`` §3–§5).

One rollout = ``num_prompts_per_rollout`` prompts (split over processes) × G sampled responses,
scored by the reward, **gathered over all processes** before group advantages, then
``ppo_epochs × mini_batches_per_rollout`` optimiser steps. With the paper's single mini-batch the
old log-probs are the detached current ones (ratio exactly 1); otherwise they are computed once
per rollout with the training forward's exact micro-batch layout.

Built on ``accelerate`` (DDP, FSDP or DeepSpeed come from the user's accelerate config; CPU-only
multi-process runs use gloo) and PEFT LoRA (the reference policy is the same model with the adapter
disabled). Checkpoints hold the adapter (safetensors), optimizer, scheduler, RNG states, step and
data position, and are read back with ``torch.load(weights_only=True)`` only.

Example (the tiny offline model; a few seconds on a CPU)::

    from dyn3d.models.tiny import build_tiny_vlm
    from dyn3d.rl import GSPOConfig, KinematicGSPO

    cfg = GSPOConfig(model_name_or_path=str(build_tiny_vlm("/tmp/tiny")), train_file="rl_train.jsonl",
                     output_dir="/tmp/run", dtype="float32", max_steps=2, max_new_tokens=16,
                     num_prompts_per_rollout=2, warmup_steps=0)
    KinematicGSPO(cfg).train()
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from dyn3d.rl.checkpoint import (
    CHECKPOINT_PREFIX,
    TRAINER_STATE,
    find_latest_checkpoint,
    rng_state,
    set_rng_state,
)
from dyn3d.rl.collate import (
    collate_prompts,
    completion_logps,
    encode_prompt,
    pad_completions,
    training_inputs,
)
from dyn3d.rl.config import GSPOConfig
from dyn3d.rl.data import RLDataset, build_messages, load_images
from dyn3d.rl.gspo import group_advantages, gspo_loss
from dyn3d.rl.rewards import AnswerReward, CompositeReward, FormatReward, KinematicReward
from dyn3d.rl.sampler import (
    HFGenerateSampler,
    RolloutRequest,
    Sampler,
    eos_token_ids,
    multimodal_token_ids,
)

__all__ = ["KinematicGSPO", "apply_lora", "lr_lambda", "init_distributed"]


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


def lr_lambda(kind: str, warmup_steps: int, max_steps: int) -> Callable[[int], float]:
    """LR multiplier: linear warmup over ``warmup_steps``, then cosine / linear decay or constant."""

    def fn(step: int) -> float:
        if step < warmup_steps:
            return float(step + 1) / float(max(1, warmup_steps))
        if kind == "constant":
            return 1.0
        progress = (step - warmup_steps) / float(max(1, max_steps - warmup_steps))
        progress = min(max(progress, 0.0), 1.0)
        if kind == "linear":
            return 1.0 - progress
        return 0.5 * (1.0 + math.cos(math.pi * progress))

    return fn


def apply_lora(model: Any, config: Any) -> Any:
    """Wrap ``model`` with a new LoRA adapter (language model only; vision tower frozen).

    Reads ``lora_r``, ``lora_alpha``, ``lora_dropout``, ``lora_target_modules`` and
    ``lora_exclude_regex`` from ``config`` (a :class:`GSPOConfig` or an SFT config).
    """
    from peft import LoraConfig, get_peft_model

    lcfg = LoraConfig(
        r=config.lora_r,
        lora_alpha=config.lora_alpha,
        lora_dropout=config.lora_dropout,
        target_modules=list(config.lora_target_modules),
        exclude_modules=config.lora_exclude_regex,
        bias="none",
    )
    peft_model = get_peft_model(model, lcfg)
    n_train = sum(p.numel() for p in peft_model.parameters() if p.requires_grad)
    if n_train == 0:
        raise ValueError(
            f"lora_target_modules={list(config.lora_target_modules)} matched no trainable module"
        )
    return peft_model


class KinematicGSPO:
    """Kinematic-GSPO trainer.

    Args:
        config: :class:`~dyn3d.rl.config.GSPOConfig`.
        model: a transformers VLM (optionally already a ``PeftModel``); default: loaded from
            ``config.model_name_or_path`` with :func:`dyn3d.models.loading.load_vlm`.
        processor: its processor (required when ``model`` is given).
        train_dataset: an :class:`~dyn3d.rl.data.RLDataset` (or anything indexable returning rows with
            ``prompt``, ``images``, ``answer``/``ground_truth_answer``, ``motion_truth``); default:
            ``config.train_file``.
        reward: a :class:`~dyn3d.rl.rewards.CompositeReward` or any callable
            ``(texts, batch) -> Tensor[B]`` or ``(Tensor[B], breakdown)``; default: R_ans + γ·R_fmt +
            λ·R_kin from the config. ``batch`` is a dict of columns (``ground_truth_answer``,
            ``motion_truth``, ``answer``, ``sample_id``, ``prompt``), one entry per response.
        sampler: a :class:`~dyn3d.rl.sampler.Sampler`; default :class:`HFGenerateSampler`.
        ref_model: reference policy when ``use_lora=False`` (default: a frozen copy).
        accelerator: an ``accelerate.Accelerator`` (default: built here, with the jsonl tracker).

    After :meth:`train`, ``history`` holds one metrics dict per optimiser step.
    """

    def __init__(
        self,
        config: GSPOConfig,
        *,
        model: Any = None,
        processor: Any = None,
        train_dataset: Any = None,
        reward: Callable[..., Any] | None = None,
        sampler: Sampler | None = None,
        ref_model: Any = None,
        accelerator: Any = None,
    ) -> None:
        from accelerate import Accelerator
        from accelerate.utils import set_seed

        config.validate()
        self.config = cfg = config
        init_distributed()
        self.output_dir = Path(cfg.output_dir)
        self.resume_dir = self._resolve_resume(cfg.resume_from)
        resume_step = 0
        if self.resume_dir is not None:
            resume_step = int(json.loads((self.resume_dir / TRAINER_STATE).read_text())["step"])
        if accelerator is None:
            from dyn3d.rl.tracking import JsonlTracker

            trackers: list[Any] = []
            if "tensorboard" in cfg.log_with and _has_tensorboard():
                trackers.append("tensorboard")
            # the jsonl tracker touches files, so only the main process may build it
            from accelerate import PartialState

            state = PartialState(cpu=not torch.cuda.is_available())
            if state.is_main_process:
                from dyn3d.rl.tracking import truncate_jsonl

                # rollouts logged after the checkpoint (or by an earlier run) would be duplicated
                truncate_jsonl(
                    self.output_dir / "logs" / "rollouts.jsonl",
                    lambda row: int(row.get("step", -1)) < resume_step,
                )
                trackers.append(
                    JsonlTracker(
                        self.output_dir / "logs" / "metrics.jsonl", resume_step=resume_step
                    )
                )
            accelerator = Accelerator(
                cpu=not torch.cuda.is_available(),
                log_with=trackers or None,
                project_dir=str(self.output_dir),
            )
        self.accelerator = accelerator
        self.world = accelerator.num_processes
        self.rank = accelerator.process_index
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

        # identical LoRA initialisation on every rank
        set_seed(cfg.seed)
        if model is None:
            from dyn3d.models.loading import load_vlm

            if not cfg.model_name_or_path:
                raise ValueError("GSPOConfig.model_name_or_path is empty and no model was given")
            model, processor = load_vlm(
                cfg.model_name_or_path,
                dtype=None if cfg.dtype == "auto" else cfg.dtype,
                max_pixels=cfg.max_pixels,
                trust_remote_code=cfg.trust_remote_code,
                image_processor_kwargs=cfg.image_processor_kwargs,
            )
        elif processor is None:
            raise ValueError("KinematicGSPO: a processor is required when a model is given")
        self.processor = processor
        self.tokenizer = getattr(processor, "tokenizer", processor)
        self.pad_token_id = self.tokenizer.pad_token_id
        if self.pad_token_id is None:
            self.pad_token_id = self.tokenizer.eos_token_id
        self._is_peft = _is_peft(model)
        if cfg.use_lora and not self._is_peft:
            model = apply_lora(model, cfg)
            self._is_peft = True
        elif not cfg.use_lora and not self._is_peft:
            import re

            rx = re.compile(cfg.lora_exclude_regex)
            for name, p in model.named_parameters():
                p.requires_grad_(rx.fullmatch(name) is None)
        if cfg.gradient_checkpointing:
            model.gradient_checkpointing_enable(
                gradient_checkpointing_kwargs={"use_reentrant": False}
            )
            if hasattr(model, "enable_input_require_grads"):
                model.enable_input_require_grads()
        self.ref_model = None
        if cfg.beta != 0.0 and not self._is_peft:
            import copy

            self.ref_model = ref_model if ref_model is not None else copy.deepcopy(model)
            self.ref_model.requires_grad_(False).eval()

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
        self.dataset = train_dataset
        self.image_root = getattr(train_dataset, "project_root", None)

        if reward is None:
            reward = CompositeReward(
                {
                    "answer": AnswerReward(),
                    "format": FormatReward(strict=cfg.strict_format),
                    "kinematic": KinematicReward(field_weights=cfg.field_weights),
                },
                {
                    "answer": cfg.answer_weight,
                    "format": cfg.format_weight,
                    "kinematic": cfg.kinematic_weight,
                },
            )
        self.reward = reward
        self.sampler: Sampler = sampler if sampler is not None else HFGenerateSampler()

        params = [p for p in model.parameters() if p.requires_grad]
        if not params:
            raise ValueError("KinematicGSPO: the model has no trainable parameters")
        optimizer = torch.optim.AdamW(
            params,
            lr=cfg.learning_rate,
            betas=(cfg.adam_beta1, cfg.adam_beta2),
            eps=cfg.adam_epsilon,
            weight_decay=cfg.weight_decay,
        )
        self.micro_per_mini = math.ceil(
            (n_local // cfg.mini_batches_per_rollout) / cfg.micro_batch_size
        )
        accelerator.gradient_accumulation_steps = self.micro_per_mini
        self.model, self.optimizer = accelerator.prepare(model, optimizer)
        if self.ref_model is not None:
            self.ref_model.to(accelerator.device)
        # scheduler stepped by hand once per optimiser step (accelerate's wrapper would step it
        # once per process)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer.optimizer if hasattr(self.optimizer, "optimizer") else self.optimizer,
            lr_lambda(cfg.lr_scheduler, cfg.warmup_steps, cfg.max_steps),
        )
        self.suppress_ids = (
            multimodal_token_ids(self._unwrapped, processor)
            if cfg.suppress_multimodal_tokens
            else ()
        )
        self.eos_ids = eos_token_ids(self._unwrapped, processor)
        self.step = 0
        self.data_position = 0
        self.history: list[dict[str, float]] = []
        self.consumed: list[Any] = []
        # per-process sampling streams
        set_seed(cfg.seed, device_specific=True)
        if self.resume_dir is not None:
            self._load_checkpoint(self.resume_dir)
        if accelerator.is_main_process:
            self.output_dir.mkdir(parents=True, exist_ok=True)
        accelerator.init_trackers("dyn3d_gspo", config=_flat_config(cfg.to_dict()))

    # ------------------------------------------------------------------ helpers

    @property
    def _unwrapped(self) -> Any:
        return self.accelerator.unwrap_model(self.model)

    def _resolve_resume(self, resume_from: str | None) -> Path | None:
        if not resume_from:
            return None
        if resume_from == "latest":
            return find_latest_checkpoint(self.config.output_dir)
        p = Path(resume_from)
        if not (p / TRAINER_STATE).is_file():
            raise ValueError(
                f"GSPOConfig.resume_from = {resume_from!r}: no {TRAINER_STATE} in that directory"
            )
        return p

    def _prompt_indices(self, start: int, count: int) -> list[int]:
        """Dataset indices of global prompt positions [start, start + count): a fresh seeded
        permutation per pass over the data."""
        n = len(self.dataset)
        out: list[int] = []
        perms: dict[int, list[int]] = {}
        for pos in range(start, start + count):
            epoch, k = divmod(pos, n)
            if epoch not in perms:
                g = torch.Generator().manual_seed(self.config.seed * 1_000_003 + epoch)
                perms[epoch] = torch.randperm(n, generator=g).tolist()
            out.append(perms[epoch][k])
        return out

    def _encode_rows(
        self, rows: Sequence[Mapping[str, Any]]
    ) -> tuple[list[dict[str, Tensor]], list[list[Any]]]:
        encs, images = [], []
        for row in rows:
            where = str(row.get("where", row.get("sample_id", "row")))
            imgs = load_images(row.get("images") or [], self.image_root, where=where)
            msgs = build_messages(
                row["prompt"], len(imgs), system_prompt=self.config.system_prompt, where=where
            )
            enc = encode_prompt(self.processor, msgs, imgs)
            length = int(enc["input_ids"].shape[1])
            if length > self.config.max_prompt_length:
                raise ValueError(
                    f"{where}: prompt is {length} tokens > GSPOConfig.max_prompt_length = "
                    f"{self.config.max_prompt_length} (prompts with images are never truncated)"
                )
            encs.append(enc)
            images.append(imgs)
        return encs, images

    def _score(
        self, texts: list[str], batch: dict[str, list[Any]]
    ) -> tuple[Tensor, dict[str, Tensor]]:
        out = self.reward(texts, batch)
        parts: Mapping[str, Tensor] = {}
        if isinstance(out, tuple):
            out, parts = out
        r = torch.as_tensor(out, dtype=torch.float64).reshape(-1).cpu()
        if r.shape != (len(texts),):
            raise ValueError(f"reward returned shape {tuple(r.shape)}, expected ({len(texts)},)")
        return r, {
            k: torch.as_tensor(v, dtype=torch.float64).reshape(-1).cpu() for k, v in parts.items()
        }

    def _micro_inputs(
        self, idx: Sequence[int], encs: list[dict[str, Tensor]], comp_ids: Tensor, comp_mask: Tensor
    ) -> tuple[dict[str, Tensor], Tensor, Tensor]:
        g = self.config.num_generations
        dev = self.accelerator.device
        t = max(int(comp_mask[list(idx)].sum(-1).max()), 1)
        ids = comp_ids[list(idx), :t].to(dev)
        mask = comp_mask[list(idx), :t].to(dev)
        prompts = collate_prompts([encs[i // g] for i in idx], self.pad_token_id, dev)
        return training_inputs(prompts, ids, mask), ids, mask

    def _forward_logps(
        self, model: Any, inputs: dict[str, Tensor], ids: Tensor, entropy: bool = False
    ) -> tuple[Tensor, Tensor | None]:
        return completion_logps(
            model, inputs, ids, temperature=self.config.temperature, with_entropy=entropy
        )

    # ------------------------------------------------------------------ training

    def train(
        self, on_step: Callable[[int, dict[str, float]], Any] | None = None
    ) -> dict[str, Any]:
        """Run until ``max_steps`` optimiser steps; returns ``{"step", "metrics"}`` (last step's).

        ``on_step(step, metrics)`` is called after every optimiser step (return ``False`` to stop
        early; a checkpoint is written at the end of that rollout).
        """
        from tqdm.auto import tqdm

        cfg = self.config
        bar = tqdm(
            total=cfg.max_steps,
            initial=self.step,
            desc="Kinematic-GSPO",
            disable=not (cfg.progress_bar and self.accelerator.is_local_main_process),
            dynamic_ncols=True,
        )
        last: dict[str, float] = {}
        last_saved = self.step
        stop = False
        while self.step < cfg.max_steps and not stop:
            for metrics in self._rollout_steps():
                last = metrics
                bar.update(1)
                bar.set_postfix(
                    reward=f"{metrics.get('reward', float('nan')):.3f}",
                    loss=f"{metrics['loss']:.4f}",
                )
                if on_step is not None and on_step(self.step, metrics) is False:
                    stop = True
            if (
                self.step // cfg.save_steps > last_saved // cfg.save_steps
                or self.step >= cfg.max_steps
                or stop
            ):
                self.save_checkpoint()
                last_saved = self.step
        bar.close()
        self.save_adapter(self.output_dir / "adapter")
        if self.accelerator.is_main_process:
            from dyn3d.rl.tracking import plot_metrics

            metrics_file = self.output_dir / "logs" / "metrics.jsonl"
            if metrics_file.is_file():
                plot_metrics(metrics_file, self.output_dir / "logs" / "metrics.png")
        self.accelerator.end_training()
        return {"step": self.step, "metrics": last}

    def _rollout_steps(self):
        """Sample one rollout and yield the metrics of each optimiser step taken on it."""
        cfg, acc = self.config, self.accelerator
        g = cfg.num_generations
        t0 = time.perf_counter()
        start = self.data_position + self.rank * self.local_prompts
        idx = self._prompt_indices(start, self.local_prompts)
        self.data_position += cfg.num_prompts_per_rollout
        rows = [self.dataset[i] for i in idx]
        self.consumed.extend(r.get("sample_id", i) for r, i in zip(rows, idx))
        encs, images = self._encode_rows(rows)

        repeated = [e for e in encs for _ in range(g)]
        request = RolloutRequest(
            prompts=[e["_text"] for e in encs],  # type: ignore[misc]
            images=images,
            num_generations=g,
            inputs=collate_prompts(repeated, self.pad_token_id, acc.device),
            max_new_tokens=cfg.max_new_tokens,
            temperature=cfg.temperature,
            top_p=cfg.top_p,
            top_k=cfg.top_k,
            suppress_token_ids=tuple(self.suppress_ids),
            eos_token_ids=tuple(self.eos_ids),
            pad_token_id=int(self.pad_token_id),
        )
        completions = [
            list(map(int, c))[: cfg.max_new_tokens]
            for c in self.sampler(self.model, self.processor, request)
        ]
        n = len(encs) * g
        if len(completions) != n:
            raise ValueError(f"sampler returned {len(completions)} completions, expected {n}")
        t_gen = time.perf_counter() - t0
        eos = set(self.eos_ids)
        texts = self.tokenizer.batch_decode(completions, skip_special_tokens=True)
        batch = {
            key: [r.get(key) for r in rows for _ in range(g)]
            for key in ("ground_truth_answer", "motion_truth", "answer", "sample_id", "prompt")
        }
        rewards, parts = self._score(texts, batch)

        # gather rewards of all processes before the group statistics (a group may span ranks)
        all_rewards = acc.gather(rewards.to(acc.device)).double().cpu()
        adv_all = group_advantages(all_rewards, g, cfg.advantage_eps, scale=cfg.scale_rewards)
        adv = adv_all[self.rank * n : (self.rank + 1) * n]

        lengths = torch.tensor([len(c) for c in completions], dtype=torch.float64)
        truncated = torch.tensor(
            [
                float(len(c) >= cfg.max_new_tokens and (not c or c[-1] not in eos))
                for c in completions
            ],
            dtype=torch.float64,
        )
        stats = torch.stack([rewards, lengths, truncated, *parts.values()], dim=1).to(acc.device)
        all_stats = acc.gather(stats).cpu()
        roll_metrics = self._rollout_metrics(all_stats, list(parts), all_rewards, g)
        roll_metrics["time/generate_s"] = t_gen
        if acc.is_main_process:
            self._write_rollouts(texts, batch, rewards)

        comp_ids, comp_mask = pad_completions(completions, self.pad_token_id)
        mini = n // cfg.mini_batches_per_rollout
        mbs = cfg.micro_batch_size
        layout = [
            [list(range(s + k, min(s + k + mbs, s + mini))) for k in range(0, mini, mbs)]
            for s in range(0, n, mini)
        ]
        ref_lp = (
            self._precompute(layout, encs, comp_ids, comp_mask, ref=True)
            if cfg.beta != 0.0
            else None
        )
        need_old = cfg.mini_batches_per_rollout > 1 or cfg.ppo_epochs > 1
        old_lp = (
            self._precompute(layout, encs, comp_ids, comp_mask, ref=False) if need_old else None
        )

        for _epoch in range(cfg.ppo_epochs):
            for m_i, micro_list in enumerate(layout):
                if self.step >= cfg.max_steps:
                    return
                t_step = time.perf_counter()
                chunk = [i for mb in micro_list for i in mb]
                n_tok = acc.reduce(
                    comp_mask[chunk].sum().to(acc.device, torch.float64), reduction="sum"
                )
                n_seq = len(chunk) * self.world
                agg: dict[str, float] = {}
                grad_norm = None
                self.model.train()
                for k, mb in enumerate(micro_list):
                    inputs, ids, mask = self._micro_inputs(mb, encs, comp_ids, comp_mask)
                    with acc.accumulate(self.model):
                        logps, ent = self._forward_logps(self.model, inputs, ids, entropy=True)
                        old = None if old_lp is None else old_lp[m_i][k].to(acc.device)
                        ref = None if ref_lp is None else ref_lp[m_i][k].to(acc.device)
                        loss, met = gspo_loss(
                            logps,
                            old,
                            adv[mb].to(acc.device, logps.dtype),
                            mask,
                            ref_logps=ref,
                            level=cfg.importance_sampling_level,
                            average=cfg.loss_avg_mode,
                            eps_low=cfg.epsilon_low,
                            eps_high=cfg.epsilon_high,
                            beta=cfg.beta,
                            dual_clip=cfg.clip_ratio_dual,
                            entropy=ent,
                            log_ratio_clamp=cfg.log_ratio_clamp,
                            kl_clamp=cfg.kl_clamp,
                            num_sequences=n_seq,
                            num_tokens=float(n_tok),
                        )
                        # partial sums over the global mini-batch: undo DDP's mean over ranks and
                        # accelerate's division by the accumulation steps
                        acc.backward(loss * self.world * self.micro_per_mini)
                        if acc.sync_gradients:
                            if cfg.max_grad_norm is not None:
                                grad_norm = acc.clip_grad_norm_(
                                    [p for p in self.model.parameters() if p.requires_grad],
                                    cfg.max_grad_norm,
                                )
                            self.optimizer.step()
                            self.scheduler.step()
                            self.optimizer.zero_grad(set_to_none=True)
                    agg["loss"] = agg.get("loss", 0.0) + float(loss.detach())
                    for key, v in met.items():
                        agg[key] = agg.get(key, 0.0) + float(v) / len(micro_list)
                metrics = self._reduce_step_metrics(agg)
                self.step += 1
                metrics.update(roll_metrics)
                metrics["lr"] = self.scheduler.get_last_lr()[0]
                if grad_norm is not None:
                    metrics["grad_norm"] = float(grad_norm)
                metrics["time/step_s"] = time.perf_counter() - t_step
                self.history.append(metrics)
                if self.step % cfg.logging_steps == 0:
                    acc.log(metrics, step=self.step)
                yield metrics

    @torch.no_grad()
    def _precompute(self, layout, encs, comp_ids, comp_mask, *, ref: bool) -> list[list[Tensor]]:
        """Per-token log-probs for every micro-batch of ``layout`` (reference or old policy)."""
        out: list[list[Tensor]] = []
        self.model.train()  # same mode (dropout) as the training forward
        for micro_list in layout:
            row = []
            for mb in micro_list:
                inputs, ids, _ = self._micro_inputs(mb, encs, comp_ids, comp_mask)
                if ref and self._is_peft:
                    with self._unwrapped.disable_adapter():
                        lp, _ = self._forward_logps(self.model, inputs, ids)
                elif ref:
                    lp, _ = self._forward_logps(self.ref_model, inputs, ids)
                else:
                    lp, _ = self._forward_logps(self.model, inputs, ids)
                row.append(lp.detach().cpu())
            out.append(row)
        return out

    def _reduce_step_metrics(self, agg: dict[str, float]) -> dict[str, float]:
        keys = sorted(agg)
        vals = torch.tensor(
            [agg[k] for k in keys], dtype=torch.float64, device=self.accelerator.device
        )
        red = self.accelerator.reduce(vals, reduction="sum").cpu()
        # "loss" holds partial sums over the global mini-batch, which add up; the other metrics are
        # per-process means, averaged over processes
        return {k: v if k == "loss" else v / self.world for k, v in zip(keys, red.tolist())}

    @staticmethod
    def _rollout_metrics(
        stats: Tensor, part_names: list[str], rewards: Tensor, g: int
    ) -> dict[str, float]:
        m: dict[str, float] = {}
        r = stats[:, 0]
        m["reward"] = float(r.mean())
        m["reward_std"] = float(r.std()) if r.numel() > 1 else 0.0
        grp_std = rewards.reshape(-1, g).std(dim=1)
        m["frac_reward_zero_std"] = float((grp_std < 1e-12).double().mean())
        m["completions/mean_length"] = float(stats[:, 1].mean())
        m["completions/min_length"] = float(stats[:, 1].min())
        m["completions/max_length"] = float(stats[:, 1].max())
        m["completions/truncated_frac"] = float(stats[:, 2].mean())
        for j, name in enumerate(part_names):
            v = stats[:, 3 + j]
            ok = ~torch.isnan(v)
            if ok.any():
                m[f"rewards/{name}/mean"] = float(v[ok].mean())
                m[f"rewards/{name}/std"] = float(v[ok].std()) if int(ok.sum()) > 1 else 0.0
        return m

    def _write_rollouts(
        self, texts: list[str], batch: dict[str, list[Any]], rewards: Tensor
    ) -> None:
        path = self.output_dir / "logs" / "rollouts.jsonl"
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("a", encoding="utf-8") as fh:
            for text, sid, r in zip(texts, batch["sample_id"], rewards.tolist()):
                fh.write(
                    json.dumps(
                        {"step": self.step, "sample_id": str(sid), "reward": r, "completion": text}
                    )
                    + "\n"
                )

    # ------------------------------------------------------------------ checkpoints

    def save_adapter(self, path: str | Path) -> None:
        """Save the trained adapter (PEFT layout, safetensors) — or the full model without LoRA."""
        acc = self.accelerator
        state = acc.get_state_dict(self.model)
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

    @property
    def _sharded_optimizer(self) -> bool:
        return str(self.accelerator.distributed_type).split(".")[-1] in ("FSDP", "DEEPSPEED")

    def _optimizer_file(self, ckpt: Path) -> Path:
        if self._sharded_optimizer:
            return ckpt / f"optimizer_{self.rank}.pt"
        return ckpt / "optimizer.pt"

    def save_checkpoint(self) -> Path:
        """Write ``output_dir/checkpoint-<step>``; returns its path."""
        acc = self.accelerator
        ckpt = self.output_dir / f"{CHECKPOINT_PREFIX}{self.step}"
        if acc.is_main_process:
            ckpt.mkdir(parents=True, exist_ok=True)
        acc.wait_for_everyone()
        self.save_adapter(ckpt / "adapter")
        opt_file = self._optimizer_file(ckpt)
        if self._sharded_optimizer:
            # each rank holds its own shard of the optimizer state
            torch.save(self.optimizer.state_dict(), opt_file)
        if acc.is_main_process:
            if not self._sharded_optimizer:
                torch.save(self.optimizer.state_dict(), opt_file)
            torch.save(self.scheduler.state_dict(), ckpt / "scheduler.pt")
            (ckpt / TRAINER_STATE).write_text(
                json.dumps(
                    {
                        "step": self.step,
                        "data_position": self.data_position,
                        "world_size": self.world,
                        "config": self.config.to_dict(),
                    },
                    indent=2,
                    default=str,
                )
                + "\n"
            )
        torch.save(rng_state(), ckpt / f"rng_state_{self.rank}.pt")
        acc.wait_for_everyone()
        if acc.is_main_process and self.config.save_total_limit:
            ckpts = sorted(
                (
                    p
                    for p in self.output_dir.glob(f"{CHECKPOINT_PREFIX}*")
                    if p.is_dir() and p != ckpt
                ),
                key=lambda p: (
                    int(p.name[len(CHECKPOINT_PREFIX) :])
                    if p.name[len(CHECKPOINT_PREFIX) :].isdigit()
                    else -1
                ),
            )
            for old in ckpts[: max(0, len(ckpts) - self.config.save_total_limit + 1)]:
                shutil.rmtree(old, ignore_errors=True)
        return ckpt

    def _load_checkpoint(self, ckpt: Path) -> None:
        from safetensors.torch import load_file

        state = json.loads((ckpt / TRAINER_STATE).read_text())
        if int(state.get("world_size", self.world)) != self.world:
            raise ValueError(
                f"{ckpt}: written by {state.get('world_size')} processes, resuming with {self.world} "
                "would change the data split and sampling streams"
            )
        unwrapped = self._unwrapped
        if self._is_peft:
            from peft import set_peft_model_state_dict

            weights = load_file(str(ckpt / "adapter" / "adapter_model.safetensors"))
            res = set_peft_model_state_dict(unwrapped, weights)
            if getattr(res, "unexpected_keys", None):
                raise ValueError(f"{ckpt}: adapter has unexpected keys {res.unexpected_keys[:5]}")
        else:
            files = sorted((ckpt / "adapter").glob("*.safetensors"))
            sd: dict[str, Tensor] = {}
            for f in files:
                sd.update(load_file(str(f)))
            unwrapped.load_state_dict(sd, strict=False)
        self.optimizer.load_state_dict(
            torch.load(self._optimizer_file(ckpt), map_location="cpu", weights_only=True)
        )
        self.scheduler.load_state_dict(
            torch.load(ckpt / "scheduler.pt", map_location="cpu", weights_only=True)
        )
        rng_file = ckpt / f"rng_state_{self.rank}.pt"
        if rng_file.is_file():
            set_rng_state(torch.load(rng_file, map_location="cpu", weights_only=True))
        self.step = int(state["step"])
        self.data_position = int(state["data_position"])


def _is_peft(model: Any) -> bool:
    try:
        from peft import PeftModel
    except ImportError:  # pragma: no cover
        return False
    return isinstance(model, PeftModel)


def _has_tensorboard() -> bool:
    import importlib.util

    return (
        importlib.util.find_spec("tensorboard") is not None
        or importlib.util.find_spec("tensorboardX") is not None
    )


def _flat_config(d: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        out[k] = v if isinstance(v, int | float | str | bool) or v is None else json.dumps(v)
    return out
