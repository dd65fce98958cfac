# Two commands that work on a fresh machine with python3 and pip:
#   make demo   - the main job on the embedded simulator
#   make test   - the whole test suite (installs every extra)
#   make lint   - ruff and the import-layers contract (CI runs it too)
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
DEMO_OUT ?= demo_out
# the suite in this many worker processes, a test module each at a time (its fixtures built once); 2 = the project's cores
TEST_JOBS ?= 2

EXTRAS := rl,bridge,cockpit,ray,test,lint,bench

.PHONY: demo test lint install install-test browser bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(VENV)/.installed: $(BIN)/python pyproject.toml
	$(BIN)/pip install -q -e '.[rl]'
	touch $@

$(VENV)/.installed-test: $(BIN)/python pyproject.toml
	$(BIN)/pip install -q -e '.[$(EXTRAS)]'
	touch $@ $(VENV)/.installed

install: $(VENV)/.installed
install-test: $(VENV)/.installed-test

# the cockpit's tests drive a real browser: Chromium and its driver from the system's packages
browser:
	@if ! command -v chromium >/dev/null || ! command -v chromedriver >/dev/null; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q chromium chromium-driver; \
	  else \
	    echo "Chromium is missing: sudo apt-get install chromium chromium-driver (the browser tests are skipped without it)"; \
	  fi; \
	fi

demo: $(VENV)/.installed
	$(BIN)/drivelab demo --out $(DEMO_OUT)

test: $(VENV)/.installed-test browser
	$(BIN)/python -m pytest -q -n $(TEST_JOBS) --dist loadfile

lint: $(VENV)/.installed-test
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks
	$(BIN)/lint-imports

bench: $(VENV)/.installed-test
	$(BIN)/python benchmarks/sim_speed.py

clean:
	rm -rf $(VENV) $(DEMO_OUT)
