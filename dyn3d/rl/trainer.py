"""`KinematicGSPO`: GSPO / GSPO-token training of a VLM with the kinematic reward (``rl.md`` §3–§5).

A small subclass of the trainer engine (:class:`~dyn3d.rl.engine.BaseTrainer`: runtime, policy,
LoRA, optimiser, checkpoints, logging, callbacks). What is GSPO's own: the reference policy, the
reward, the sampler and the loss; each training unit is one rollout (:meth:`KinematicGSPO.collect_rollout`,
built from the functions of :mod:`dyn3d.rl.rollout`) followed by its optimiser steps
(:meth:`KinematicGSPO.optimise_rollout`, from :mod:`dyn3d.rl.update`). With LoRA the reference
policy is the same model with the adapter disabled.

Diagnostics, per optimiser step in ``logs/metrics.jsonl`` (and ``logs/metrics.png``): the reward's
mean and std and each term's, ``frac_reward_zero_std`` (groups whose G rewards are all equal: no
learning signal), the clip fractions (low, high), ``kl`` to the reference (whenever a reference is
available: β ≠ 0, LoRA, or ``kl_metric``), ``entropy``, ``grad_norm``, the response lengths,
``parse_rate`` (responses with a parsable answer letter) and, every ``probe_steps`` steps, the
validation probe's ``probe/pass@1`` (greedy) and ``probe/pass@G`` (G samples at the rollout
temperature). A rollout whose every group has zero reward variance warns while the run goes on, and
the run warns again at its end with the count.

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
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import torch
from torch import Tensor

from dyn3d.rl.callbacks import call_callbacks
from dyn3d.rl.collate import collate_prompts, completion_logps, pad_completions
from dyn3d.rl.config import GSPOConfig
from dyn3d.rl.data import RLDataset
from dyn3d.rl.engine import BaseTrainer, shuffled_positions
from dyn3d.rl.gspo import PolicyLoss, group_advantages, gspo_loss
from dyn3d.rl.optim import Optimizers
from dyn3d.rl.parse import parse_response
from dyn3d.rl.rewards import (
    AnswerReward,
    CompositeReward,
    FormatReward,
    KinematicReward,
    RewardTerm,
)
from dyn3d.rl.rewards.truth import truth_columns
from dyn3d.rl.rollout import (
    Rollout,
    encode_rows,
    reward_columns,
    rollout_metrics,
    score,
    write_rollouts,
)
from dyn3d.rl.sampler import (
    HFGenerateSampler,
    RolloutRequest,
    Sampler,
    eos_token_ids,
    multimodal_token_ids,
)
from dyn3d.rl.update import micro_inputs, micro_layout, precompute_logps, reduce_step_metrics

__all__ = ["KinematicGSPO", "default_reward"]


def default_reward(
    config: GSPOConfig,
    *,
    extra_terms: Mapping[str, RewardTerm] | None = None,
    extra_weights: Mapping[str, float] | None = None,
) -> CompositeReward:
    """R = answer_weight·R_ans + format_weight·R_fmt + kinematic_weight·R_kin from ``config``,
    plus the user's ``extra_terms`` (weight 1 each unless ``extra_weights`` says otherwise).

    Every setting of the config (``strict_format``, ``field_weights``, the three weights) is kept,
    so adding a term never changes the paper's three.

    Example:
        >>> import torch
        >>> from dyn3d.rl import GSPOConfig
        >>> def brevity(texts, batch):
        ...     return torch.tensor([-len(t) / 100 for t in texts], dtype=torch.float64)
        >>> r = default_reward(GSPOConfig(strict_format=True), extra_terms={"brevity": brevity},
        ...                    extra_weights={"brevity": 0.5})
        >>> r.weights, r.terms["format"].strict
        ({'answer': 1.0, 'format': 0.1, 'kinematic': 0.1, 'brevity': 0.5}, True)
    """
    for name in extra_weights or {}:
        if name not in (extra_terms or {}):
            raise ValueError(f"default_reward: extra_weights names {name!r}, which is not in extra_terms")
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
            **{k: float(v) for k, v in (extra_weights or {}).items()},
        },
        extra_terms=extra_terms,
    )


class KinematicGSPO(BaseTrainer):
    """Kinematic-GSPO trainer.

    Args:
        config: :class:`~dyn3d.rl.config.GSPOConfig`.
        policy, model, processor, optimizers, callbacks, accelerator: as
            :class:`~dyn3d.rl.engine.BaseTrainer` (a ``policy`` must satisfy
            :class:`~dyn3d.models.base.TrainablePolicy`, checked here).
        train_dataset: an :class:`~dyn3d.rl.data.RLDataset` (or anything indexable returning rows with
            ``prompt``, ``images``, ``answer``/``ground_truth_answer``, ``motion_truth``); default:
            ``config.train_file``.
        reward: a :class:`~dyn3d.rl.rewards.CompositeReward` or any callable
            ``(texts, batch) -> Tensor[B]`` or ``(Tensor[B], breakdown)``; default
            :func:`default_reward` (R_ans + γ·R_fmt + λ·R_kin from the config). ``batch`` is one
            list per column (TRL's shape): every column of the dataset rows (first
            ``ground_truth_answer``, ``motion_truth``, ``answer``, ``sample_id``, ``prompt``), one
            entry per response.
        sampler: a :class:`~dyn3d.rl.sampler.Sampler`; default :class:`HFGenerateSampler`.
        ref_model: reference policy when ``use_lora=False`` (default: a frozen copy).
        loss: any callable with :func:`~dyn3d.rl.gspo.gspo_loss`'s signature
            (:class:`~dyn3d.rl.gspo.PolicyLoss`); default :func:`gspo_loss`.
        probe_dataset: rows (as ``train_dataset``) of the validation probe run every
            ``config.probe_steps`` steps (default: ``config.probe_file``, else none); its first
            ``config.probe_size`` rows are scored by answer correctness (R_ans = 1).

    After :meth:`train`, ``history`` holds one metrics dict per optimiser step, ``consumed`` the
    sample ids this process trained on, in order, and ``zero_variance_rollouts`` the steps of the
    rollouts whose every group had equal rewards.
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
        probe_dataset: Any = None,
    ) -> None:
        if loss is not None and not callable(loss):
            raise ValueError(f"KinematicGSPO: loss must be callable, got {type(loss).__name__}")
        if reward is not None and not callable(reward):
            raise ValueError(f"KinematicGSPO: reward must be callable, got {type(reward).__name__}")
        self.reward: Callable[..., Any] = reward if reward is not None else default_reward(config)
        self.sampler: Sampler = sampler if sampler is not None else HFGenerateSampler()
        self.loss: PolicyLoss = loss if loss is not None else gspo_loss
        self.ref_model = ref_model
        self.consumed: list[Any] = []
        self.zero_variance_rollouts: list[int] = []
        self._rollouts = 0
        self._probe_arg = probe_dataset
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

    def _dataset_from(self, rows: Any, path: str | None, what: str) -> Any:
        cfg = self.config
        if rows is None and path:
            rows = RLDataset(path, project_root=cfg.project_root, max_images_per_prompt=cfg.max_images_per_prompt)
        if rows is not None and len(rows) == 0:
            raise ValueError(f"KinematicGSPO: the {what} dataset is empty")
        return rows

    def _load_dataset(self, train_dataset: Any) -> Any:
        if train_dataset is None and not self.config.train_file:
            raise ValueError("GSPOConfig.train_file is empty and no train_dataset was given")
        self.probe_dataset = self._dataset_from(self._probe_arg, self.config.probe_file, "probe")
        if self.config.probe_steps and self.probe_dataset is None:
            raise ValueError(
                f"GSPOConfig.probe_steps = {self.config.probe_steps} needs probe rows: set probe_file or "
                "pass probe_dataset="
            )
        return self._dataset_from(train_dataset, self.config.train_file, "training")

    def _setup(self, model: Any) -> None:
        cfg = self.config
        if (cfg.beta != 0.0 or cfg.kl_metric) and not self._is_peft:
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
        rollout = self.collect_rollout()
        call_callbacks(self.callbacks, "on_rollout", self, rollout)
        yield from self.optimise_rollout(rollout)

    def _on_train_end(self) -> None:
        n, bad = self._rollouts, len(self.zero_variance_rollouts)
        if bad and self.accelerator.is_main_process:
            every = "every rollout" if bad == n else f"{bad} of {n} rollouts"
            warnings.warn(
                f"Kinematic-GSPO: in {every} every group of {self.config.num_generations} responses had "
                "equal rewards (zero advantages): those steps did not change the policy. Check that the "
                "start model produces the response layout and that the reward varies (docs/rl.md, "
                "'Diagnostics').",
                RuntimeWarning,
                stacklevel=3,
            )

    # ------------------------------------------------------------------ rollouts

    def _request(self, encs: Sequence[dict[str, Tensor]], images: list[list[Any]], g: int, *,
                 do_sample: bool = True) -> RolloutRequest:
        cfg = self.config
        repeated = [e for e in encs for _ in range(g)]
        return RolloutRequest(
            prompts=[e["_text"] for e in encs],  # type: ignore[misc]
            images=images,
            num_generations=g,
            inputs=collate_prompts(repeated, self.pad_token_id, self.accelerator.device),
            max_new_tokens=cfg.max_new_tokens,
            temperature=cfg.temperature,
            top_p=cfg.top_p,
            top_k=cfg.top_k,
            suppress_token_ids=tuple(self.suppress_ids),
            eos_token_ids=tuple(self.eos_ids),
            pad_token_id=int(self.pad_token_id),
            do_sample=do_sample,
        )

    def _sample(self, rows: Sequence[Mapping[str, Any]], g: int, *, do_sample: bool = True,
                image_root: Any = None) -> tuple[list[dict[str, Tensor]], list[list[Any]], list[list[int]]]:
        cfg = self.config
        root = self.image_root if image_root is None else image_root
        encs, images = encode_rows(self.policy, rows, root, system_prompt=cfg.system_prompt,
                                   max_prompt_length=cfg.max_prompt_length)
        request = self._request(encs, images, g, do_sample=do_sample)
        completions = [list(map(int, c))[: cfg.max_new_tokens]
                       for c in self.sampler(self.model, self.processor, request)]
        if len(completions) != len(encs) * g:
            raise ValueError(f"sampler returned {len(completions)} completions, expected {len(encs) * g}")
        return encs, images, completions

    def collect_rollout(self) -> Rollout:
        """Sample, score and advantage the next rollout (advances the data position).

        The main process appends the completions to ``logs/rollouts.jsonl``; a rollout whose every
        group has equal rewards warns.
        """
        cfg, acc = self.config, self.accelerator
        g = cfg.num_generations
        t0 = time.perf_counter()
        start = self.data_position + self.rank * self.local_prompts
        idx = shuffled_positions(len(self.dataset), cfg.seed, start, self.local_prompts)
        self.data_position += cfg.num_prompts_per_rollout
        rows = [self.dataset[i] for i in idx]
        self.consumed.extend(r.get("sample_id", i) for r, i in zip(rows, idx))
        encs, images, completions = self._sample(rows, g)
        t_gen = time.perf_counter() - t0
        texts = self.tokenizer.batch_decode(completions, skip_special_tokens=True)
        batch = reward_columns(rows, g)
        rewards, parts = score(self.reward, texts, batch)

        # gather rewards of all processes before the group statistics (a group may span ranks)
        all_rewards = acc.gather(rewards.to(acc.device)).double().cpu()
        adv_all = group_advantages(all_rewards, g, cfg.advantage_eps, scale=cfg.scale_rewards)
        n = len(encs) * g
        adv = adv_all[self.rank * n : (self.rank + 1) * n]

        eos = set(self.eos_ids)
        lengths = torch.tensor([len(c) for c in completions], dtype=torch.float64)
        truncated = torch.tensor(
            [float(len(c) >= cfg.max_new_tokens and (not c or c[-1] not in eos)) for c in completions],
            dtype=torch.float64,
        )
        parsed = torch.tensor([float(a is not None) for a in parse_response(texts).answers], dtype=torch.float64)
        stats = torch.stack([rewards, lengths, truncated, parsed, *parts.values()], dim=1).to(acc.device)
        metrics = rollout_metrics(acc.gather(stats).cpu(), list(parts), all_rewards, g)
        metrics["time/generate_s"] = t_gen
        self._rollouts += 1
        if metrics["frac_reward_zero_std"] >= 1.0:
            self.zero_variance_rollouts.append(self.step)
            if acc.is_main_process:
                warnings.warn(
                    f"Kinematic-GSPO step {self.step}: every group's rewards are equal (mean "
                    f"{metrics['reward']:.3f}); this rollout's advantages are zero and it cannot change "
                    "the policy",
                    RuntimeWarning,
                    stacklevel=2,
                )
        if acc.is_main_process:
            write_rollouts(self.output_dir / "logs" / "rollouts.jsonl", self.step, texts, batch["sample_id"],
                           rewards)
        comp_ids, comp_mask = pad_completions(completions, self.pad_token_id)
        return Rollout(step=self.step, rows=rows, encodings=encs, images=images, completions=completions,
                       texts=texts, batch=batch, rewards=rewards, parts=parts, advantages=adv,
                       completion_ids=comp_ids, completion_mask=comp_mask, metrics=metrics)

    # ------------------------------------------------------------------ updates

    def _logps(self, model: Any, inputs: dict[str, Tensor], ids: Tensor, entropy: bool = False
               ) -> tuple[Tensor, Tensor | None]:
        return completion_logps(model, inputs, ids, temperature=self.config.temperature, with_entropy=entropy)

    def _micro(self, rollout: Rollout, idx: Sequence[int]) -> tuple[dict[str, Tensor], Tensor, Tensor]:
        return micro_inputs(rollout.encodings, rollout.completion_ids, rollout.completion_mask, idx,
                            num_generations=self.config.num_generations, pad_token_id=self.pad_token_id,
                            device=self.accelerator.device)

    def _precompute(self, layout: list[list[list[int]]], rollout: Rollout, *, ref: bool) -> list[list[Tensor]]:
        """Old (``ref=False``) or reference log-probs of every micro-batch of ``layout``."""
        self.model.train()  # same mode (dropout) as the training forward
        batches = [[self._micro(rollout, mb)[:2] for mb in micro_list] for micro_list in layout]
        if ref and self.ref_model is None:  # LoRA: the same model with the adapter disabled
            return precompute_logps(lambda x, i: self._logps(self.model, x, i)[0], batches,
                                    context=self._unwrapped.disable_adapter)
        model = self.ref_model if ref else self.model
        return precompute_logps(lambda x, i: self._logps(model, x, i)[0], batches)

    def optimise_rollout(self, rollout: Rollout) -> Iterator[dict[str, float]]:
        """Take the optimiser steps on ``rollout``; yield each step's metrics (recorded and logged).

        Stops early once ``step`` reaches ``max_steps``.
        """
        cfg, acc = self.config, self.accelerator
        n = len(rollout.completions)
        comp_mask = rollout.completion_mask
        layout = micro_layout(n, cfg.mini_batches_per_rollout, cfg.micro_batch_size)
        with_ref = cfg.beta != 0.0 or cfg.kl_metric
        ref_lp = self._precompute(layout, rollout, ref=True) if with_ref else None
        need_old = cfg.mini_batches_per_rollout > 1 or cfg.ppo_epochs > 1
        old_lp = self._precompute(layout, rollout, ref=False) if need_old else None
        adv = rollout.advantages

        for _epoch in range(cfg.ppo_epochs):
            for m_i, micro_list in enumerate(layout):
                if self.step >= self.max_steps:
                    return
                t_step = time.perf_counter()
                chunk = [i for mb in micro_list for i in mb]
                n_tok = acc.reduce(comp_mask[chunk].sum().to(acc.device, torch.float64), reduction="sum")
                n_seq = len(chunk) * self.world
                agg: dict[str, float] = {}
                grad_norm = None
                self.model.train()
                for k, mb in enumerate(micro_list):
                    inputs, ids, mask = self._micro(rollout, mb)
                    with acc.accumulate(self.model):
                        logps, ent = self._logps(self.model, inputs, ids, entropy=True)
                        old = None if old_lp is None else old_lp[m_i][k].to(acc.device)
                        ref = None if ref_lp is None else ref_lp[m_i][k].to(acc.device)
                        loss, met = self.loss(
                            logps, old, adv[mb].to(acc.device, logps.dtype), mask,
                            ref_logps=ref, level=cfg.importance_sampling_level, average=cfg.loss_avg_mode,
                            eps_low=cfg.epsilon_low, eps_high=cfg.epsilon_high, beta=cfg.beta,
                            dual_clip=cfg.clip_ratio_dual, entropy=ent, log_ratio_clamp=cfg.log_ratio_clamp,
                            kl_clamp=cfg.kl_clamp, num_sequences=n_seq, num_tokens=float(n_tok),
                        )
                        # partial sums over the global mini-batch: undo DDP's mean over ranks and
                        # accelerate's division by the accumulation steps
                        acc.backward(loss * self.world * self.micro_per_mini)
                        if acc.sync_gradients:
                            if cfg.max_grad_norm is not None:
                                grad_norm = acc.clip_grad_norm_(
                                    [p for p in self.model.parameters() if p.requires_grad], cfg.max_grad_norm
                                )
                            self.optimizer.step()
                            self.scheduler.step()
                            self.optimizer.zero_grad(set_to_none=True)
                    agg["loss"] = agg.get("loss", 0.0) + float(loss.detach())
                    for key, v in met.items():
                        agg[key] = agg.get(key, 0.0) + float(v) / len(micro_list)
                metrics = reduce_step_metrics(acc, agg, self.world)
                self.step += 1
                metrics.update(rollout.metrics)
                metrics["lr"] = self.scheduler.get_last_lr()[0]
                if grad_norm is not None:
                    metrics["grad_norm"] = float(grad_norm)
                metrics["time/step_s"] = time.perf_counter() - t_step
                if cfg.probe_steps and (self.step % cfg.probe_steps == 0 or self.step == 1):
                    metrics.update(self.run_probe())
                self._record(metrics)
                yield metrics

    # ------------------------------------------------------------------ validation probe

    def run_probe(self) -> dict[str, float]:
        """pass@1 (greedy) and pass@G (G samples at the rollout temperature) on the first
        ``probe_size`` probe rows, scored by answer correctness; ``{}`` without probe rows.

        Every process probes the same rows (the probe is small); the model's training mode and the
        sampling RNG are restored afterwards, so a probe does not change the training run.
        """
        if self.probe_dataset is None:
            return {}
        cfg = self.config
        rows = [self.probe_dataset[i] for i in range(min(cfg.probe_size, len(self.probe_dataset)))]
        rng = torch.get_rng_state()
        try:
            torch.manual_seed(cfg.seed + 7_919)
            # the probe's images are relative to its own dataset's root (other rooms than training's)
            root = getattr(self.probe_dataset, "project_root", None)
            _, _, greedy = self._sample(rows, 1, do_sample=False, image_root=root)
            _, _, sampled = self._sample(rows, cfg.num_generations, image_root=root)
        finally:
            torch.set_rng_state(rng)
        g = cfg.num_generations
        gold = truth_columns(reward_columns(rows, 1), len(rows))["ground_truth_answer"]
        dec = self.tokenizer.batch_decode
        ok1 = AnswerReward()(dec(greedy, skip_special_tokens=True), {"ground_truth_answer": gold})
        okg = AnswerReward()(dec(sampled, skip_special_tokens=True),
                             {"ground_truth_answer": [x for x in gold for _ in range(g)]}).reshape(-1, g)
        return {"probe/pass@1": float(ok1.mean()), f"probe/pass@{g}": float(okg.amax(1).mean()),
                "probe/n": float(len(rows))}

