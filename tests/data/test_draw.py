"""Tests of rectangle drawing."""

from __future__ import annotations

import numpy as np
import pytest

from fvitgrasp.data.draw import NEGATIVE_COLOR, POSITIVE_COLOR, draw_rects, draw_scene
from fvitgrasp.geometry.rects import GraspRects


def test_draw_rects_paints_the_edges_and_copies():
    image = np.zeros((60, 80, 3), dtype=np.uint8)
    r = GraspRects([40.0, 30.0, 0.0, 40.0, 20.0])  # x in [20, 60], y in [20, 40]
    out = draw_rects(image, r, color=(0, 255, 0), thickness=1)
    assert image.max() == 0  # input untouched
    assert out.shape == (60, 80, 3) and out.dtype == np.uint8
    # jaw edges (across the closing direction, x = 20 and x = 60) in the given colour
    assert tuple(out[30, 20]) == (0, 255, 0) and tuple(out[30, 60]) == (0, 255, 0)
    # closing-direction edges (y = 20 and y = 40) darker
    top = out[20, 30]
    assert top[1] > 0 and top[1] < 255 and top[0] == 0
    # far from the rectangle nothing is drawn
    assert out[5, 5].max() == 0 and out[30, 40 - 8].max() == 0


def test_closing_edges_are_thicker():
    image = np.zeros((100, 100, 3), dtype=np.uint8)
    r = GraspRects([50.0, 50.0, 0.0, 60.0, 40.0])
    out = draw_rects(image, r, thickness=3)
    column = out[:, 50, 1] > 0  # crosses the two closing edges (y = 30, 70)
    row = out[50, :, 1] > 0  # crosses the two jaw edges (x = 20, 80)
    assert column.sum() > row.sum()


def test_draw_scene_uses_green_for_positives_red_for_negatives():
    image = np.full((60, 120), 128, dtype=np.uint8)  # grey, 2-D
    pos = GraspRects([30.0, 30.0, 0.0, 30.0, 20.0])
    neg = GraspRects([90.0, 30.0, 0.0, 30.0, 20.0])
    out = draw_scene(image, positives=pos, negatives=neg)
    assert out.shape == (60, 120, 3)
    assert tuple(out[30, 15]) == POSITIVE_COLOR
    assert tuple(out[30, 75]) == NEGATIVE_COLOR
    pred = draw_scene(image, predictions=pos, prediction_color=(0, 0, 255))
    assert tuple(pred[30, 15]) == (0, 0, 255)


def test_bad_images():
    with pytest.raises(ValueError, match="uint8"):
        draw_rects(np.zeros((4, 4, 3), np.float32), GraspRects.empty())
    with pytest.raises(ValueError, match="thickness"):
        draw_rects(np.zeros((4, 4, 3), np.uint8), GraspRects.empty(), thickness=0)
