"""Fixtures for the simulation tests: skip without pydrake; local Drake models."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(scope="session")
def pydrake():
    """pydrake, or a skip where the sim extra is not installed; under CI (``CI=true``, where
    ``make test`` installs it) a missing pydrake is a failure, not a skip."""
    if os.environ.get("CI", "").lower() == "true":
        import pydrake

        return pydrake
    return pytest.importorskip("pydrake", reason="pydrake (the sim extra) is not installed")


@pytest.fixture(scope="session")
def drake_models(drake_models_dir, pydrake):
    """The local drake_models folder, exported as FVITGRASP_DRAKE_MODELS for the product code."""
    os.environ["FVITGRASP_DRAKE_MODELS"] = str(drake_models_dir)
    import logging

    logging.getLogger("drake").setLevel(logging.ERROR)
    return drake_models_dir
