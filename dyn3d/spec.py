"""The Dyn-3D constants: one home for every name, unit, bin edge and threshold the layers share.

This module is the bottom layer of dyn3d (``docs/architecture.md``): plain Python, no torch, no
numpy, no dyn3d import. Geometry computes the motion fields named here, the question generators
and QC bin them with these edges, the reward scores them with the same edges, and the reports
group results by the same Δd buckets, so a question's answer and the reward's field score can
never disagree about what "the same range" means.

Sources are tagged as in the spec: [paper], [code] (the authors' release), [dyn3d] (a decision,
``../shared/spec/README.md``).

Example:
    >>> from dyn3d import spec
    >>> spec.bin_index(1.5, spec.KINEMATIC_BINS["displacement_distance"])
    2
    >>> spec.delta_d_bucket(0.3)
    0.5
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

__all__ = [
    "MOTION_FIELDS",
    "SCALAR_FIELDS",
    "VECTOR_FIELD",
    "FIELD_UNITS",
    "TOTAL_DISTANCE_BINS",
    "DISPLACEMENT_DISTANCE_BINS",
    "ROTATION_ANGLE_BINS",
    "AVERAGE_SPEED_BINS",
    "DISPLACEMENT_VECTOR_BINS",
    "KINEMATIC_BINS",
    "COS_THRESHOLDS",
    "NEAR_ZERO_NORM",
    "NEAR_ZERO_RADIUS",
    "MIN_TRANSLATION_M",
    "MIN_ROTATION_DEG",
    "ROTATION_BIN_MARGIN_DEG",
    "STRAIGHT_RATIO",
    "LOOP_RATIO",
    "LOOP_MIN_LENGTH_M",
    "MOTION_TRUTH_DECIMALS",
    "DELTA_D_BUCKETS",
    "DELTA_D_EDGES",
    "ANSWER_LETTERS",
    "OPTION_LETTERS",
    "DIRECTIONS_8",
    "DIRECTIONS_4",
    "SECTOR_WIDTH_DEG",
    "DIRECTIONS_3",
    "DIRECTIONS_2",
    "DIRECTION_3WAY_BACK_DEG",
    "ROUTE_TURNS",
    "ROUTE_TURN_EDGES_DEG",
    "TRAJECTORY_NAMES",
    "NONLINEAR_TRAJECTORIES",
    "FRAME_SETS",
    "DEFAULT_FRAME_SET",
    "NUM_KEYFRAMES",
    "VIDEO_FPS",
    "SE3FPS_ALPHA",
    "MAX_PIXELS",
    "RL_MAX_PIXELS",
    "ANSWER_REWARD_WEIGHT",
    "FORMAT_REWARD_WEIGHT",
    "KINEMATIC_REWARD_WEIGHT",
    "SH_C0",
    "BACKGROUND_ALPHA",
    "bin_index",
    "check_fps",
    "delta_d_bucket",
]

# ------------------------------------------------------------------------------ motion truth
#: The five motion fields of ``motion_truth`` in the response layout's order (rl.md §1.1) [code].
MOTION_FIELDS: tuple[str, ...] = (
    "total_distance",
    "displacement_distance",
    "displacement_vector",
    "rotation_angle",
    "average_speed",
)
#: The scalar motion fields, in the column order of the reward's batched tensors.
SCALAR_FIELDS: tuple[str, ...] = (
    "total_distance",
    "displacement_distance",
    "rotation_angle",
    "average_speed",
)
#: The one vector field: displacement in the first keyframe's OpenCV camera frame (D8), metres.
VECTOR_FIELD = "displacement_vector"
#: Units of each field as the response layout writes them (rl.md §1.1).
FIELD_UNITS: dict[str, str] = {
    "total_distance": "m",
    "displacement_distance": "m",
    "displacement_vector": "m",
    "rotation_angle": "deg",
    "average_speed": "m/s",
}

# ------------------------------------------------------------------------------ bins (rl.md §2.3)
# Each quantity is cut into four half-open ranges by three ascending thresholds; a value equal to
# a threshold belongs to the higher range (the authors' strict ``<`` rule) [code].
#: metres
TOTAL_DISTANCE_BINS: tuple[float, ...] = (0.5, 4.0, 9.0)
#: metres
DISPLACEMENT_DISTANCE_BINS: tuple[float, ...] = (0.5, 1.5, 3.0)
#: degrees
ROTATION_ANGLE_BINS: tuple[float, ...] = (15.0, 360.0, 600.0)
#: The in-place rotation video's accumulated rotation stays at least this far from every
#: ROTATION_ANGLE_BINS edge (degrees), so its B3 answer and reward bin never sit on an edge: with N
#: steps of 360°/N it is 360° − 360°/N (357° at the paper's 120 frames, 3° below the 360° edge).
ROTATION_BIN_MARGIN_DEG = 1.0
#: metres per second
AVERAGE_SPEED_BINS: tuple[float, ...] = (0.15, 0.4, 0.8)
#: magnitude bins of the displacement vector (= the displacement-distance bins), metres
DISPLACEMENT_VECTOR_BINS: tuple[float, ...] = DISPLACEMENT_DISTANCE_BINS
#: Every binned motion field and its thresholds.
KINEMATIC_BINS: dict[str, tuple[float, ...]] = {
    "total_distance": TOTAL_DISTANCE_BINS,
    "displacement_distance": DISPLACEMENT_DISTANCE_BINS,
    "displacement_vector": DISPLACEMENT_VECTOR_BINS,
    "rotation_angle": ROTATION_ANGLE_BINS,
    "average_speed": AVERAGE_SPEED_BINS,
}
#: Direction score of the displacement vector: cos ≥ 0.866 → +1, 0.5 ≤ cos < 0.866 → 0, else −1.
COS_THRESHOLDS: tuple[float, float] = (0.866, 0.5)
#: A vector norm below this is "near zero" (direction undefined).
NEAR_ZERO_NORM = 1e-6
#: Near-zero rule: the direction scores +1 iff both norms are below this radius (metres).
NEAR_ZERO_RADIUS = 0.5

# ------------------------------------------------------------------------------ classifiers
#: Translation is significant iff the path length is at least this (B17, metres).
MIN_TRANSLATION_M = 0.5
#: Rotation is significant iff the accumulated rotation is at least this (B17, degrees). It is the
#: first rotation-angle bin edge, so "rotates" means the same thing to B17 and to the reward.
MIN_ROTATION_DEG = ROTATION_ANGLE_BINS[0]
#: A path is straight iff ``‖Δ‖ / L ≥ STRAIGHT_RATIO`` (B18).
STRAIGHT_RATIO = 0.9
#: A path is a closed loop iff ``‖Δ‖ / L < LOOP_RATIO`` and ``L ≥ LOOP_MIN_LENGTH_M`` (B18).
LOOP_RATIO = 0.25
LOOP_MIN_LENGTH_M = 2.0
#: Stored statistics are rounded to this many decimals before binning (geometry.md §6).
MOTION_TRUTH_DECIMALS = 6

# ------------------------------------------------------------------------------ Δd (D6)
#: Δd buckets, metres: the nearest in log scale to the mean keyframe-to-keyframe displacement.
DELTA_D_BUCKETS: tuple[float, ...] = (0.1, 0.5, 1.0, 2.0, 5.0)
#: Log-scale edges between neighbouring buckets: their geometric means (0.2236…, 0.7071…, 1.4142…,
#: 3.1623… m). Kept exact, never rounded, so every layer puts a value on the same side.
DELTA_D_EDGES: tuple[float, ...] = tuple(
    math.sqrt(a * b) for a, b in zip(DELTA_D_BUCKETS[:-1], DELTA_D_BUCKETS[1:], strict=True)
)

# ------------------------------------------------------------------------------ questions
#: Letters of the four options of every Dyn-3D question.
ANSWER_LETTERS = "ABCD"
#: Letters a parser accepts for option lists of up to eight entries (VSI-Bench style files).
OPTION_LETTERS = "ABCDEFGH"
#: The 8 egocentric sectors of D7, by index ``⌊(φ + 22.5)/45⌋ mod 8``, clockwise from ahead.
DIRECTIONS_8: tuple[str, ...] = (
    "Front",
    "Front-Right",
    "Right",
    "Rear-Right",
    "Rear",
    "Rear-Left",
    "Left",
    "Front-Left",
)
#: The 4 quadrants of D7 by index, clockwise from straight ahead like :data:`DIRECTIONS_8`:
#: 0 Front-Right φ ∈ [0, 90), 1 Rear-Right [90, 180], 2 Rear-Left (−180, −90), 3 Front-Left [−90, 0).
DIRECTIONS_4: tuple[str, ...] = ("Front-Right", "Rear-Right", "Rear-Left", "Front-Left")
#: Width of one of the 8 sectors, degrees.
SECTOR_WIDTH_DEG = 45.0
#: Object-relative direction answers of the Dyn-3D-Instruct SFT tasks (VSI-Bench's relative-direction
#: difficulty levels), azimuth φ in the floor frame "standing at A facing B" (0° = ahead, +90° = right):
#: 3-way: back for |φ| ≥ ``DIRECTION_3WAY_BACK_DEG``, else left (φ < 0) / right (φ > 0);
#: 2-way: left (φ < 0) / right (φ > 0).
DIRECTIONS_3: tuple[str, ...] = ("left", "right", "back")
DIRECTIONS_2: tuple[str, ...] = ("left", "right")
DIRECTION_3WAY_BACK_DEG = 135.0
#: Route-turn answers: the turn at the waypoint toward the goal, by the turn angle φ
#: (straight |φ| < first edge, left / right up to the second edge, back beyond it).
ROUTE_TURNS: tuple[str, ...] = ("go straight", "turn left", "turn right", "turn back")
ROUTE_TURN_EDGES_DEG: tuple[float, float] = (45.0, 135.0)

# ------------------------------------------------------------------------------ videos, frames
#: The paper's five counterfactual trajectories (benchmark.md §3.2) [paper].
TRAJECTORY_NAMES: tuple[str, ...] = ("fast", "smooth", "slow", "rotation", "translation")
#: The three that share one curved path at different speeds (the "non-linear trajectories").
NONLINEAR_TRAJECTORIES: tuple[str, ...] = ("fast", "smooth", "slow")
#: Names of the built-in frame sets: SE(3)-FPS keyframes, uniform, flow-proxy FPS.
FRAME_SETS: tuple[str, ...] = ("se3fps", "uniform", "flow")
#: The frame set evaluation uses unless told otherwise (D3) [paper].
DEFAULT_FRAME_SET = "se3fps"
#: Keyframes per video (k = 8) [paper].
NUM_KEYFRAMES = 8
#: Frame rate of the trajectory videos, frames per second (geometry.md §5) [paper]. Check a rate
#: with :func:`check_fps`.
VIDEO_FPS = 30.0
#: SE(3)-FPS translation weight α: d = α·(translation) + (1 − α)·(rotation) (geometry.md §4) [paper].
SE3FPS_ALPHA = 0.7

# ------------------------------------------------------------------------------ models and reward
#: Pixel budget per frame of the VLM's image processor in evaluation and SFT: 200,704 = 256·28²
#: (256 visual tokens of Qwen2.5-VL's 28-pixel merged patches) [code].
MAX_PIXELS = 200_704
#: The same budget in RL rollouts: 100,352 = 128·28² [code].
RL_MAX_PIXELS = 100_352
#: Weights of R = 1.0·R_ans + γ·R_fmt + λ·R_kin: γ = λ = 0.1; λ = 0 is Base GSPO (rl.md §2) [paper].
ANSWER_REWARD_WEIGHT = 1.0
FORMAT_REWARD_WEIGHT = 0.1
KINEMATIC_REWARD_WEIGHT = 0.1

# ------------------------------------------------------------------------------ formats
#: Degree-0 real spherical-harmonics basis constant, 1 / (2√π): the 3DGS PLY colour encoding.
SH_C0 = 0.28209479177387814
#: A rendered frame whose alpha stays below this at every pixel shows only background (build QC).
BACKGROUND_ALPHA = 1e-3


def bin_index(value: float, thresholds: Sequence[float]) -> int:
    """Range index of ``|value|``: the number of thresholds ``t`` with ``|value| >= t``.

    The scalar twin of :func:`dyn3d.rl.rewards.bin_index` (batched tensors).

    Example:
        >>> bin_index(1.5, (0.5, 1.5, 3.0))
        2
        >>> bin_index(-0.49, (0.5, 1.5, 3.0))
        0
    """
    v = abs(float(value))
    return sum(1 for t in thresholds if v >= t)


def check_fps(value: object, name: str = "fps") -> float:
    """``value`` as a frame rate (a finite number > 0, not a bool), else a one-line ``ValueError``.

    ``name`` says what is checked, e.g. ``"fps"`` for an argument or ``"poses.json: field 'fps'"``
    for a file's field: the message reads ``"<name> = <value>: ..."``.

    Example:
        >>> check_fps(30)
        30.0
        >>> check_fps(0, "x.json: field 'fps'")
        Traceback (most recent call last):
        ...
        ValueError: x.json: field 'fps' = 0: must be > 0
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} = {value!r}: expected a number")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} = {value!r}: must be finite")
    if v <= 0:
        raise ValueError(f"{name} = {value!r}: must be > 0")
    return v


def delta_d_bucket(value: float) -> float:
    """Nearest Δd bucket in log scale; a value on an edge goes to the higher bucket (D6).

    Raises:
        ValueError: ``value`` is negative or not finite.

    Example:
        >>> [delta_d_bucket(v) for v in (0.0, 0.2236, 0.23, 0.7071068, 1.0, 3.2, 40.0)]
        [0.1, 0.1, 0.5, 1.0, 1.0, 5.0, 5.0]
    """
    v = float(value)
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"delta_d must be a finite non-negative number, got {value!r}")
    return DELTA_D_BUCKETS[sum(1 for e in DELTA_D_EDGES if v >= e)]
