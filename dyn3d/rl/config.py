"""`GSPOConfig`: every knob of :class:`~dyn3d.rl.trainer.KinematicGSPO`, with the paper's defaults.

Defaults reproduce the Dyn-3D paper's Kinematic-GSPO run (``rl.md`` §5.2); where the paper is silent
they follow the authors' released EasyR1 configuration. Load from YAML with
:meth:`GSPOConfig.from_yaml`; unknown keys and bad values raise ``ValueError`` naming the field.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "GSPOConfig",
    "LORA_TARGETS",
    "VISION_MODULES_REGEX",
    "load_yaml_config",
    "coerce_fields",
]

#: LoRA targets of the paper (attention and MLP projections of the language model).
LORA_TARGETS: tuple[str, ...] = (
    "q_proj",
    "k_proj",
    "v_proj",
    "o_proj",
    "gate_proj",
    "up_proj",
    "down_proj",
)
#: Modules that never get an adapter (vision tower and projector of Qwen-VL and InternVL).
VISION_MODULES_REGEX = r".*(visual|vision_tower|vision_model|mlp1|multi_modal_projector).*"


@dataclass
class GSPOConfig:
    """Configuration of Kinematic-GSPO training.

    Model and data
        model_name_or_path: the merged SFT checkpoint RL starts from (local dir or hub id).
        train_file: RL rows (``rl_train.jsonl``, benchmark.md §9.3). May be ``None`` when a dataset
            object is passed to the trainer.
        output_dir: checkpoints, logs and the final adapter go here.
        project_root: replaces the ``__PROJECT_ROOT__`` placeholder in image paths (default: the
            directory of ``train_file``); relative image paths are resolved against it too.
        dtype: model dtype (``"bfloat16"`` as the authors; ``"float32"`` on CPU).
        trust_remote_code: forwarded to transformers.
        max_pixels: image pixel budget (authors' RL: 100,352 for Qwen; ``None`` keeps the processor's).
        image_processor_kwargs: attributes set on the image processor (InternVL single tile:
            ``{crop_to_patches: false}``).
        system_prompt: optional system message (none in the authors' RL data).
        max_prompt_length: prompts longer than this raise (prompts with images are never truncated).
        max_images_per_prompt: rows with more images raise (authors: 8).

    Rollout (paper: 12 prompts × G = 4, T = 1.0, top-p 0.95, no top-k, ≤ 192 tokens)
        num_prompts_per_rollout: prompts per rollout over all processes (12).
        num_generations: G responses per prompt (4).
        temperature: 1.0.  top_p: 0.95.  top_k: ``None`` = no top-k.
        max_new_tokens: 192.
        suppress_multimodal_tokens: never sample image/video placeholders or vision-start (True).

    Optimisation (paper: AdamW lr 1e-5, wd 1e-2, cosine, 150 warmup, 3,000 steps, grad clip 1.0)
        learning_rate, weight_decay, adam_beta1 (0.9), adam_beta2 (0.999), adam_epsilon (1e-8).
        lr_scheduler: ``"cosine"`` (or ``"constant"``, ``"linear"``), after ``warmup_steps`` (150).
        max_steps: optimiser steps (3,000).
        micro_batch_size: responses per forward/backward (1, as the authors).
        max_grad_norm: 1.0.
        mini_batches_per_rollout: optimiser steps per rollout and epoch (1, as the paper's run: the
            step happens at θ = θ_old, so the ratio is exactly 1 and the ε clip is inert; > 1 makes
            later mini-batches off-policy and old log-probs are recomputed once per rollout).
        ppo_epochs: passes over each rollout (1).

    Loss (D2)
        importance_sampling_level: ``"sequence_token"`` (GSPO-token), ``"sequence"``, ``"token"``.
        loss_avg_mode: ``"seq"`` (every response weighs the same) or ``"token"``.
        epsilon_low, epsilon_high: 3e-4, 4e-4.
        beta: k3 KL weight 1e-2 (0 skips the reference forward).
        clip_ratio_dual: ``None`` (off) or a constant > 1 such as 3.0.
        log_ratio_clamp: 20.0.   kl_clamp: 10.0.
        advantage_eps: 1e-6.   scale_rewards: ``"group"``, ``"batch"`` or ``"none"``.

    Reward (R = answer_weight·R_ans + format_weight·R_fmt + kinematic_weight·R_kin)
        answer_weight: 1.0.  format_weight: γ = 0.1.  kinematic_weight: λ = 0.1 (0 = Base GSPO).
        strict_format: the strict format variant (off, as in every shipped config).
        field_weights: per-field kinematic weights (default 1 each).

    LoRA (paper: r 32, α 64 on q, k, v, o, gate, up, down; vision tower frozen)
        use_lora: True (False trains every language-model weight and keeps a frozen reference copy).
        lora_r: 32.  lora_alpha: 64.  lora_dropout: 0.0 (PEFT default, as the authors' RL).
        lora_target_modules: :data:`LORA_TARGETS`.
        lora_exclude_regex: :data:`VISION_MODULES_REGEX`.
        gradient_checkpointing: False (the authors use it on GPUs; trades compute for memory).

    Bookkeeping
        seed: 1 (the authors' shuffle seed); sampling uses ``seed + process index``.
        save_steps: checkpoint every N optimiser steps (100), at the end of a rollout.
        logging_steps: 1.   save_total_limit: keep the newest N checkpoints (``None`` = all).
        resume_from: checkpoint directory, or ``"latest"`` for the newest in ``output_dir``.
        log_with: trackers besides jsonl (``["tensorboard"]`` is used when installed).
        progress_bar: tqdm on the main process.
    """

    model_name_or_path: str = ""
    train_file: str | None = None
    output_dir: str = "outputs/gspo"
    project_root: str | None = None
    dtype: str = "bfloat16"
    trust_remote_code: bool = False
    max_pixels: int | None = 100_352
    image_processor_kwargs: dict[str, Any] | None = None
    system_prompt: str | None = None
    max_prompt_length: int = 4096
    max_images_per_prompt: int = 8

    num_prompts_per_rollout: int = 12
    num_generations: int = 4
    temperature: float = 1.0
    top_p: float = 0.95
    top_k: int | None = None
    max_new_tokens: int = 192
    suppress_multimodal_tokens: bool = True

    learning_rate: float = 1e-5
    weight_decay: float = 1e-2
    adam_beta1: float = 0.9
    adam_beta2: float = 0.999
    adam_epsilon: float = 1e-8
    lr_scheduler: str = "cosine"
    warmup_steps: int = 150
    max_steps: int = 3000
    micro_batch_size: int = 1
    max_grad_norm: float = 1.0
    mini_batches_per_rollout: int = 1
    ppo_epochs: int = 1

    importance_sampling_level: str = "sequence_token"
    loss_avg_mode: str = "seq"
    epsilon_low: float = 3e-4
    epsilon_high: float = 4e-4
    beta: float = 1e-2
    clip_ratio_dual: float | None = None
    log_ratio_clamp: float = 20.0
    kl_clamp: float = 10.0
    advantage_eps: float = 1e-6
    scale_rewards: str = "group"

    answer_weight: float = 1.0
    format_weight: float = 0.1
    kinematic_weight: float = 0.1
    strict_format: bool = False
    field_weights: dict[str, float] | None = None

    use_lora: bool = True
    lora_r: int = 32
    lora_alpha: int = 64
    lora_dropout: float = 0.0
    lora_target_modules: list[str] = field(default_factory=lambda: list(LORA_TARGETS))
    lora_exclude_regex: str = VISION_MODULES_REGEX
    gradient_checkpointing: bool = False

    seed: int = 1
    save_steps: int = 100
    logging_steps: int = 1
    save_total_limit: int | None = None
    resume_from: str | None = None
    log_with: list[str] = field(default_factory=lambda: ["tensorboard"])
    progress_bar: bool = True

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first invalid field."""

        def bad(name: str, why: str) -> None:
            raise ValueError(f"GSPOConfig.{name} = {getattr(self, name)!r}: {why}")

        for name in (
            "num_prompts_per_rollout",
            "max_new_tokens",
            "max_steps",
            "micro_batch_size",
            "mini_batches_per_rollout",
            "ppo_epochs",
            "lora_r",
            "save_steps",
            "logging_steps",
            "max_prompt_length",
            "max_images_per_prompt",
        ):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                bad(name, "must be a positive integer")
        if not isinstance(self.num_generations, int) or self.num_generations < 2:
            bad("num_generations", "must be an integer >= 2 (group advantages need a std)")
        if self.warmup_steps < 0:
            bad("warmup_steps", "must be >= 0")
        if self.temperature <= 0:
            bad("temperature", "must be > 0")
        if not 0 < self.top_p <= 1:
            bad("top_p", "must be in (0, 1]")
        if self.top_k is not None and self.top_k < 0:
            bad("top_k", "must be None or >= 0")
        if self.importance_sampling_level not in ("sequence_token", "sequence", "token"):
            bad("importance_sampling_level", "must be 'sequence_token', 'sequence' or 'token'")
        if self.loss_avg_mode not in ("seq", "token"):
            bad("loss_avg_mode", "must be 'seq' or 'token'")
        if self.scale_rewards not in ("group", "batch", "none"):
            bad("scale_rewards", "must be 'group', 'batch' or 'none'")
        if self.lr_scheduler not in ("cosine", "linear", "constant"):
            bad("lr_scheduler", "must be 'cosine', 'linear' or 'constant'")
        if not 0 <= self.epsilon_low < 1:
            bad("epsilon_low", "must be in [0, 1)")
        if self.epsilon_high < 0:
            bad("epsilon_high", "must be >= 0")
        if self.beta < 0:
            bad("beta", "must be >= 0")
        if self.clip_ratio_dual is not None and self.clip_ratio_dual <= 1:
            bad("clip_ratio_dual", "must be None or > 1")
        if self.learning_rate <= 0:
            bad("learning_rate", "must be > 0")
        if self.max_grad_norm is not None and self.max_grad_norm <= 0:
            bad("max_grad_norm", "must be > 0 (or null to disable clipping)")
        if self.dtype not in ("bfloat16", "float16", "float32", "float64", "auto"):
            bad("dtype", "must be bfloat16, float16, float32, float64 or auto")
        if not 0 <= self.lora_dropout < 1:
            bad("lora_dropout", "must be in [0, 1)")
        rollout = self.num_prompts_per_rollout * self.num_generations
        if rollout % self.mini_batches_per_rollout:
            bad(
                "mini_batches_per_rollout",
                f"must divide the rollout size {rollout} (num_prompts_per_rollout x num_generations)",
            )
        if self.save_total_limit is not None and self.save_total_limit < 1:
            bad("save_total_limit", "must be None or >= 1")

    # ------------------------------------------------------------------ (de)serialisation

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any], *, source: str = "config") -> GSPOConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"{source}: unknown GSPOConfig field(s) {unknown}")
        values = coerce_fields(cls, values, source)
        try:
            return cls(**values)
        except TypeError as err:
            raise ValueError(f"{source}: {err}") from err
        except ValueError as err:
            raise ValueError(f"{source}: {err}") from err

    @classmethod
    def from_yaml(cls, path: str | Path, overrides: dict[str, Any] | None = None) -> GSPOConfig:
        """Load from a YAML file (a mapping of field names; ``overrides`` win)."""
        values = load_yaml_config(path)
        values.update(overrides or {})
        return cls.from_dict(values, source=str(path))


def coerce_fields(cls: type, values: dict[str, Any], source: str) -> dict[str, Any]:
    """Turn numeric strings into numbers for float/int fields.

    YAML 1.1 reads ``1e-5`` (no dot) as a string; accept it, and name the field when a value cannot
    be read as the field's type.
    """
    types = {f.name: str(f.type) for f in dataclasses.fields(cls)}
    out = dict(values)
    for key, value in values.items():
        t = types.get(key, "")
        if not isinstance(value, str) or "str" in t:
            continue
        try:
            if "float" in t:
                out[key] = float(value)
            elif t.startswith("int"):
                out[key] = int(value)
        except ValueError as err:
            raise ValueError(f"{source}: field {key!r} = {value!r} is not a valid {t}") from err
    return out


def load_yaml_config(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping with ``yaml.safe_load``; ValueError naming the file on bad content."""
    import yaml

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"config file {p} does not exist")
    try:
        values = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as err:
        raise ValueError(f"{p}: invalid YAML: {err}") from err
    if not isinstance(values, dict):
        raise ValueError(f"{p}: expected a mapping of config fields, got {type(values).__name__}")
    return values
