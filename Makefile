# Set-up-free entry points, each installing what it needs into .venv (sizes: README.md):
# `make demo` runs the pipeline on a synthetic recording (the core install, no torch),
# `make train-demo` trains and evaluates LookOut on synthetic streets (adds the `train`
# extra; a few minutes on 2 cores), `make test` runs the tests (adds the `dev` extra).
PY ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
# One stamp per install; each lists what it depends on, so no target skips an install
# that it (or a later target) needs, and editing pyproject.toml reinstalls.
CORE := $(VENV)/.installed-core
TRAIN := $(VENV)/.installed-train
DEV := $(VENV)/.installed-dev
DEPS := pyproject.toml requirements/nodeps.txt requirements/dev-nodeps.txt requirements/sources.txt

.PHONY: venv demo train-demo results test lint bench clean

$(CORE): $(DEPS)
	@command -v apt-get >/dev/null && ! ldconfig -p | grep -q libusb-1.0.so.0 && \
	  (apt-get update -qq && apt-get install -y -qq libusb-1.0-0) || true
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e .
	$(BIN)/pip install -q --no-deps -r requirements/nodeps.txt
	touch $@

$(TRAIN): $(CORE)
	$(BIN)/pip install -q -e '.[train]'
	touch $@

$(DEV): $(CORE)
	$(BIN)/pip install -q -e '.[dev]'
	$(BIN)/pip install -q --no-deps -r requirements/dev-nodeps.txt
	$(BIN)/pip download -q --no-deps -d $(VENV)/sources -r requirements/sources.txt
	touch $@ $(TRAIN)

venv: $(CORE)

demo: $(CORE)
	$(BIN)/and-build demo --out demo-output --overwrite

train-demo: $(TRAIN)
	$(BIN)/and-train demo --out train-demo-output --overwrite

results: $(TRAIN)
	$(BIN)/python bench/results.py --out out/results --docs docs/results.md

test: $(DEV)
	$(BIN)/python -m pytest -q

lint: $(DEV)
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

bench: $(CORE)
	$(BIN)/python bench/ingest.py

clean:
	rm -rf $(VENV) demo-output train-demo-output
