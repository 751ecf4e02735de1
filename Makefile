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
	$(BIN)/mypy

test: lint
	$(BIN)/python -m pytest tests

eval: $(STAMP)
	$(BIN)/pothole eval --drives 10 --speeds 30,40,50 --json

clean:
	rm -rf $(VENV) build *.egg-info
