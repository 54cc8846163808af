"""The WSG 50 GripperSpec against Drake's SDF, and the boxes it derives."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from fvitgrasp.geometry.gripper import WSG_50, GripperSpec


def _floats(text: str) -> np.ndarray:
    return np.array([float(t) for t in text.split()])


def _link(model: ET.Element, name: str) -> ET.Element:
    return next(link for link in model.iter("link") if link.get("name") == name)


def _box_size(link: ET.Element, collision_name: str = "collision") -> np.ndarray:
    col = next(c for c in link.iter("collision") if c.get("name") == collision_name)
    return _floats(col.find("geometry/box/size").text)


def test_wsg_50_matches_drakes_sdf(drake_models_dir):
    sdf = drake_models_dir / "wsg_50_description" / "sdf" / "schunk_wsg_50_with_tip.sdf"
    model = ET.parse(sdf).getroot().find("model")
    body_pose = _floats(_link(model, "body").find("pose").text)
    left_pose = _floats(_link(model, "left_finger").find("pose").text)
    right_pose = _floats(_link(model, "right_finger").find("pose").text)
    # Link poses are in the model frame; G is the body link frame (no rotation).
    np.testing.assert_allclose(body_pose[3:], 0.0)
    np.testing.assert_allclose(right_pose[:3] - body_pose[:3], [WSG_50.finger_center_x_closed, WSG_50.finger_center_y, 0])
    np.testing.assert_allclose(left_pose[:3] - body_pose[:3], [-WSG_50.finger_center_x_closed, WSG_50.finger_center_y, 0])
    np.testing.assert_allclose(_box_size(_link(model, "body")), WSG_50.body_size)
    np.testing.assert_allclose(_box_size(_link(model, "right_finger")), WSG_50.finger_size)
    np.testing.assert_allclose(_box_size(_link(model, "left_finger")), WSG_50.finger_size)
    travel = 0.0
    for joint in model.iter("joint"):
        lim = joint.find("axis/limit")
        travel += float(lim.find("upper").text) - float(lim.find("lower").text)
    np.testing.assert_allclose(travel, WSG_50.max_opening)
    # Tip pads: spheres on the right finger, inwards (-x of the finger frame).
    right = _link(model, "right_finger")
    pads = [c for c in right.iter("collision") if c.find("geometry/sphere") is not None]
    centres = np.array([_floats(c.find("pose").text)[:3] for c in pads])
    radius = float(pads[0].find("geometry/sphere/radius").text)
    inner_face = -WSG_50.finger_size[0] / 2
    np.testing.assert_allclose(inner_face - (centres[:, 0].min() - radius), WSG_50.pad_protrusion)
    tip = WSG_50.finger_size[1] / 2
    np.testing.assert_allclose(tip - (centres[:, 1].min() - radius), WSG_50.contact_length)


def test_boxes_follow_the_opening():
    closed, open_ = WSG_50.finger_boxes(0.0), WSG_50.finger_boxes()
    # Inner faces: right lo x, left hi x.
    np.testing.assert_allclose(closed[1, 0, 0] - closed[0, 1, 0], WSG_50.gap(0.0))
    np.testing.assert_allclose(open_[1, 0, 0] - open_[0, 1, 0], WSG_50.gap(0.0) + WSG_50.max_opening)
    np.testing.assert_allclose(WSG_50.max_gap, 0.011 + 0.11)
    region = WSG_50.closing_region()
    np.testing.assert_allclose(region[:, 0], [open_[0, 1, 0], open_[1, 0, 0]])
    np.testing.assert_allclose(region[:, 1], [WSG_50.finger_base_y, WSG_50.finger_tip_y])
    contact = WSG_50.contact_region()
    assert contact[0, 1] > region[0, 1] and contact[1, 1] == region[1, 1]
    # Fingers stand on the palm: their base is at the palm's top face (within 0.2 mm).
    assert abs(WSG_50.finger_base_y - WSG_50.palm_box()[1, 1]) < 2e-4
    assert WSG_50.collision_boxes().shape == (3, 2, 3)
    with pytest.raises(ValueError, match="opening must be in"):
        WSG_50.finger_boxes(0.2)


def test_opening_for_width_makes_the_pads_touch():
    width = 0.05
    opening = WSG_50.opening_for_width(width)
    np.testing.assert_allclose(WSG_50.pad_gap(opening), width)


def test_spec_rejects_nonsense():
    with pytest.raises(ValueError, match="max_opening"):
        GripperSpec("bad", -1.0, (0.01, 0.05, 0.02), 0.05, 0.01, (0.1, 0.05, 0.05), (0, 0, 0), 0.0, 0.02)
