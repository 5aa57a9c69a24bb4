"""Bootstrap confidence intervals over questions: the one home of dyn3d's accuracy CIs.

* :func:`bootstrap_ci` -- percentile CI of the mean of one vector (e.g. 0/1 correctness);
* :func:`paired_bootstrap_diff` -- mean of ``a − b`` over aligned questions with a paired CI (the
  same resampled questions on both sides, so the CI reflects the per-question difference, not two
  independent accuracies);
* :func:`replicate_t_interval` -- Student-t CI of a mean over independent replicates (training
  seeds). A CI over questions treats the trained models as fixed; this one asks whether another seed
  would give the same answer, which a few seeds often cannot say.

The bootstrap CIs are :func:`scipy.stats.bootstrap` with ``method="percentile"`` (``paired=True``
for the difference), seeded through numpy's ``default_rng``: the same inputs and seed give the
same interval on every machine. (The percentile method is the one dyn3d reports; scipy's default
BCa would widen or shift small-sample intervals and fails on all-equal vectors, e.g. 100 % accuracy.)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["bootstrap_ci", "paired_bootstrap_diff", "replicate_t_interval"]


def _check(level: float, n_boot: int) -> None:
    if not 0.0 < level < 1.0:
        raise ValueError(f"bootstrap: level must be in (0, 1), got {level!r}")
    if n_boot < 1:
        raise ValueError(f"bootstrap: n_boot must be >= 1, got {n_boot!r}")


def _mean(x: np.ndarray, axis: int = -1) -> np.ndarray:
    return x.mean(axis=axis)


def _mean_diff(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    return (x - y).mean(axis=axis)


def _percentile_bootstrap(samples: tuple[np.ndarray, ...], statistic, *, n_boot: int, seed: int, level: float,
                          paired: bool = False) -> tuple[float, float]:
    from scipy.stats import bootstrap

    if samples[0].size == 1:  # every resample is the one item (scipy asks for two or more)
        value = float(statistic(*(x[None] for x in samples))[0])
        return value, value
    res = bootstrap(samples, statistic, n_resamples=n_boot, confidence_level=level, method="percentile",
                    paired=paired, vectorized=True, rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def bootstrap_ci(
    values: Sequence[float], *, n_boot: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[float, float]:
    """Percentile bootstrap CI of the mean of ``values`` (resampling items with replacement).

    Raises:
        ValueError: no values, or a bad ``level`` / ``n_boot``.

    Example:
        >>> lo, hi = bootstrap_ci([1, 0] * 50)
        >>> 0.39 < lo < 0.5 < hi < 0.61
        True
        >>> bootstrap_ci([1, 1, 1]), bootstrap_ci([0.5])
        ((1.0, 1.0), (0.5, 0.5))
    """
    _check(level, n_boot)
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        raise ValueError("bootstrap_ci: no values")
    return _percentile_bootstrap((x,), _mean, n_boot=n_boot, seed=seed, level=level)


def paired_bootstrap_diff(
    a: Sequence[float],
    b: Sequence[float],
    *,
    n_boot: int = 2000,
    seed: int = 0,
    level: float = 0.95,
) -> tuple[float, float, float]:
    """``(mean(a − b), lo, hi)``: paired bootstrap over aligned items (question i is ``a[i]``, ``b[i]``).

    Raises:
        ValueError: ``a`` and ``b`` differ in length, are empty, or ``level`` / ``n_boot`` are bad.

    Example:
        >>> real = [1] * 40 + [0] * 10
        >>> swapped = [1] * 20 + [0] * 30
        >>> mean, lo, hi = paired_bootstrap_diff(real, swapped)
        >>> round(mean, 2), lo > 0
        (0.4, True)
    """
    _check(level, n_boot)
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    if x.shape != y.shape:
        raise ValueError(f"paired_bootstrap_diff: {x.size} values against {y.size}; align them by question")
    if x.size == 0:
        raise ValueError("paired_bootstrap_diff: no values")
    lo, hi = _percentile_bootstrap((x, y), _mean_diff, n_boot=n_boot, seed=seed, level=level, paired=True)
    return float((x - y).mean()), lo, hi


def replicate_t_interval(values: Sequence[float], *, level: float = 0.95) -> tuple[float, float, float]:
    """``(mean, lo, hi)``: the Student-t interval ``mean ± t(level, n − 1) · sd / √n`` over ``n`` replicates.

    Raises:
        ValueError: fewer than two values, a non-finite value, or ``level`` outside (0, 1).

    Example:
        >>> mean, lo, hi = replicate_t_interval([1.0, 2.0, 3.0])
        >>> mean, round(lo, 3), round(hi, 3)
        (2.0, -0.484, 4.484)
    """
    from scipy.stats import t as student_t

    if not 0.0 < level < 1.0:
        raise ValueError(f"replicate_t_interval: level must be in (0, 1), got {level}")
    x = np.asarray(values, dtype=np.float64)
    if x.size < 2:
        raise ValueError(f"replicate_t_interval: needs at least 2 replicates, got {x.size}")
    if not np.isfinite(x).all():
        raise ValueError("replicate_t_interval: non-finite value")
    m = float(x.mean())
    half = float(student_t.ppf(0.5 + level / 2, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size))
    return m, m - half, m + half
