"""dyn3d.io: the one home of every file format dyn3d reads or writes.

Above :mod:`dyn3d.spec` and below everything else (``docs/architecture.md``): no torch at import.

* :mod:`dyn3d.io.atomic` -- atomic writes (:func:`atomic_write_text`, :func:`atomic_write_json`);
* :mod:`dyn3d.io.jsonl` -- JSON Lines rows (questions, results, training rows);
* :mod:`dyn3d.io.ply` -- 3DGS and mesh PLY files (:func:`read_gaussian_ply`, :func:`read_ply_vertices`);
* :mod:`dyn3d.io.poses` -- pose files and nerfstudio ``camera_path.json``;
* :mod:`dyn3d.io.paths` -- names that become paths (:func:`safe_component`, :func:`resolve_inside`);
* :mod:`dyn3d.io.video` -- reading frames of a video or a frame folder.
"""

from dyn3d.io.atomic import atomic_write_bytes, atomic_write_json, atomic_write_text, json_text
from dyn3d.io.jsonl import iter_jsonl, read_jsonl

__all__ = [
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "json_text",
    "iter_jsonl",
    "read_jsonl",
]
