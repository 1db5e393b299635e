# Set-up-free entry points: `make demo` runs the pipeline on a synthetic recording,
# `make train-demo` trains and evaluates LookOut on synthetic streets (a few minutes),
# `make test` runs the tests. Both create the virtual environment first.
PY ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv demo train-demo results test lint bench clean

$(STAMP): pyproject.toml requirements/nodeps.txt
	@command -v apt-get >/dev/null && ! ldconfig -p | grep -q libusb-1.0.so.0 && \
	  (apt-get update -qq && apt-get install -y -qq libusb-1.0-0) || true
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	$(BIN)/pip install -q --no-deps -r requirements/nodeps.txt
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/and-build demo --out demo-output --overwrite

train-demo: $(STAMP)
	$(BIN)/and-train demo --out train-demo-output --overwrite

results: $(STAMP)
	$(BIN)/python bench/results.py --out out/results --docs docs/results.md

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

bench: $(STAMP)
	$(BIN)/python bench/ingest.py

clean:
	rm -rf $(VENV) demo-output train-demo-output
