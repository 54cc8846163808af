"""Project checkpoints: one safetensors unit (config in its header) + a JSON copy; atomic, strict, clear errors."""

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
    sidecar.unlink()  # the JSON is a readable copy: the safetensors file alone is the checkpoint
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


def test_header_config_not_matching_weights(tmp_path, rewrite_checkpoint_record):
    path = save_checkpoint(tmp_path / "a.safetensors", create_model("fvit_grasp_tiny"), {})
    rewrite_checkpoint_record(path, lambda r: r["model_config"].update(depths=[1, 1, 1, 1]))
    with pytest.raises(ValueError, match="unexpected keys.*layers.2.blocks.1"):
        load_checkpoint(path)
    with pytest.raises(ValueError, match="depths: checkpoint"):
        load_checkpoint(path, expected_config=get_config("fvit_grasp_tiny"))
    rewrite_checkpoint_record(path, lambda r: r.update(metadata=[1]))
    with pytest.raises(ValueError, match="a.safetensors: 'metadata' must be a JSON object"):
        load_checkpoint(path)


@pytest.mark.parametrize("key, value, wanted", [
    ("img_size", "256", "a list of integers"), ("embed_dim", 96.5, "an integer"),
    ("head_type", 3, "a string"), ("alpha", "0.9", "a number"), ("depths", [2, "2", 6, 2], "a list of integers"),
])
def test_a_config_value_of_the_wrong_type_is_named(tmp_path, rewrite_checkpoint_record, key, value, wanted):
    path = save_checkpoint(tmp_path / "a.safetensors", create_model("fvit_grasp_tiny"), {})
    rewrite_checkpoint_record(path, lambda r: r["model_config"].update({key: value}))
    with pytest.raises(ValueError, match=rf"a.safetensors: bad 'model_config': ModelConfig: '{key}' must be {wanted}"):
        load_checkpoint(path)


def test_edited_json_copy_does_not_change_the_checkpoint(tmp_path):
    path = save_checkpoint(tmp_path / "a.safetensors", create_model("fvit_grasp_tiny"), {"k": 1})
    sidecar = checkpoint_paths(path)[1]
    data = json.loads(sidecar.read_text())
    data["model_config"]["depths"] = [1, 1, 1, 1]
    sidecar.write_text(json.dumps(data))
    model, meta = load_checkpoint(path)
    assert model.config.depths == (1, 1, 2, 1) and meta == {"k": 1}


def test_kill_between_weights_and_json_leaves_a_loadable_checkpoint(tmp_path, monkeypatch):
    from fvitgrasp.models import checkpoint_io

    real = checkpoint_io.write_bytes_atomic
    calls = []

    def dies_on_json(path, data):
        calls.append(path)
        if str(path).endswith(".json"):
            raise KeyboardInterrupt("killed between the two writes")
        return real(path, data)

    monkeypatch.setattr(checkpoint_io, "write_bytes_atomic", dies_on_json)
    model = create_model("fvit_grasp_tiny").eval()
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(tmp_path / "best.safetensors", model, {"step": 7})
    assert not (tmp_path / "best.json").exists()
    loaded, meta = load_checkpoint(tmp_path / "best.safetensors")
    assert meta == {"step": 7}
    with torch.no_grad():
        torch.testing.assert_close(loaded(_x()), model(_x()), atol=0, rtol=0)


def _as_version_1(path):
    """Strip the header record: what a version-1 checkpoint (config in the JSON only) is."""
    from safetensors.torch import load_file, save_file

    save_file(load_file(str(path)), str(path), metadata={"format": "fvitgrasp-checkpoint"})


def test_version_1_checkpoint_needs_its_hash(tmp_path):
    model = create_model("fvit_grasp_tiny").eval()
    path = save_checkpoint(tmp_path / "old.safetensors", model, {"e": 1})
    _as_version_1(path)
    sidecar = checkpoint_paths(path)[1]
    data = json.loads(sidecar.read_text())
    data["version"] = 1
    data["weights_sha256"] = __import__("hashlib").sha256(path.read_bytes()).hexdigest()
    sidecar.write_text(json.dumps(data))
    loaded, meta = load_checkpoint(path)  # an old pair that belongs together loads
    assert meta == {"e": 1}
    data["weights_sha256"] = "0" * 64
    sidecar.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="SHA-256 does not match"):
        load_checkpoint(path)
    del data["weights_sha256"]
    sidecar.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="no 'weights_sha256'.*cannot be verified"):
        load_checkpoint(path)
    sidecar.unlink()
    with pytest.raises(FileNotFoundError, match="carries none in its header"):
        load_checkpoint(path)


def test_missing_and_corrupt_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.safetensors"):
        load_checkpoint(tmp_path / "nothing.safetensors")
    path = save_checkpoint(tmp_path / "b.safetensors", create_model("fvit_grasp_tiny"), {})
    path.write_bytes(b"garbage")
    with pytest.raises(ValueError, match="b.safetensors: not a valid safetensors file"):
        load_checkpoint(path)


def test_metadata_must_be_json(tmp_path):
    with pytest.raises(ValueError, match=r"offending keys: \['when'\]"):
        save_checkpoint(tmp_path / "c.safetensors", create_model("fvit_grasp_tiny"), {"when": object()})
    assert not (tmp_path / "c.safetensors").exists()


def test_half_precision_checkpoint_loads_as_float32(tmp_path):
    model = create_model("fvit_grasp_tiny", head_type="rect_cossin").eval()
    full = save_checkpoint(tmp_path / "full.safetensors", model, {})
    half = save_checkpoint(tmp_path / "half.safetensors", model, {"k": 2}, dtype=torch.float16)
    assert half.stat().st_size < 0.6 * full.stat().st_size
    loaded, meta = load_checkpoint(half)
    assert meta == {"k": 2} and all(p.dtype == torch.float32 for p in loaded.parameters())
    with torch.no_grad():
        torch.testing.assert_close(loaded(_x()), model(_x()), atol=5e-3, rtol=5e-3)
