# fvitgrasp: the two set-up commands are `make demo` (main job) and `make test` (test suite).
# Both create the virtual environment .venv and install the project into it on first use.

PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= out/demo
# Drake downloads its model package itself; on a machine without internet point
# FVITGRASP_DRAKE_MODELS at a local copy. A sibling ../shared/drake_models is used when present.
FVITGRASP_DRAKE_MODELS ?= $(abspath $(wildcard ../shared/drake_models))
export FVITGRASP_DRAKE_MODELS

.PHONY: demo test test-fast install clean help

help:
	@echo "make demo       create .venv, install, run a seeded hybrid pick-and-place episode (shipped detector) into $(OUT)"
	@echo "make test       create .venv, install, run the test suite"
	@echo "make test-fast  the test suite without tests marked slow"

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install -e '.[sim,dev]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	rm -f $(OUT)/settings_hybrid.json  # the demo runs with this release's settings, whatever ran there before
	$(BIN)/fvitgrasp simulate --method hybrid --object 006_mustard_bottle --seed 3 --out $(OUT)
	@echo "demo: pictures, Meshcat replay and episode records are in $(OUT)"

test: $(STAMP)
	$(BIN)/python -m pytest

test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not slow"

clean:
	rm -rf $(VENV) out .pytest_cache
