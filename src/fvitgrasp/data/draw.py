"""Drawing grasp rectangles on images (Pillow ``ImageDraw``), for looking at data and results.

Each rectangle is drawn as its four edges. The two edges along the closing direction
(corner 0 -> 1 and 2 -> 3, the path the fingers travel) are drawn thicker and darker; the
two thin edges across it (1 -> 2, 3 -> 0) are where the jaw plates sit. A dot marks the
centre.
"""

from __future__ import annotations

import numpy as np

from fvitgrasp.geometry.rects import GraspRects

__all__ = ["draw_rects", "draw_scene", "POSITIVE_COLOR", "NEGATIVE_COLOR", "PREDICTION_COLOR"]

POSITIVE_COLOR = (0, 255, 0)
NEGATIVE_COLOR = (255, 0, 0)
PREDICTION_COLOR = (255, 200, 0)


def _darker(color: tuple[int, int, int]) -> tuple[int, int, int]:
    return tuple(int(c * 0.55) for c in color)  # type: ignore[return-value]


def _as_rgb_image(image: np.ndarray):
    from PIL import Image

    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise ValueError(f"image must be uint8, found {image.dtype}")
    if image.ndim == 2:
        image = np.stack([image] * 3, axis=-1)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) or (H, W) uint8, found shape {image.shape}")
    return Image.fromarray(image.copy())


def _draw(pil, rects: GraspRects, color, thickness: int) -> None:
    from PIL import ImageDraw

    draw = ImageDraw.Draw(pil)
    dark = _darker(color)
    for c in rects.corners():
        pts = [tuple(map(float, p)) for p in c]
        draw.line([pts[1], pts[2]], fill=tuple(color), width=thickness)
        draw.line([pts[3], pts[0]], fill=tuple(color), width=thickness)
        draw.line([pts[0], pts[1]], fill=dark, width=thickness + 1)
        draw.line([pts[2], pts[3]], fill=dark, width=thickness + 1)
    for cx, cy in rects.centers:
        r = max(1.0, thickness / 2 + 0.5)
        draw.ellipse([cx - r, cy - r, cx + r, cy + r], fill=tuple(color))


def draw_rects(
    image: np.ndarray,
    rects: GraspRects,
    color: tuple[int, int, int] = POSITIVE_COLOR,
    thickness: int = 2,
) -> np.ndarray:
    """A copy of ``image`` (``(H, W, 3)`` or ``(H, W)`` uint8) with ``rects`` drawn, ``(H, W, 3)``."""
    if thickness < 1:
        raise ValueError(f"thickness must be >= 1, found {thickness}")
    pil = _as_rgb_image(image)
    _draw(pil, rects, color, int(thickness))
    return np.asarray(pil).copy()


def draw_scene(
    image: np.ndarray,
    positives: GraspRects | None = None,
    negatives: GraspRects | None = None,
    predictions: GraspRects | None = None,
    prediction_color: tuple[int, int, int] = PREDICTION_COLOR,
    thickness: int = 2,
) -> np.ndarray:
    """Ground truth and predictions on one image: negatives red, positives green, then
    predictions on top in ``prediction_color``."""
    if thickness < 1:
        raise ValueError(f"thickness must be >= 1, found {thickness}")
    pil = _as_rgb_image(image)
    for rects, color in (
        (negatives, NEGATIVE_COLOR),
        (positives, POSITIVE_COLOR),
        (predictions, prediction_color),
    ):
        if rects is not None:
            _draw(pil, rects, color, int(thickness))
    return np.asarray(pil).copy()
