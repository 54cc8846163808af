"""Shared test fixtures.

``../shared`` (beside the checkout) holds reference data that a user's clone does not have.
Tests that need it skip with the reason, except under CI (``CI=true``), where a missing
path is a failure.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# torch's compile stack (triton, with its own LLVM) must be loaded before VTK's software
# renderer first renders in this process: in the other order (a Drake episode, then a test
# whose Lightning training imports triton) the process segfaults. Test files run in any
# order, so it is loaded here, first.
try:
    import triton  # noqa: F401
except ImportError:  # a torch build without triton: nothing to clash with
    pass

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DIR = Path(os.environ.get("FVITGRASP_SHARED_DIR", REPO_ROOT.parent / "shared"))


def _require(path: Path) -> Path:
    if path.exists():
        return path
    reason = f"reference data not found at {path} (set FVITGRASP_SHARED_DIR)"
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(reason + "; under CI=true it must exist")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    return _require(SHARED_DIR)


@pytest.fixture(scope="session")
def cornell_sample_dir() -> Path:
    return _require(SHARED_DIR / "cornell_sample")


@pytest.fixture(scope="session")
def litv2_reference_dir() -> Path:
    return _require(SHARED_DIR / "litv2_reference")


@pytest.fixture(scope="session")
def drake_models_dir() -> Path:
    """The local ``drake_models`` copy; also exported as FVITGRASP_DRAKE_MODELS."""
    path = _require(SHARED_DIR / "drake_models")
    os.environ.setdefault("FVITGRASP_DRAKE_MODELS", str(path))
    return path


@pytest.fixture
def one_torch_thread():
    """Run torch on one thread for the test: the test machines share two cores between
    many processes, and oversubscribed intra-op threads make small models tens of times
    slower. Test modules that train or run models opt in with
    ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def rewrite_checkpoint_record():
    """A function ``(path, edit)`` that rewrites the config record in a checkpoint's
    safetensors header with ``edit(record)`` (in place), to build mismatched checkpoints."""
    import json

    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    def rewrite(path, edit):
        with safe_open(str(path), framework="pt") as f:
            header = dict(f.metadata())
        record = json.loads(header["fvitgrasp"])
        edit(record)
        header["fvitgrasp"] = json.dumps(record)
        save_file(load_file(str(path)), str(path), metadata=header)

    return rewrite
