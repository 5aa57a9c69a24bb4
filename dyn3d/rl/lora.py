"""What a trainer trains: a new LoRA adapter on the language model, or every non-vision weight."""

from __future__ import annotations

import re
from typing import Any

__all__ = ["apply_lora", "attach_adapter", "is_peft"]


def is_peft(model: Any) -> bool:
    """Whether ``model`` is a PEFT model (False when peft is not installed)."""
    try:
        from peft import PeftModel
    except ImportError:  # pragma: no cover
        return False
    return isinstance(model, PeftModel)


def apply_lora(model: Any, config: Any) -> Any:
    """Wrap ``model`` with a new LoRA adapter (language model only; vision tower frozen).

    Reads ``lora_r``, ``lora_alpha``, ``lora_dropout``, ``lora_target_modules`` and
    ``lora_exclude_regex`` from ``config`` (a :class:`~dyn3d.rl.config.TrainerConfig`).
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


def attach_adapter(model: Any, config: Any) -> tuple[Any, bool]:
    """The model to train and whether it is a PEFT model.

    A ``PeftModel`` is used as is. Otherwise ``use_lora`` attaches a new adapter
    (:func:`apply_lora`); without LoRA every weight outside ``lora_exclude_regex`` (the vision
    tower) is trainable. ``gradient_checkpointing`` is enabled on the result when asked for.
    """
    peft = is_peft(model)
    if config.use_lora and not peft:
        model = apply_lora(model, config)
        peft = True
    elif not config.use_lora and not peft:
        rx = re.compile(config.lora_exclude_regex)
        for name, p in model.named_parameters():
            p.requires_grad_(rx.fullmatch(name) is None)
    if config.gradient_checkpointing:
        model.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
        if hasattr(model, "enable_input_require_grads"):
            model.enable_input_require_grads()
    return model, peft
