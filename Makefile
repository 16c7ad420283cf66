# Two commands do all the set-up (a virtual environment in .venv, agvfmu installed editable):
#   make paper   builds the FMUs and co-simulates the paper's experiments (results/)
#   make test    runs the whole test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: paper test test-fast build wheel clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

paper: $(STAMP)
	$(BIN)/agvfmu paper --out results

test: $(STAMP)
	$(BIN)/python -m pytest

# before every commit: no FMU build, nothing in real time, no SITL, nothing slow
test-fast: $(STAMP)
	$(BIN)/python -m pytest -m "not build and not realtime and not sitl and not slow"

build: $(STAMP)
	$(BIN)/agvfmu build --out build

wheel: $(STAMP)
	$(BIN)/python -m pip wheel --no-deps --quiet -w dist .

clean:
	rm -rf results dist .setuptools-build build/*.fmu build/*.ssp
