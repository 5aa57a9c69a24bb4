"""Range partitions of the continuous kinematic quantities (benchmark.md §5 note 3, rl.md §2.3).

The binned question types (B1, B3, B4, B5, B6, B19) use the Kinematic-GSPO reward's bins so that a
question's answer and the reward's field score agree on what "the same range" means. Each quantity is
split into exactly four half-open ranges by three thresholds; a value equal to a threshold belongs to
the higher range (the reward's strict ``<`` rule), and the bin index is the number of thresholds
``t`` with ``|value| >= t``.

The thresholds are :data:`dyn3d.spec.KINEMATIC_BINS`, the table the reward reads too; this module
adds only the option text of each range.

Example:
    >>> BINS["displacement_distance"].label(2.4)
    '1.5 m to under 3 m'
    >>> BINS["average_speed"].labels[0]
    'less than 0.15 m/s (near-stationary)'
"""

from __future__ import annotations

from dataclasses import dataclass

from dyn3d.spec import KINEMATIC_BINS, bin_index

__all__ = [
    "BINS",
    "QuantityBins",
    "bin_index",
]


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


def _labels(
    th: tuple[float, float, float], unit: str, names: tuple[str, ...] | None = None
) -> tuple[str, str, str, str]:
    a, b, c = (_fmt(t) for t in th)
    sep = "" if unit == "°" else " "
    out = [
        f"less than {a}{sep}{unit}",
        f"{a}{sep}{unit} to under {b}{sep}{unit}",
        f"{b}{sep}{unit} to under {c}{sep}{unit}",
        f"{c}{sep}{unit} or more",
    ]
    if names is not None:
        out = [f"{o} ({n})" for o, n in zip(out, names, strict=True)]
    return tuple(out)  # type: ignore[return-value]


def _make(name: str, unit: str, names: tuple[str, ...] | None = None) -> QuantityBins:
    lo, mid, hi = KINEMATIC_BINS[name]
    th = (lo, mid, hi)
    return QuantityBins(name, unit, th, _labels(th, unit, names))


#: The four binned quantities, keyed by their motion-truth field name.
BINS: dict[str, QuantityBins] = {
    "displacement_distance": _make("displacement_distance", "m"),
    "total_distance": _make("total_distance", "m"),
    "rotation_angle": _make("rotation_angle", "degrees"),
    "average_speed": _make("average_speed", "m/s", ("near-stationary", "slow", "moderate", "fast")),
}
