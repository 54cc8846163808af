"""Reading image files as the arrays the rest of the package takes.

One reader for every RGB file a user hands over (a Cornell scene, an image to ``predict``):
any Pillow mode (grey, RGBA, palette) becomes ``(H, W, 3)`` uint8 RGB, and a missing or
unreadable file is an error naming it, not a Pillow traceback.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["ImageReadError", "read_mask", "read_rgb"]


class ImageReadError(ValueError):
    """A file that exists but is not an image Pillow can decode (the message names it)."""


def read_rgb(path: str | Path) -> np.ndarray:
    """The image at ``path`` as ``(H, W, 3)`` uint8 RGB.

    Raises ``FileNotFoundError`` for a missing file and :class:`ImageReadError` (a
    ``ValueError``) for one that cannot be decoded, both naming the path.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: image file not found")
    try:
        with Image.open(path) as image:
            if image.mode in ("I;16", "I;16B", "I;16L", "I", "F"):
                return _grey_to_rgb8(np.asarray(image), path)
            return np.asarray(image.convert("RGB"), dtype=np.uint8).copy()
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise ImageReadError(f"{path}: cannot read image (not a readable image file: {exc})") from None


def _grey_to_rgb8(values: np.ndarray, path: Path) -> np.ndarray:
    """A 16-bit / 32-bit / float grey image as uint8 RGB: integers by their bit depth (a
    16-bit PNG's 0..65535 -> 0..255, which Pillow's own conversion clips to white), floats
    in [0, 1] scaled by 255."""
    v = np.asarray(values)
    if v.dtype.kind == "f":
        if not np.isfinite(v).all() or v.min() < 0 or v.max() > 1:
            raise ImageReadError(f"{path}: a float image must hold values in [0, 1] to be read as RGB")
        grey = np.round(v * 255)
    else:
        bits = 16 if v.max(initial=0) < 2**16 else 32
        grey = v.astype(np.float64) / (2**bits - 1) * 255
    grey = np.clip(np.round(grey), 0, 255).astype(np.uint8)
    return np.repeat(grey[:, :, None], 3, axis=2)


def read_mask(path: str | Path) -> np.ndarray:
    """A mask image (any non-zero pixel is in the mask) as ``(H, W)`` bool.

    Raises like :func:`read_rgb`, naming the path.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: mask file not found")
    try:
        with Image.open(path) as image:
            return np.asarray(image.convert("L")) > 0
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise ImageReadError(f"{path}: cannot read mask image ({exc})") from None
