# The two set-up commands: `make demo` and `make test`. Both create .venv on first use.
VENV    := .venv
PY      := $(VENV)/bin/python
PIP     := $(PY) -m pip install --quiet --disable-pip-version-check

.PHONY: demo test lint mutation clean

$(PY):
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

demo: $(PY)
	$(PIP) -e .
	$(VENV)/bin/safetrack run paper-n5m5

test: $(PY)
	$(PIP) -e '.[all,dev]'
	$(PY) -m pytest -q

lint: $(PY)
	$(PIP) 'ruff>=0.5'
	$(VENV)/bin/ruff check src tests examples
	$(VENV)/bin/ruff format --check src tests examples

# Mutation testing of the core modules ([tool.mutmut] in pyproject.toml); not in CI: it
# takes a while. `mutmut results` lists the survivors, `mutmut show NAME` one of them.
mutation: $(PY)
	$(PIP) -e '.[all,dev]' 'mutmut>=3.8'
	$(VENV)/bin/mutmut run
	$(PY) tools/mutation_scores.py

clean:
	rm -rf results .pytest_cache mutants
