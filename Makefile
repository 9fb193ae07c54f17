# `make demo` / `make test` / `make bench` set up .venv from nothing when needed, from uv.lock only:
# exact versions and sha256 hashes of every package, no resolver at install time. `make lock`
# re-resolves the loose ranges of pyproject.toml and rewrites uv.lock (then commit it).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# uv, the installer, bootstrapped by pip from hashed wheels into a folder of its own (uv sync would
# remove it from .venv, which it keeps exactly as the lock says).
UV_DIR := .uv
UV     := $(UV_DIR)/bin/uv
EXTRAS := --extra sim --extra dev --extra cluster
# Use the Python found above, never one that uv downloads.
export UV_PYTHON_DOWNLOADS := never
export UV_PROJECT_ENVIRONMENT := $(VENV)

.PHONY: demo test bench faults lint lock clean sitl sitl-accuracy

$(UV): tools/uv-requirements.txt
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "Python 3.11+ needed, found " + sys.version'
	rm -rf $(UV_DIR)
	$(PYTHON) -m pip install --quiet --disable-pip-version-check --no-deps --require-hashes \
		--target $(UV_DIR) -r tools/uv-requirements.txt
	touch $(UV)

# Two steps: the locked dependencies (setuptools among them), then the project itself, built by
# that setuptools without build isolation ([tool.uv] in pyproject.toml).
$(STAMP): $(UV) uv.lock pyproject.toml
	$(UV) sync --quiet --frozen --python $(PYTHON) $(EXTRAS) --no-install-project
	$(UV) sync --quiet --frozen --python $(PYTHON) $(EXTRAS)
	$(VENV)/bin/python -m tools.compile_runtime_deps
	touch $(STAMP)

lock: $(UV)
	$(UV) lock --upgrade --python $(PYTHON)

demo: $(STAMP)
	$(BIN)/tuav demo

# The last line printed is the number of reruns (tests/conftest.py), also when it is 0.
test: $(STAMP)
	$(BIN)/python -m pytest -n 2 --dist loadgroup -q

bench: $(STAMP)
	$(BIN)/python -m benchmarks.run

faults: $(STAMP)
	$(BIN)/python -m benchmarks.run faults

# `uv lock --check` fails when pyproject.toml changed and uv.lock was not regenerated.
lint: $(STAMP)
	$(BIN)/ruff check .
	$(UV) lock --check --quiet --python $(PYTHON)

clean:
	rm -rf $(VENV) $(UV_DIR) .pytest_cache

# The tests on the real autopilots (ArduCopter SITL, PX4 SIH from ../shared/sitl); they say so when
# the binaries are missing. One worker: each SITL already takes a core.
sitl: $(STAMP)
	$(BIN)/python -m pytest -m sitl -q -p no:cacheprovider

# Short scenario-1, -2, -3 missions (5 battery sets each) on both SITLs vs `tuav simulate` (the
# hover-error model on PX4 SIH): results/sitl_accuracy.md. 30 flights, about half an hour.
sitl-accuracy: $(STAMP)
	$(BIN)/python -m sim.e2e.sitl_accuracy --out results/sitl_accuracy.md
