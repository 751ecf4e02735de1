# Pothole Edge: the README's commands. Each target makes its own virtual environment.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test eval lint venv clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/pothole demo

lint: $(STAMP)
	$(BIN)/ruff check edge drivers services tools tests
	$(BIN)/ruff format --check edge drivers services tools tests
	$(BIN)/mypy

test: lint
	$(BIN)/python -m pytest tests

eval: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[plots]'
	mkdir -p out
	$(BIN)/pothole eval --drives 9 --potholes 12 --speeds 30,40,50 --json --plots docs/measured > out/eval.json
	$(BIN)/pothole bench --json > out/bench.json
	$(BIN)/python -m tools.measured --eval out/eval.json --bench out/bench.json --readme README.md --plots docs/measured

clean:
	rm -rf $(VENV) build *.egg-info
