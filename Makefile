# Two entry points (README "Quick start"): `make reproduce` runs the paper's experiments,
# `make test` runs the test suite. Each creates or reuses the virtual environment .venv.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.torchnav-installed
OUT ?= results

.PHONY: venv reproduce test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	# The CPU build of torch first (it lies on disk); a bare `torch` would pull a CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[native,rl,gym,dev,images,ray]'
	-$(PY) -m pip install -q -e '.[bench]'
	touch $(STAMP)

venv: $(STAMP)

reproduce: $(STAMP)
	$(VENV)/bin/torchnav reproduce --out $(OUT)

test: $(STAMP)
	$(PY) -m pytest -q -p no:cacheprovider

lint: $(STAMP)
	$(VENV)/bin/ruff check torchnav layers training tests
	$(VENV)/bin/mypy

bench: $(STAMP)
	$(VENV)/bin/torchnav bench

clean:
	rm -rf $(VENV) $(OUT) build *.egg-info
