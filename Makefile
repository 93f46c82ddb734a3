# The two quick-start commands (README): `make demo` and `make test`. Both set up .venv from pinned
# requirements first, so they work on a fresh machine with only python3 (3.10+) on PATH.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.gaussedit-installed
PLUGINS := plugins/gaussedit-cpu plugins/gaussedit-gsplat plugins/gaussedit-onnx
PYTEST_ARGS ?=

.PHONY: setup demo test bench dist clean

setup: $(STAMP)

$(STAMP): requirements/ci.txt pyproject.toml $(wildcard plugins/*/pyproject.toml)
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements/ci.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps --no-build-isolation -e . $(addprefix -e ,$(PLUGINS))
	$(PY) -m gaussedit_cpu.warmup
	touch $@

demo: setup
	$(VENV)/bin/gaussedit demo --out demo-output --force

# pytest's exit code 5 (no tests collected) is a failure here: an empty suite must never pass.
test: setup
	@$(PY) -m pytest -n 2 $(PYTEST_ARGS); code=$$?; \
	if [ $$code -eq 5 ]; then echo "pytest collected no tests" >&2; exit 1; fi; exit $$code

bench: setup
	$(PY) benchmarks/render.py
	$(PY) benchmarks/edit.py
	$(PY) benchmarks/guidance.py

# Wheels and sdists of the core and of each first-party plugin (docs/install.md), in dist/.
dist: setup
	rm -rf dist
	for project in . $(PLUGINS); do $(PY) -m build --no-isolation --outdir dist $$project || exit 1; done

clean:
	rm -rf $(VENV) demo-output .pytest_cache dist
