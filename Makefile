# The two commands of the README: `make demo` and `make test`.
# Both create .venv if it is missing, install the pinned CPU torch and then the project, and are
# quiet and idempotent on a second run (the install is redone only when pyproject.toml changes).

PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.koopenv-installed
TORCH   = torch==2.13.0

.PHONY: setup demo test lint bench clean

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "koopenv needs Python >= 3.11")'
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@echo "installing $(TORCH) (CPU) and koopenv into $(VENV) (log: $(VENV)/install.log) ..."
	@$(PY) -m pip install -q --disable-pip-version-check $(TORCH) > $(VENV)/install.log 2>&1 \
		|| (tail -20 $(VENV)/install.log; exit 1)
	@$(PY) -m pip install -q --disable-pip-version-check -e '.[dev]' >> $(VENV)/install.log 2>&1 \
		|| (tail -20 $(VENV)/install.log; exit 1)
	@touch $(STAMP)

setup: $(STAMP)

demo: setup
	@$(PY) scripts/demo.py

lint: setup
	@$(VENV)/bin/ruff check --quiet .

test: lint
	@$(PY) -m pytest -q

bench: setup
	@$(PY) scripts/bench_dp.py

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache build *.egg-info
