# All set-up happens here: `make demo` and `make test` create .venv from the
# hash-locked environment.lock on first use, so a fresh machine needs only
# Python 3.11 and make.

PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out

HYBRID := data/hybrid/.generated

.PHONY: venv demo test test-browser lab lock samples hybrid clean

# Install exactly a hash-locked file into a venv, nothing the resolver would pick on the
# day (--no-deps), then `pip check`: a lock that misses a package fails here, loudly.
# $(1): the venv directory, $(2): the lock file.
define install_lock
	$(1)/bin/python -m pip install --quiet --require-hashes --no-deps -r $(2)
	$(1)/bin/python -m pip check
endef

venv: $(STAMP)

# The stamp is written last: a bootstrap that fails half-way leaves no stamp, and the
# next `make` builds the venv again from empty (--clear), so no half-made venv is ever
# taken for a finished one; `make clean` removes it altogether.
$(STAMP): environment.lock pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info[:2] == (3, 11), "Python 3.11 is required, found " + sys.version.split()[0]'
	$(PYTHON) -m venv --clear $(VENV)
	$(call install_lock,$(VENV),environment.lock)
	$(BIN)/python -m pip install --quiet --no-build-isolation --no-deps -e .
	$(BIN)/python -m pip check
	touch $(STAMP)

## The hybrid sets: synthetic needles with exact truth drawn into the real frames of
## data/real (data/generate_hybrid.py, deterministic, a few seconds). Made here, not kept
## in git; made again when the generator, the frames or what it uses change.
hybrid: $(HYBRID)

$(HYBRID): $(STAMP) data/generate_hybrid.py data/scenes.py needleloc/synth.py needleloc/region.py \
		$(wildcard data/real/*/*.png)
	$(BIN)/python data/generate_hybrid.py
	touch $@

## The main job on the bundled data; results go to $(OUT)/, linked from $(OUT)/index.html
## (the rendered notebooks in $(OUT)/notebooks/ work offline: MathJax is copied beside them).
demo: $(STAMP) $(HYBRID)
	$(BIN)/python -m needleloc.mainjob --out $(OUT)

## The whole test suite.
test: $(STAMP) $(HYBRID)
	$(BIN)/python -m pytest

## Browser check: each of the 7 notebooks in JupyterLab in headless Chromium, all cells run
## (no error output), its first widget moved and its output changed; screenshots in
## $(OUT)/browser/<notebook>/ (about 3.5 min; needs Debian's chromium + chromium-driver,
## which .ci/run installs when missing). PYTHONPATH lets the kernels import the helper
## package that lives beside the notebooks (notebooks/coursework).
test-browser: $(STAMP)
	PYTHONPATH=$(CURDIR)/notebooks $(BIN)/python tests/browser_check.py --out $(OUT)/browser

## JupyterLab on the teaching notebooks.
lab: $(STAMP)
	$(BIN)/jupyter lab --notebook-dir=notebooks

## Regenerate environment.lock (from pyproject.toml) and data/sim.lock (from
## data/sim-requirements.in, PyMUST and what it needs, at the versions of environment.lock)
## with a pinned uv in .venv-lock, then prove that the new lock installs the way the
## bootstrap installs it, in a throw-away venv. Existing pins are kept; UPGRADE=1 moves
## every package to its newest release.
UV_VERSION := 0.13.15
UV_FLAGS   := --universal --python-version 3.11 --generate-hashes --no-header $(if $(UPGRADE),--upgrade)
lock:
	test -x .venv-lock/bin/uv || { $(PYTHON) -m venv .venv-lock && .venv-lock/bin/python -m pip install --quiet "uv==$(UV_VERSION)"; }
	.venv-lock/bin/uv pip compile pyproject.toml --extra test --extra build $(UV_FLAGS) -o environment.lock
	.venv-lock/bin/uv pip compile data/sim-requirements.in -c environment.lock $(UV_FLAGS) -o data/sim.lock
	$(PYTHON) -m venv --clear .venv-lockcheck
	$(call install_lock,.venv-lockcheck,environment.lock)
	$(call install_lock,.venv-lockcheck,data/sim.lock)
	rm -rf .venv-lockcheck

## Regenerate data/samples and data/sequence with PyMUST (~10 + ~4 min on 2 cores;
## not needed to run or test).
# PyMUST goes into its own venv, .venv-sim, installed from data/sim.lock exactly as the
# test venv is from environment.lock, so the test venv stays exactly the lock.
SIM_STAMP := .venv-sim/.installed
$(SIM_STAMP): data/sim.lock
	$(PYTHON) -m venv --clear .venv-sim
	$(call install_lock,.venv-sim,data/sim.lock)
	touch $(SIM_STAMP)

samples: $(SIM_STAMP)
	.venv-sim/bin/python data/generate_samples.py --jobs 2
	.venv-sim/bin/python data/generate_sequence.py

## Start over: removes every venv and every output (the next make re-creates them).
clean:
	rm -rf $(VENV) .venv-sim .venv-lock .venv-lockcheck $(OUT) data/hybrid .pytest_cache .hypothesis *.egg-info
