"""The one image loader: frame paths (or PIL images) → RGB PIL images, for evaluation and training.

Evaluation passes the JPEG paths of one video; training rows (benchmark.md §9.3, §9.4) may carry the
authors' ``__PROJECT_ROOT__`` placeholder or paths relative to a project root, and in-memory PIL
images. Every caller goes through :func:`load_images`, so a model sees the same pixels in both.

A frame is untrusted input: :func:`check_image` reads its header only and refuses (one line naming
the file) what is not an image or holds more than ``PIL.Image.MAX_IMAGE_PIXELS`` pixels (a
decompression bomb: a few KiB on disk, gigabytes once decoded). Adapters that send a file's bytes
unread (the OpenAI-compatible client) call it too.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "PROJECT_ROOT_PLACEHOLDER",
    "ImageNotFoundError",
    "ImageRefusedError",
    "resolve_image_path",
    "check_image",
    "load_images",
]

PROJECT_ROOT_PLACEHOLDER = "__PROJECT_ROOT__"


class ImageNotFoundError(FileNotFoundError, ValueError):
    """A frame file is missing.

    Both bases, because evaluation code used to see PIL's ``FileNotFoundError`` and training code
    this module's ``ValueError``; either ``except`` clause keeps working.
    """


class ImageRefusedError(ValueError):
    """A frame file that is no image, a damaged one, or a decompression bomb."""


def _open_checked(p: Path, prefix: str) -> Any:
    """``PIL.Image.open(p)`` (lazy: header only) with every refusal as one :class:`ImageRefusedError`."""
    from PIL import Image

    with warnings.catch_warnings():
        # Pillow only warns between MAX_IMAGE_PIXELS and twice that: refuse the whole range
        warnings.simplefilter("error", Image.DecompressionBombWarning)
        try:
            im = Image.open(p)
        except (Image.DecompressionBombError, Image.DecompressionBombWarning) as err:
            raise ImageRefusedError(
                f"{prefix}image {p}: refused as a decompression bomb ({err})"
            ) from None
        except (OSError, SyntaxError, ValueError) as err:
            raise ImageRefusedError(f"{prefix}image {p}: not a readable image ({err})") from None
    limit = Image.MAX_IMAGE_PIXELS
    if limit is not None and im.width * im.height > limit:  # MAX_IMAGE_PIXELS lowered after open
        im.close()
        raise ImageRefusedError(
            f"{prefix}image {p}: {im.width}x{im.height} pixels exceeds PIL.Image.MAX_IMAGE_PIXELS"
            f"={limit} (a decompression bomb?)"
        )
    return im


def check_image(path: str | Path, *, where: str | None = None) -> Path:
    """``path`` when it is an image file of at most ``PIL.Image.MAX_IMAGE_PIXELS`` pixels.

    Only the header is read.

    Raises:
        ImageNotFoundError: no such file.
        ImageRefusedError: not an image, or too many pixels; the message names the file.

    Example:
        >>> import tempfile, pathlib
        >>> from PIL import Image
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "f.jpg"
        >>> Image.new("RGB", (4, 3)).save(p); check_image(p) == p
        True
        >>> _ = p.write_bytes(b"not a jpeg"); check_image(p)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        dyn3d.models.images.ImageRefusedError: image ...f.jpg: not a readable image (...)
    """
    p = Path(path)
    prefix = f"{where}: " if where is not None else ""
    if not p.is_file():
        raise ImageNotFoundError(f"{prefix}image {p} does not exist")
    _open_checked(p, prefix).close()
    return p


def resolve_image_path(path: str | Path, root: str | Path | None = None) -> Path:
    """``path`` with ``__PROJECT_ROOT__`` replaced by ``root`` and, if relative, joined to it.

    Example:
        >>> resolve_image_path("__PROJECT_ROOT__/f/1.jpg", "/data").as_posix()
        '/data/f/1.jpg'
        >>> resolve_image_path("f/1.jpg", "/data").as_posix(), resolve_image_path("f/1.jpg").as_posix()
        ('/data/f/1.jpg', 'f/1.jpg')
        >>> resolve_image_path("__PROJECT_ROOT__/../etc/x.jpg", "/data")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        dyn3d.io.paths.UnsafePathError: image __PROJECT_ROOT__/../etc/x.jpg: path ... leaves its root /data ...

    A path relative to ``root`` or under ``__PROJECT_ROOT__`` must resolve inside ``root`` (links
    resolved); an absolute path is the row's own choice and is taken as it is.
    """
    text = str(path)
    if root is None:
        return Path(text)
    rooted = PROJECT_ROOT_PLACEHOLDER in text or not Path(text).is_absolute()
    text = text.replace(PROJECT_ROOT_PLACEHOLDER, str(root))
    p = Path(text)
    if not p.is_absolute():
        p = Path(root) / p
    if rooted:  # a path the row places under the root must stay there (no "..", no link out)
        from dyn3d.io.paths import resolve_inside

        resolve_inside(root, p.absolute(), source=f"image {path}", field=None)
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
        ImageRefusedError: a file is not an image, is damaged, or is a decompression bomb.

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
        prefix = f"{where}: " if where is not None else ""
        with _open_checked(p, prefix) as im:
            try:
                out.append(im.convert("RGB"))
            except (OSError, SyntaxError, ValueError) as err:  # a truncated or corrupt body
                raise ImageRefusedError(f"{prefix}image {p}: not a readable image ({err})") from None
    return out
