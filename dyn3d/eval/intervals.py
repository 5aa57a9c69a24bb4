"""Bootstrap confidence intervals over questions: the one home of dyn3d's accuracy CIs.

* :func:`bootstrap_ci` -- percentile CI of the mean of one vector (e.g. 0/1 correctness);
* :func:`paired_bootstrap_diff` -- mean of ``a − b`` over aligned questions with a paired CI (the
  same resampled questions on both sides, so the CI reflects the per-question difference, not two
  independent accuracies);
* :func:`replicate_t_interval` -- Student-t CI of a mean over independent replicates (training
  seeds). A CI over questions treats the trained models as fixed; this one asks whether another seed
  would give the same answer, which a few seeds often cannot say.

Both are seeded and deterministic: the same inputs and seed give the same interval on every
machine (numpy's ``default_rng``).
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


def _percentiles(boot: np.ndarray, level: float) -> tuple[float, float]:
    lo, hi = np.quantile(boot, [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(lo), float(hi)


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
        >>> bootstrap_ci([1, 1, 1])
        (1.0, 1.0)
    """
    _check(level, n_boot)
    x = np.asarray(values, dtype=np.float64)
    if x.size == 0:
        raise ValueError("bootstrap_ci: no values")
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, size=(n_boot, x.size))
    return _percentiles(x[idx].mean(axis=1), level)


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
    d = x - y
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, d.size, size=(n_boot, d.size))
    lo, hi = _percentiles(d[idx].mean(axis=1), level)
    return float(d.mean()), lo, hi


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
