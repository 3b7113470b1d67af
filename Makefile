# All set-up happens here: `make demo` and `make test` create .venv from the
# hash-locked environment.lock on first use, so a fresh machine needs only
# Python 3.11 and make.

PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out

.PHONY: venv demo test test-browser lab lock samples clean

venv: $(STAMP)

$(STAMP): environment.lock pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info[:2] == (3, 11), "Python 3.11 is required, found " + sys.version.split()[0]'
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --require-hashes -r environment.lock
	$(BIN)/python -m pip install --quiet --no-build-isolation --no-deps -e .
	touch $(STAMP)

## The main job on the bundled data; results go to $(OUT)/.
demo: $(STAMP)
	$(BIN)/python -m needleloc.mainjob --out $(OUT)

## The whole test suite.
test: $(STAMP)
	$(BIN)/python -m pytest

## Browser check: a widget notebook in JupyterLab in headless Chromium, a slider moved
## (needs Debian's chromium + chromium-driver; .ci/run installs them when missing).
test-browser: $(STAMP)
	$(BIN)/python tests/browser_check.py --out $(OUT)/browser

## JupyterLab on the teaching notebooks.
lab: $(STAMP)
	$(BIN)/jupyter lab --notebook-dir=notebooks

## Regenerate environment.lock from pyproject.toml (needs `uv`: pip install uv).
lock:
	uv pip compile pyproject.toml --extra test --extra build --universal \
	    --python-version 3.11 --generate-hashes --no-header -o environment.lock

## Regenerate data/samples and data/sequence with PyMUST (~10 + ~4 min on 2 cores;
## not needed to run or test).
# PyMUST goes into its own venv, .venv-sim, so the test venv stays exactly the lock.
samples:
	test -x .venv-sim/bin/python || $(PYTHON) -m venv .venv-sim
	.venv-sim/bin/python -m pip install --quiet --require-hashes -r environment.lock
	.venv-sim/bin/python -m pip install --quiet "pymust==0.1.9"
	.venv-sim/bin/python data/generate_samples.py --jobs 2
	.venv-sim/bin/python data/generate_sequence.py

clean:
	rm -rf $(VENV) .venv-sim $(OUT) .pytest_cache .hypothesis *.egg-info
