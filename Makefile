# `make demo` / `make test` / `make bench` set up .venv from nothing when needed.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test bench faults lint clean sitl

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "Python 3.11+ needed, found " + sys.version' 
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[sim,dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/tuav demo

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 --dist loadgroup -q

bench: $(STAMP)
	$(BIN)/python -m benchmarks.run

faults: $(STAMP)
	$(BIN)/python -m benchmarks.run faults

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) .pytest_cache

# The tests on the real autopilots (ArduCopter SITL, PX4 SIH from ../shared/sitl); they say so when
# the binaries are missing. One worker: each SITL already takes a core.
sitl: $(STAMP)
	$(BIN)/python -m pytest -m sitl -q -p no:cacheprovider
