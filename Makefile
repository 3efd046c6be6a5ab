PY ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install test lint typecheck unit run bench clean

# Installing is a prerequisite of every target, so `make run` and `make test`
# work on a fresh clone. torch goes first, pinned, so that the bounded
# requirement in the torch extra never pulls a multi-GB CUDA build.
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install torch==2.13.0
	$(BIN)/pip install -e '.[dev,torch]'
	touch $(STAMP)

install: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check pgg services scripts tests bench

typecheck: $(STAMP)
	$(BIN)/mypy pgg services scripts
	$(BIN)/python scripts/gen_protos.py --check

unit: $(STAMP)
	$(BIN)/pytest

test: lint typecheck unit

run: $(STAMP)
	$(BIN)/pgg serve

bench: $(STAMP)
	$(BIN)/python bench/throughput.py

clean:
	rm -rf $(VENV) build *.egg-info .mypy_cache .pytest_cache .ruff_cache .hypothesis
