# Two commands: `make demo` and `make test`. Both create the virtual environment if missing.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
OUT    ?= results/demo

.PHONY: demo test lint bench clean

# Debian libraries of MuJoCo's offscreen renderer (EGL + Mesa; videos of the MuJoCo world).
# A no-op when they are installed; without apt-get (or root) runs still work, without video.
GL_PKGS := libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libopengl0

$(STAMP): pyproject.toml
	@dpkg -s $(GL_PKGS) >/dev/null 2>&1 || { command -v apt-get >/dev/null && \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(GL_PKGS)) \
	  || echo "note: could not install $(GL_PKGS): MuJoCo videos unavailable"; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --disable-pip-version-check -q -e '.[dev]'
	$(BIN)/python -c "import dvmc.kernels"  # compile the numba kernels once, into __pycache__
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/dvmc demo --out $(OUT)

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/lint-imports

test: lint
	$(BIN)/python -c "import dvmc.kernels"  # (re)compile the kernels before workers start
	$(BIN)/python -m pytest -q -n 2 --dist loadfile

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_control_cycle.py

clean:
	rm -rf $(VENV) results build src/*.egg-info
