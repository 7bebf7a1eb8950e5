# Two commands: `make demo` and `make test`. Both create the virtual environment if missing.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
OUT    ?= results/demo

.PHONY: demo test unit lint bench clean perception browser

# Debian libraries of MuJoCo's offscreen renderer (EGL + Mesa; videos of the MuJoCo world).
# A no-op when they are installed; without apt-get (or root) runs still work, without video.
GL_PKGS := libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libopengl0

$(STAMP): pyproject.toml
	@dpkg -s $(GL_PKGS) >/dev/null 2>&1 || { command -v apt-get >/dev/null && \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(GL_PKGS)) \
	  || echo "note: could not install $(GL_PKGS): MuJoCo videos unavailable"; }
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --disable-pip-version-check -q -e '.[dev]'
	$(BIN)/python -c "import dvmc.kernels, dvmc.sim.mujoco_world"  # compile the numba kernels once
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/dvmc demo --out $(OUT)

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/lint-imports

# Debian's chromium for the viewer's browser tests (tests/test_viewer.py); no browser download
browser:
	command -v chromium >/dev/null || (apt-get update && apt-get install -y chromium)

# Hand perception in its own environment: MediaPipe 0.10.21 (the last release with the hand
# model in the wheel) needs numpy < 2; dvmc itself goes in without its dependencies (perception
# uses only its messages and Zenoh transport). The real hand photos of Debian's opencv-doc
# (handSrc.jpg, handDst.jpg) are extracted from the package into .cache/opencv-doc/.
PVENV  ?= .venv-perception
PSTAMP := $(PVENV)/.installed-stamp
HANDS  := .cache/opencv-doc/handSrc.jpg

$(PSTAMP): pyproject.toml
	test -x $(PVENV)/bin/python || $(PYTHON) -m venv $(PVENV)
	$(PVENV)/bin/python -m pip install --disable-pip-version-check -q "mediapipe==0.10.21" "numpy>=1.26,<2" "eclipse-zenoh>=1.0,<2"
	$(PVENV)/bin/python -m pip install --disable-pip-version-check -q --no-deps -e .
	touch $(PSTAMP)

$(HANDS):
	mkdir -p .cache/opencv-doc/deb
	cd .cache/opencv-doc/deb && (apt-get download opencv-doc || (apt-get update -qq && apt-get download opencv-doc))
	dpkg-deb --fsys-tarfile .cache/opencv-doc/deb/opencv-doc_*.deb | tar -x -C .cache/opencv-doc --strip-components=7 ./usr/share/doc/opencv-doc/opencv4/html/handSrc.jpg ./usr/share/doc/opencv-doc/opencv4/html/handDst.jpg
	rm -rf .cache/opencv-doc/deb

perception: $(PSTAMP) $(HANDS)

test: lint perception browser
	$(BIN)/python -c "import dvmc.kernels, dvmc.sim.mujoco_world"  # (re)compile the kernels before workers start
	$(BIN)/python -m pytest -q -n 2 --dist loadfile --no-loadscope-reorder  # files in the order of tests/conftest.py

# The unit suite alone (no whole-workcell runs): seconds, not minutes
unit: $(STAMP)
	$(BIN)/python -m pytest -q -m "not world"

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_control_cycle.py

clean:
	rm -rf $(VENV) results build src/*.egg-info
