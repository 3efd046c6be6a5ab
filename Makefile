PY ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: install test lint typecheck unit run bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip

install: $(BIN)/python
	$(BIN)/pip install torch==2.13.0
	$(BIN)/pip install -e '.[dev,torch]'

lint: $(BIN)/python
	$(BIN)/ruff check pgg tests bench

typecheck: $(BIN)/python
	$(BIN)/mypy pgg

unit: $(BIN)/python
	$(BIN)/pytest

test: lint typecheck unit

run: $(BIN)/python
	$(BIN)/pgg demo

bench: $(BIN)/python
	$(BIN)/python bench/throughput.py

clean:
	rm -rf $(VENV) build *.egg-info .mypy_cache .pytest_cache .ruff_cache
