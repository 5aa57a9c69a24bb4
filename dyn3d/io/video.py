"""Reading the frames of a video: a video file, a folder of frame images, or images in memory.

The one frame reader of dyn3d (the optical-flow sampler reads its candidates through it). Frames
come back as OpenCV BGR ``uint8`` arrays ``[H, W, 3]`` (what ``cv2`` decodes), keyed by frame index.
OpenCV is imported when a file is read, so this module costs nothing to import.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["IMAGE_SUFFIXES", "frame_files", "video_frame_count", "read_frames"]

#: File name endings of the frame images of a frame folder (case-insensitive).
IMAGE_SUFFIXES: tuple[str, ...] = (".jpg", ".jpeg", ".png", ".bmp")


def _is_path(source: Any) -> bool:
    return isinstance(source, (str, os.PathLike))


def frame_files(folder: str | os.PathLike) -> list[Path]:
    """The frame images of a folder in name order: file ``i`` is frame ``i``.

    Raises:
        ValueError: ``folder`` is not a directory.

    Example:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> for name in ("frame_0001.jpg", "frame_0000.jpg", "notes.txt"):
        ...     _ = (d / name).write_bytes(b"")
        >>> [p.name for p in frame_files(d)]
        ['frame_0000.jpg', 'frame_0001.jpg']
    """
    d = Path(folder)
    if not d.is_dir():
        raise ValueError(f"frames: {str(d)!r} is not a folder")
    return sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def video_frame_count(source: Any) -> int:
    """Number of frames of ``source``: a video file (the container's frame count), a frame folder
    (its images) or a sequence (``len``).

    Raises:
        ValueError: a video that OpenCV cannot open.

    Example:
        >>> video_frame_count([np.zeros((4, 4, 3), np.uint8)] * 5)
        5
    """
    if not _is_path(source):
        return len(source)
    if Path(source).is_dir():
        return len(frame_files(source))
    import cv2

    cap = cv2.VideoCapture(str(source))
    if not cap.isOpened():
        raise ValueError(f"frames: cannot open video {str(source)!r}")
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    return max(n, 0)


def read_frames(
    source: Any,
    indices: Iterable[int],
    *,
    prepare: Callable[[np.ndarray], np.ndarray] | None = None,
) -> dict[int, np.ndarray]:
    """Frames ``indices`` of ``source``, each passed through ``prepare`` as soon as it is read.

    A video file is decoded once from the start up to the last wanted frame (seeking is not
    frame-exact in every container); only the wanted frames are kept, so ``prepare`` (e.g. a
    grey-scale resize) bounds the memory of long videos. A frame folder reads the wanted files; a
    sequence (list, array ``[N, H, W, 3]``, tensor) is indexed, tensors converted to numpy.

    Args:
        source: a video path, a frame folder (:func:`frame_files`), or a sequence of images.
        indices: frame indices to read.
        prepare: ``fn(image) -> array`` applied to every frame read; identity if None.

    Returns:
        ``{index: frame}``.

    Raises:
        ValueError: naming the video or folder that cannot be opened, or the first missing frame.

    Example:
        >>> video = np.arange(5 * 2 * 2 * 3, dtype=np.uint8).reshape(5, 2, 2, 3)
        >>> sorted(read_frames(video, [4, 1], prepare=lambda f: int(f.sum())).items())
        [(1, 210), (4, 642)]
    """
    wanted = [int(i) for i in indices]
    keep = prepare if prepare is not None else (lambda f: f)
    out: dict[int, np.ndarray] = {}
    if not wanted:
        return out
    if _is_path(source) and Path(source).is_dir():
        import cv2

        files = frame_files(source)
        for i in sorted(set(wanted)):
            if not 0 <= i < len(files):
                raise ValueError(f"frames: folder {str(source)!r} holds {len(files)} frames, frame {i} requested")
            img = cv2.imread(str(files[i]), cv2.IMREAD_COLOR)
            if img is None:
                raise ValueError(f"frames: cannot read {str(files[i])!r}")
            out[i] = keep(img)
        return out
    if _is_path(source):
        import cv2

        want = set(wanted)
        cap = cv2.VideoCapture(str(source))
        if not cap.isOpened():
            raise ValueError(f"frames: cannot open video {str(source)!r}")
        try:
            last = max(want)
            i = 0
            while i <= last:
                ok, img = cap.read()
                if not ok:
                    break
                if i in want:
                    out[i] = keep(img)
                i += 1
        finally:
            cap.release()
        missing = sorted(want - set(out))
        if missing:
            raise ValueError(f"frames: video {str(source)!r} ended before frame {missing[0]}")
        return out
    for i in wanted:
        f = source[i]
        if hasattr(f, "detach"):  # a torch tensor, without importing torch here
            f = f.detach().cpu().numpy()
        out[i] = keep(np.asarray(f))
    return out
