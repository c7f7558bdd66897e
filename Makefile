# Two commands do everything on a fresh machine: `make run` and `make test`.
VENV   := .venv
PY     := $(VENV)/bin/python
DREAM  := $(VENV)/bin/dream
STAMP  := $(VENV)/.installed

.PHONY: setup run explore test test-slow lint bench faults clean

setup: $(STAMP)

# The venv is created only when missing; torch is pinned first so that no CUDA build is pulled.
$(VENV)/bin/python:
	python3.11 -m venv $(VENV) || python3 -m venv $(VENV)

$(STAMP): $(VENV)/bin/python pyproject.toml
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

run: setup
	$(DREAM) run

# The same three robots mapping the arena: goals from the frontiers of their shared map.
explore: setup
	$(DREAM) run --mission explore

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

# The layers (pyproject's import contract), lint and format, and the type check; CI runs it before the tests.
lint: setup
	$(VENV)/bin/lint-imports
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy

bench: setup
	$(DREAM) bench system

# Every fault scenario on 10 seeds and 20 nemesis missions (about two hours); writes docs/reliability.md.
faults: setup
	$(DREAM) faults all --seeds 10 --nemesis 20

clean:
	rm -rf $(VENV) .pytest_cache
