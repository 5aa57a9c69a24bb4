"""Training configurations: the fields every trainer shares, and GSPO's and SFT's own.

(Over 500 lines: every field carries its help text and paper default, TRL style, and the typed
YAML coercion sits beside the dataclasses it checks.)

:class:`TrainerConfig` holds what the trainer engine (:mod:`dyn3d.rl.engine`) reads: model and
data paths, LoRA, optimiser and scheduler, checkpointing, logging and the seed.
:class:`GSPOConfig` (Kinematic-GSPO, ``rl.md`` §5.2) and :class:`SFTConfig` (answer-only SFT,
``rl.md`` §5.1) extend it. Every field documents itself in ``metadata["help"]`` (as TRL's configs
do), naming the paper's default where the paper has one ([paper]; [code] = the authors' released
EasyR1 / SFT scripts where the paper is silent). Choices are ``Literal`` types.

Load from YAML with :meth:`TrainerConfig.from_yaml`; unknown keys and bad values raise
``ValueError`` naming the field.

Example:
    >>> from dyn3d.rl.config import GSPOConfig, SFTConfig, field_help
    >>> GSPOConfig().num_generations, SFTConfig().learning_rate
    (4, 2e-05)
    >>> field_help(GSPOConfig, "beta")
    'weight of the k3 KL to the reference policy; 0 skips the reference forward (paper: 1e-2)'
"""

from __future__ import annotations

import dataclasses
import math
import os
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

from dyn3d.rl.gspo import (
    AVERAGES,
    LEVELS,
    REWARD_SCALES,
    ImportanceSamplingLevel,
    LossAverage,
    RewardScale,
)
from dyn3d.spec import (
    ANSWER_REWARD_WEIGHT,
    FORMAT_REWARD_WEIGHT,
    KINEMATIC_REWARD_WEIGHT,
    MAX_PIXELS,
    RL_MAX_PIXELS,
)

__all__ = [
    "TrainerConfig",
    "GSPOConfig",
    "SFTConfig",
    "DTypeName",
    "SchedulerName",
    "LORA_TARGETS",
    "VISION_MODULES_REGEX",
    "field_help",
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

#: Model dtypes a config may name (``"auto"`` keeps the checkpoint's).
DTypeName = Literal["bfloat16", "float16", "float32", "float64", "auto"]
#: Learning-rate schedules after the linear warm-up.
SchedulerName = Literal["cosine", "linear", "constant"]
DTYPES: tuple[str, ...] = get_args(DTypeName)
SCHEDULERS: tuple[str, ...] = get_args(SchedulerName)

C = TypeVar("C", bound="TrainerConfig")


def _f(default: Any, help: str) -> Any:
    """A dataclass field with a help text; list and dict defaults are copied per instance."""
    if isinstance(default, list | dict):
        return field(default_factory=lambda: type(default)(default), metadata={"help": help})
    return field(default=default, metadata={"help": help})


def field_help(cls: type, name: str) -> str:
    """The ``metadata["help"]`` of field ``name`` of config class ``cls``."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return str(f.metadata.get("help", ""))
    raise KeyError(f"{cls.__name__} has no field {name!r}")


@dataclass
class TrainerConfig:
    """The fields of every dyn3d trainer (see each field's ``metadata["help"]``).

    Subclasses re-declare a field to change its default (GSPO and SFT differ in learning rate,
    weight decay, LoRA dropout, pixel budget, seed and step counts, as in the paper).
    """

    # ------------------------------------------------------------------ model and data
    model_name_or_path: str = _f(
        "", "the VLM to train: local directory or hub id (RL: the merged SFT checkpoint)"
    )
    train_file: str | None = _f(
        None, "training rows (JSONL); may be None when a dataset object is given to the trainer"
    )
    output_dir: str = _f("outputs/run", "checkpoints, logs and the final adapter go here")
    project_root: str | None = _f(
        None,
        "replaces __PROJECT_ROOT__ in image paths and resolves relative ones "
        "(default: the bench root recorded in export.json beside train_file, else its folder)",
    )
    dtype: DTypeName = _f(
        "bfloat16", "model dtype (paper: bfloat16; float32 on a CPU; auto = the checkpoint's)"
    )
    trust_remote_code: bool = _f(False, "forwarded to transformers (off: no code from the hub)")
    max_pixels: int | None = _f(
        RL_MAX_PIXELS, "image pixel budget per frame; None keeps the processor's (RL [code]: 100,352)"
    )
    image_processor_kwargs: dict[str, Any] | None = _f(
        None,
        "attributes set on the image processor (InternVL single tile: {crop_to_patches: false})",
    )
    system_prompt: str | None = _f(None, "optional system message (none in the authors' data)")

    # ------------------------------------------------------------------ optimiser, scheduler
    learning_rate: float = _f(1e-5, "AdamW peak learning rate (paper RL: 1e-5)")
    weight_decay: float = _f(1e-2, "AdamW weight decay (paper RL: 1e-2)")
    adam_beta1: float = _f(0.9, "AdamW beta1 (paper: 0.9)")
    adam_beta2: float = _f(0.999, "AdamW beta2 (paper: 0.999)")
    adam_epsilon: float = _f(1e-8, "AdamW epsilon (paper: 1e-8)")
    lr_scheduler: SchedulerName = _f(
        "cosine", "schedule after the linear warm-up: cosine to 0 (paper), linear or constant"
    )
    max_steps: int | None = _f(3000, "optimiser steps (paper RL: 3,000)")
    max_grad_norm: float | None = _f(1.0, "gradient-norm clip (paper: 1.0); None disables clipping")

    # ------------------------------------------------------------------ LoRA
    use_lora: bool = _f(
        True,
        "train a LoRA adapter (paper); False trains every language-model weight (GSPO then keeps "
        "a frozen copy as the reference)",
    )
    lora_r: int = _f(32, "LoRA rank (paper: 32)")
    lora_alpha: int = _f(64, "LoRA alpha (paper: 64)")
    lora_dropout: float = _f(0.0, "LoRA dropout (RL [code]: 0.0, the PEFT default)")
    lora_target_modules: list[str] = _f(
        list(LORA_TARGETS), "modules that get an adapter (paper: q, k, v, o, gate, up, down)"
    )
    lora_exclude_regex: str = _f(
        VISION_MODULES_REGEX,
        "modules that never get an adapter (paper: the vision tower is frozen)",
    )
    gradient_checkpointing: bool = _f(
        False, "trade compute for memory (the authors use it on GPUs)"
    )

    # ------------------------------------------------------------------ bookkeeping
    seed: int = _f(1, "seed of the LoRA initialisation and the data order (RL [code]: 1)")
    save_steps: int = _f(100, "checkpoint every N optimiser steps")
    logging_steps: int = _f(1, "log metrics every N optimiser steps")
    save_total_limit: int | None = _f(None, "keep the newest N checkpoints (None: all)")
    resume_from: str | None = _f(
        None, "checkpoint directory to resume from, or 'latest' for the newest in output_dir"
    )
    log_with: list[str] = _f(
        ["tensorboard"], "trackers besides logs/metrics.jsonl ('tensorboard' when installed)"
    )
    progress_bar: bool = _f(True, "tqdm progress bar on the main process")

    def __post_init__(self) -> None:
        # Type-check (and convert unambiguous strings) before the range checks, so that a
        # constructor call with use_lora="false" fails or converts instead of reading as True.
        names = [f.name for f in dataclasses.fields(self)]
        values = coerce_fields(type(self), {n: getattr(self, n) for n in names}, type(self).__name__)
        for n in names:
            setattr(self, n, values[n])
        self.validate()

    def _bad(self, name: str, why: str) -> None:
        raise ValueError(f"{type(self).__name__}.{name} = {getattr(self, name)!r}: {why}")

    def _positive_ints(self, *names: str) -> None:
        for name in names:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                self._bad(name, "must be a positive integer")

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first invalid field."""
        self._positive_ints("lora_r", "save_steps", "logging_steps")
        if self.learning_rate <= 0:
            self._bad("learning_rate", "must be > 0")
        if self.lr_scheduler not in SCHEDULERS:
            self._bad("lr_scheduler", "must be 'cosine', 'linear' or 'constant'")
        if self.max_grad_norm is not None and self.max_grad_norm <= 0:
            self._bad("max_grad_norm", "must be > 0 (or null to disable clipping)")
        if self.dtype not in DTYPES:
            self._bad("dtype", "must be bfloat16, float16, float32, float64 or auto")
        if not 0 <= self.lora_dropout < 1:
            self._bad("lora_dropout", "must be in [0, 1)")
        if self.save_total_limit is not None and self.save_total_limit < 1:
            self._bad("save_total_limit", "must be None or >= 1")

    # ------------------------------------------------------------------ (de)serialisation

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls: type[C], values: dict[str, Any], *, source: str = "config") -> C:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"{source}: unknown {cls.__name__} field(s) {unknown}")
        values = coerce_fields(cls, values, source)
        try:
            return cls(**values)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{source}: {err}") from err

    @classmethod
    def from_yaml(cls: type[C], path: str | Path, overrides: dict[str, Any] | None = None) -> C:
        """Load from a YAML file (a mapping of field names; ``overrides`` win)."""
        values = load_yaml_config(path)
        values.update(overrides or {})
        return cls.from_dict(values, source=str(path))


@dataclass
class GSPOConfig(TrainerConfig):
    """Configuration of Kinematic-GSPO training (:class:`~dyn3d.rl.trainer.KinematicGSPO`).

    Defaults reproduce the paper's Kinematic-GSPO run (``rl.md`` §5.2); where the paper is silent
    they follow the authors' released EasyR1 configuration. Rollout: 12 prompts × G = 4,
    T = 1.0, top-p 0.95, no top-k, ≤ 192 tokens. Optimisation: AdamW lr 1e-5, wd 1e-2, cosine after
    150 warm-up steps, 3,000 steps, clip 1.0. Loss: GSPO-token, ε 3e-4 / 4e-4, β 1e-2. Reward:
    R_ans + 0.1·R_fmt + 0.1·R_kin. LoRA r 32, α 64 on q, k, v, o, gate, up, down; vision frozen.
    """

    output_dir: str = _f("outputs/gspo", "checkpoints, logs and the final adapter go here")
    max_prompt_length: int = _f(
        4096, "prompts longer than this raise (prompts with images are never truncated)"
    )
    max_images_per_prompt: int = _f(8, "rows with more images raise (authors: 8)")

    # ------------------------------------------------------------------ rollout
    num_prompts_per_rollout: int = _f(12, "prompts per rollout over all processes (paper: 12)")
    num_generations: int = _f(4, "G responses per prompt (paper: 4)")
    temperature: float = _f(1.0, "sampling temperature (paper: 1.0)")
    top_p: float = _f(0.95, "nucleus sampling (paper: 0.95)")
    top_k: int | None = _f(None, "top-k sampling; None = no top-k (paper)")
    max_new_tokens: int = _f(192, "response length cap in tokens (paper: 192)")
    suppress_multimodal_tokens: bool = _f(
        True, "never sample image/video placeholders or vision start/end tokens"
    )

    # ------------------------------------------------------------------ optimisation
    warmup_steps: int = _f(150, "linear warm-up steps (paper: 150)")
    max_steps: int = _f(3000, "optimiser steps (paper: 3,000)")
    micro_batch_size: int = _f(1, "responses per forward/backward (authors: 1)")
    mini_batches_per_rollout: int = _f(
        1,
        "optimiser steps per rollout and epoch (paper: 1: the step happens at θ = θ_old, the "
        "ratio is exactly 1 and the ε clip is inert; > 1 makes later mini-batches off-policy)",
    )
    ppo_epochs: int = _f(1, "passes over each rollout (paper: 1)")

    # ------------------------------------------------------------------ loss (D2)
    importance_sampling_level: ImportanceSamplingLevel = _f(
        "sequence_token",
        "importance ratio: sequence_token (GSPO-token, D2), sequence (the paper's equation) or "
        "token (GRPO)",
    )
    loss_avg_mode: LossAverage = _f(
        "seq", "seq: every response weighs the same (paper); token: every token"
    )
    epsilon_low: float = _f(3e-4, "lower clip range of the ratio (paper: 3e-4)")
    epsilon_high: float = _f(4e-4, "upper clip range of the ratio (paper: 4e-4)")
    beta: float = _f(
        1e-2,
        "weight of the k3 KL to the reference policy; 0 skips the reference forward (paper: 1e-2)",
    )
    clip_ratio_dual: float | None = _f(None, "dual-clip constant > 1 such as 3.0; None = off")
    kl_metric: bool = _f(
        True,
        "log the k3 KL to the reference every step even when beta = 0 (one more no-grad forward per "
        "micro-batch; without LoRA a frozen copy of the start model); not in the paper",
    )
    log_ratio_clamp: float = _f(20.0, "log-ratio clamp before exp ([code]: 20)")
    kl_clamp: float = _f(10.0, "per-token k3 clamp ([code]: 10)")
    advantage_eps: float = _f(1e-6, "added to the group std ([code]: 1e-6)")
    scale_rewards: RewardScale = _f(
        "group", "divide centred rewards by the group std (paper), the batch std, or none"
    )

    # ------------------------------------------------------------------ reward
    answer_weight: float = _f(ANSWER_REWARD_WEIGHT, "weight of R_ans (paper: 1.0)")
    format_weight: float = _f(FORMAT_REWARD_WEIGHT, "weight γ of R_fmt (paper: 0.1)")
    kinematic_weight: float = _f(KINEMATIC_REWARD_WEIGHT, "weight λ of R_kin (paper: 0.1; 0 = Base GSPO)")
    strict_format: bool = _f(False, "the strict format variant (off in every shipped config)")
    field_weights: dict[str, float] | None = _f(
        None, "per-field kinematic weights (default 1 each; <= 0 drops a field)"
    )

    # ------------------------------------------------------------------ validation probe
    probe_file: str | None = _f(
        None, "RL rows (JSONL) of a fixed validation probe; rooms the run does not train on"
    )
    probe_steps: int = _f(
        0,
        "every N optimiser steps (and at step 1) log probe/pass@1 (greedy) and probe/pass@G "
        "(G samples); 0 = no probe (not in the paper)",
    )
    probe_size: int = _f(32, "probe rows used (the file's first N)")

    # ------------------------------------------------------------------ LoRA, bookkeeping
    lora_dropout: float = _f(0.0, "LoRA dropout (RL [code]: 0.0, the PEFT default)")
    seed: int = _f(
        1, "seed of the LoRA init and data order (RL [code]: 1); sampling uses seed + rank"
    )
    save_steps: int = _f(100, "checkpoint every N optimiser steps, at the end of a rollout")

    def validate(self) -> None:
        super().validate()
        self._positive_ints(
            "num_prompts_per_rollout",
            "max_new_tokens",
            "max_steps",
            "micro_batch_size",
            "mini_batches_per_rollout",
            "ppo_epochs",
            "max_prompt_length",
            "max_images_per_prompt",
        )
        if not isinstance(self.num_generations, int) or self.num_generations < 2:
            self._bad("num_generations", "must be an integer >= 2 (group advantages need a std)")
        if self.warmup_steps < 0:
            self._bad("warmup_steps", "must be >= 0")
        if not isinstance(self.probe_steps, int) or self.probe_steps < 0:
            self._bad("probe_steps", "must be an integer >= 0 (0: no probe)")
        if not isinstance(self.probe_size, int) or self.probe_size < 1:
            self._bad("probe_size", "must be an integer >= 1")
        if self.temperature <= 0:
            self._bad("temperature", "must be > 0")
        if not 0 < self.top_p <= 1:
            self._bad("top_p", "must be in (0, 1]")
        if self.top_k is not None and self.top_k < 0:
            self._bad("top_k", "must be None or >= 0")
        if self.importance_sampling_level not in LEVELS:
            self._bad(
                "importance_sampling_level", "must be 'sequence_token', 'sequence' or 'token'"
            )
        if self.loss_avg_mode not in AVERAGES:
            self._bad("loss_avg_mode", "must be 'seq' or 'token'")
        if self.scale_rewards not in REWARD_SCALES:
            self._bad("scale_rewards", "must be 'group', 'batch' or 'none'")
        if not 0 <= self.epsilon_low < 1:
            self._bad("epsilon_low", "must be in [0, 1)")
        if self.epsilon_high < 0:
            self._bad("epsilon_high", "must be >= 0")
        if self.beta < 0:
            self._bad("beta", "must be >= 0")
        if self.clip_ratio_dual is not None and self.clip_ratio_dual <= 1:
            self._bad("clip_ratio_dual", "must be None or > 1")
        rollout = self.num_prompts_per_rollout * self.num_generations
        if rollout % self.mini_batches_per_rollout:
            self._bad(
                "mini_batches_per_rollout",
                f"must divide the rollout size {rollout} (num_prompts_per_rollout x num_generations)",
            )


@dataclass
class SFTConfig(TrainerConfig):
    """Configuration of answer-only SFT (:class:`~dyn3d.rl.sft.AnswerOnlySFT`, ``rl.md`` §5.1).

    Defaults: the paper (effective batch 16, lr 2e-5, 1 epoch) and the authors' scripts (wd 0.05,
    cosine, 3 % warm-up, LoRA r 32 / α 64 / dropout 0.05, 5 % held out with seed 42).
    """

    model_name_or_path: str = _f(
        "", "the base VLM: local directory or hub id (paper: Qwen3-VL-8B-Instruct, InternVL-3.5-8B)"
    )
    output_dir: str = _f("outputs/sft", "checkpoints, logs and the final adapter go here")
    max_pixels: int | None = _f(
        MAX_PIXELS, "image pixel budget per frame; None keeps the processor's (SFT [code]: 200,704)"
    )
    max_length: int = _f(4096, "prompt + answer tokens; longer samples raise")

    learning_rate: float = _f(2e-5, "AdamW peak learning rate (paper SFT: 2e-5)")
    weight_decay: float = _f(0.05, "AdamW weight decay (SFT [code]: 0.05)")
    adam_beta2: float = _f(0.999, "AdamW beta2 (Qwen [code]: 0.999; InternVL [code]: 0.95)")
    warmup_ratio: float = _f(0.03, "linear warm-up as a fraction of the steps (SFT [code]: 3 %)")
    num_train_epochs: int = _f(1, "passes over the training rows (paper: 1)")
    max_steps: int | None = _f(None, "optimiser steps; None = the epochs' steps")
    per_device_batch_size: int = _f(1, "samples per forward/backward on each process ([code]: 1)")
    gradient_accumulation_steps: int = _f(
        8, "micro-batches per optimiser step (8 × 2 GPUs = the paper's batch 16)"
    )

    lora_dropout: float = _f(0.05, "LoRA dropout (SFT [code]: 0.05)")

    eval_fraction: float = _f(
        0.05, "fraction of rows held out for evaluation ([code]: 5 %); 0 = off"
    )
    eval_seed: int = _f(42, "seed of the held-out split ([code]: 42)")
    eval_steps: int = _f(25, "evaluate every N optimiser steps")
    save_steps: int = _f(25, "checkpoint every N optimiser steps")
    logging_steps: int = _f(10, "log metrics every N optimiser steps (and at the last)")
    seed: int = _f(42, "seed of the LoRA initialisation and the data order (SFT [code]: 42)")

    def validate(self) -> None:
        super().validate()
        self._positive_ints(
            "per_device_batch_size",
            "gradient_accumulation_steps",
            "num_train_epochs",
            "eval_steps",
            "max_length",
        )
        if self.max_steps is not None and self.max_steps < 1:
            self._bad("max_steps", "must be None or >= 1")
        if not 0 <= self.eval_fraction < 1:
            self._bad("eval_fraction", "must be in [0, 1)")
        if not 0 <= self.warmup_ratio < 1:
            self._bad("warmup_ratio", "must be in [0, 1)")


#: The strings a boolean field accepts besides YAML's own booleans (``--set use_lora=no``).
_TRUE_WORDS = frozenset({"true", "yes", "1", "on"})
_FALSE_WORDS = frozenset({"false", "no", "0", "off"})


class _Bad(Exception):
    """Internal: a value does not fit its annotation (``why`` says what was expected)."""

    def __init__(self, why: str) -> None:
        super().__init__(why)
        self.why = why


def _describe(tp: Any) -> str:
    """A short human name of an annotation: ``int or null``, ``one of 'a', 'b'``, ``list of str``."""
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin in (Union, types.UnionType):
        return " or ".join("null" if a is type(None) else _describe(a) for a in get_args(tp))
    if origin in (list, tuple):
        (inner, *_) = get_args(tp) or (Any,)
        return f"a list of {_describe(inner)}"
    if origin is dict:
        k, v = get_args(tp) or (Any, Any)
        return f"a mapping of {_describe(k)} to {_describe(v)}"
    if tp is Any:
        return "any value"
    return getattr(tp, "__name__", str(tp))


def _coerce(tp: Any, value: Any) -> Any:
    """``value`` checked against annotation ``tp`` and converted where that is unambiguous.

    Strings are parsed for numbers (YAML 1.1 reads ``1e-5`` as a string) and for the boolean words
    true/false/yes/no/on/off/1/0; ``bool("false")`` being True is exactly the bug this prevents.
    Raises :class:`_Bad` naming what was expected.
    """
    origin = get_origin(tp)
    if tp is Any:
        return value
    if tp is type(None):
        if value is None:
            return None
        raise _Bad("expected null")
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None:
            if type(None) in args:
                return None
            raise _Bad(f"expected {_describe(tp)}, got null")
        members = [a for a in args if a is not type(None)]
        if len(members) == 1:  # Optional[X]: X's own message is the more precise one
            return _coerce(members[0], value)
        # Try the members in annotation order; the first that fits wins.
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(arg, value)
            except _Bad:
                continue
        raise _Bad(f"expected {_describe(tp)}")
    if origin is Literal:
        if value in get_args(tp) and not isinstance(value, bool):
            return value
        raise _Bad(f"expected {_describe(tp)}")
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, int) and value in (0, 1):
            return bool(value)
        if isinstance(value, str) and value.strip().lower() in _TRUE_WORDS | _FALSE_WORDS:
            return value.strip().lower() in _TRUE_WORDS
        raise _Bad("expected a boolean (true/false, yes/no, 1/0)")
    if tp is int:
        if isinstance(value, bool):
            raise _Bad("expected an integer, got a boolean")
        if isinstance(value, int):
            return value
        if isinstance(value, float | str):
            try:
                f = float(value)
            except ValueError:
                raise _Bad("expected an integer") from None
            if f.is_integer():
                return int(f)
        raise _Bad("expected an integer")
    if tp is float:
        if isinstance(value, bool):
            raise _Bad("expected a number, got a boolean")
        if isinstance(value, int | float):
            f = float(value)
        elif isinstance(value, str):
            try:
                f = float(value)
            except ValueError:
                raise _Bad("expected a number") from None
        else:
            raise _Bad("expected a number")
        if not math.isfinite(f):  # a NaN learning rate or β logs a null loss, then crashes a step later
            raise _Bad("expected a finite number (not NaN or an infinity)")
        return f
    if tp is str:
        if isinstance(value, str):
            return value
        if isinstance(value, os.PathLike):  # a pathlib.Path for a path field, from Python
            return os.fspath(value)
        raise _Bad(f"expected a string, got {type(value).__name__}")
    if origin in (list, tuple):
        if isinstance(value, str) or not isinstance(value, list | tuple):
            example = "[q_proj, v_proj]" if value and isinstance(value, str) else "[a, b]"
            raise _Bad(f"expected {_describe(tp)} (a YAML list such as {example}), got {type(value).__name__}")
        (inner, *_) = get_args(tp) or (Any,)
        items = []
        for i, item in enumerate(value):
            try:
                items.append(_coerce(inner, item))
            except _Bad as err:
                raise _Bad(f"item {i} ({item!r}): {err.why}") from None
        return items
    if origin is dict:
        if not isinstance(value, dict):
            raise _Bad(f"expected {_describe(tp)} (a YAML mapping such as {{key: value}}), "
                       f"got {type(value).__name__}")
        kt, vt = get_args(tp) or (Any, Any)
        out = {}
        for k, v in value.items():
            try:
                out[_coerce(kt, k)] = _coerce(vt, v)
            except _Bad as err:
                raise _Bad(f"entry {k!r}: {err.why}") from None
        return out
    if isinstance(tp, type):
        if isinstance(value, tp):
            return value
        raise _Bad(f"expected {_describe(tp)}")
    return value


def coerce_fields(cls: type, values: dict[str, Any], source: str) -> dict[str, Any]:
    """Check every value against its field's annotated type, converting unambiguous strings.

    Booleans accept YAML booleans and the words true/false/yes/no/on/off/1/0; ints and floats
    accept numeric strings; ``Literal`` fields their choices; ``list[str]`` a list (never a bare
    string); mappings a mapping. ``source`` names the file in the error, which also names the
    field and the value. Unknown keys are left for the caller.

    Example:
        >>> from dyn3d.rl.config import GSPOConfig, coerce_fields
        >>> coerce_fields(GSPOConfig, {"use_lora": "false", "learning_rate": "1e-5"}, "c.yaml")
        {'use_lora': False, 'learning_rate': 1e-05}
        >>> coerce_fields(GSPOConfig, {"lora_target_modules": "q_proj"}, "c.yaml")
        Traceback (most recent call last):
        ...
        ValueError: c.yaml: field 'lora_target_modules' = 'q_proj': expected a list of str (a YAML list such as [q_proj, v_proj]), got str
    """
    hints = get_type_hints(cls)
    out = dict(values)
    for key, value in values.items():
        if key not in hints:
            continue
        try:
            out[key] = _coerce(hints[key], value)
        except _Bad as err:
            where = f"{source}.{key}" if source == cls.__name__ else f"{source}: field {key!r}"
            raise ValueError(f"{where} = {value!r}: {err.why}") from None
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
