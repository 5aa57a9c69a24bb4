"""Group advantages and the GSPO / GSPO-token / GRPO clipped policy loss (``rl.md`` §3–§4).

Functional and stateless: log-probabilities in, a scalar loss and detached metrics out.

Shapes: ``B`` responses, ``T`` completion positions; ``mask`` [B, T] marks valid tokens.
"""

from __future__ import annotations

from typing import Literal, Protocol, get_args

import torch
from torch import Tensor

__all__ = [
    "ImportanceSamplingLevel",
    "LossAverage",
    "RewardScale",
    "LEVELS",
    "AVERAGES",
    "REWARD_SCALES",
    "PolicyLoss",
    "group_advantages",
    "k3_kl",
    "masked_mean",
    "gspo_loss",
]

#: Level of the importance ratio: GSPO-token (D2), the paper's sequence level, or GRPO's token level.
ImportanceSamplingLevel = Literal["sequence_token", "sequence", "token"]
#: How the per-token losses are averaged: every response weighs the same, or every token.
LossAverage = Literal["seq", "token"]
#: What divides the centred group rewards: the group's std, the batch's std, or nothing.
RewardScale = Literal["group", "batch", "none"]
LEVELS: tuple[str, ...] = get_args(ImportanceSamplingLevel)
AVERAGES: tuple[str, ...] = get_args(LossAverage)
REWARD_SCALES: tuple[str, ...] = get_args(RewardScale)


def group_advantages(rewards: Tensor, G: int, eps: float = 1e-6, *, scale: str = "group") -> Tensor:
    """Group-normalised advantages A_i = (R_i − mean_group) / (std_group + eps).

    ``std`` is unbiased (Bessel, G − 1). Responses are grouped consecutively (prompt-major: the G
    responses of prompt p are rows p·G … p·G + G − 1). A group with identical rewards gets A = 0.

    Args:
        rewards: [P*G] rewards (gathered over all processes first: a group may span ranks).
        G: group size (≥ 2).
        eps: added to the standard deviation (1e-6 as the authors; TRL uses 1e-4).
        scale: ``"group"`` (default) divides by the group std, ``"batch"`` by the std of the whole
            batch, ``"none"`` only centres.

    Returns:
        [P*G] advantages, same dtype as ``rewards``.

    Example:
        >>> import torch
        >>> from dyn3d.rl import group_advantages
        >>> group_advantages(torch.tensor([1.0, 0.0, 0.0, 1.0, 0.5, 0.5]), G=2).round(decimals=4)
        tensor([ 0.7071, -0.7071, -0.7071,  0.7071,  0.0000,  0.0000])
    """
    if rewards.ndim != 1:
        raise ValueError(
            f"group_advantages: rewards must be [P*G], got shape {tuple(rewards.shape)}"
        )
    if G < 2:
        raise ValueError(f"group_advantages: G must be >= 2 (unbiased std), got {G}")
    if rewards.numel() % G != 0:
        raise ValueError(f"group_advantages: {rewards.numel()} rewards are not a multiple of G={G}")
    if scale not in REWARD_SCALES:
        raise ValueError(
            f"group_advantages: scale must be 'group', 'batch' or 'none', got {scale!r}"
        )
    r = rewards.reshape(-1, G)
    centred = r - r.mean(dim=1, keepdim=True)
    if scale == "group":
        centred = centred / (r.std(dim=1, unbiased=True, keepdim=True) + eps)
    elif scale == "batch":
        centred = centred / (rewards.std(unbiased=True) + eps)
    return centred.reshape(-1)


def k3_kl(
    logps: Tensor, ref_logps: Tensor, *, log_ratio_clamp: float = 20.0, kl_clamp: float = 10.0
) -> Tensor:
    """Per-token k3 estimator of KL(π_θ ‖ π_ref): exp(r) − r − 1 with r = log π_ref − log π_θ.

    ``r`` is clamped to ±``log_ratio_clamp`` before ``exp``, the result to ±``kl_clamp``. k3 ≥ 0 and
    is 0 (with zero gradient) where π_θ = π_ref.

    Example:
        >>> import torch
        >>> from dyn3d.rl import k3_kl
        >>> k3_kl(torch.tensor([-1.0, -2.0]), torch.tensor([-1.0, -1.0]))
        tensor([0.0000, 0.7183])
    """
    r = (ref_logps - logps).clamp(-log_ratio_clamp, log_ratio_clamp)
    return (torch.exp(r) - r - 1.0).clamp(-kl_clamp, kl_clamp)


def masked_mean(x: Tensor, mask: Tensor, dim: int | None = None) -> Tensor:
    """Mean of ``x`` over ``mask`` (all elements or along ``dim``); empty rows give 0."""
    m = mask.to(x.dtype)
    if dim is None:
        return (x * m).sum() / m.sum().clamp_min(1.0)
    return (x * m).sum(dim) / m.sum(dim).clamp_min(1.0)


class PolicyLoss(Protocol):
    """What :class:`~dyn3d.rl.trainer.KinematicGSPO` accepts as ``loss=``: :func:`gspo_loss`'s signature.

    The trainer calls it once per micro-batch with the keyword arguments below and backpropagates
    the returned scalar. ``metrics`` (any names; 0-d tensors or floats) are averaged over the
    micro-batches and processes and logged under their names.
    """

    def __call__(
        self,
        logps: Tensor,
        old_logps: Tensor | None,
        advantages: Tensor,
        mask: Tensor,
        *,
        ref_logps: Tensor | None = None,
        level: str = "sequence_token",
        average: str = "seq",
        eps_low: float = 3e-4,
        eps_high: float = 4e-4,
        beta: float = 0.01,
        dual_clip: float | None = None,
        entropy: Tensor | None = None,
        log_ratio_clamp: float = 20.0,
        kl_clamp: float = 10.0,
        num_sequences: int | float | None = None,
        num_tokens: int | float | None = None,
    ) -> tuple[Tensor, dict[str, Tensor]]: ...


def gspo_loss(
    logps: Tensor,
    old_logps: Tensor | None,
    advantages: Tensor,
    mask: Tensor,
    *,
    ref_logps: Tensor | None = None,
    level: str = "sequence_token",
    average: str = "seq",
    eps_low: float = 3e-4,
    eps_high: float = 4e-4,
    beta: float = 0.01,
    dual_clip: float | None = None,
    entropy: Tensor | None = None,
    log_ratio_clamp: float = 20.0,
    kl_clamp: float = 10.0,
    num_sequences: int | float | None = None,
    num_tokens: int | float | None = None,
) -> tuple[Tensor, dict[str, Tensor]]:
    """Clipped GSPO / GSPO-token / GRPO surrogate with an optional per-token k3 KL (``rl.md`` §4).

    Levels of the importance ratio (δ = log π_θ − log π_old per token, s_i = masked mean of δ):

    * ``"sequence_token"`` (default, D2): λ_{i,t} = sg[s_i] + log π_θ − sg[log π_θ];
    * ``"sequence"`` (the paper's equation): one λ_i = s_i per response;
    * ``"token"`` (GRPO): λ_{i,t} = δ_{i,t}.

    ratio = exp(clamp(λ, ±log_ratio_clamp)); pg = max(−A·ratio, −A·clip(ratio, 1 − eps_low,
    1 + eps_high)); with ``dual_clip`` C, pg = min(pg, −A·C) where A < 0. The loss adds β·k3 per token
    and averages with ``"seq"`` (every response weighs the same) or ``"token"`` (every token).

    Micro-batching: pass the global ``num_sequences`` (``"seq"``) or ``num_tokens`` (``"token"``) of
    the whole mini-batch (all micro-batches, all processes) to get a partial sum whose gradients add
    up exactly; by default they are this call's own counts.

    Args:
        logps: [B, T] log π_θ of the sampled tokens (with gradient).
        old_logps: [B, T] log π_old, or ``None`` for on-policy (= ``logps.detach()``: ratio 1).
        advantages: [B] (or [B, T] for token-level advantages; not with level ``"sequence"``).
        mask: [B, T] bool or 0/1 valid-token mask.
        ref_logps: [B, T] log π_ref; required when ``beta`` ≠ 0, ignored when ``beta`` = 0.
        level, average, eps_low, eps_high, beta, dual_clip: see above (paper defaults).
        entropy: optional [B, T] per-token entropy, only reported in the metrics.

    Returns:
        ``(loss, metrics)``; metrics (detached 0-d tensors): ``pg_loss``, ``kl``, ``ratio_mean``,
        ``ratio_min``, ``ratio_max``, ``clip_ratio/low_mean``, ``clip_ratio/high_mean``,
        ``clip_ratio/region_mean`` (fractions of sequences; of tokens for level ``"token"``),
        ``entropy`` when given.

    Example:
        >>> import torch
        >>> from dyn3d.rl import gspo_loss
        >>> logps = torch.tensor([[-1.0, -2.0], [-0.5, -0.1]], requires_grad=True)
        >>> mask = torch.tensor([[1, 1], [1, 0]])
        >>> loss, m = gspo_loss(logps, None, torch.tensor([1.0, -1.0]), mask, beta=0.0)
        >>> loss.item(), m["ratio_mean"].item()
        (0.0, 1.0)
    """
    if level not in LEVELS:
        raise ValueError(f"gspo_loss: level must be one of {LEVELS}, got {level!r}")
    if average not in AVERAGES:
        raise ValueError(f"gspo_loss: average must be one of {AVERAGES}, got {average!r}")
    if logps.ndim != 2:
        raise ValueError(f"gspo_loss: logps must be [B, T], got shape {tuple(logps.shape)}")
    if mask.shape != logps.shape:
        raise ValueError(
            f"gspo_loss: mask shape {tuple(mask.shape)} != logps shape {tuple(logps.shape)}"
        )
    if old_logps is not None and old_logps.shape != logps.shape:
        raise ValueError(
            f"gspo_loss: old_logps shape {tuple(old_logps.shape)} != logps shape {tuple(logps.shape)}"
        )
    if not (0.0 <= eps_low < 1.0 and eps_high >= 0.0):
        raise ValueError(
            f"gspo_loss: need 0 <= eps_low < 1 and eps_high >= 0, got {eps_low}, {eps_high}"
        )
    if dual_clip is not None and dual_clip <= 1.0:
        raise ValueError(f"gspo_loss: dual_clip must be > 1, got {dual_clip}")
    b, t = logps.shape
    if advantages.shape == (b,):
        adv_tok = advantages[:, None].expand(b, t)
    elif advantages.shape == (b, t):
        if level == "sequence":
            raise ValueError("gspo_loss: level 'sequence' needs one advantage per response [B]")
        adv_tok = advantages
    else:
        raise ValueError(
            f"gspo_loss: advantages must be [{b}] or [{b}, {t}], got {tuple(advantages.shape)}"
        )
    adv_tok = adv_tok.to(logps.dtype)
    m = mask.to(logps.dtype)
    lengths = m.sum(-1)
    safe_len = lengths.clamp_min(1.0)
    old = logps.detach() if old_logps is None else old_logps.to(logps.dtype)
    delta = (logps - old) * m

    lo, hi = 1.0 - eps_low, 1.0 + eps_high
    if level == "sequence":
        lam = delta.sum(-1) / safe_len  # [B], gradient through the mean
        adv = advantages.to(logps.dtype)
    elif level == "sequence_token":
        s = (delta.sum(-1) / safe_len).detach()
        lam = s[:, None] + logps - logps.detach()
        adv = adv_tok
    else:
        lam = delta
        adv = adv_tok
    ratio = torch.exp(lam.clamp(-log_ratio_clamp, log_ratio_clamp))
    clipped = ratio.clamp(lo, hi)
    pg = torch.maximum(-adv * ratio, -adv * clipped)
    if dual_clip is not None:
        pg = torch.where(adv < 0, torch.minimum(pg, -adv * dual_clip), pg)

    use_kl = beta != 0.0
    if use_kl and ref_logps is None:
        raise ValueError("gspo_loss: ref_logps is required when beta != 0")
    # with beta = 0 a given reference is only watched: the "kl" metric, never the loss or its gradient
    watch_kl = ref_logps is not None
    if watch_kl:
        if ref_logps.shape != logps.shape:
            raise ValueError(
                f"gspo_loss: ref_logps shape {tuple(ref_logps.shape)} != logps shape {tuple(logps.shape)}"
            )
        kl = k3_kl(
            logps if use_kl else logps.detach(), ref_logps.to(logps.dtype),
            log_ratio_clamp=log_ratio_clamp, kl_clamp=kl_clamp,
        )
    else:
        kl = torch.zeros_like(logps)

    if average == "seq":
        n_seq = float(b if num_sequences is None else num_sequences)
        if level == "sequence":
            per_seq_pg = pg
        else:
            per_seq_pg = (pg * m).sum(-1) / safe_len
        per_seq_kl = (kl * m).sum(-1) / safe_len
        pg_loss = per_seq_pg.sum() / n_seq
        kl_loss = per_seq_kl.sum() / n_seq
    else:
        n_tok = float(m.sum().item() if num_tokens is None else num_tokens)
        n_tok = max(n_tok, 1.0)
        if level == "sequence":
            pg_sum = (pg * lengths).sum()
        else:
            pg_sum = (pg * m).sum()
        pg_loss = pg_sum / n_tok
        kl_loss = (kl * m).sum() / n_tok
    loss = pg_loss + beta * kl_loss if use_kl else pg_loss

    with torch.no_grad():
        valid = lengths > 0
        if level == "token":
            r_d, a_d, w = ratio.detach(), adv.detach(), m.bool()
        else:
            # one ratio per response (every token of sequence_token has the same value)
            r_seq = lam.detach() if level == "sequence" else lam.detach()[:, 0]
            r_d = torch.exp(r_seq.clamp(-log_ratio_clamp, log_ratio_clamp))
            a_d = (
                advantages.detach().to(logps.dtype)
                if advantages.ndim == 1
                else masked_mean(adv.detach(), m, -1)
            )
            w = valid
        low = (r_d < lo) & (a_d < 0) & w
        high = (r_d > hi) & (a_d > 0) & w
        denom = max(float(w.sum()), 1.0)
        rv = r_d[w] if bool(w.any()) else torch.ones(1, dtype=logps.dtype, device=logps.device)
        metrics: dict[str, Tensor] = {
            "pg_loss": pg_loss.detach(),
            "kl": masked_mean((kl * m).sum(-1) / safe_len, valid.to(logps.dtype))
            if watch_kl
            else torch.zeros((), dtype=logps.dtype),
            "ratio_mean": rv.mean(),
            "ratio_min": rv.min(),
            "ratio_max": rv.max(),
            "clip_ratio/low_mean": low.sum().to(logps.dtype) / denom,
            "clip_ratio/high_mean": high.sum().to(logps.dtype) / denom,
            "clip_ratio/region_mean": (low | high).sum().to(logps.dtype) / denom,
        }
        if entropy is not None:
            metrics["entropy"] = masked_mean(entropy.detach().to(logps.dtype), m)
    return loss, metrics
