"""Graspability of a resting object from its points: a flat box wider than the gripper
opens is ungraspable, the same box on its side is not."""

from __future__ import annotations

import numpy as np
import pytest

from fvitgrasp.geometry.graspability import assess_graspability, horizontal_widths
from fvitgrasp.geometry.gripper import WSG_50


def box_top_and_sides(size, yaw_deg=0.0, n=3000, seed=0):
    """Points a camera above would see of a box of ``size`` (x, y, z) resting on z = 0: its
    top face and a strip of two sides, turned by ``yaw_deg`` about z."""
    rng = np.random.default_rng(seed)
    sx, sy, sz = size
    top = np.column_stack([rng.uniform(-sx / 2, sx / 2, n), rng.uniform(-sy / 2, sy / 2, n), np.full(n, sz)])
    side = np.column_stack([np.full(n // 4, sx / 2), rng.uniform(-sy / 2, sy / 2, n // 4), rng.uniform(0, sz, n // 4)])
    p = np.vstack([top, side])
    c, s = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
    return p @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + [0.6, 0.1, 0.0]


CRACKER = (0.158, 0.207, 0.066)


@pytest.mark.parametrize("yaw", [0.0, 27.0, 90.0])
def test_flat_box_wider_than_the_opening_is_ungraspable(yaw):
    v = assess_graspability(box_top_and_sides(CRACKER, yaw), WSG_50.pad_gap(), floor_z=0.0)
    assert not v.graspable
    assert v.min_width == pytest.approx(0.158, abs=0.003) and v.max_width == pytest.approx(0.207, abs=0.003)
    assert v.height == pytest.approx(0.066, abs=1e-9)
    assert "ungraspable" in v.reason and "0.158" in v.reason


@pytest.mark.parametrize("size", [(0.066, 0.207, 0.158), (0.158, 0.066, 0.207)])
def test_box_on_its_side_or_end_is_graspable(size):
    v = assess_graspability(box_top_and_sides(size, 40.0), WSG_50.pad_gap(), floor_z=0.0)
    assert v.graspable and v.reason == ""
    assert v.min_width == pytest.approx(0.066, abs=0.003)


def test_widths_of_a_rotated_rectangle_are_its_sides():
    p = box_top_and_sides((0.05, 0.12, 0.03), yaw_deg=63.0)
    w_min, w_across, angle = horizontal_widths(p, n_directions=360)
    assert w_min == pytest.approx(0.05, abs=0.001) and w_across == pytest.approx(0.12, abs=0.001)
    assert np.rad2deg(angle) == pytest.approx(63.0, abs=1.0)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="p_W must be"):
        horizontal_widths(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="opening must be"):
        assess_graspability(np.zeros((3, 3)), 0.0, 0.0)
