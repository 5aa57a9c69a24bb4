"""The one image loader: frame paths (or PIL images) → RGB PIL images, for evaluation and training.

Evaluation passes the JPEG paths of one video; training rows (benchmark.md §9.3, §9.4) may carry the
authors' ``__PROJECT_ROOT__`` placeholder or paths relative to a project root, and in-memory PIL
images. Every caller goes through :func:`load_images`, so a model sees the same pixels in both.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["PROJECT_ROOT_PLACEHOLDER", "ImageNotFoundError", "resolve_image_path", "load_images"]

PROJECT_ROOT_PLACEHOLDER = "__PROJECT_ROOT__"


class ImageNotFoundError(FileNotFoundError, ValueError):
    """A frame file is missing.

    Both bases, because evaluation code used to see PIL's ``FileNotFoundError`` and training code
    this module's ``ValueError``; either ``except`` clause keeps working.
    """


def resolve_image_path(path: str | Path, root: str | Path | None = None) -> Path:
    """``path`` with ``__PROJECT_ROOT__`` replaced by ``root`` and, if relative, joined to it.

    Example:
        >>> resolve_image_path("__PROJECT_ROOT__/f/1.jpg", "/data").as_posix()
        '/data/f/1.jpg'
        >>> resolve_image_path("f/1.jpg", "/data").as_posix(), resolve_image_path("f/1.jpg").as_posix()
        ('/data/f/1.jpg', 'f/1.jpg')
    """
    text = str(path)
    if root is not None:
        text = text.replace(PROJECT_ROOT_PLACEHOLDER, str(root))
    p = Path(text)
    if not p.is_absolute() and root is not None:
        p = Path(root) / p
    return p


def load_images(
    images: Sequence[Any], root: str | Path | None = None, *, where: str | None = None
) -> list[Any]:
    """Open images as RGB PIL images, in the given order.

    Args:
        images: file paths (``str``/``Path``) or PIL images (converted to RGB, not re-read).
        root: project root for ``__PROJECT_ROOT__`` and relative paths (:func:`resolve_image_path`);
            ``None`` takes paths as they are.
        where: prefix of the error message (for example the training row ``file:line``).

    Returns:
        ``len(images)`` ``PIL.Image.Image`` in mode ``"RGB"``.

    Raises:
        ImageNotFoundError: a path is not a file; the message names the resolved path.

    Example:
        >>> from PIL import Image
        >>> [im.mode for im in load_images([Image.new("L", (4, 3))])]
        ['RGB']
        >>> load_images(["missing.jpg"], where="row 3")
        Traceback (most recent call last):
        ...
        dyn3d.models.images.ImageNotFoundError: row 3: image missing.jpg does not exist
    """
    from PIL import Image

    out = []
    for item in images:
        if isinstance(item, Image.Image):
            out.append(item.convert("RGB"))
            continue
        p = resolve_image_path(item, root)
        if not p.is_file():
            prefix = f"{where}: " if where is not None else ""
            raise ImageNotFoundError(f"{prefix}image {p} does not exist")
        with Image.open(p) as im:
            out.append(im.convert("RGB"))
    return out
