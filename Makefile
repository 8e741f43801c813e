# twinrig — quick start: `make demo`, then `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    ?= out

.PHONY: demo test bench lint venv clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/twinrig paper --out $(OUT)/paper

test: $(STAMP)
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) -m bench.run --out bench/results

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy paper bus runtime controller emulator supervisor twinrig bench

clean:
	rm -rf $(OUT) bench/results .pytest_cache .mypy_cache .ruff_cache
