# `make demo` and `make test` create (or reuse) the virtual environment themselves.
PYTHON ?= python3.12
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.tactool-installed

.PHONY: venv demo test lint typecheck unit slow suite system bench fuzz clean resolve viewer-low

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev,text,scale,record]"
	touch $(STAMP)

demo: venv
	$(BIN)/tactool demo --out tactool-demo

lint: venv
	$(BIN)/ruff check .

typecheck: venv
	$(BIN)/mypy

# System packages some tests need, installed where the machine allows (else those tests skip): headless
# Chromium for the report's screenshot, libusb for loading pyrealsense2.
system:
	@bash scripts/ensure-apt chromium "command -v chromium || command -v chromium-browser" "the report screenshot test"
	@bash scripts/ensure-apt libusb-1.0-0 "ldconfig -p | grep -q libusb-1.0.so.0" "the RealSense driver tests"

# The tests in three tiers: `unit` the fast ones (not marked slow), `slow` only those marked slow, `suite` all
# of them in one run, which is what `make test` and CI run. --durations prints the slowest tests.
PYTEST := HF_HUB_OFFLINE=1 $(BIN)/python -m pytest -q --durations=15

unit: venv system
	$(PYTEST) -m "not slow"

slow: venv system
	$(PYTEST) -m slow

suite: venv system
	$(PYTEST)

test: lint typecheck resolve suite viewer-low

# pip's resolver on tactool with lerobot's own tools (lerobot-record, lerobot-dataset-viz need core-scripts):
# one environment must hold both. A dry run: nothing is installed.
LEROBOT_SPEC := $(shell sed -n 's/^ *"\(lerobot\)\[dataset\]\([^"]*\)",.*/\1[core-scripts]\2/p' pyproject.toml)
resolve: venv
	$(BIN)/python -m pip install --dry-run --quiet --ignore-installed ".[dev,text,scale,record]" "$(LEROBOT_SPEC)"
	@echo "resolves with $(LEROBOT_SPEC)"

# The viewer's tests at the low end of the rerun-sdk range too (the version lerobot[viz] allows), from a
# side folder on PYTHONPATH so the environment itself keeps the newest.
RERUN_LOW := $(shell sed -n 's/^ *"rerun-sdk>=\([0-9.]*\),.*/\1/p' pyproject.toml)
RERUN_LOW_DIR := $(VENV)/rerun-low-$(RERUN_LOW)
viewer-low: venv
	test -f $(RERUN_LOW_DIR)/.done || ($(BIN)/python -m pip install --quiet --no-deps --target $(RERUN_LOW_DIR) \
		"rerun-sdk==$(RERUN_LOW).*" && touch $(RERUN_LOW_DIR)/.done)
	PYTHONPATH=$(RERUN_LOW_DIR):$(RERUN_LOW_DIR)/rerun_sdk $(BIN)/python -c \
		"import rerun; assert rerun.__version__.startswith('$(RERUN_LOW).'), rerun.__version__; print('rerun', rerun.__version__)"
	PYTHONPATH=$(RERUN_LOW_DIR):$(RERUN_LOW_DIR)/rerun_sdk $(PYTEST) tests/test_view.py

# Nightly-style fuzzing of the decoders (over 10,000 generated messages; `make unit` runs a quick subset).
fuzz: venv
	HYPOTHESIS_PROFILE=nightly HF_HUB_OFFLINE=1 $(BIN)/python -m pytest -q tests/test_fuzz.py

bench: venv
	$(BIN)/python benchmarks/convert.py
	$(BIN)/python benchmarks/stats.py
	$(BIN)/python benchmarks/resume.py
	$(BIN)/python benchmarks/latent.py
	$(BIN)/python benchmarks/attention.py
	$(BIN)/python benchmarks/attention.py --backward
	$(BIN)/python benchmarks/dataloader.py
	$(BIN)/python benchmarks/cache.py
	$(BIN)/python benchmarks/parallel.py

clean:
	rm -rf tactool-demo .pytest_cache .mypy_cache .ruff_cache
