# facevis: the two commands of the README are `make demo` and `make test`.
# Set-up is idempotent: the venv is rebuilt only when the package metadata changes.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.facevis-installed
SYSTEM_STAMP := $(VENV)/.system-checked
BROWSER_STAMP := $(VENV)/.browser-checked
export VTK_DEFAULT_OPENGL_WINDOW ?= vtkEGLRenderWindow

.PHONY: setup demo test lint pytest docs bench fuzz clean

setup: $(SYSTEM_STAMP) $(STAMP)

$(SYSTEM_STAMP): tools/check-system.sh
	@tools/check-system.sh
	@mkdir -p $(VENV) && touch $@

$(BROWSER_STAMP): tools/check-browser.sh
	@tools/check-browser.sh
	@if command -v chromium >/dev/null || command -v chromium-browser >/dev/null; then mkdir -p $(VENV) && touch $@; fi

$(STAMP): setup.cfg pyproject.toml constraints.txt
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e ".[dev,marks]"
	@touch $@

demo: setup
	$(BIN)/facevis run sample_data/digital_speaker --out out/demo

test: setup lint pytest docs

lint: setup
	$(BIN)/ruff check facevis apps tests benchmarks docs tools

pytest: setup $(BROWSER_STAMP)
	$(BIN)/python -m pytest

docs: setup
	$(BIN)/python -m sphinx -W --keep-going -q -b html docs out/docs

bench: setup
	$(BIN)/python benchmarks/run.py

# the error-contract campaign (docs/errors.rst): damaged inputs against every verb, ~25 min on 2 cores
fuzz: setup
	$(BIN)/python tools/fuzz.py

clean:
	rm -rf out build *.egg-info .pytest_cache
