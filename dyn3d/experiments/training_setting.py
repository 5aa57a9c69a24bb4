"""The named settings of the training ablation (:class:`TrainingSetting`, :data:`SETTINGS`).

A setting fixes everything a run of ``examples/table_training_ablation.py`` depends on: the rooms
(``build_args`` / ``build_config``), the tiny model, the SFT and GSPO budgets, the seeds and the
evaluation (``eval_args``). ``setting.json`` records it, so anyone can build rooms of other seeds and
evaluate the checkpoints the same way. docs/benchmarks.md records every run of every setting.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from dyn3d.spec import TRAJECTORY_NAMES

__all__ = [
    "TRAINING_SETTING",
    "SETTING_V1",
    "QUICK_SETTING",
    "KINEMATIC_TYPES",
    "ARMS",
    "ARM_LABELS",
    "FRAME_MODES",
    "TrainingSetting",
    "SETTINGS",
    "get_setting",
]

#: The name of the embedded setting of the training ablation (the default of the example).
SETTING_V1 = "cpu-kinematic-v1"
#: The default of ``examples/table_training_ablation.py``: ``cpu-kinematic-v2``, the candidate the
#: recipe search chose on validation rooms (:mod:`dyn3d.experiments.recipe_search`, docs/benchmarks.md).
TRAINING_SETTING = "cpu-kinematic-v2"
#: ``--quick``: the pipeline in a few minutes, not a result.
QUICK_SETTING = f"{SETTING_V1}-quick"
#: Kinematic (B1–B6) and trajectory (B17–B19) types: what the frames' motion decides. B2 asks for the
#: duration, which the prompt does not state, so it is left out.
KINEMATIC_TYPES: tuple[str, ...] = ("B1", "B3", "B4", "B5", "B6", "B17", "B18", "B19")
#: The four arms, in table order.
ARMS: tuple[str, ...] = ("untrained", "sft", "base_gspo", "kinematic_gspo")
ARM_LABELS: dict[str, str] = {
    "untrained": "(a) untrained",
    "sft": "(b) SFT only",
    "base_gspo": "(c) Base GSPO (λ = 0)",
    "kinematic_gspo": "(d) Kinematic-GSPO (λ = 0.1)",
}
#: Frame modes every model is evaluated with (real = the video's own keyframes).
FRAME_MODES: tuple[str, ...] = ("real", "swapped", "blank")
#: Trajectory frame counts of the setting: the paper's durations at 6 fps (five times fewer poses).
_FRAMES = {"fast": 30, "smooth": 90, "slow": 180, "rotation": 24, "translation": 24}
#: ≈ 1.2 M parameters: a 4-layer, 128-wide language model and a 2-block, 64-wide vision tower.
_TEXT = {"hidden_size": 128, "intermediate_size": 384, "num_hidden_layers": 4, "num_attention_heads": 8,
         "num_key_value_heads": 4}
_VISION = {"hidden_size": 64, "intermediate_size": 128, "out_hidden_size": 128, "num_heads": 2}
#: Matches no parameter name: full fine-tuning trains the vision tower too (the model is from scratch).
_TRAIN_EVERYTHING = r"(?!)"


@dataclass(frozen=True)
class TrainingSetting:
    """One embedded setting of the training ablation (every field is recorded in ``setting.json``).

    Rooms: training seeds ``0 .. train_rooms-1``, held-out seeds ``heldout_seed ..
    heldout_seed+eval_rooms-1`` (disjoint, so no held-out room is ever trained on), validation seeds
    from ``validation_seed`` (settings are chosen there; with ``probe_steps`` > 0 GSPO logs its
    validation probe, ``probe_size`` rows, on them every ``probe_steps`` steps). Renders
    ``width``×``height``, videos of ``trajectory_frames`` at ``fps``, SE(3)-FPS keyframes only
    (k = 8), build profile ``profile`` (``all``: every question that passes the filters, so the rooms
    do not move when the ``paper`` profile's fitted keep rates do). Model: :func:`~dyn3d.models.build_tiny_vlm` with ``text_config`` / ``vision_config``.
    Training: SFT ``sft_steps`` × ``sft_batch`` rows at ``sft_lr`` (cosine), then GSPO
    ``gspo_steps`` × (``gspo_prompts`` × ``gspo_generations``) at ``gspo_lr`` (constant), β = ``gspo_beta``.
    Every training question appears ``option_orders`` times, with seeded option orders; the SFT
    targets use ``response_layout`` (:data:`~dyn3d.experiments.training_rows.RESPONSE_LAYOUTS`). The
    ``generate`` protocol (parse rate, R_kin of the truth line; ~150 generated tokens per question) is
    run for the first ``generate_seeds`` seeds; the headline ``likelihood`` protocol for every seed.

    Example:
        >>> s = get_setting("cpu-kinematic-v1")
        >>> s.build_args()[:4], s.eval_args()[:2]
        (['--width', '96', '--height', '64'], ['--protocol', 'likelihood'])
    """

    name: str
    train_rooms: int
    eval_rooms: int
    heldout_seed: int = 1000
    validation_seed: int = 2000
    width: int = 96
    height: int = 64
    fps: float = 6.0
    trajectory_frames: Mapping[str, int] = field(default_factory=lambda: dict(_FRAMES))
    room_gaussians: int = 4000
    profile: str = "all"
    types: tuple[str, ...] = KINEMATIC_TYPES
    option_orders: int = 4
    response_layout: str = "text_first"
    arch: str = "qwen2_5_vl"
    text_config: Mapping[str, Any] = field(default_factory=lambda: dict(_TEXT))
    vision_config: Mapping[str, Any] = field(default_factory=lambda: dict(_VISION))
    sft_steps: int = 600
    sft_batch: int = 4
    sft_lr: float = 2e-3
    gspo_steps: int = 30
    gspo_prompts: int = 4
    gspo_generations: int = 4
    gspo_lr: float = 2e-4
    gspo_beta: float = 0.0
    gspo_max_new_tokens: int = 160
    eval_max_new_tokens: int = 160
    probe_steps: int = 0
    probe_size: int = 16
    seeds: tuple[int, ...] = (1, 2, 3)
    generate_seeds: int = 3

    def build_args(self) -> list[str]:
        """``dyn3d bench build`` arguments (besides ``--synthetic``, ``--synthetic-seed``, ``--out``)
        that make rooms of this setting."""
        frames = ",".join(f"{k}={v}" for k, v in self.trajectory_frames.items())
        return ["--width", str(self.width), "--height", str(self.height), "--fps", f"{self.fps:g}",
                "--trajectory-frames", frames, "--frame-sets", "se3fps", "--room-gaussians",
                str(self.room_gaussians), "--profile", self.profile, "--no-contact-sheets"]

    def build_config(self) -> Any:
        """The :class:`~dyn3d.bench.build.BuildConfig` of :meth:`build_args` (what the ablation builds)."""
        from dyn3d.bench.build import BuildConfig, parse_frame_sets

        return BuildConfig(width=self.width, height=self.height, fps=self.fps, frame_sets=parse_frame_sets(["se3fps"]),
                           trajectories=tuple(TRAJECTORY_NAMES), contact_sheets=False,
                           profile=self.profile, trajectory_kwargs={"frames": dict(self.trajectory_frames)})

    def eval_args(self) -> list[str]:
        """``dyn3d bench eval`` arguments of the headline protocol."""
        return ["--protocol", "likelihood", "--types", ",".join(self.types)]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["trajectory_frames"] = dict(self.trajectory_frames)
        return d


#: The named settings. ``cpu-kinematic-v2`` is the default: ``cpu-kinematic-v1`` with the ``scan``
#: response layout, chosen on validation rooms; every seed runs the ``generate`` protocol too.
#: ``cpu-kinematic-v1`` (about 30 min on 2 free cores with two worker processes): 600 SFT steps × 4
#: rows, then 30 GSPO steps per arm; only its first seed runs the slow ``generate`` protocol
#: (≈ 120 generated tokens per question). ``cpu-kinematic-v1-long`` is
#: the same with 150 GSPO steps (about an hour more). ``cpu-kinematic-v1-quick`` is
#: ``--quick`` (under 5 min: the pipeline, not a result); ``micro`` is the test suite's (seconds of
#: training; numbers meaningless). docs/benchmarks.md records every run of them, in order.
SETTINGS: dict[str, TrainingSetting] = {
    SETTING_V1: TrainingSetting(SETTING_V1, train_rooms=16, eval_rooms=6, generate_seeds=1),
    # registered before it ran (2026-12-16, session 4): v1 with 5x the GSPO steps (2,400 responses per
    # arm and seed; the paper's 3,000 steps are 6,000 or 144,000), the most two cores run in an hour;
    # v1's SFT is the same, so its SFT checkpoints can seed this one's OUT (docs/benchmarks.md)
    f"{SETTING_V1}-long": TrainingSetting(f"{SETTING_V1}-long", train_rooms=16, eval_rooms=6,
                                          generate_seeds=1, gspo_steps=150),
    # chosen on validation rooms (2026-12-23, session 6): the recipe search's best Kinematic-GSPO
    # accuracy under the generate protocol, c7-scan (v1 with the scan response layout and 288 new
    # tokens); every seed runs the generate protocol, and GSPO logs its validation probe
    TRAINING_SETTING: TrainingSetting(TRAINING_SETTING, train_rooms=16, eval_rooms=6, generate_seeds=3,
                                      response_layout="scan", gspo_max_new_tokens=288, eval_max_new_tokens=288,
                                      probe_steps=15, probe_size=8),
    QUICK_SETTING: TrainingSetting(
        QUICK_SETTING, train_rooms=2, eval_rooms=1, sft_steps=40, sft_batch=2, gspo_steps=3,
        gspo_prompts=2, option_orders=2, generate_seeds=1,
    ),
    "micro": TrainingSetting(
        "micro", train_rooms=1, eval_rooms=1, room_gaussians=1500, sft_steps=2, sft_batch=2, gspo_steps=1,
        gspo_prompts=1, gspo_generations=2, gspo_max_new_tokens=8, eval_max_new_tokens=8, option_orders=1, seeds=(1,),
        text_config={"hidden_size": 32, "intermediate_size": 64, "num_attention_heads": 2,
                     "num_key_value_heads": 1},
        vision_config={"hidden_size": 16, "intermediate_size": 32, "out_hidden_size": 32, "num_heads": 1},
    ),
}


def get_setting(name: str, **overrides: Any) -> TrainingSetting:
    """The named setting, with ``overrides`` (e.g. ``seeds=(1, 2)``); ValueError lists the names."""
    if name not in SETTINGS:
        raise ValueError(f"unknown training setting {name!r}; known: {', '.join(SETTINGS)}")
    return replace(SETTINGS[name], **overrides) if overrides else SETTINGS[name]
