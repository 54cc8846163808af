"""Project checkpoints: ``x.safetensors`` (weights *and* config) + ``x.json`` (a readable copy).

No pickled code. The safetensors file is the checkpoint: its header's metadata holds the
config record ``{"format", "version", "model_config", "metadata"}`` as JSON (key
``fvitgrasp``), so one atomic rename publishes weights and config together and a kill can
never leave a half pair. The JSON beside it is a copy of that record plus
``weights_file`` / ``weights_sha256``, for people and tools that read JSON; it is written
after the weights and never needed to load. Version-1 checkpoints (config only in the
JSON) still load, and then the JSON's SHA-256 must be present and match. Loading rebuilds
the model from the config and loads strictly; any difference is reported with the
missing, unexpected and mis-shaped key names.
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
VERSION = 2
READABLE_VERSIONS = (1, 2)
HEADER_KEY = "fvitgrasp"


def checkpoint_paths(path: str | Path) -> tuple[Path, Path]:
    """``(weights.safetensors, sidecar.json)`` for ``x``, ``x.safetensors`` or ``x.json``."""
    path = Path(path)
    if path.suffix in (".safetensors", ".json"):
        path = path.with_suffix("")
    return path.with_suffix(".safetensors"), path.with_suffix(".json")



def save_checkpoint(path: str | Path, model: GraspModel, metadata: dict[str, Any] | None = None,
                    dtype: torch.dtype | None = None) -> Path:
    """Write ``model``'s weights and config (+ JSON-serialisable ``metadata``); returns the weights path.

    ``dtype`` (e.g. ``torch.float16``) stores the floating-point tensors in that precision
    (half the size; loading casts them back to the model's float32).
    """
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
    if dtype is not None:
        tensors = {k: v.to(dtype) if v.is_floating_point() else v for k, v in tensors.items()}
    record = {"format": FORMAT, "version": VERSION, "model_config": model.config.to_dict(), "metadata": metadata}
    blob = save(tensors, metadata={"format": FORMAT, "model": model.config.name,
                                   HEADER_KEY: json.dumps(record, sort_keys=True)})
    write_bytes_atomic(weights_path, blob)  # the checkpoint, complete
    sidecar = {**record, "weights_file": weights_path.name, "weights_sha256": hashlib.sha256(blob).hexdigest()}
    write_bytes_atomic(sidecar_path, (json.dumps(sidecar, indent=2, sort_keys=True) + "\n").encode())
    return weights_path


def _json_ok(value: Any) -> bool:
    try:
        json.dumps(value)
        return True
    except TypeError:
        return False


def _header_record(weights_path: Path) -> dict[str, Any] | None:
    """The config record embedded in a version-2 safetensors header (None in version 1)."""
    from safetensors import safe_open

    try:
        with safe_open(str(weights_path), framework="pt") as f:
            header = f.metadata() or {}
    except Exception as exc:  # safetensors raises its own error types
        raise ValueError(f"{weights_path}: not a valid safetensors file ({exc})") from None
    text = header.get(HEADER_KEY)
    if text is None:
        return None
    try:
        record = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{weights_path}: the config in its header is not valid JSON ({exc.msg})") from None
    if not isinstance(record, dict):
        raise ValueError(f"{weights_path}: the config in its header is not a JSON object")
    return record


def _check_record(raw: Any, where: Path) -> tuple[ModelConfig, dict[str, Any]]:
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise ValueError(f"{where}: not a fvitgrasp checkpoint config (format {raw.get('format') if isinstance(raw, dict) else None!r}, expected {FORMAT!r})")
    if raw.get("version") not in READABLE_VERSIONS:
        raise ValueError(f"{where}: checkpoint version {raw.get('version')!r}, this fvitgrasp reads versions {READABLE_VERSIONS}")
    if "model_config" not in raw:
        raise ValueError(f"{where}: missing key 'model_config'")
    try:
        config = ModelConfig.from_dict(raw["model_config"])
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: bad 'model_config': {exc}") from exc
    metadata = raw.get("metadata", {})
    if not isinstance(metadata, dict):
        raise ValueError(f"{where}: 'metadata' must be a JSON object, found {type(metadata).__name__}")
    return config, dict(metadata)


def read_sidecar(path: str | Path) -> tuple[ModelConfig, dict[str, Any], dict[str, Any]]:
    """``(config, metadata, raw record)`` of a checkpoint, with clear errors.

    From the safetensors header when it carries the config (version 2), else from the
    JSON beside it (version 1).
    """
    weights_path, sidecar_path = checkpoint_paths(path)
    if weights_path.is_file():
        record = _header_record(weights_path)
        if record is not None:
            config, metadata = _check_record(record, weights_path)
            return config, metadata, record
    if not sidecar_path.is_file():
        if not weights_path.is_file():
            raise FileNotFoundError(f"checkpoint not found: {weights_path}")
        raise FileNotFoundError(f"checkpoint config not found: {weights_path} carries none in its header "
                                f"(an older checkpoint) and {sidecar_path} is missing")
    try:
        raw = json.loads(sidecar_path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{sidecar_path}: invalid JSON at line {exc.lineno}: {exc.msg}") from exc
    config, metadata = _check_record(raw, sidecar_path)
    return config, metadata, raw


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
    if weights_path.is_file() and _header_record(weights_path) is None:
        # version 1: the config lives in the JSON, so the pair must be proven to belong together
        if not sidecar_path.is_file():
            raise FileNotFoundError(f"checkpoint config not found: {sidecar_path} (expected beside {weights_path.name})")
        try:
            sha = json.loads(sidecar_path.read_text()).get("weights_sha256")
        except json.JSONDecodeError as exc:
            raise ValueError(f"{sidecar_path}: invalid JSON at line {exc.lineno}: {exc.msg}") from exc
        if not isinstance(sha, str):
            raise ValueError(f"{sidecar_path}: no 'weights_sha256', so {weights_path.name} cannot be verified "
                             "against this config; re-export the checkpoint")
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


def config_differences(a: ModelConfig, b: ModelConfig) -> dict[str, tuple[Any, Any]]:
    """{field: (value in ``a``, value in ``b``)} for every field where two configs differ."""
    da, db = a.to_dict(), b.to_dict()
    return {k: (da[k], db[k]) for k in da if da[k] != db.get(k)}


def load_checkpoint(
    path: str | Path, map_location: str | torch.device = "cpu", expected_config: ModelConfig | None = None
) -> tuple[GraspModel, dict[str, Any]]:
    """Rebuild the model from the sidecar config, load its weights; returns ``(model, metadata)``.

    ``expected_config``: if given, the sidecar's config must equal it (``ValueError``
    listing the differing fields otherwise). The model is returned in eval mode.
    """
    config, metadata, raw = read_sidecar(path)
    if expected_config is not None and config != expected_config:
        diff = config_differences(config, expected_config)
        raise ValueError(
            f"{checkpoint_paths(path)[1]}: checkpoint config differs from the expected one: "
            + ", ".join(f"{k}: checkpoint {v[0]!r} vs expected {v[1]!r}" for k, v in diff.items())
        )
    model = create_model_from_config(config)
    load_weights_into(model, path, map_location)
    model.to(map_location)
    model.eval()
    return model, metadata
