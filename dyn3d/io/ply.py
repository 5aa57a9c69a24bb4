"""Standard 3DGS PLY reading and writing (Inria / nerfstudio ``ns-export gaussian-splat`` layouts).

One ``vertex`` element; properties looked up **by name** (spec §12.1):
``x y z [nx ny nz] f_dc_0..2 f_rest_0..{3(K-1)-1} opacity scale_0..2 rot_0..3`` (all float32),
or the ``--ply-color-mode rgb`` variant with ``red green blue`` uchar instead of the SH fields.
``f_rest`` is channel-major: ``f_rest_{c·(K−1) + (k−1)}`` is channel c of basis k. Values are the
**stored** activations: log scales, logit opacities, unnormalised w, x, y, z quaternions.
Every malformed input raises ``ValueError`` naming the file and the offending property.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from dyn3d.spec import SH_C0

__all__ = [
    "GaussianPly",
    "UnsupportedPlyError",
    "read_gaussian_ply",
    "read_ply_vertices",
    "write_gaussian_ply",
    "write_mesh_ply",
]

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


class UnsupportedPlyError(ValueError):
    """A PLY whose layout :func:`read_ply_vertices` does not read (ascii, list or unknown types).

    Such a file may still be valid (trimesh reads ascii meshes), so a caller that can fall back to
    another reader catches this subclass; a broken file raises a plain ``ValueError``.
    """


@dataclass
class GaussianPly:
    """Arrays of a 3DGS PLY in stored activations (float32 unless read otherwise).

    ``means [N, 3]``, ``quats [N, 4]`` (w, x, y, z), ``log_scales [N, 3]``,
    ``logit_opacities [N]``, ``sh_coeffs [N, K, 3]`` (K = (degree + 1)², band 0 = DC),
    ``normals [N, 3]`` or None.
    """

    means: np.ndarray
    quats: np.ndarray
    log_scales: np.ndarray
    logit_opacities: np.ndarray
    sh_coeffs: np.ndarray
    normals: np.ndarray | None = None

    @property
    def sh_degree(self) -> int:
        return math.isqrt(self.sh_coeffs.shape[1]) - 1


def _suffix_sorted(names: list[str], prefix: str) -> list[str]:
    pat = re.compile(rf"^{prefix}(\d+)$")
    found = sorted((int(m.group(1)), n) for n in names if (m := pat.match(n)))
    return [n for _, n in found]


def read_ply_vertices(path: str | os.PathLike) -> np.ndarray:
    """Read the ``vertex`` element of a binary PLY as a numpy structured array.

    Raises:
        UnsupportedPlyError: a layout this reader does not cover: ascii format, list properties in
            ``vertex`` or in an element before it, an unknown property type.
        ValueError: not a PLY, truncated data or a vertex count that does not match the data size;
            the message names the file.
    """
    path = Path(path)
    with path.open("rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        data = _read_header(fh, size)
        end = data.find(b"end_header")
        if not data.startswith(b"ply") or end < 0:
            raise ValueError(f"{path}: not a PLY file (missing 'ply' magic or 'end_header')")
        nl = data.find(b"\n", end)
        body_start = nl + 1 if nl >= 0 else len(data)
        return _read_vertex(path, fh, size, data[:end], body_start)


def _read_header(fh: BinaryIO, size: int, chunk: int = 1 << 16) -> bytes:
    """The file's first bytes up to the newline after ``end_header`` (or all of it without one)."""
    data = fh.read(min(size, chunk))
    while len(data) < size:
        end = data.find(b"end_header")
        if end >= 0 and data.find(b"\n", end) >= 0:
            break
        data += fh.read(chunk)
    return data


def _read_vertex(path: Path, fh: BinaryIO, size: int, header: bytes, body_start: int) -> np.ndarray:
    # the vertex block is read straight into its array (np.fromfile): no whole-file bytes object and
    # no structured copy, ~10x faster on a garden-sized 3DGS file (docs/benchmarks.md, PLY reading)
    lines = header.decode("ascii", errors="replace").splitlines()
    fmt = None
    elements: list[tuple[str, int, list[tuple[str, str]], bool]] = []
    for line in lines[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            fmt = tok[1] if len(tok) > 1 else None
        elif tok[0] == "element":
            if len(tok) != 3 or not tok[2].isdigit():
                raise ValueError(f"{path}: bad element line {line!r}")
            elements.append((tok[1], int(tok[2]), [], False))
        elif tok[0] == "property":
            if not elements:
                raise ValueError(f"{path}: property before any element: {line!r}")
            name, count, props, has_list = elements[-1]
            if tok[1] == "list":
                elements[-1] = (name, count, props, True)
                props.append((tok[-1], "list"))
                continue
            if len(tok) != 3 or tok[1] not in _PLY_TYPES:
                raise UnsupportedPlyError(f"{path}: property {tok[-1]!r} has unsupported type line {line!r}")
            props.append((tok[2], _PLY_TYPES[tok[1]]))
    endian = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(fmt or "")
    if endian is None:
        raise UnsupportedPlyError(f"{path}: unsupported PLY format {fmt!r} (binary_little_endian "
                                  "or binary_big_endian required)")
    offset = body_start
    for name, count, props, has_list in elements:
        if name == "vertex":
            if has_list:
                raise UnsupportedPlyError(f"{path}: element 'vertex' has list properties")
            dtype = np.dtype([(p, endian + t) for p, t in props])
            need = count * dtype.itemsize
            avail = size - offset
            if avail < need:
                raise ValueError(f"{path}: truncated: element 'vertex' declares {count} vertices of "
                                 f"{dtype.itemsize} bytes ({need} bytes) but only {avail} bytes follow")
            if avail > need and name == elements[-1][0]:
                raise ValueError(f"{path}: element 'vertex' count {count} does not match the data "
                                 f"size ({avail} bytes = {avail / dtype.itemsize:.3f} vertices)")
            fh.seek(offset)
            return np.fromfile(fh, dtype=dtype, count=count)
        if has_list:
            raise UnsupportedPlyError(f"{path}: element {name!r} with list properties precedes 'vertex'")
        offset += count * np.dtype([(p, endian + t) for p, t in props]).itemsize
    raise ValueError(f"{path}: missing element 'vertex'")


def _column(path: Path, v: np.ndarray, names: list[str]) -> np.ndarray:
    for n in names:
        if n not in v.dtype.names:
            raise ValueError(f"{path}: missing property {n!r} (element 'vertex')")
    out = np.stack([v[n] for n in names], -1).astype(np.float32, copy=False)
    bad = ~np.isfinite(out)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise ValueError(f"{path}: property {names[col]!r} has {int(bad[:, col].sum())} non-finite "
                         f"value(s) (first at vertex {row}: {out[row, col]})")
    return out


def read_gaussian_ply(path: str | os.PathLike, *, dc_is_logit: bool = False) -> GaussianPly:
    """Read a 3DGS PLY into stored-activation arrays.

    The SH degree is inferred from the ``f_rest_*`` count (3·((d + 1)² − 1)); the uchar
    ``red green blue`` variant becomes a degree-0 DC coefficient (rgb/255 − 0.5)/C0.
    ``dc_is_logit=True`` reads f_dc as colour logits (2024 degree-0 splatfacto exports).

    Raises:
        ValueError: missing property, bad f_rest count, truncated file, wrong vertex count,
            non-finite values; the message names the file and the property.
    """
    path = Path(path)
    v = read_ply_vertices(path)
    names = list(v.dtype.names)
    means = _column(path, v, ["x", "y", "z"])
    normals = _column(path, v, ["nx", "ny", "nz"]) if "nx" in names else None
    if "f_dc_0" not in names and {"red", "green", "blue"} <= set(names):
        rgb = _column(path, v, ["red", "green", "blue"])
        if v.dtype["red"] == np.uint8:
            rgb = rgb / np.float32(255.0)
        sh = ((rgb - np.float32(0.5)) / np.float32(SH_C0))[:, None, :].astype(np.float32)
    else:
        dc = _column(path, v, ["f_dc_0", "f_dc_1", "f_dc_2"])
        if dc_is_logit:
            dc = ((1.0 / (1.0 + np.exp(-dc.astype(np.float64))) - 0.5) / SH_C0).astype(np.float32)
        rest_names = _suffix_sorted(names, "f_rest_")
        n_rest = len(rest_names)
        if rest_names != [f"f_rest_{i}" for i in range(n_rest)]:
            raise ValueError(f"{path}: property 'f_rest_*' indices are not contiguous from 0: {rest_names}")
        k = n_rest // 3 + 1
        if n_rest % 3 or math.isqrt(k) ** 2 != k or math.isqrt(k) - 1 > 3:
            raise ValueError(f"{path}: property 'f_rest_*' count {n_rest} is not 3·((d+1)²−1) for an "
                             "SH degree d in 0..3 (expected 0, 9, 24 or 45)")
        rest = _column(path, v, rest_names) if n_rest else np.zeros((len(v), 0), np.float32)
        rest = rest.reshape(len(v), 3, k - 1).transpose(0, 2, 1)
        sh = np.concatenate([dc[:, None, :], rest], 1)
    opac = _column(path, v, ["opacity"])[:, 0]
    scales = _column(path, v, ["scale_0", "scale_1", "scale_2"])
    quats = _column(path, v, ["rot_0", "rot_1", "rot_2", "rot_3"])
    if len(v) and (np.linalg.norm(quats, axis=1) == 0).any():
        raise ValueError(f"{path}: property 'rot_*' has zero-length quaternions")
    return GaussianPly(means, quats, scales, opac, np.ascontiguousarray(sh), normals)


def write_gaussian_ply(
    path: str | os.PathLike, ply: GaussianPly, *, normals: bool = False, color_mode: str = "sh_coeffs"
) -> Path:
    """Write ``ply`` as a binary little-endian float32 3DGS PLY (Inria / nerfstudio order).

    Args:
        normals: write ``nx ny nz`` (zeros unless ``ply.normals`` is set), as Inria/nerfstudio do.
        color_mode: ``"sh_coeffs"`` (default) or ``"rgb"`` (uchar colours of the DC term only).

    Example:
        >>> import numpy as np, tempfile, os
        >>> p = GaussianPly(np.zeros((2, 3), np.float32), np.tile(np.float32([1, 0, 0, 0]), (2, 1)),
        ...                 np.zeros((2, 3), np.float32), np.zeros(2, np.float32), np.zeros((2, 4, 3), np.float32))
        >>> f = write_gaussian_ply(os.path.join(tempfile.mkdtemp(), "s.ply"), p)
        >>> read_gaussian_ply(f).sh_degree
        1
    """
    path = Path(path)
    n, k = ply.sh_coeffs.shape[:2]
    if math.isqrt(k) ** 2 != k or ply.sh_coeffs.shape[2] != 3:
        raise ValueError(f"{path}: sh_coeffs must be [N, (d+1)², 3], got {ply.sh_coeffs.shape}")
    if color_mode not in ("sh_coeffs", "rgb"):
        raise ValueError(f"color_mode must be 'sh_coeffs' or 'rgb', got {color_mode!r}")
    cols: list[tuple[str, np.ndarray]] = [(c, ply.means[:, i]) for i, c in enumerate("xyz")]
    if normals:
        nrm = ply.normals if ply.normals is not None else np.zeros((n, 3), np.float32)
        cols += [(c, nrm[:, i]) for i, c in enumerate(("nx", "ny", "nz"))]
    if color_mode == "sh_coeffs":
        cols += [(f"f_dc_{i}", ply.sh_coeffs[:, 0, i]) for i in range(3)]
        rest = ply.sh_coeffs[:, 1:, :].transpose(0, 2, 1).reshape(n, -1)  # channel-major
        cols += [(f"f_rest_{i}", rest[:, i]) for i in range(rest.shape[1])]
    else:
        rgb = np.clip(ply.sh_coeffs[:, 0, :].astype(np.float64) * SH_C0 + 0.5, 0, 1)
        rgb8 = np.round(rgb * 255).astype(np.uint8)
        cols += [(c, rgb8[:, i]) for i, c in enumerate(("red", "green", "blue"))]
    cols.append(("opacity", ply.logit_opacities))
    cols += [(f"scale_{i}", ply.log_scales[:, i]) for i in range(3)]
    cols += [(f"rot_{i}", ply.quats[:, i]) for i in range(4)]
    dtype = np.dtype([(name, "u1" if arr.dtype == np.uint8 else "<f4") for name, arr in cols])
    rec = np.empty(n, dtype)
    for name, arr in cols:
        rec[name] = arr
    header = ["ply", "format binary_little_endian 1.0", "comment written by dyn3d",
              f"element vertex {n}"]
    header += [f"property {'uchar' if dtype[name] == np.uint8 else 'float'} {name}" for name, _ in cols]
    header.append("end_header")
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(rec.tobytes())
    return path


def write_mesh_ply(path: str | os.PathLike, verts: np.ndarray, faces: np.ndarray, colours: np.ndarray) -> None:
    """Write a triangle mesh as a binary little-endian PLY like ScanNet++'s mesh files.

    Args:
        path: the output file.
        verts: [V, 3] vertex positions (written as float32).
        faces: [F, 3] vertex indices (int32).
        colours: [V, 3] uint8 RGB per vertex.
    """
    vdt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    vd = np.empty(len(verts), dtype=vdt)
    vd["x"], vd["y"], vd["z"] = verts[:, 0], verts[:, 1], verts[:, 2]
    vd["red"], vd["green"], vd["blue"] = colours[:, 0], colours[:, 1], colours[:, 2]
    fdt = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
    fd = np.empty(len(faces), dtype=fdt)
    fd["n"] = 3
    fd["i"] = faces
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment dyn3d synthetic room\n"
        f"element vertex {len(verts)}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with Path(path).open("wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(vd.tobytes())
        fh.write(fd.tobytes())

