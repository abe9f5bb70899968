# Two commands on a fresh machine: `make dataset` and `make test`.
# Each first does the set-up (system libraries, then .venv with the project installed);
# re-running is fast because the venv is rebuilt only when pyproject.toml changes.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
export PYOPENGL_PLATFORM := osmesa
export PYTHONUNBUFFERED := 1

.PHONY: setup sysdeps dataset test bench clean

setup: sysdeps $(STAMP)

sysdeps:
	@bash scripts/install-sysdeps.sh

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q -e '.[test]'
	$(BIN)/python -m pip check
	@touch $(STAMP)

## Build the demo mesh library (when meshes/ holds no objects).
dataset: setup
	$(BIN)/synthgen meshes demo --if-empty

test: setup
	$(BIN)/python -m pytest -q

bench: setup
	$(BIN)/python -m bench

clean:
	rm -rf runs .pytest_cache
