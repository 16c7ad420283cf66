# Two commands do all the set-up (a virtual environment in .venv, agvfmu installed editable):
#   make paper   builds the FMUs and co-simulates the paper's experiments (results/)
#   make test    runs the whole test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: paper test test-fast build wheel clean

# everything: the extras (native: zig; tune: Dask; plot: matplotlib) and the test tools. pip
# prints what it collects and installs (a few minutes on a fresh clone), so the step is not silent.
$(STAMP): pyproject.toml
	@echo "make: setting up $(VENV) (a virtual environment with agvfmu and all its extras) ..."
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade --progress-bar off pip
	$(BIN)/python -m pip install --progress-bar off -e '.[all,test]'
	touch $(STAMP)
	@echo "make: $(VENV) is ready"

paper: $(STAMP)
	@echo "make: building the FMUs and co-simulating the paper's experiments into results/ ..."
	$(BIN)/agvfmu paper --out results

# on every core (pytest-xdist; the FMUs are built once for all workers), then what runs in real
# time or drives SITL on its own, so no other test's load is on its clock
test: $(STAMP)
	$(BIN)/python -m pytest -n auto -m "not realtime and not sitl"
	$(BIN)/python -m pytest -m "realtime or sitl"

# before every commit: no FMU build, nothing in real time, no SITL, nothing slow
test-fast: $(STAMP)
	$(BIN)/python -m pytest -n auto -m "not build and not realtime and not sitl and not slow"

build: $(STAMP)
	$(BIN)/agvfmu build --out build

wheel: $(STAMP)
	$(BIN)/python -m pip wheel --no-deps --quiet -w dist .

clean:
	rm -rf results dist .setuptools-build build/*.fmu build/*.ssp
