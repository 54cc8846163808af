"""Shipped checkpoints by name: ``drake-bin`` loads without a path, unknown names list the
known ones, and paths stay paths (that the shipped detector finds the object in scenes it
never trained on: tests/sim/test_pretrained_unseen.py)."""

from __future__ import annotations

import numpy as np
import pytest

from fvitgrasp.pretrained import PRETRAINED, pretrained_path, resolve_checkpoint


def test_unknown_pretrained_name_lists_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown pretrained checkpoint 'drake-bim'; known: drake-bin"):
        pretrained_path("drake-bim")
    with pytest.raises(ValueError, match="known: drake-bin"):
        resolve_checkpoint("drake-bim")  # a bare word is a name


def test_paths_stay_paths(tmp_path):
    assert resolve_checkpoint(tmp_path / "x.safetensors") == tmp_path / "x.safetensors"
    assert resolve_checkpoint("runs/a/best.safetensors").name == "best.safetensors"
    assert resolve_checkpoint(tmp_path) == tmp_path  # an existing folder (kfold) is a path


def test_drake_bin_loads_by_name():
    from fvitgrasp.inference import GraspDetector

    assert set(PRETRAINED) == {"drake-bin", "drake-bin-zoom"}
    sizes = [pretrained_path(name).stat().st_size for name in PRETRAINED]
    assert sum(sizes) < 32 * 2**20  # fp16, small enough for git together
    det = GraspDetector.from_pretrained("drake-bin")
    assert det.head_type == "rect_cossin" and det.crop_size == 480 and det.img_size == 256
    assert det.metadata["model_name"] == "fvit_grasp_xs"
    # its zoom refiner comes with it, by name and by the package file, unless asked not to
    assert det.refiner is not None and det.refiner.is_zoom and det.refiner.crop_size == 192
    assert GraspDetector.from_checkpoint(pretrained_path("drake-bin")).refiner is not None
    assert GraspDetector.from_pretrained("drake-bin", refiner=None).refiner is None
    assert GraspDetector.from_checkpoint("drake-bin").img_size == det.img_size
    with pytest.raises(ValueError, match="zoom detector"):
        GraspDetector.from_pretrained("drake-bin-zoom").predict(np.zeros((480, 640, 3), np.uint8))
    with pytest.raises(ValueError, match="known: drake-bin"):
        GraspDetector.from_pretrained("cornell")
