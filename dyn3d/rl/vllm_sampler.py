"""vLLM rollouts for :class:`~dyn3d.rl.trainer.KinematicGSPO`: the :class:`VLLMSampler`.

The trainer keeps its transformers policy (log-probabilities, gradients, LoRA, checkpoints); vLLM
only generates. Before each rollout the sampler copies the policy's weights into its engine when any
changed since the last copy (after each optimiser step; nothing when none happened), with a LoRA
adapter merged in (``W + ΔW``, computed aside: the policy itself is never merged in place), and drops
vLLM's prefix cache, whose keys and values the old weights computed. So the completions are
samples of the policy being trained, as with :class:`~dyn3d.rl.sampler.HFGenerateSampler`.

The engine runs in the trainer's process (``VLLM_ENABLE_V1_MULTIPROCESSING=0``, as TRL's colocate
mode), so the weights pass by reference, not through a socket, into vLLM's in-place
``reload_weights``. vLLM is imported on first use; without
it, building a :class:`VLLMSampler` raises one line saying so.

Example (needs vllm; a few seconds with the tiny model on a CPU)::

    from dyn3d.models.tiny import build_tiny_vlm
    from dyn3d.rl import GSPOConfig, KinematicGSPO
    from dyn3d.rl.vllm_sampler import VLLMSampler

    path = str(build_tiny_vlm("/tmp/tiny", arch="qwen2_vl"))
    cfg = GSPOConfig(model_name_or_path=path, train_file="rl_train.jsonl", output_dir="/tmp/run",
                     dtype="float32", max_steps=2, max_new_tokens=16, warmup_steps=0)
    KinematicGSPO(cfg, sampler=VLLMSampler(path, dtype="float32")).train()
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from dyn3d.models.base import stable_seed
from dyn3d.models.vllm import require_vllm
from dyn3d.rl.sampler import RolloutRequest, _gathered_for_generation, truncate_at_eos

__all__ = ["VLLMSampler", "merged_weights"]

_PEFT_PREFIX = re.compile(r"^base_model\.model\.")


def _tensor_version(t: Tensor) -> int:
    # In-place updates (optimizer.step, load_state_dict's copy_) bump a tensor's version counter.
    return int(t._version)


def merged_weights(model: Any) -> Iterator[tuple[str, Tensor, tuple[int, ...]]]:
    """``(checkpoint name, weight, version key)`` of every weight of ``model``, LoRA merged in.

    For a PEFT model each LoRA layer's weight is ``base + Σ get_delta_weight(adapter)`` over its
    active, unmerged adapters, and its version key covers the base and the LoRA factors, so that a
    step on the adapter marks the merged weight changed. Names lose PEFT's ``base_model.model.``
    prefix and ``.base_layer``; LoRA factors are not yielded. The version keys let a caller send
    only what changed since it last looked.

    Example:
        >>> import torch
        >>> lin = torch.nn.Linear(2, 2)
        >>> [(name, tuple(w.shape)) for name, w, _ in merged_weights(lin)]
        [('weight', (2, 2)), ('bias', (2,))]
    """
    lora_layers: dict[str, Any] = {}
    for mod_name, mod in model.named_modules():
        if hasattr(mod, "base_layer") and hasattr(mod, "lora_A") and hasattr(mod, "get_delta_weight"):
            lora_layers[mod_name] = mod
    with torch.no_grad():
        for name, param in model.named_parameters(remove_duplicate=True):
            if ".lora_" in name or name.startswith("lora_"):
                continue
            weight, key = param.detach(), (_tensor_version(param),)
            owner, _, leaf = name.rpartition(".base_layer.")
            if owner in lora_layers and leaf == "weight":
                layer = lora_layers[owner]
                merged = getattr(layer, "merged_adapters", [])
                for adapter in layer.active_adapters:
                    if adapter in layer.lora_A and adapter not in merged:
                        weight = weight + layer.get_delta_weight(adapter).to(weight.dtype)
                        key += tuple(
                            _tensor_version(p)
                            for p in (*layer.lora_A[adapter].parameters(),
                                      *layer.lora_B[adapter].parameters())
                        )
            clean = _PEFT_PREFIX.sub("", name).replace(".base_layer.", ".")
            yield clean, weight, key


class VLLMSampler:
    """Sample GSPO rollouts with vLLM (the :class:`~dyn3d.rl.sampler.Sampler` protocol).

    Args:
        model_path: the checkpoint the policy was loaded from (the engine loads it once; later
            weights come from the policy).
        dtype: engine dtype (``"auto"``, ``"float32"``, ``"bfloat16"``); match the policy's.
        seed: seeds each prompt's sampling (per call and prompt), so reruns give the same rollouts.
        max_model_len: prompt + completion budget of the engine in tokens (``None``: the model's).
        max_images_per_prompt: images one prompt may carry (vLLM's ``limit_mm_per_prompt``).
        sync_weights: before each rollout, copy the policy's weights into the engine when any
            changed (turn off only to sample from the checkpoint as loaded).
        **engine_kwargs: passed to ``vllm.LLM`` (``gpu_memory_utilization``,
            ``tensor_parallel_size``, ``enforce_eager``, …).

    After a call, ``last_synced`` is the number of tensors copied before it (0: none had changed).
    With several optimiser steps per rollout, the copy before the next rollout carries them all.

    Example (needs vllm)::

        sampler = VLLMSampler("/tmp/tiny", dtype="float32", enforce_eager=True)
        KinematicGSPO(cfg, sampler=sampler).train()   # sampler.last_synced > 0 after a step
    """

    def __init__(
        self,
        model_path: str | Path,
        *,
        dtype: str = "auto",
        seed: int = 0,
        max_model_len: int | None = None,
        max_images_per_prompt: int = 8,
        sync_weights: bool = True,
        **engine_kwargs: Any,
    ) -> None:
        require_vllm("VLLMSampler")
        self.model_path = str(model_path)
        self.dtype = dtype
        self.seed = int(seed)
        self.max_model_len = max_model_len
        self.max_images_per_prompt = int(max_images_per_prompt)
        self.sync_weights = bool(sync_weights)
        self.engine_kwargs = dict(engine_kwargs)
        self.llm: Any = None
        self.calls = 0
        self.last_synced = 0
        self._versions: dict[str, tuple[int, ...]] = {}
        self._allowed: tuple[tuple[int, ...], list[int]] = ((), [])

    # ------------------------------------------------------------------ engine

    def _engine(self, processor: Any) -> Any:
        if self.llm is not None:
            return self.llm
        # In-process engine core: weight updates and apply_model pass tensors by reference.
        os.environ.setdefault("VLLM_ENABLE_V1_MULTIPROCESSING", "0")
        from vllm import LLM

        kwargs: dict[str, Any] = {
            "model": self.model_path,
            "dtype": self.dtype,
            "seed": self.seed,
            "limit_mm_per_prompt": {"image": self.max_images_per_prompt, "video": 0},
        }
        if self.max_model_len is not None:
            kwargs["max_model_len"] = int(self.max_model_len)
        ip = getattr(processor, "image_processor", None)
        # The engine runs the checkpoint's own processor; give it the policy's pixel budget, so a
        # frame becomes the same number of tokens in vLLM as in the trainer's forward pass.
        mm = {k: int(getattr(ip, k)) for k in ("max_pixels", "min_pixels") if getattr(ip, k, None)}
        if mm:
            kwargs["mm_processor_kwargs"] = mm
        kwargs.update(self.engine_kwargs)
        self.llm = LLM(**kwargs)
        return self.llm

    def sync(self, model: Any) -> int:
        """Copy the weights of ``model`` (LoRA merged) into the engine if any changed since the last
        copy; returns how many tensors were copied (0 when none changed).

        All weights go together, through vLLM's in-place ``reload_weights`` (checkpoint names): on
        the CPU, vLLM repacks a linear layer's weight for its GEMM kernel after loading, so a layer
        can only be reloaded whole, and a fused ``qkv_proj`` needs its q, k and v together.
        """
        llm = self.llm
        with _gathered_for_generation(model) as m:
            weights, changed = [], False
            for name, weight, key in merged_weights(m):
                weights.append((name, weight.detach()))
                if self._versions.get(name) != key:
                    changed = True
                    self._versions[name] = key
            if not changed:
                return 0
            llm.collective_rpc(
                "reload_weights", kwargs={"weights_iterator": weights, "is_checkpoint_format": True}
            )
            # cached prefixes hold keys/values that the old weights computed
            llm.reset_prefix_cache()
        return len(weights)

    # ------------------------------------------------------------------ sampling

    def sampling_params(self, request: RolloutRequest, prompt_index: int) -> Any:
        """vLLM ``SamplingParams`` of prompt ``prompt_index`` of ``request`` (G samples)."""
        from vllm import SamplingParams

        allowed = None
        if request.suppress_token_ids:
            banned = tuple(sorted(set(request.suppress_token_ids)))
            if self._allowed[0] != banned:  # a vocabulary-long list: built once, not per prompt
                vocab = self.llm.llm_engine.model_config.get_vocab_size()
                self._allowed = (banned, [i for i in range(vocab) if i not in set(banned)])
            allowed = self._allowed[1]
        return SamplingParams(
            n=request.num_generations,
            # vLLM's greedy decoding is temperature 0
            temperature=request.temperature if request.do_sample else 0.0,
            top_p=request.top_p if request.do_sample else 1.0,
            top_k=int(request.top_k) if request.top_k and request.do_sample else 0,
            max_tokens=request.max_new_tokens,
            min_tokens=0,
            stop_token_ids=list(request.eos_token_ids) or None,
            allowed_token_ids=allowed,
            repetition_penalty=1.0,
            seed=stable_seed(self.seed, self.calls, prompt_index) % (2**63),
            detokenize=False,
        )

    def __call__(self, model: Any, processor: Any, request: RolloutRequest) -> list[list[int]]:
        llm = self._engine(processor)
        self.last_synced = self.sync(model) if self.sync_weights else 0
        prompts: list[dict[str, Any]] = []
        for text, imgs in zip(request.prompts, request.images, strict=True):
            item: dict[str, Any] = {"prompt": text}
            if imgs:
                item["multi_modal_data"] = {"image": list(imgs)}
            prompts.append(item)
        params = [self.sampling_params(request, p) for p in range(len(prompts))]
        outputs = llm.generate(prompts, params, use_tqdm=False)
        self.calls += 1
        eos = set(request.eos_token_ids)
        completions: list[list[int]] = []
        for out in outputs:  # vLLM returns requests in submission order
            for c in sorted(out.outputs, key=lambda c: c.index):
                ids = [int(t) for t in c.token_ids]
                completions.append(truncate_at_eos(ids, eos, request.pad_token_id) if eos else ids)
        return completions
