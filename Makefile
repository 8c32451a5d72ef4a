# The two set-up commands: `make demo` and `make test`. Both create .venv on first use.
VENV    := .venv
PY      := $(VENV)/bin/python
PIP     := $(PY) -m pip install --quiet --disable-pip-version-check

.PHONY: demo test quick lint mutation clean

$(PY):
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

demo: $(PY)
	$(PIP) -e .
	$(VENV)/bin/safetrack run paper-n5m5

test: $(PY)
	$(PIP) -e '.[all,dev]'
	$(PY) -m pytest -q

# Every test but those marked slow (real processes, Zenoh sessions, whole bench sections).
quick: $(PY)
	$(PIP) -e '.[all,dev]'
	$(PY) -m pytest -q -m "not slow"

# Lint, format and types ([tool.mypy] in pyproject.toml names the modules checked); mypy
# sees every extra, as the tests do, so that its verdict does not depend on what is installed.
lint: $(PY)
	$(PIP) -e '.[all,dev]'
	$(VENV)/bin/ruff check src tests examples
	$(VENV)/bin/ruff format --check src tests examples
	$(VENV)/bin/mypy

# Mutation testing of the core modules ([tool.mutmut] in pyproject.toml); not in CI: it
# takes a while. `mutmut results` lists the survivors, `mutmut show NAME` one of them.
mutation: $(PY)
	$(PIP) -e '.[all,dev]' 'mutmut>=3.8'
	$(VENV)/bin/mutmut run
	$(PY) tools/mutation_scores.py

clean:
	rm -rf results .pytest_cache mutants
