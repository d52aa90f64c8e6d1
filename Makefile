# Two entry points: `make test` (the suite) and `make demo` (the headless demo bake).
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: test test-fast test-matrix test-4.2 test-4.5 test-5.0 test-5.3 bench demo viewer report venv clean

venv: $(STAMP)

$(STAMP): requirements.txt requirements/common.txt
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found (Python 3.11 is required by bpy==5.0.1)"; exit 1; }
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt
	touch $(STAMP)

## The whole suite, slow tests included, headless, on the newest Blender release this machine
## has the Python for (5.3.1 on Python 3.13; else 5.0.1), in its own .venv-<leg>.
test:
	bash scripts/setup_viewer.sh --no-apt
	bash scripts/matrix.sh newest

## Everything except tests marked slow, on the same release.
test-fast:
	bash scripts/matrix.sh newest -- -q -m "not slow"

## The headless demo: builds, bakes and renders a scene into out/ and exports out/demo.glb.
demo: $(STAMP)
	$(PY) scripts/demo.py --out out

## The three.js viewer (viewer/): installs its npm packages from the lockfile, serves the
## repository on localhost and prints the address of out/demo.glb in it (make demo first).
VIEWER_PORT ?= 8000
viewer:
	bash scripts/setup_viewer.sh --no-apt
	@echo "PRT viewer: http://localhost:$(VIEWER_PORT)/viewer/?model=../out/demo.glb  (Ctrl+C stops it)"
	python3 -m http.server $(VIEWER_PORT) --bind 127.0.0.1

## The error-versus-run-time report against Cycles, written to docs/report/.
report: $(STAMP)
	$(PY) scripts/report.py

## The whole suite on every release of the matrix (4.2 LTS, 4.5 LTS, 5.0.1, 5.3.1), each in
## its own .venv-<leg> made from requirements/bpy-<leg>.txt; `make test-4.2` etc. run one leg.
test-matrix:
	bash scripts/matrix.sh

test-4.2 test-4.5 test-5.0 test-5.3:
	bash scripts/matrix.sh $(@:test-%=%)

bench: $(STAMP)
	$(PY) scripts/bench_sh.py

clean:
	rm -rf $(VENV) .venv-4.2 .venv-4.5 .venv-5.0 .venv-5.3 dist out .pytest_cache viewer/node_modules
