"""Project checkpoints: safetensors + JSON sidecar, atomic, strict, clear errors."""

from __future__ import annotations

import json

import pytest
import torch

from fvitgrasp.models import create_model, get_config
from fvitgrasp.models.checkpoint_io import checkpoint_paths, load_checkpoint, load_weights_into, save_checkpoint


def _x():
    return torch.randn(2, 3, 64, 64, generator=torch.Generator().manual_seed(0))


def test_round_trip_same_outputs_and_metadata(tmp_path):
    model = create_model("fvit_grasp_tiny", head_type="rect_cossin").eval()
    path = save_checkpoint(tmp_path / "run" / "best.safetensors", model, {"epoch": 3, "accuracy": 0.5})
    weights, sidecar = checkpoint_paths(path)
    assert weights.is_file() and sidecar.is_file()
    assert not [p for p in weights.parent.iterdir() if p.name.endswith(".tmp")]  # no temp files left
    side = json.loads(sidecar.read_text())
    assert side["model_config"]["head_type"] == "rect_cossin" and side["metadata"]["epoch"] == 3
    loaded, meta = load_checkpoint(tmp_path / "run" / "best")  # stem works too
    assert meta == {"epoch": 3, "accuracy": 0.5}
    assert loaded.config == model.config and not loaded.training
    with torch.no_grad():
        torch.testing.assert_close(loaded(_x()), model(_x()), atol=0, rtol=0)


def test_other_configuration_lists_keys(tmp_path):
    tiny = create_model("fvit_grasp_tiny")
    path = save_checkpoint(tmp_path / "tiny.safetensors", tiny, {})
    deeper = create_model("fvit_grasp_tiny", depths=(1, 1, 3, 1))
    with pytest.raises(ValueError) as err:
        load_weights_into(deeper, path)
    msg = str(err.value)
    assert "tiny.safetensors" in msg and "missing keys" in msg and "backbone.layers.2.blocks.2.attn.l_kv.weight" in msg and "more)" in msg
    other_head = create_model("fvit_grasp_tiny", head_type="polygon")
    with pytest.raises(ValueError, match=r"shape mismatches \[head\.mlp\.6\.bias: checkpoint \(5,\) vs model \(8,\)"):
        load_weights_into(other_head, path)
    resnet = create_model("resnet50")
    with pytest.raises(ValueError, match="unexpected keys"):
        load_weights_into(resnet, path)


def test_sidecar_config_not_matching_weights(tmp_path):
    path = save_checkpoint(tmp_path / "a.safetensors", create_model("fvit_grasp_tiny"), {})
    sidecar = checkpoint_paths(path)[1]
    data = json.loads(sidecar.read_text())
    data["model_config"]["depths"] = [1, 1, 1, 1]
    sidecar.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="unexpected keys.*layers.2.blocks.1"):
        load_checkpoint(path)
    with pytest.raises(ValueError, match="depths: checkpoint"):
        load_checkpoint(path, expected_config=get_config("fvit_grasp_tiny"))


def test_missing_and_corrupt_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.json"):
        load_checkpoint(tmp_path / "nothing.safetensors")
    path = save_checkpoint(tmp_path / "b.safetensors", create_model("fvit_grasp_tiny"), {})
    path.write_bytes(b"garbage")
    with pytest.raises(ValueError, match="SHA-256 does not match"):
        load_checkpoint(path)
    checkpoint_paths(path)[1].write_text("{not json")
    with pytest.raises(ValueError, match="invalid JSON at line 1"):
        load_checkpoint(path)


def test_metadata_must_be_json(tmp_path):
    with pytest.raises(ValueError, match=r"offending keys: \['when'\]"):
        save_checkpoint(tmp_path / "c.safetensors", create_model("fvit_grasp_tiny"), {"when": object()})
    assert not (tmp_path / "c.safetensors").exists()
