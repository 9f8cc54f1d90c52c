# Two commands do everything on a fresh machine: `make demo` and `make test`.
# Each bootstraps the virtual environment in $(VENV) if it is missing or stale.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.roofopt-installed
MOVIZ := moviz==0.4.5

.PHONY: setup demo test bench clean-cache

$(STAMP): requirements.txt pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps $(MOVIZ)
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .
	touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(PY) -m roofopt demo --out runs/demo

# one worker per core; tests that share a DDS domain are one group on one worker
test: setup
	$(PY) -m pytest -n auto --dist loadgroup

bench: setup
	$(PY) benchmarks/bench_retarget.py
	$(PY) benchmarks/bench_refine.py
	$(PY) benchmarks/bench_mesh_roof.py
	$(PY) benchmarks/bench_env.py
	$(PY) benchmarks/bench_recipes.py
	$(PY) benchmarks/bench_warp.py
	$(PY) benchmarks/bench_execute.py

clean-cache:
	rm -rf .cache
