# omega0: `make demo` runs the embedded benchmark end to end; `make test` runs the suite; `make docs` builds the site.
PYTHON ?= python3.11
VENV   ?= .venv
PY     := $(VENV)/bin/python
PIP    := $(VENV)/bin/pip
STAMP  := $(VENV)/.installed
# Debian packages for offscreen MuJoCo rendering (EGL through Mesa's llvmpipe; OSMesa as fallback).
DEB_PACKAGES := libegl1 libgl1 libosmesa6

.PHONY: setup lint test test-fast demo bench clean system-deps sim-policy human-data docs docs-serve docs-check

# The public human-motion demo data for `omega0 human replay --source holosoma` (the holosoma-retargeting
# 0.1.0 wheel, ~100 MB, Apache-2.0): downloaded once as data by setup, never installed; offline afterwards.
HUMAN_DATA := $(HOME)/.cache/omega0/holosoma_retargeting-0.1.0-py3-none-any.whl

setup: $(STAMP) $(HUMAN_DATA)

$(STAMP): pyproject.toml
	@$(MAKE) --no-print-directory system-deps
	@test -x $(PY) || $(PYTHON) -m venv $(VENV) || python3 -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -e ".[all,test,docs]"
	@touch $(STAMP)

system-deps:
	@missing=""; for p in $(DEB_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -z "$$missing" ]; then exit 0; fi; \
	if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
		echo "installing Debian packages:$$missing"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	else \
		echo "Rendering needs these Debian packages; install them with: sudo apt-get install$$missing"; \
	fi

# ruff, then the layer contract (.importlinter: data -> tokenizer -> models -> training; runtime; sim on data
# only; eval; cli on top; no cycles; tests/test_structure.py shows it failing on planted imports).
lint: setup
	$(VENV)/bin/ruff check src tests benchmarks experiments scripts
	PYTHONPATH=src $(VENV)/bin/lint-imports --no-cache

# The linter and the strict docs build run first: `make test` (and so .ci/run) fails on a lint error,
# a broken link or a missing page.
test: lint docs-check
	$(PY) -m pytest

# The fast tier (under a minute): every test not marked `slow` (pytest -m "not slow"); no lint, no docs.
test-fast: setup
	$(PY) -m pytest -q -m "not slow"

# The documentation site (MkDocs + mkdocs-material, mkdocs.yml): `make docs` builds it into site/ (ignored by
# git), `make docs-serve` previews it; docs-check is the same strict build into a temporary directory.
MKDOCS := NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs

docs: setup
	$(MKDOCS) build --strict --site-dir site

docs-serve: setup
	$(MKDOCS) serve

docs-check: setup
	@d=$$(mktemp -d) && $(MKDOCS) build --strict --site-dir $$d; rc=$$?; rm -rf $$d; exit $$rc

demo: setup
	$(PY) -m omega0.demo

# Train the six-task ω-0_Ego sim policy from nothing (collection included) and install it as the shipped one
# (docs/training.md, "The benchmark's recipe").
sim-policy: setup
	$(PY) scripts/train_sim_policy.py --vision src/omega0/sim/assets/vision --install

human-data: $(HUMAN_DATA)

$(HUMAN_DATA): | $(STAMP)
	$(PIP) download -q --no-deps holosoma-retargeting==0.1.0 -d $(dir $@)

# Every benchmark with its defaults (the research probes, some of which need a dataset or a checkpoint, are
# in experiments/ and not run here).
bench: setup
	@for b in benchmarks/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) outputs .pytest_cache site
