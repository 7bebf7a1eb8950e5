# Two commands: `make demo` and `make test`. Both create the virtual environment if missing.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
OUT    ?= results/demo

.PHONY: demo test lint bench clean browser

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --disable-pip-version-check -q -e '.[dev]'
	$(BIN)/python -c "import dvmc.kernels"  # compile the numba kernels once, into __pycache__
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/dvmc demo --out $(OUT)

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/lint-imports

# Debian's chromium for the viewer's browser tests (tests/test_viewer.py); no browser download
browser:
	command -v chromium >/dev/null || (apt-get update && apt-get install -y chromium)

test: lint browser
	$(BIN)/python -c "import dvmc.kernels"  # (re)compile the kernels before workers start
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_control_cycle.py

clean:
	rm -rf $(VENV) results build src/*.egg-info
