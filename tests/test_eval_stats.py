"""Bootstrap CIs (dyn3d.eval.intervals) and the vision-ablation table (dyn3d.eval.report.vision_ablation)."""

import json
import math

import numpy as np
import pytest

from dyn3d.eval.intervals import bootstrap_ci, paired_bootstrap_diff
from dyn3d.eval.report import vision_ablation, vision_ablation_markdown, write_vision_ablation


def test_bootstrap_ci_matches_the_normal_approximation():
    rng = np.random.default_rng(1)
    x = (rng.random(400) < 0.3).astype(float)
    lo, hi = bootstrap_ci(x, n_boot=4000, seed=3)
    p, se = x.mean(), math.sqrt(x.mean() * (1 - x.mean()) / x.size)
    # independent oracle: the Wald interval p ± 1.96 se (close for n = 400)
    assert lo == pytest.approx(p - 1.96 * se, abs=0.01) and hi == pytest.approx(p + 1.96 * se, abs=0.01)
    assert bootstrap_ci(x, seed=3) == bootstrap_ci(x, seed=3)  # seeded
    assert bootstrap_ci(x, seed=3) != bootstrap_ci(x, seed=4)


def test_paired_diff_is_paired():
    rng = np.random.default_rng(0)
    a = (rng.random(300) < 0.6).astype(int)
    b = a.copy()
    b[:30] = 0  # b = a with at most 30 right answers removed: a strongly correlated pair
    mean, lo, hi = paired_bootstrap_diff(a, b, seed=1)
    assert mean == pytest.approx((a - b).mean())
    # paired: the CI follows sd(a − b)/√n, far narrower than two independent accuracies would give
    d = a - b
    half = 1.96 * d.std() / math.sqrt(d.size)
    assert hi - lo == pytest.approx(2 * half, rel=0.2)
    unpaired_half = 1.96 * math.sqrt(a.var() / a.size + b.var() / b.size)
    assert hi - lo < unpaired_half
    assert lo > 0


def test_bad_bootstrap_inputs():
    with pytest.raises(ValueError, match="no values"):
        bootstrap_ci([])
    with pytest.raises(ValueError, match="align them by question"):
        paired_bootstrap_diff([1, 0], [1])
    with pytest.raises(ValueError, match="level"):
        bootstrap_ci([1], level=95)


def _rows(correct, dims):
    return [{"id": f"q{i}", "dimension": d, "is_correct": bool(c), "model": "m", "predicted_answer": "A"}
            for i, (c, d) in enumerate(zip(correct, dims))]


def test_vision_ablation_table(tmp_path):
    dims = ["kinematic"] * 40 + ["spatial"] * 20
    real = _rows([1] * 30 + [0] * 10 + [1] * 10 + [0] * 10, dims)
    swapped = _rows([1] * 10 + [0] * 30 + [1] * 10 + [0] * 10, dims)
    blank = _rows([0] * 60, dims)[:50]  # only 50 questions answered: pairs use the common ids
    folder = tmp_path / "swapped"
    folder.mkdir()
    (folder / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in swapped))
    t = vision_ablation({"real": real, "swapped": folder, "blank": blank}, n_boot=500)
    by = {(c["contrast"], c["dimension"]): c for c in t["contrasts"]}
    k = by[("real − swapped", "kinematic")]
    assert (k["n"], k["diff"]) == (40, pytest.approx(0.5)) and k["lo"] > 0
    s = by[("real − swapped", "spatial")]
    assert s["diff"] == 0 and s["lo"] == s["hi"] == 0  # identical answers: no gap, no spread
    assert by[("real − blank", "overall")]["n"] == 50
    assert not any(c["mode"] == "shuffled" for c in t["contrasts"])  # not run: left out
    assert t["accuracy"]["real"]["kinematic"] == {"accuracy": 0.75, "n": 40}
    md = vision_ablation_markdown(t)
    assert "| real − swapped | reads the motion | +50.0 [" in md and "(n=40)" in md
    paths = write_vision_ablation(t, tmp_path)
    assert [p.name for p in paths] == ["vision_ablation.json", "vision_ablation.md"]
    with pytest.raises(ValueError, match="frames mode 'real'"):
        vision_ablation({"swapped": swapped})
    with pytest.raises(ValueError, match="does not exist"):
        vision_ablation({"real": tmp_path / "nowhere"})


def test_replicate_t_interval_by_hand():
    from dyn3d.eval.intervals import replicate_t_interval

    # six seeds' differences; t(0.975, 5) = 2.570582 from a printed table, sd by hand
    d = [63.9, 34.7, 13.9, 27.8, 63.9, -26.4]
    m = sum(d) / 6
    sd = (sum((x - m) ** 2 for x in d) / 5) ** 0.5
    mean, lo, hi = replicate_t_interval(d)
    assert abs(mean - m) < 1e-12
    assert abs((hi - lo) / 2 - 2.570582 * sd / 6 ** 0.5) < 1e-4
    assert lo < 0 < hi
    for bad, msg in (([1.0], "at least 2"), ([1.0, float("nan")], "non-finite")):
        with pytest.raises(ValueError, match=msg):
            replicate_t_interval(bad)
    with pytest.raises(ValueError, match="level"):
        replicate_t_interval([1.0, 2.0], level=1.0)


def test_bootstrap_is_scipys_percentile_bootstrap_with_the_old_numbers():
    """scipy.stats.bootstrap (percentile, seeded default_rng) reproduces the resampling dyn3d wrote by
    hand before: the same index draws and the same linear-interpolated quantiles."""
    rng = np.random.default_rng(7)
    a = (rng.random(250) < 0.55).astype(float)
    b = (rng.random(250) < 0.45).astype(float)
    for seed in (0, 5):
        idx = np.random.default_rng(seed).integers(0, a.size, size=(2000, a.size))
        want = np.quantile(a[idx].mean(axis=1), [0.025, 0.975])
        assert bootstrap_ci(a, seed=seed) == pytest.approx(tuple(want), abs=1e-12)
        want_d = np.quantile((a - b)[idx].mean(axis=1), [0.025, 0.975])
        mean, lo, hi = paired_bootstrap_diff(a, b, seed=seed)
        assert (lo, hi) == pytest.approx(tuple(want_d), abs=1e-12) and mean == pytest.approx((a - b).mean())
    # degenerate vectors keep a defined interval: one question, or every answer right
    assert bootstrap_ci([1.0]) == (1.0, 1.0) and bootstrap_ci([1, 1, 1, 1]) == (1.0, 1.0)
    assert paired_bootstrap_diff([1], [0]) == (1.0, 1.0, 1.0)
