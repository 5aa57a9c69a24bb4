"""A small VSI-Bench-format set made from an embedded build, so the VSI table runs without VSI-Bench."""

from __future__ import annotations

import shutil
from pathlib import Path

from dyn3d.io.atomic import atomic_write_text, json_text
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

    bench, dest = Path(bench), Path(dest)
    if (dest / "test.jsonl").is_file():
        return dest
    keep = set(load_split(bench / "split.json")[split])
    rows = [r for r in read_jsonl(bench / "questions.jsonl") + read_jsonl(bench / "extra_questions.jsonl")
            if str(r["scene_id"]) in keep and str(r["type_id"]) in _VSI_TYPES]
    if not rows:
        raise ValueError(f"{bench}: no question of types {sorted(_VSI_TYPES)} in the {split} scenes")
    out = []
    for r in rows:
        video = f"{r['scene_id']}_{r['trajectory_name']}"
        cache = dest / "frame_cache" / "dyn3d" / video / "8f"
        if not cache.is_dir():
            cache.mkdir(parents=True)
            for j, i in enumerate(sorted(r["frame_sets"]["uniform"])):
                shutil.copy2(bench / "frames" / str(r["scene_id"]) / f"video_{r['trajectory_name']}" / f"frame_{int(i):04d}.jpg",
                             cache / f"frame_{j:04d}.jpg")
        out.append({"id": str(r["id"]), "dataset": "dyn3d", "scene_name": video,
                    "question_type": _VSI_TYPES[str(r["type_id"])],
                    "question": str(r["question"]).split("\n")[0].strip(),
                    "options": [f"{ANSWER_LETTERS[k]}. {o}" for k, o in enumerate(r["options"])],
                    "ground_truth": r["correct_answer"]})
    atomic_write_text(dest / "test.jsonl", "".join(json_text(o, indent=None) for o in out))
    return dest
