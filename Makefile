# ilsg — the commands the README names. Every target installs first (quick when nothing changed).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.ilsg-installed

.PHONY: install run test services ui bench clean-data

install: $(STAMP)

# Re-install only when the project's dependencies changed (the package itself is editable).
$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[dev]'
	@touch $(STAMP)

## The main job: the whole asset graph on the quick profile (synthetic drop if landing/ is empty).
run: install
	$(BIN)/ilsg --profile quick run

## The test suite (what CI runs), against real services: Debian's PostgreSQL 15 server (a throwaway
## cluster per session) and Chromium with its chromedriver (the UI's browser test). Missing ones are
## installed with apt-get when run as root; otherwise it says how, and stops: the tests never skip them.
test: install services
	$(BIN)/python -m pytest

PG_BINDIR := $(shell pg_config --bindir 2>/dev/null || echo /usr/lib/postgresql/15/bin)
SERVICES_PRESENT = test -x $(PG_BINDIR)/initdb -a -x $(PG_BINDIR)/pg_ctl \
	-a -x /usr/bin/chromium -a -x /usr/bin/chromedriver

services:
	@if ! $(SERVICES_PRESENT); then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    echo "installing what the tests use: postgresql-15 chromium chromium-driver (Debian) ..."; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql-15 chromium chromium-driver; \
	  else \
	    echo "the tests need Debian's PostgreSQL 15 server and Chromium with its driver:" >&2; \
	    echo "  sudo apt-get install -y postgresql-15 chromium chromium-driver" >&2; exit 1; \
	  fi; \
	fi

## The Dagster UI on http://127.0.0.1:3000 (instance under the data root, or in PostgreSQL with
## ILSG_POSTGRES_URL set: `ilsg ui` says which).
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
	$(BIN)/ilsg bench train --algo bcq --seeds 2 --json
	$(BIN)/ilsg bench tune --json
	$(BIN)/ilsg bench pool --json

## Remove everything produced under the data root (.ilsg/ unless ILSG_HOME is set).
clean-data:
	rm -rf $${ILSG_HOME:-.ilsg}
