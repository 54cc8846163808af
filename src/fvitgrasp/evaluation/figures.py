"""Example grids like the paper's figure: ground truth in green, the prediction in red.

Each tile is a scene cropped to the square the model saw (its centre crop; for a detector
with a zoom refiner, the refiner's square about the prediction, where its few-pixel jaws are
visible), with every positive rectangle drawn in green and the predicted rectangle in red,
captioned with the scene id, the verdict and the best IoU. Pillow only (no display needed).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from PIL import Image, ImageDraw

from fvitgrasp.atomic import atomic_output
from fvitgrasp.data.draw import draw_rects
from fvitgrasp.geometry.rects import GraspRects

GREEN = (0, 200, 0)
RED = (230, 0, 0)


def render_tile(
    rgb: np.ndarray,
    positives: GraspRects,
    predicted: GraspRects,
    crop_size: int | None,
    caption: str,
    tile: int = 256,
    centre: tuple[float, float] | None = None,
) -> Image.Image:
    """One captioned tile: the scene's centre square of ``crop_size`` pixels (or the square
    about ``centre``, scene pixels, black beyond the image) with the drawings."""
    from fvitgrasp.data.augment import center_crop_affine, warp_image

    drawn = draw_rects(rgb, positives, color=GREEN, thickness=2)
    drawn = draw_rects(drawn, predicted, color=RED, thickness=2)
    height, width = drawn.shape[:2]
    side = min(width, height) if crop_size is None else min(int(crop_size), width, height)
    A = center_crop_affine((width, height), (side, side), (tile, tile), centre)
    crop = Image.fromarray(warp_image(np.ascontiguousarray(drawn), A, (tile, tile)))
    canvas = Image.new("RGB", (tile, tile + 18), (255, 255, 255))
    canvas.paste(crop, (0, 0))
    ImageDraw.Draw(canvas).text((4, tile + 3), caption, fill=(0, 0, 0))
    return canvas


def save_grid(tiles: Sequence[Image.Image], path: str | Path, columns: int = 4) -> Path:
    """Tile images into a grid PNG at ``path`` (written atomically)."""
    if not tiles:
        raise ValueError("save_grid needs at least one tile")
    path = Path(path)
    columns = max(1, min(columns, len(tiles)))
    rows = (len(tiles) + columns - 1) // columns
    tw, th = tiles[0].size
    grid = Image.new("RGB", (columns * tw, rows * th), (255, 255, 255))
    for k, t in enumerate(tiles):
        grid.paste(t, ((k % columns) * tw, (k // columns) * th))
    with atomic_output(path, suffix=".png") as tmp:
        grid.save(tmp, format="PNG")
    return path
