"""Project checkpoints: ``x.safetensors`` (weights) + ``x.json`` (config and metadata).

No pickled code: the weights are a safetensors file, the JSON sidecar holds
``{"format", "version", "model_config", "metadata", "weights_file", "weights_sha256"}``.
Both files are written atomically (temporary file in the same folder, then
``os.replace``), the weights first, so a crash never leaves a sidecar pointing at a
half-written file; the SHA-256 in the sidecar catches a pair that does not belong
together. Loading rebuilds the model from the config and loads strictly; any
difference is reported with the missing, unexpected and mis-shaped key names.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import torch
from torch import nn

from fvitgrasp.atomic import write_bytes_atomic
from fvitgrasp.models.litv2 import _key_report
from fvitgrasp.models.registry import GraspModel, ModelConfig, create_model_from_config

__all__ = ["save_checkpoint", "load_checkpoint", "load_weights_into", "read_sidecar", "checkpoint_paths"]

FORMAT = "fvitgrasp-checkpoint"
VERSION = 1


def checkpoint_paths(path: str | Path) -> tuple[Path, Path]:
    """``(weights.safetensors, sidecar.json)`` for ``x``, ``x.safetensors`` or ``x.json``."""
    path = Path(path)
    if path.suffix in (".safetensors", ".json"):
        path = path.with_suffix("")
    return path.with_suffix(".safetensors"), path.with_suffix(".json")



def save_checkpoint(path: str | Path, model: GraspModel, metadata: dict[str, Any] | None = None) -> Path:
    """Write ``model``'s weights and config (+ JSON-serialisable ``metadata``); returns the weights path."""
    from safetensors.torch import save

    if not isinstance(getattr(model, "config", None), ModelConfig):
        raise ValueError(f"save_checkpoint needs a GraspModel with a ModelConfig, got {type(model).__name__}")
    metadata = dict(metadata or {})
    try:
        json.dumps(metadata)
    except TypeError as exc:
        bad = [k for k, v in metadata.items() if not _json_ok(v)]
        raise ValueError(f"checkpoint metadata must be JSON-serialisable; offending keys: {bad} ({exc})") from exc
    weights_path, sidecar_path = checkpoint_paths(path)
    tensors = {k: v.detach().to("cpu").contiguous().clone() for k, v in model.state_dict().items()}
    blob = save(tensors, metadata={"format": FORMAT, "model": model.config.name})
    write_bytes_atomic(weights_path, blob)
    sidecar = {
        "format": FORMAT,
        "version": VERSION,
        "model_config": model.config.to_dict(),
        "metadata": metadata,
        "weights_file": weights_path.name,
        "weights_sha256": hashlib.sha256(blob).hexdigest(),
    }
    write_bytes_atomic(sidecar_path, (json.dumps(sidecar, indent=2, sort_keys=True) + "\n").encode())
    return weights_path


def _json_ok(value: Any) -> bool:
    try:
        json.dumps(value)
        return True
    except TypeError:
        return False


def read_sidecar(path: str | Path) -> tuple[ModelConfig, dict[str, Any], dict[str, Any]]:
    """``(config, metadata, raw sidecar)`` from a checkpoint's JSON, with clear errors."""
    _, sidecar_path = checkpoint_paths(path)
    if not sidecar_path.is_file():
        raise FileNotFoundError(f"checkpoint config not found: {sidecar_path} (expected beside the .safetensors file)")
    try:
        raw = json.loads(sidecar_path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{sidecar_path}: invalid JSON at line {exc.lineno}: {exc.msg}") from exc
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise ValueError(f"{sidecar_path}: not a fvitgrasp checkpoint config (format {raw.get('format') if isinstance(raw, dict) else None!r}, expected {FORMAT!r})")
    if raw.get("version") != VERSION:
        raise ValueError(f"{sidecar_path}: checkpoint version {raw.get('version')!r}, this fvitgrasp reads version {VERSION}")
    if "model_config" not in raw:
        raise ValueError(f"{sidecar_path}: missing key 'model_config'")
    try:
        config = ModelConfig.from_dict(raw["model_config"])
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{sidecar_path}: bad 'model_config': {exc}") from exc
    return config, dict(raw.get("metadata", {})), raw


def _read_weights(weights_path: Path, map_location: str | torch.device, expected_sha256: str | None) -> dict[str, torch.Tensor]:
    from safetensors.torch import load

    if not weights_path.is_file():
        raise FileNotFoundError(f"checkpoint weights not found: {weights_path}")
    blob = weights_path.read_bytes()
    if expected_sha256 is not None and hashlib.sha256(blob).hexdigest() != expected_sha256:
        raise ValueError(f"{weights_path}: SHA-256 does not match its JSON sidecar (the pair was mixed up or the file is corrupt)")
    try:
        tensors = load(blob)
    except Exception as exc:  # safetensors raises its own error types
        raise ValueError(f"{weights_path}: not a valid safetensors file ({exc})") from exc
    return {k: v.to(map_location) for k, v in tensors.items()}


def load_weights_into(model: nn.Module, path: str | Path, map_location: str | torch.device = "cpu") -> nn.Module:
    """Load checkpoint weights strictly into an existing ``model``.

    ``ValueError`` naming the file and the missing / unexpected / mis-shaped keys when the
    checkpoint was written for another configuration.
    """
    weights_path, sidecar_path = checkpoint_paths(path)
    sha = None
    if sidecar_path.is_file():
        sha = json.loads(sidecar_path.read_text()).get("weights_sha256")
    state = _read_weights(weights_path, map_location, sha)
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    wrong = sorted(
        f"{k}: checkpoint {tuple(state[k].shape)} vs model {tuple(own[k].shape)}"
        for k in set(state) & set(own)
        if tuple(state[k].shape) != tuple(own[k].shape)
    )
    if missing or unexpected or wrong:
        name = getattr(getattr(model, "config", None), "name", type(model).__name__)
        raise ValueError(f"{weights_path}: weights do not fit model {name!r}; " + _key_report(missing, unexpected, wrong))
    model.load_state_dict(state, strict=True)
    return model


def load_checkpoint(
    path: str | Path, map_location: str | torch.device = "cpu", expected_config: ModelConfig | None = None
) -> tuple[GraspModel, dict[str, Any]]:
    """Rebuild the model from the sidecar config, load its weights; returns ``(model, metadata)``.

    ``expected_config``: if given, the sidecar's config must equal it (``ValueError``
    listing the differing fields otherwise). The model is returned in eval mode.
    """
    config, metadata, raw = read_sidecar(path)
    if expected_config is not None and config != expected_config:
        a, b = config.to_dict(), expected_config.to_dict()
        diff = {k: (a[k], b[k]) for k in a if a[k] != b[k]}
        raise ValueError(
            f"{checkpoint_paths(path)[1]}: checkpoint config differs from the expected one: "
            + ", ".join(f"{k}: checkpoint {v[0]!r} vs expected {v[1]!r}" for k, v in diff.items())
        )
    model = create_model_from_config(config)
    load_weights_into(model, path, map_location)
    model.to(map_location)
    model.eval()
    return model, metadata
