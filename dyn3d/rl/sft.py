"""Answer-only SFT with LoRA (``rl.md`` §0, §5.1) or full fine-tuning, and :func:`merge_adapter`.

``SFTConfig(use_lora=False)`` trains every weight outside ``lora_exclude_regex`` instead of an
adapter (a from-scratch model needs it; ``lora_exclude_regex=r"(?!)"`` trains the vision tower too),
and the final ``output_dir/adapter`` is then a full checkpoint, loadable without ``merge_adapter``.

The loss covers only the assistant turn (the option letter and the chat template's end-of-turn
tokens, so the model learns to stop); prompt tokens and images carry no loss. The vision tower is
frozen (LoRA on the language model's q, k, v, o, gate, up, down projections). A held-out fraction
(5 %, seed 42, as the authors) is evaluated every ``eval_steps`` (loss and first-token letter
accuracy). :func:`merge_adapter` folds the adapter into the base weights — the merged SFT checkpoint
that RL starts from.

:class:`AnswerOnlySFT` is a small subclass of the trainer engine
(:class:`~dyn3d.rl.engine.BaseTrainer`), which brings the runtime, LoRA, optimiser, atomic
checkpoints (sharded optimiser states, ``save_total_limit``, the world-size check on resume),
logging and callbacks.
"""

from __future__ import annotations

import math
import shutil
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import torch

from dyn3d.models.images import load_images
from dyn3d.models.policy import assistant_turn_ids
from dyn3d.rl.collate import (
    collate_prompts,
    completion_logits,
    encode_prompt,
    pad_completions,
    training_inputs,
)
from dyn3d.rl.config import SFTConfig
from dyn3d.rl.data import SFTDataset
from dyn3d.rl.engine import BaseTrainer, shuffled_positions
from dyn3d.rl.optim import Optimizers

__all__ = ["SFTConfig", "AnswerOnlySFT", "merge_adapter"]


class AnswerOnlySFT(BaseTrainer):
    """Answer-only LoRA SFT of a VLM.

    Args:
        config: :class:`~dyn3d.rl.config.SFTConfig`.
        policy, model, processor, optimizers, callbacks, accelerator: as
            :class:`~dyn3d.rl.engine.BaseTrainer`.
        train_dataset: an :class:`~dyn3d.rl.data.SFTDataset` (default: ``config.train_file``).

    ``history`` holds one dict per optimiser step (``loss``, ``lr``, ``grad_norm``, and
    ``eval_loss`` / ``eval_accuracy`` when evaluated).
    """

    tracker_project = "dyn3d_sft"
    progress_desc = "answer-only SFT"
    log_last_step = True

    def __init__(
        self,
        config: SFTConfig,
        *,
        policy: Any = None,
        model: Any = None,
        processor: Any = None,
        train_dataset: Any = None,
        optimizers: Optimizers | None = None,
        callbacks: Sequence[Any] | None = None,
        accelerator: Any = None,
    ) -> None:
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

    def _load_dataset(self, train_dataset: Any) -> Any:
        cfg = self.config
        if train_dataset is None:
            if not cfg.train_file:
                raise ValueError("SFTConfig.train_file is empty and no train_dataset was given")
            train_dataset = SFTDataset(cfg.train_file, project_root=cfg.project_root)
        return train_dataset

    def _setup(self, model: Any) -> None:
        cfg = self.config
        n = len(self.dataset)
        g = torch.Generator().manual_seed(cfg.eval_seed)
        perm = torch.randperm(n, generator=g).tolist()
        n_eval = int(round(n * cfg.eval_fraction)) if n > 1 else 0
        self.eval_indices = sorted(perm[:n_eval])
        self.train_indices = sorted(perm[n_eval:])
        self.global_batch = cfg.per_device_batch_size * cfg.gradient_accumulation_steps * self.world

    def _total_steps(self) -> int:
        cfg = self.config
        steps_per_epoch = max(1, len(self.train_indices) // self.global_batch)
        return cfg.max_steps or steps_per_epoch * cfg.num_train_epochs

    def _warmup_steps(self) -> int:
        return int(math.ceil(self.config.warmup_ratio * self.max_steps))

    def _accumulation_steps(self) -> int:
        return self.config.gradient_accumulation_steps

    # ------------------------------------------------------------------ samples and loss

    def _sample(self, i: int) -> tuple[dict[str, torch.Tensor], list[int]]:
        row = self.dataset[i]
        where = str(row.get("where", i))
        imgs = load_images(row["images"], self.image_root, where=where)
        msgs = self.policy.build_messages(
            imgs, row["prompt"], system_prompt=self.config.system_prompt, where=where
        )
        enc = encode_prompt(self.processor, msgs, imgs)
        try:
            ans = assistant_turn_ids(self.processor, msgs, row["answer"])
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None
        if enc["input_ids"].shape[1] + len(ans) > self.config.max_length:
            raise ValueError(
                f"{where}: {enc['input_ids'].shape[1] + len(ans)} tokens > SFTConfig.max_length = "
                f"{self.config.max_length}"
            )
        return enc, ans

    def _loss(self, indices: list[int]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Mean answer-token NLL of a micro-batch, greedy-correct first tokens, and the count."""
        dev = self.accelerator.device
        samples = [self._sample(i) for i in indices]
        prompts = collate_prompts([s[0] for s in samples], self.pad_token_id, dev)
        ids, mask = pad_completions([s[1] for s in samples], self.pad_token_id, dev)
        logits = completion_logits(self.model, training_inputs(prompts, ids, mask), ids.shape[1])
        logps = logits.gather(-1, ids.unsqueeze(-1)).squeeze(-1) - torch.logsumexp(logits, dim=-1)
        m = mask.to(logps.dtype)
        loss = -(logps * m).sum() / m.sum().clamp_min(1.0)
        # greedy decoding would produce the answer's first token (the option letter)
        first_correct = (logits[:, 0].argmax(-1) == ids[:, 0]).sum()
        return loss, first_correct, torch.tensor(len(indices), device=dev)

    def _position_indices(self, start: int, count: int) -> list[int]:
        """Training rows of global positions ``[start, start + count)`` (seeded order per pass)."""
        order = shuffled_positions(len(self.train_indices), self.config.seed, start, count)
        return [self.train_indices[k] for k in order]

    @torch.no_grad()
    def evaluate(self) -> dict[str, float]:
        """Eval loss (answer tokens) and first-token letter accuracy on the held-out rows."""
        acc = self.accelerator
        if not self.eval_indices:
            return {}
        mine = self.eval_indices[acc.process_index :: acc.num_processes]
        tot = torch.zeros(3, dtype=torch.float64, device=acc.device)
        self.model.eval()
        for i in mine:
            loss, correct, cnt = self._loss([i])
            tot += torch.stack([loss.double(), correct.double(), cnt.double()])
        self.model.train()
        tot = acc.reduce(tot, reduction="sum")
        n = max(float(tot[2]), 1.0)
        return {"eval_loss": float(tot[0]) / n, "eval_accuracy": float(tot[1]) / n}

    # ------------------------------------------------------------------ one optimiser step

    def _training_steps(self) -> Iterator[dict[str, float]]:
        cfg, acc = self.config, self.accelerator
        world, rank = self.world, self.rank
        bs = cfg.per_device_batch_size
        self.model.train()
        t0 = time.perf_counter()
        idx = self._position_indices(self.data_position, self.global_batch)
        self.data_position += self.global_batch
        loss_sum = 0.0
        grad_norm = None
        for k in range(cfg.gradient_accumulation_steps):
            base = (k * world + rank) * bs
            with acc.accumulate(self.model):
                loss, _, _ = self._loss(idx[base : base + bs])
                acc.backward(loss)
                if acc.sync_gradients:
                    if cfg.max_grad_norm is not None:
                        grad_norm = acc.clip_grad_norm_(
                            [p for p in self.model.parameters() if p.requires_grad],
                            cfg.max_grad_norm,
                        )
                    self.optimizer.step()
                    self.scheduler.step()
                    self.optimizer.zero_grad(set_to_none=True)
            loss_sum += float(loss.detach()) / cfg.gradient_accumulation_steps
        self.step += 1
        red = acc.reduce(
            torch.tensor([loss_sum], dtype=torch.float64, device=acc.device), reduction="mean"
        )
        metrics = {"loss": float(red[0]), "lr": self.scheduler.get_last_lr()[0]}
        if grad_norm is not None:
            metrics["grad_norm"] = float(grad_norm)
        metrics["time/step_s"] = time.perf_counter() - t0
        if self.step % cfg.eval_steps == 0 or self.step == self.max_steps:
            metrics.update(self.evaluate())
        self._record(metrics)
        yield metrics


def merge_adapter(
    base: str | Path,
    adapter: str | Path,
    out_dir: str | Path,
    *,
    dtype: str | None = "bfloat16",
    max_shard_size: str = "5GB",
    trust_remote_code: bool = False,
) -> Path:
    """Merge a LoRA adapter into its base model and save the merged checkpoint (safetensors).

    The base is loaded on CPU in ``dtype`` (bf16 as the authors), the adapter applied and folded in
    with PEFT's safe merge (which checks for NaNs), then the model is written in shards of
    ``max_shard_size`` together with the processor and tokenizer. For a local remote-code base
    (InternVL), its ``*.py`` and template files are copied too.

    Returns:
        ``out_dir``.
    """
    from dyn3d.models.loading import load_vlm

    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"merge_adapter: output directory {out} is not empty")
    model, processor = load_vlm(
        base, dtype=dtype, device="cpu", adapter_path=adapter, trust_remote_code=trust_remote_code
    )
    merged = model.merge_and_unload(safe_merge=True)
    out.mkdir(parents=True, exist_ok=True)
    merged.save_pretrained(str(out), max_shard_size=max_shard_size, safe_serialization=True)
    processor.save_pretrained(str(out))
    base_dir = Path(base)
    if base_dir.is_dir():
        for pattern in (
            "*.py",
            "*.jinja",
            "chat_template.json",
            "preprocessor_config.json",
            "dyn3d_tiny.json",
        ):
            for f in base_dir.glob(pattern):
                if not (out / f.name).exists():
                    shutil.copy2(f, out / f.name)
    return out
