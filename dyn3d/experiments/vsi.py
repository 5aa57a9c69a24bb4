"""A small VSI-Bench-format set made from an embedded build, so the VSI table runs without VSI-Bench."""

from __future__ import annotations

import shutil
from pathlib import Path

from dyn3d.io.jsonl import write_jsonl
from dyn3d.spec import ANSWER_LETTERS

__all__ = ["vsi_from_benchmark"]

#: dyn3d question type → the VSI-Bench task it stands in for.
_VSI_TYPES = {"B12": "object_rel_distance", "B7": "object_rel_direction_hard",
              "B8": "object_rel_direction_hard", "AO": "obj_appearance_order"}


def vsi_from_benchmark(bench: str | Path, dest: str | Path, *, split: str = "eval") -> Path:
    """Write a small VSI-Bench-format set (``test.jsonl`` + ``frame_cache/dyn3d/<video>/8f``) from the
    embedded build's held-out questions, for running the VSI table without VSI-Bench.

    Mapping (dyn3d's): B12 → ``object_rel_distance``; B7/B8 → ``object_rel_direction_hard``; the
    appearance-order training type → ``obj_appearance_order``; no Route Plan questions. Frames: the
    8 uniform frames of each video (VSI-Bench itself uses 32). ``test.jsonl`` is written last,
    atomically; a rerun that finds it returns at once.
    """
    from dyn3d.bench.export import load_split
    from dyn3d.io.jsonl import read_jsonl
    from dyn3d.io.paths import safe_component

    bench, dest = Path(bench), Path(dest)
    if (dest / "test.jsonl").is_file():
        return dest
    keep = set(load_split(bench / "split.json")[split])
    rows = [r for r in read_jsonl(bench / "questions.jsonl") + read_jsonl(bench / "extra_questions.jsonl")
            if str(r["scene_id"]) in keep and str(r["type_id"]) in _VSI_TYPES]
    if not rows:
        raise ValueError(f"{bench}: no question of types {sorted(_VSI_TYPES)} in the {split} scenes")
    out = []
    src = str(bench / "questions.jsonl")
    for r in rows:
        # the rows become paths: one safe component each (the build's file is untrusted input)
        scene = safe_component(r.get("scene_id"), source=src, field="scene_id")
        traj = safe_component(r.get("trajectory_name"), source=src, field="trajectory_name")
        video = f"{scene}_{traj}"
        cache = dest / "frame_cache" / "dyn3d" / video / "8f"
        if not cache.is_dir():
            cache.mkdir(parents=True)
            for j, i in enumerate(sorted(int(i) for i in r["frame_sets"]["uniform"])):
                if i < 0:
                    raise ValueError(f"{src}: question {r['id']!r}: field 'frame_sets.uniform' holds {i}")
                shutil.copy2(bench / "frames" / scene / f"video_{traj}" / f"frame_{i:04d}.jpg",
                             cache / f"frame_{j:04d}.jpg")
        out.append({"id": str(r["id"]), "dataset": "dyn3d", "scene_name": video,
                    "question_type": _VSI_TYPES[str(r["type_id"])],
                    "question": str(r["question"]).split("\n")[0].strip(),
                    "options": [f"{ANSWER_LETTERS[k]}. {o}" for k, o in enumerate(r["options"])],
                    "ground_truth": r["correct_answer"]})
    write_jsonl(dest / "test.jsonl", out)
    return dest
