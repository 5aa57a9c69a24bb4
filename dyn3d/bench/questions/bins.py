"""Range partitions of the continuous kinematic quantities (benchmark.md §5 note 3, rl.md §2.3).

The binned question types (B1, B3, B4, B5, B6, B19) reuse the Kinematic-GSPO reward's bins so that a
question's answer and the reward's field score agree on what "the same range" means. Each quantity is
split into exactly four half-open ranges by three thresholds; a value equal to a threshold belongs to
the higher range (the reward's strict ``<`` rule), and the bin index is the number of thresholds
``t`` with ``|value| >= t``.

The thresholds are those of :data:`dyn3d.rl.rewards.KINEMATIC_BINS` (rl.md §2.3). They are not
imported from there, because that module imports torch and the question generators must stay a
light, numpy-only import (``import dyn3d.bench`` loads them); ``tests/test_questions_types.py``
asserts that both tables are equal, so they cannot drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "BINS",
    "QuantityBins",
    "bin_index",
]

# rl.md §2.3, equal to dyn3d.rl.rewards.KINEMATIC_BINS (checked by the tests)
_THRESHOLDS: dict[str, tuple[float, float, float]] = {
    "total_distance": (0.5, 4.0, 9.0),
    "displacement_distance": (0.5, 1.5, 3.0),
    "rotation_angle": (15.0, 360.0, 600.0),
    "average_speed": (0.15, 0.4, 0.8),
}

def bin_index(value: float, thresholds: tuple[float, ...]) -> int:
    """Index of the range of ``|value|``: the number of thresholds ``t`` with ``|value| >= t``.

    Example:
        >>> bin_index(1.5, (0.5, 1.5, 3.0))
        2
        >>> bin_index(0.49, (0.5, 1.5, 3.0))
        0
    """
    v = abs(float(value))
    return sum(1 for t in thresholds if v >= t)


@dataclass(frozen=True)
class QuantityBins:
    """Four ranges of one quantity and the option text of each range.

    Attributes:
        name: the motion-truth field name (rl.md §1.1).
        unit: unit printed in the option text.
        thresholds: the three ascending thresholds.
        labels: option text of each of the four ranges, lowest first.
    """

    name: str
    unit: str
    thresholds: tuple[float, float, float]
    labels: tuple[str, str, str, str]

    def index(self, value: float) -> int:
        """Range index of ``value`` (0..3)."""
        return bin_index(value, self.thresholds)

    def label(self, value: float) -> str:
        """Option text of the range holding ``value``."""
        return self.labels[self.index(value)]


def _fmt(t: float) -> str:
    return f"{t:g}"


def _labels(th: tuple[float, float, float], unit: str, names: tuple[str, ...] | None = None) -> tuple[str, str, str, str]:
    a, b, c = (_fmt(t) for t in th)
    sep = "" if unit == "°" else " "
    out = [
        f"less than {a}{sep}{unit}",
        f"{a}{sep}{unit} to under {b}{sep}{unit}",
        f"{b}{sep}{unit} to under {c}{sep}{unit}",
        f"{c}{sep}{unit} or more",
    ]
    if names is not None:
        out = [f"{o} ({n})" for o, n in zip(out, names)]
    return tuple(out)  # type: ignore[return-value]


def _make(name: str, unit: str, names: tuple[str, ...] | None = None) -> QuantityBins:
    th = _THRESHOLDS[name]
    return QuantityBins(name, unit, th, _labels(th, unit, names))


#: The four binned quantities, keyed by their motion-truth field name.
BINS: dict[str, QuantityBins] = {
    "displacement_distance": _make("displacement_distance", "m"),
    "total_distance": _make("total_distance", "m"),
    "rotation_angle": _make("rotation_angle", "degrees"),
    "average_speed": _make("average_speed", "m/s", ("near-stationary", "slow", "moderate", "fast")),
}
