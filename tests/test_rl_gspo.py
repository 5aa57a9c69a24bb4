"""GSPO loss and group advantages (rl.md §3–§4), with TRL 1.20 as an optional oracle."""

from __future__ import annotations

import math
from collections import defaultdict
from types import SimpleNamespace

import pytest
import torch

from dyn3d.rl import group_advantages, gspo_loss, k3_kl


def _batch(b=6, t=9, dtype=torch.float32, seed=0, spread=1e-3):
    g = torch.Generator().manual_seed(seed)
    logps = (-torch.rand(b, t, generator=g, dtype=torch.float64) * 3).to(dtype)
    old = logps + spread * torch.randn(b, t, generator=g, dtype=torch.float64).to(dtype)
    ref = logps + 0.1 * torch.randn(b, t, generator=g, dtype=torch.float64).to(dtype)
    lengths = torch.randint(1, t + 1, (b,), generator=g)
    mask = torch.arange(t)[None, :] < lengths[:, None]
    adv = torch.randn(b, generator=g, dtype=torch.float64).to(dtype)
    return logps, old, ref, mask, adv


def _grad(level, average, logps, old, ref, mask, adv, **kw):
    x = logps.clone().requires_grad_(True)
    loss, metrics = gspo_loss(x, old, adv, mask, ref_logps=ref, level=level, average=average, **kw)
    loss.backward()
    return loss.detach(), x.grad, metrics


@pytest.mark.parametrize("dtype,tol", [(torch.float32, 1e-6), (torch.float64, 1e-12)])
@pytest.mark.parametrize("spread", [1e-4, 1e-3, 0.05])
def test_sequence_token_equals_sequence_under_seq_average(dtype, tol, spread):
    logps, old, ref, mask, adv = _batch(dtype=dtype, spread=spread)
    la, ga, ma = _grad("sequence_token", "seq", logps, old, ref, mask, adv)
    lb, gb, mb = _grad("sequence", "seq", logps, old, ref, mask, adv)
    assert (ga - gb).abs().max().item() <= tol
    assert abs(la.item() - lb.item()) <= 10 * tol
    assert ma["clip_ratio/region_mean"] == mb["clip_ratio/region_mean"]
    assert (ga[~mask] == 0).all()


def test_token_average_differs_from_gspo():
    logps, old, ref, mask, adv = _batch(dtype=torch.float64, spread=1e-4)
    _, g_seq, _ = _grad("sequence", "seq", logps, old, ref, mask, adv, beta=0.0)
    _, g_tok, _ = _grad("sequence_token", "token", logps, old, ref, mask, adv, beta=0.0)
    assert (g_seq - g_tok).abs().max().item() > 1e-3
    # token level (GRPO) is a different estimator again
    _, g_grpo, _ = _grad("token", "seq", logps, old, ref, mask, adv, beta=0.0)
    assert (g_seq - g_grpo).abs().max().item() > 1e-6


def test_clipping_masks_exactly_the_sequences_outside_the_range():
    t = 4
    logps = torch.full((6, t), -1.0, dtype=torch.float64)
    # sequence log-ratio s_i; eps_low 3e-4, eps_high 4e-4
    s = torch.tensor([1e-3, 1e-3, -1e-3, -1e-3, 1e-4, -1e-4], dtype=torch.float64)
    adv = torch.tensor([1.0, -1.0, 1.0, -1.0, 1.0, -1.0], dtype=torch.float64)
    old = logps - s[:, None]
    mask = torch.ones(6, t, dtype=torch.bool)
    for level in ("sequence", "sequence_token"):
        _, g, m = _grad(level, "seq", logps, old, None, mask, adv, beta=0.0)
        zero = (g == 0).all(dim=1).tolist()
        # clipped: ratio > 1+eps_high with A > 0 (row 0), ratio < 1-eps_low with A < 0 (row 3)
        assert zero == [True, False, False, True, False, False], level
        assert m["clip_ratio/high_mean"].item() == pytest.approx(1 / 6)
        assert m["clip_ratio/low_mean"].item() == pytest.approx(1 / 6)
        assert m["clip_ratio/region_mean"].item() == pytest.approx(2 / 6)
    # token level clips per token
    old_tok = logps.clone()
    old_tok[0, :2] -= 1e-3  # two tokens of row 0 above 1+eps_high, A > 0
    _, g, m = _grad("token", "seq", logps, old_tok, None, mask, adv, beta=0.0)
    assert (g[0, :2] == 0).all() and (g[0, 2:] != 0).all()
    assert m["clip_ratio/high_mean"].item() == pytest.approx(2 / 24)


def test_dual_clip_caps_negative_advantages():
    logps = torch.full((2, 3), -1.0, dtype=torch.float64)
    old = logps - 2.0  # ratio e^2 ≈ 7.4
    adv = torch.tensor([-1.0, 1.0], dtype=torch.float64)
    mask = torch.ones(2, 3, dtype=torch.bool)
    loss_off, g_off, _ = _grad("sequence", "seq", logps, old, None, mask, adv, beta=0.0)
    loss_on, g_on, _ = _grad(
        "sequence", "seq", logps, old, None, mask, adv, beta=0.0, dual_clip=3.0
    )
    assert (g_off[0] != 0).all() and (g_on[0] == 0).all()
    # row 0: off = -A*ratio = e^2, on = -A*C = 3; row 1 is clipped at 1+eps_high: -(1.0004)
    assert loss_off.item() == pytest.approx((math.exp(2) - 1.0004) / 2)
    assert loss_on.item() == pytest.approx((3.0 - 1.0004) / 2)
    with pytest.raises(ValueError, match="dual_clip"):
        gspo_loss(logps, old, adv, mask, beta=0.0, dual_clip=0.5)


def test_beta_zero_removes_reference():
    logps, old, _, mask, adv = _batch(dtype=torch.float64)
    l0, g0, m0 = _grad("sequence_token", "seq", logps, old, None, mask, adv, beta=0.0)
    nan_ref = torch.full_like(logps, float("nan"))
    l1, g1, _ = _grad("sequence_token", "seq", logps, old, nan_ref, mask, adv, beta=0.0)
    assert torch.equal(g0, g1) and l0 == l1 and m0["kl"].item() == 0.0
    with pytest.raises(ValueError, match="ref_logps is required"):
        gspo_loss(logps, old, adv, mask, beta=0.01)


def test_kl_term_k3():
    logps, old, ref, mask, adv = _batch(dtype=torch.float64)
    k = k3_kl(logps, ref)
    assert (k >= 0).all()
    x = logps.clone().requires_grad_(True)
    same = k3_kl(x, logps.clone())
    same.sum().backward()
    assert (same == 0).all() and (x.grad == 0).all()
    l_kl, _, m = _grad("sequence_token", "seq", logps, old, ref, mask, adv, beta=0.5)
    l_no, _, _ = _grad("sequence_token", "seq", logps, old, ref, mask, adv, beta=0.0)
    per_seq = (k * mask).sum(-1) / mask.sum(-1)
    assert l_kl.item() == pytest.approx(l_no.item() + 0.5 * per_seq.mean().item(), abs=1e-12)
    assert m["kl"].item() == pytest.approx(per_seq.mean().item())
    # clamps: r clamped to ±20 before exp, k3 to ±10
    assert k3_kl(torch.tensor([-100.0]), torch.tensor([0.0])).item() == 10.0


@pytest.mark.parametrize("average", ["seq", "token"])
@pytest.mark.parametrize("level", ["sequence_token", "sequence", "token"])
def test_micro_batch_invariance(level, average):
    logps, old, ref, mask, adv = _batch(b=8, dtype=torch.float64)
    _, g_full, _ = _grad(level, average, logps, old, ref, mask, adv)
    x = logps.clone().requires_grad_(True)
    n_tok = int(mask.sum())
    for i in range(8):
        sl = slice(i, i + 1)
        loss, _ = gspo_loss(x[sl], old[sl], adv[sl], mask[sl], ref_logps=ref[sl], level=level,
                            average=average, num_sequences=8, num_tokens=n_tok)  # fmt: skip
        loss.backward()
    assert (x.grad - g_full).abs().max().item() < 1e-12


def test_on_policy_ratio_is_exactly_one():
    logps, _, ref, mask, adv = _batch(dtype=torch.float32)
    for level in ("sequence_token", "sequence", "token"):
        _, g, m = _grad(level, "seq", logps, None, ref, mask, adv)
        assert m["ratio_mean"].item() == 1.0 and m["ratio_min"].item() == 1.0
        assert m["clip_ratio/region_mean"].item() == 0.0
        # gradient = -(1/B) sum_i A_i (1/|y_i|) grad log pi + beta grad KL
    _, g_pg, _ = _grad("sequence_token", "seq", logps, None, ref, mask, adv, beta=0.0)
    want = -(adv[:, None] / mask.sum(-1, keepdim=True)) * mask / logps.shape[0]
    torch.testing.assert_close(g_pg, want.to(g_pg.dtype))


def test_loss_shape_errors():
    logps, old, ref, mask, adv = _batch()
    with pytest.raises(ValueError, match="level"):
        gspo_loss(logps, old, adv, mask, level="seq")
    with pytest.raises(ValueError, match="average"):
        gspo_loss(logps, old, adv, mask, average="mean")
    with pytest.raises(ValueError, match="mask shape"):
        gspo_loss(logps, old, adv, mask[:, :2])
    with pytest.raises(ValueError, match="advantages"):
        gspo_loss(logps, old, adv[:2], mask, beta=0.0)
    with pytest.raises(ValueError, match="one advantage per response"):
        gspo_loss(logps, old, adv[:, None].expand_as(logps), mask, level="sequence", beta=0.0)


def test_entropy_metric():
    logps, old, ref, mask, adv = _batch()
    ent = torch.rand_like(logps)
    _, m = gspo_loss(logps, old, adv, mask, ref_logps=ref, entropy=ent)
    assert m["entropy"].item() == pytest.approx(((ent * mask).sum() / mask.sum()).item(), rel=1e-6)


# ----------------------------------------------------------------------------- advantages


def test_group_advantages_unbiased_std_and_constant_groups():
    r = torch.tensor([1.0, 2.0, 3.0, 4.0, 0.5, 0.5, 0.5, 0.5], dtype=torch.float64)
    a = group_advantages(r, G=4, eps=1e-6)
    std = math.sqrt(((1.5**2) * 2 + (0.5**2) * 2) / 3)  # Bessel: divide by G - 1
    want = [(-1.5) / (std + 1e-6), (-0.5) / (std + 1e-6), 0.5 / (std + 1e-6), 1.5 / (std + 1e-6)]
    assert a[:4].tolist() == pytest.approx(want, rel=1e-12)
    assert a[4:].tolist() == [0.0, 0.0, 0.0, 0.0]
    assert group_advantages(r, 4, scale="none")[:4].tolist() == [-1.5, -0.5, 0.5, 1.5]
    b = group_advantages(r, 4, eps=0.0, scale="batch")
    assert b[0].item() == pytest.approx((1.0 - 2.5) / r.std().item())
    # eps matters for tiny spreads
    tiny = torch.tensor([0.0, 1e-6], dtype=torch.float64)
    assert group_advantages(tiny, 2, eps=1e-6)[1].item() == pytest.approx(
        5e-7 / (math.sqrt(2) * 5e-7 + 1e-6), rel=1e-9
    )
    with pytest.raises(ValueError, match="multiple of G"):
        group_advantages(r[:7], 4)
    with pytest.raises(ValueError, match="G must be >= 2"):
        group_advantages(r, 1)


# ----------------------------------------------------------------------------- TRL oracle


def _trl_loss(logps, old, ref, mask, adv, beta, eps_low, eps_high, level="sequence"):
    pytest.importorskip("trl", reason="optional oracle: pip install 'trl==1.20.*'")
    import trl
    from trl.trainer.grpo_trainer import GRPOTrainer

    if not trl.__version__.startswith("1.20"):
        pytest.skip(f"oracle pinned to trl 1.20, found {trl.__version__}")
    x = logps.clone().requires_grad_(True)
    identity = SimpleNamespace(
        gather=lambda t: t, reduce=lambda t, reduction="sum": t, gather_for_metrics=lambda t: t,
        num_processes=1, sync_gradients=True,
    )  # fmt: skip
    fake = SimpleNamespace(
        _get_per_token_logps_and_entropies=lambda *a, **k: (x, torch.zeros_like(x), None),
        aux_loss_enabled=False, top_entropy_quantile=1.0, use_vllm=False,
        off_policy_mask_threshold=None, importance_sampling_level=level, beta=beta,
        args=SimpleNamespace(use_bias_correction_kl=False, delta=None), loss_type="grpo",
        epsilon_low=eps_low, epsilon_high=eps_high, model=SimpleNamespace(training=True),
        current_gradient_accumulation_steps=1, _entropy_bonus_enabled=False,
        _metrics=defaultdict(lambda: defaultdict(list)), accelerator=identity,
    )  # fmt: skip
    b, t = logps.shape
    inputs = {
        "prompt_ids": torch.zeros(b, 1, dtype=torch.long), "prompt_mask": torch.ones(b, 1),
        "completion_ids": torch.zeros(b, t, dtype=torch.long), "completion_mask": mask.to(logps.dtype),
        "advantages": adv, "old_per_token_logps": old, "ref_per_token_logps": ref,
    }  # fmt: skip
    loss = GRPOTrainer._compute_loss(fake, None, inputs)
    loss.backward()
    return loss.detach(), x.grad, fake._metrics["train"]


@pytest.mark.parametrize("beta", [0.0, 0.04])
@pytest.mark.parametrize("spread", [1e-4, 5e-3])
def test_trl_oracle_sequence_level(beta, spread):
    logps, old, ref, mask, adv = _batch(b=8, t=7, dtype=torch.float64, spread=spread)
    l_trl, g_trl, m_trl = _trl_loss(logps, old, ref, mask, adv, beta, 3e-4, 4e-4)
    l_ours, g_ours, m_ours = _grad("sequence", "seq", logps, old, ref, mask, adv, beta=beta)
    assert l_ours.item() == pytest.approx(l_trl.item(), abs=1e-12)
    assert (g_ours - g_trl).abs().max().item() < 1e-12
    for k in ("clip_ratio/low_mean", "clip_ratio/high_mean", "clip_ratio/region_mean"):
        assert m_ours[k].item() == pytest.approx(m_trl[k][0], abs=1e-12)
    # GSPO-token has no TRL oracle; it matches through the sequence level (rl.md §7.1)
    _, g_st, _ = _grad("sequence_token", "seq", logps, old, ref, mask, adv, beta=beta)
    assert (g_st - g_trl).abs().max().item() < 1e-12


@pytest.mark.parametrize("beta", [0.0, 0.04])
def test_trl_oracle_token_level(beta):
    """GRPO (token ratios) with per-sequence averaging equals TRL's loss_type="grpo"."""
    logps, old, ref, mask, adv = _batch(b=8, t=7, dtype=torch.float64, spread=5e-3)
    l_trl, g_trl, m_trl = _trl_loss(logps, old, ref, mask, adv, beta, 3e-4, 4e-4, level="token")
    l_ours, g_ours, m_ours = _grad("token", "seq", logps, old, ref, mask, adv, beta=beta)
    assert l_ours.item() == pytest.approx(l_trl.item(), abs=1e-12)
    assert (g_ours - g_trl).abs().max().item() < 1e-12
    assert m_ours["clip_ratio/region_mean"].item() == pytest.approx(
        m_trl["clip_ratio/region_mean"][0], abs=1e-12
    )
