"""Answer-only SFT with LoRA on accelerate, and :func:`merge_adapter` (``rl.md`` §0, §5.1).

The loss covers only the assistant turn (the option letter and the chat template's end-of-turn
tokens, so the model learns to stop); prompt tokens and images carry no loss. The vision tower is
frozen (LoRA on the language model's q, k, v, o, gate, up, down projections). A held-out fraction
(5 %, seed 42, as the authors) is evaluated every ``eval_steps`` (loss and first-token letter
accuracy). :func:`merge_adapter` folds the adapter into the base weights — the merged SFT checkpoint
that RL starts from.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from dyn3d.rl.collate import (
    collate_prompts,
    completion_logits,
    encode_prompt,
    pad_completions,
    training_inputs,
)
from dyn3d.rl.config import LORA_TARGETS, VISION_MODULES_REGEX, coerce_fields, load_yaml_config
from dyn3d.rl.data import SFTDataset, build_messages, load_images

__all__ = ["SFTConfig", "AnswerOnlySFT", "merge_adapter"]


@dataclass
class SFTConfig:
    """Configuration of answer-only SFT (defaults: the paper / the authors' scripts).

    Model and data
        model_name_or_path: the base VLM (Qwen3-VL-8B-Instruct or InternVL-3.5-8B).
        train_file: SFT rows (``sft_train.jsonl``, benchmark.md §9.4).
        output_dir, project_root, dtype (``"bfloat16"``), trust_remote_code, system_prompt.
        max_pixels: 200,704 (the authors' Qwen SFT; ``None`` keeps the processor's).
        image_processor_kwargs: attributes set on the image processor (InternVL: single tile).
        max_length: 4096 tokens (prompt + answer); longer samples raise.

    Optimisation (paper: effective batch 16, lr 2e-5, 1 epoch; code: wd 0.05, cosine, warmup 3 %)
        learning_rate: 2e-5.  weight_decay: 0.05.  adam_beta1 0.9, adam_beta2 0.999 (InternVL: 0.95).
        lr_scheduler: ``"cosine"``.  warmup_ratio: 0.03.
        num_train_epochs: 1.  max_steps: ``None`` (= the epochs' steps).
        per_device_batch_size: 1.  gradient_accumulation_steps: 8 (× 2 GPUs = 16).
        max_grad_norm: 1.0.

    LoRA: r 32, α 64, dropout 0.05 (the authors' SFT), targets q, k, v, o, gate, up, down.

    Evaluation and bookkeeping
        eval_fraction: 0.05 held out (seed ``eval_seed`` 42); 0 disables.
        eval_steps: 25.  save_steps: 25.  logging_steps: 10.  seed: 42.
        resume_from: a checkpoint dir or ``"latest"``.
    """

    model_name_or_path: str = ""
    train_file: str | None = None
    output_dir: str = "outputs/sft"
    project_root: str | None = None
    dtype: str = "bfloat16"
    trust_remote_code: bool = False
    system_prompt: str | None = None
    max_pixels: int | None = 200_704
    image_processor_kwargs: dict[str, Any] | None = None
    max_length: int = 4096

    learning_rate: float = 2e-5
    weight_decay: float = 0.05
    adam_beta1: float = 0.9
    adam_beta2: float = 0.999
    adam_epsilon: float = 1e-8
    lr_scheduler: str = "cosine"
    warmup_ratio: float = 0.03
    num_train_epochs: int = 1
    max_steps: int | None = None
    per_device_batch_size: int = 1
    gradient_accumulation_steps: int = 8
    max_grad_norm: float = 1.0

    lora_r: int = 32
    lora_alpha: int = 64
    lora_dropout: float = 0.05
    lora_target_modules: list[str] = field(default_factory=lambda: list(LORA_TARGETS))
    lora_exclude_regex: str = VISION_MODULES_REGEX
    gradient_checkpointing: bool = False

    eval_fraction: float = 0.05
    eval_seed: int = 42
    eval_steps: int = 25
    save_steps: int = 25
    logging_steps: int = 10
    seed: int = 42
    resume_from: str | None = None
    progress_bar: bool = True

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> None:
            raise ValueError(f"SFTConfig.{name} = {getattr(self, name)!r}: {why}")

        for name in ("per_device_batch_size", "gradient_accumulation_steps", "num_train_epochs", "eval_steps",
                     "save_steps", "logging_steps", "lora_r", "max_length"):  # fmt: skip
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                bad(name, "must be a positive integer")
        if self.max_steps is not None and self.max_steps < 1:
            bad("max_steps", "must be None or >= 1")
        if not 0 <= self.eval_fraction < 1:
            bad("eval_fraction", "must be in [0, 1)")
        if not 0 <= self.warmup_ratio < 1:
            bad("warmup_ratio", "must be in [0, 1)")
        if self.learning_rate <= 0:
            bad("learning_rate", "must be > 0")
        if self.lr_scheduler not in ("cosine", "linear", "constant"):
            bad("lr_scheduler", "must be 'cosine', 'linear' or 'constant'")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_yaml(cls, path: str | Path, overrides: dict[str, Any] | None = None) -> SFTConfig:
        values = load_yaml_config(path)
        values.update(overrides or {})
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"{path}: unknown SFTConfig field(s) {unknown}")
        values = coerce_fields(cls, values, str(path))
        try:
            return cls(**values)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path}: {err}") from err


def _answer_ids(
    processor: Any, messages: list[dict[str, Any]], answer: str, where: str
) -> list[int]:
    """Token ids of the assistant turn as the chat template renders it after the generation prompt."""
    tok = getattr(processor, "tokenizer", processor)
    prompt = processor.apply_chat_template(messages, add_generation_prompt=True, tokenize=False)
    full = processor.apply_chat_template(
        [*messages, {"role": "assistant", "content": [{"type": "text", "text": answer}]}],
        tokenize=False,
    )
    if not full.startswith(prompt):
        # templates that render the assistant turn differently from the generation prompt
        return tok(answer, add_special_tokens=False)["input_ids"] + [tok.eos_token_id]
    suffix = full[len(prompt) :]
    ids = tok(suffix, add_special_tokens=False)["input_ids"]
    if not ids:
        raise ValueError(f"{where}: the assistant answer renders to no tokens")
    return ids


class AnswerOnlySFT:
    """Answer-only LoRA SFT of a VLM on accelerate.

    Args:
        config: :class:`SFTConfig`.
        model, processor: optional (default: :func:`~dyn3d.models.loading.load_vlm` of the config).
        train_dataset: an :class:`~dyn3d.rl.data.SFTDataset` (default: ``config.train_file``).

    ``history`` holds one dict per optimiser step (``loss``, ``lr``, and ``eval_loss`` /
    ``eval_accuracy`` when evaluated).
    """

    def __init__(
        self,
        config: SFTConfig,
        *,
        model: Any = None,
        processor: Any = None,
        train_dataset: Any = None,
    ) -> None:
        from accelerate import Accelerator, PartialState
        from accelerate.utils import set_seed

        from dyn3d.rl.checkpoint import find_latest_checkpoint
        from dyn3d.rl.tracking import JsonlTracker
        from dyn3d.rl.trainer import apply_lora, init_distributed, lr_lambda

        self.config = cfg = config
        init_distributed()
        self.output_dir = Path(cfg.output_dir)
        resume = cfg.resume_from
        self.resume_dir = (
            find_latest_checkpoint(self.output_dir)
            if resume == "latest"
            else (Path(resume) if resume else None)
        )
        if self.resume_dir is not None and not (self.resume_dir / "trainer_state.json").is_file():
            raise ValueError(f"SFTConfig.resume_from = {resume!r}: no trainer_state.json there")
        resume_step = (
            json.loads((self.resume_dir / "trainer_state.json").read_text())["step"]
            if self.resume_dir
            else 0
        )
        state = PartialState(cpu=not torch.cuda.is_available())
        trackers = (
            [JsonlTracker(self.output_dir / "logs" / "metrics.jsonl", resume_step=resume_step)]
            if state.is_main_process
            else []
        )
        self.accelerator = acc = Accelerator(
            cpu=not torch.cuda.is_available(),
            log_with=trackers or None,
            project_dir=str(self.output_dir),
            gradient_accumulation_steps=cfg.gradient_accumulation_steps,
        )
        set_seed(cfg.seed)
        if model is None:
            from dyn3d.models.loading import load_vlm

            if not cfg.model_name_or_path:
                raise ValueError("SFTConfig.model_name_or_path is empty and no model was given")
            model, processor = load_vlm(cfg.model_name_or_path, dtype=None if cfg.dtype == "auto" else cfg.dtype,
                                        max_pixels=cfg.max_pixels, trust_remote_code=cfg.trust_remote_code,
                                        image_processor_kwargs=cfg.image_processor_kwargs)  # fmt: skip
        elif processor is None:
            raise ValueError("AnswerOnlySFT: a processor is required when a model is given")
        self.processor = processor
        self.tokenizer = getattr(processor, "tokenizer", processor)
        self.pad_token_id = (
            self.tokenizer.pad_token_id
            if self.tokenizer.pad_token_id is not None
            else self.tokenizer.eos_token_id
        )
        model = apply_lora(model, cfg)
        if cfg.gradient_checkpointing:
            model.gradient_checkpointing_enable(
                gradient_checkpointing_kwargs={"use_reentrant": False}
            )
            model.enable_input_require_grads()
        if train_dataset is None:
            if not cfg.train_file:
                raise ValueError("SFTConfig.train_file is empty and no train_dataset was given")
            train_dataset = SFTDataset(cfg.train_file, project_root=cfg.project_root)
        self.dataset = train_dataset
        self.image_root = getattr(train_dataset, "project_root", None)
        n = len(train_dataset)
        g = torch.Generator().manual_seed(cfg.eval_seed)
        perm = torch.randperm(n, generator=g).tolist()
        n_eval = int(round(n * cfg.eval_fraction)) if n > 1 else 0
        self.eval_indices = sorted(perm[:n_eval])
        self.train_indices = sorted(perm[n_eval:])
        world = acc.num_processes
        self.global_batch = cfg.per_device_batch_size * cfg.gradient_accumulation_steps * world
        steps_per_epoch = max(1, len(self.train_indices) // self.global_batch)
        self.max_steps = cfg.max_steps or steps_per_epoch * cfg.num_train_epochs
        params = [p for p in model.parameters() if p.requires_grad]
        optimizer = torch.optim.AdamW(params, lr=cfg.learning_rate, betas=(cfg.adam_beta1, cfg.adam_beta2),
                                      eps=cfg.adam_epsilon, weight_decay=cfg.weight_decay)  # fmt: skip
        self.model, self.optimizer = acc.prepare(model, optimizer)
        warmup = int(math.ceil(cfg.warmup_ratio * self.max_steps))
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer.optimizer, lr_lambda(cfg.lr_scheduler, warmup, self.max_steps)
        )
        self.step = 0
        self.data_position = 0
        self.history: list[dict[str, float]] = []
        if self.resume_dir is not None:
            self._load(self.resume_dir)
        acc.init_trackers(
            "dyn3d_sft",
            config={
                k: (v if isinstance(v, int | float | str | bool) or v is None else json.dumps(v))
                for k, v in cfg.to_dict().items()
            },
        )

    @property
    def _unwrapped(self) -> Any:
        return self.accelerator.unwrap_model(self.model)

    def _sample(self, i: int) -> tuple[dict[str, torch.Tensor], list[int]]:
        row = self.dataset[i]
        where = str(row.get("where", i))
        imgs = load_images(row["images"], self.image_root, where=where)
        msgs = build_messages(
            row["prompt"], len(imgs), system_prompt=self.config.system_prompt, where=where
        )
        enc = encode_prompt(self.processor, msgs, imgs)
        ans = _answer_ids(self.processor, msgs, row["answer"], where)
        if enc["input_ids"].shape[1] + len(ans) > self.config.max_length:
            raise ValueError(
                f"{where}: {enc['input_ids'].shape[1] + len(ans)} tokens > SFTConfig.max_length = {self.config.max_length}"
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
        n = len(self.train_indices)
        out = []
        for pos in range(start, start + count):
            epoch, k = divmod(pos, n)
            g = torch.Generator().manual_seed(self.config.seed * 1_000_003 + epoch)
            perm = torch.randperm(n, generator=g).tolist()
            out.append(self.train_indices[perm[k]])
        return out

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

    def train(self) -> dict[str, Any]:
        from tqdm.auto import tqdm

        cfg, acc = self.config, self.accelerator
        world, rank = acc.num_processes, acc.process_index
        bs = cfg.per_device_batch_size
        bar = tqdm(total=self.max_steps, initial=self.step, desc="answer-only SFT",
                   disable=not (cfg.progress_bar and acc.is_local_main_process))  # fmt: skip
        self.model.train()
        while self.step < self.max_steps:
            t0 = time.perf_counter()
            idx = self._position_indices(self.data_position, self.global_batch)
            self.data_position += self.global_batch
            loss_sum = 0.0
            for k in range(cfg.gradient_accumulation_steps):
                base = (k * world + rank) * bs
                with acc.accumulate(self.model):
                    loss, _, _ = self._loss(idx[base : base + bs])
                    acc.backward(loss)
                    if acc.sync_gradients:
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
            metrics = {"loss": float(red[0]), "lr": self.scheduler.get_last_lr()[0], "grad_norm": float(grad_norm),
                       "time/step_s": time.perf_counter() - t0}  # fmt: skip
            if self.step % cfg.eval_steps == 0 or self.step == self.max_steps:
                metrics.update(self.evaluate())
            self.history.append(metrics)
            if self.step % cfg.logging_steps == 0 or self.step == self.max_steps:
                acc.log(metrics, step=self.step)
            bar.update(1)
            bar.set_postfix(loss=f"{metrics['loss']:.4f}")
            if self.step % cfg.save_steps == 0 or self.step == self.max_steps:
                self.save_checkpoint()
        bar.close()
        self._save_adapter(self.output_dir / "adapter")
        if self.accelerator.is_main_process:
            from dyn3d.rl.tracking import plot_metrics

            metrics_file = self.output_dir / "logs" / "metrics.jsonl"
            if metrics_file.is_file():
                plot_metrics(metrics_file, self.output_dir / "logs" / "metrics.png")
        acc.end_training()
        return {"step": self.step, "metrics": self.history[-1] if self.history else {}}

    def _save_adapter(self, path: Path) -> None:
        acc = self.accelerator
        state = acc.get_state_dict(self.model)
        if acc.is_main_process:
            self._unwrapped.save_pretrained(
                str(path), state_dict=state, safe_serialization=True, save_embedding_layers=False
            )
        acc.wait_for_everyone()

    def save_checkpoint(self) -> Path:
        from dyn3d.rl.checkpoint import rng_state

        acc = self.accelerator
        ckpt = self.output_dir / f"checkpoint-{self.step}"
        if acc.is_main_process:
            ckpt.mkdir(parents=True, exist_ok=True)
        acc.wait_for_everyone()
        self._save_adapter(ckpt / "adapter")
        if acc.is_main_process:
            torch.save(self.optimizer.state_dict(), ckpt / "optimizer.pt")
            torch.save(self.scheduler.state_dict(), ckpt / "scheduler.pt")
            (ckpt / "trainer_state.json").write_text(json.dumps(
                {"step": self.step, "data_position": self.data_position, "world_size": acc.num_processes,
                 "config": self.config.to_dict()}, indent=2, default=str) + "\n")  # fmt: skip
        torch.save(rng_state(), ckpt / f"rng_state_{acc.process_index}.pt")
        acc.wait_for_everyone()
        return ckpt

    def _load(self, ckpt: Path) -> None:
        from peft import set_peft_model_state_dict
        from safetensors.torch import load_file

        from dyn3d.rl.checkpoint import set_rng_state

        state = json.loads((ckpt / "trainer_state.json").read_text())
        set_peft_model_state_dict(
            self._unwrapped, load_file(str(ckpt / "adapter" / "adapter_model.safetensors"))
        )
        self.optimizer.load_state_dict(
            torch.load(ckpt / "optimizer.pt", map_location="cpu", weights_only=True)
        )
        self.scheduler.load_state_dict(
            torch.load(ckpt / "scheduler.pt", map_location="cpu", weights_only=True)
        )
        rng = ckpt / f"rng_state_{self.accelerator.process_index}.pt"
        if rng.is_file():
            set_rng_state(torch.load(rng, map_location="cpu", weights_only=True))
        self.step = int(state["step"])
        self.data_position = int(state["data_position"])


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
