# ilsg — the commands the README names. Every target installs first (quick when nothing changed).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.ilsg-installed

.PHONY: install run test ui bench clean-data

install: $(STAMP)

# Re-install only when the project's dependencies changed (the package itself is editable).
$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	@touch $(STAMP)

## The main job: the whole asset graph on the quick profile (synthetic drop if landing/ is empty).
run: install
	$(BIN)/ilsg --profile quick run

## The test suite (what CI runs).
test: install
	$(BIN)/python -m pytest

## The Dagster UI on http://127.0.0.1:3000 (instance under the data root).
ui: install
	$(BIN)/ilsg ui

## Benchmarks, each next to its reference in the same run (the training one against d3rlpy,
## the optional `bench` extra, installed here and nowhere else).
bench: install
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[dev,bench]'
	$(BIN)/ilsg bench ingest --minutes 60 --json
	$(BIN)/ilsg bench mdp --minutes 60 --json
	$(BIN)/ilsg bench sim --duration 600 --json
	$(BIN)/ilsg bench train --json

## Remove everything produced under the data root (.ilsg/ unless ILSG_HOME is set).
clean-data:
	rm -rf $${ILSG_HOME:-.ilsg}
