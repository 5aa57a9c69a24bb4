"""Quality control: recompute every answer from the raw poses and boxes (benchmark.md §11).

QC is one independent recomputation of every type, in three files that import none of the
generators: :mod:`dyn3d.bench.qc_evidence` (the raw inputs: boxes, poses, camera, depth),
:mod:`dyn3d.bench.qc_answers` (the answer of every type, from those inputs) and this module (the
checks of a video's rows, its poses and its renders; the names of the other two are re-exported).

This module is deliberately a **second code path**. It never reads the per-video metadata and never
calls the generators' helpers: it reads the camera-to-world poses of every rendered frame (the
``video_<trajectory>.json`` pose file), the oriented boxes of ``segments_anno.json`` (``normalizedAxes``
row-wise → rotation ``reshape(3, 3).T``), optionally the rendered expected-depth maps of the
keyframes (for B16), and the question rows. From those alone it recomputes the camera statistics
(scipy rotations for the geodesic angles), visibility by the 8-corner rule, camera-frame positions,
closest-point distances, directions, counts and sizes, derives the expected answer text of every
question, and checks that the option under ``correct_answer`` carries it — plus the structural rules
(four distinct options — three or two for the 3- and 2-way direction tasks D3 / D2 — the answer present exactly once, ``motion_truth`` and the Δd bucket
consistent with the poses, the ambiguity margins). Shared with the generators are only the spec's
vocabulary: the constants of :mod:`dyn3d.spec` (bin thresholds, class edges, Δd buckets, letters,
direction names), the option texts of the binned types and the generation margins.

:func:`verify_questions` returns a :class:`QCReport`; :func:`check_questions` raises
:class:`QCError` naming every failing question id, and marks passing rows
``qc = {"recomputed": true, "validation_passed": true}``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from dyn3d.bench.qc_answers import expected_answer, option_texts
from dyn3d.bench.qc_evidence import Box, VideoEvidence, load_boxes
from dyn3d.bench.questions.base import GenerationConfig
from dyn3d.spec import (
    BACKGROUND_ALPHA,
    DELTA_D_BUCKETS,
    DELTA_D_EDGES,
    ROTATION_ANGLE_BINS,
    ROTATION_BIN_MARGIN_DEG,
)

__all__ = [
    "Box", "QCError", "QCReport", "VideoEvidence", "check_questions", "load_boxes", "rotation_video_problems",
    "verify_questions", "render_failure", "render_problems",
]

_DD_EDGES = np.asarray(DELTA_D_EDGES, dtype=np.float64)


class QCError(ValueError):
    """Recomputation disagreed with generated questions; the message lists their ids and reasons."""


@dataclass
class QCReport:
    """Outcome of :func:`verify_questions`: how many rows were checked and which failed why."""

    checked: int = 0
    failures: list[tuple[str, str]] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.failures


def rotation_video_problems(ev: VideoEvidence) -> list[str]:
    """What is wrong with an in-place rotation video's poses (empty list: nothing).

    Recomputed from the poses alone (scipy geodesic angles): the first and last views differ (by
    at least half the mean frame step; the old ``2π·i/(N−1)`` spacing repeated the first view), the
    accumulated rotation is 360° to within one frame step (the paper's "360° in-place rotation"),
    and it stays at least :data:`~dyn3d.spec.ROTATION_BIN_MARGIN_DEG` from every B3 / reward bin
    edge (:data:`~dyn3d.spec.ROTATION_ANGLE_BINS`), so the B3 answer cannot flip on rounding.

    Example:
        >>> import numpy as np
        >>> c2w = np.tile(np.eye(4), (4, 1, 1))
        >>> rotation_video_problems(VideoEvidence(c2w, 30.0, 8, 8, 4.0, 4.0, 4.0, 4.0, []))[0][:24]
        'first and last views are'
    """
    out: list[str] = []
    R = ev.c2w[:, :3, :3]
    if len(R) < 2:
        return ["a rotation video needs at least 2 frames"]
    steps = np.degrees(Rotation.from_matrix(np.einsum("nji,njk->nik", R[:-1], R[1:])).magnitude())
    total = float(steps.sum())
    step = float(steps.max())
    end_gap = float(np.degrees(Rotation.from_matrix(R[0].T @ R[-1]).magnitude()))
    if end_gap < 0.5 * float(steps.mean()) or end_gap < 1e-6:
        out.append(f"first and last views are the same ({end_gap:.4f}° apart; mean step {steps.mean():.4f}°)")
    if abs(total - 360.0) > step + 1e-9:
        out.append(f"accumulated rotation {total:.4f}° is not 360° to within one frame step ({step:.4f}°)")
    edge = min(ROTATION_ANGLE_BINS, key=lambda e: abs(total - e))
    if abs(total - edge) < ROTATION_BIN_MARGIN_DEG:
        out.append(f"accumulated rotation {total:.4f}° is within {ROTATION_BIN_MARGIN_DEG}° of the {edge}° bin edge")
    return out


def render_problems(
    frame_indices: Sequence[int], alpha_max: Sequence[float], finite: Sequence[bool],
    *, min_alpha: float = BACKGROUND_ALPHA,
) -> list[str]:
    """What is wrong with a video's rendered frames (empty list: nothing).

    A frame whose largest alpha is below ``min_alpha`` shows only background (the camera sees
    no Gaussian: a broken pose, scene or scale); a frame with NaN / Inf colour or depth is
    corrupt. Either would still produce questions with confident answers about frames that show
    nothing, so the build leaves the video out with these reasons (:func:`render_failure`) and
    builds the scene's other videos.

    Args:
        frame_indices: the video frame index of each rendered frame.
        alpha_max: per frame, the largest accumulated alpha over its pixels.
        finite: per frame, whether every colour and depth value is finite.

    Example:
        >>> render_problems([0, 5, 9], [0.9, 0.0, 0.5], [True, True, False])
        ['frame 5 is entirely background (max alpha 0 < 0.001)', 'frame 9 has non-finite colour or depth']
    """
    out: list[str] = []
    for i, a, ok in zip(frame_indices, alpha_max, finite, strict=True):
        a = float(a)
        if not math.isfinite(a) or not ok:
            out.append(f"frame {int(i)} has non-finite colour or depth")
        elif a < min_alpha:
            out.append(f"frame {int(i)} is entirely background (max alpha {a:.3g} < {min_alpha:g})")
    return out


def render_failure(problems: Sequence[str], *, limit: int = 5) -> str:
    """Why a video fails the render QC, in one line: the first ``limit`` problems of
    :func:`render_problems`, and how many more there are (a 900-frame video of background would
    otherwise give a 40 kB reason in ``DONE.json`` and ``build_report.json``).

    Example:
        >>> render_failure([f"frame {i} is entirely background" for i in range(7)], limit=2)
        'frame 0 is entirely background; frame 1 is entirely background; ... and 5 more'
    """
    more = len(problems) - limit
    return "; ".join(problems[:limit]) + (f"; ... and {more} more" if more > 0 else "")


def verify_questions(
    rows: Sequence[dict[str, Any]], evidence: VideoEvidence, cfg: GenerationConfig | None = None
) -> QCReport:
    """Recompute every answer of one video's rows from ``evidence``; mark passing rows' ``qc``.

    Args:
        rows: question rows of a single video (same ``keyframe_indices``).
        evidence: the raw poses, camera, boxes and depth maps of that video.
        cfg: the generation thresholds (margins are re-checked).

    Returns:
        A :class:`QCReport`; rows that agree get ``qc = {"recomputed": True, "validation_passed": True}``.
    """
    cfg = cfg or GenerationConfig()
    report = QCReport()
    st = evidence.stats()
    n = len(evidence.c2w)
    if rows and str(rows[0].get("trajectory_type") or rows[0].get("trajectory_name")) == "rotation":
        video = f"{rows[0].get('scene_id')}:{rows[0].get('trajectory_name')}"
        report.failures += [(video, why) for why in rotation_video_problems(evidence)]
    for row in rows:
        report.checked += 1
        rid = str(row.get("id"))
        try:
            texts, marked = option_texts(row)
            kf = [int(i) for i in row.get("keyframe_indices") or []]
            if not kf or any(i < 0 or i >= n for i in kf):
                raise AssertionError(f"keyframe_indices {kf} out of range for {n} frames")
            exp = expected_answer(row, evidence, kf, cfg, st)
            if texts.count(exp) != 1:
                raise AssertionError(f"recomputed answer {exp!r} appears {texts.count(exp)} times in the options")
            if marked != exp:
                raise AssertionError(f"marked answer {marked!r} but the poses and boxes give {exp!r}")
            if row.get("answer_text") != exp:
                raise AssertionError(f"answer_text {row.get('answer_text')!r} != {exp!r}")
            mt = row.get("motion_truth") or {}
            for k, v in st.items():
                if k in mt and abs(float(mt[k]) - v) > 1e-4 * max(1.0, abs(v)):
                    raise AssertionError(f"motion_truth.{k} = {mt[k]} but the poses give {v}")
            cen = evidence.c2w[kf, :3, 3]
            dd = float(np.linalg.norm(np.diff(cen, axis=0), axis=1).mean()) if len(kf) > 1 else 0.0
            bucket = DELTA_D_BUCKETS[int(np.searchsorted(_DD_EDGES, dd, side="right"))]
            if row.get("delta_d_bucket") is not None and float(row["delta_d_bucket"]) != bucket:
                raise AssertionError(f"delta_d_bucket {row['delta_d_bucket']} but the keyframes give {bucket} ({dd:.4f} m)")
        except (AssertionError, KeyError, TypeError, ValueError, IndexError) as exc:
            report.failures.append((rid, str(exc)))
            row["qc"] = {"recomputed": True, "validation_passed": False}
            continue
        row["qc"] = {"recomputed": True, "validation_passed": True}
    return report


def check_questions(
    rows: Sequence[dict[str, Any]], evidence: VideoEvidence, cfg: GenerationConfig | None = None
) -> QCReport:
    """:func:`verify_questions`, raising :class:`QCError` with every failing id and reason."""
    report = verify_questions(rows, evidence, cfg)
    if report.failures:
        lines = "\n".join(f"  {i}: {why}" for i, why in report.failures[:50])
        more = "" if len(report.failures) <= 50 else f"\n  … and {len(report.failures) - 50} more"
        raise QCError(f"QC failed for {len(report.failures)} of {report.checked} questions:\n{lines}{more}")
    return report
