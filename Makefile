# One-command entry points (see README.md).  Everything runs from a local venv.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# VS Code's TextMate engine, for tests/interop/test_textmate_grammar.py (skipped without npm).
TM_TEST  := editors/textmate/test
TM_STAMP := $(TM_TEST)/node_modules/.installed

.PHONY: setup bytecode demo test test-slow docs bench clean reproduce

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test,gym,lsp,docs,storm,dask,mpi]'
	touch $(STAMP)

$(TM_STAMP): $(TM_TEST)/package.json $(TM_TEST)/package-lock.json
	@if command -v npm >/dev/null 2>&1; then \
		npm ci --prefix $(TM_TEST) --no-audit --no-fund --silent && touch $@ \
		|| echo "npm ci failed: tests/interop/test_textmate_grammar.py will skip its engine tests"; \
	else echo "npm not found: tests/interop/test_textmate_grammar.py will skip its engine tests"; fi

# Byte-compile the package: an editable install leaves that to the first import, which writes nothing
# when PYTHONDONTWRITEBYTECODE is set, and then every mdpdsl process compiles ~50 modules afresh (~0.1 s
# of start-up).  Quick when nothing changed.
bytecode: $(STAMP)
	@$(BIN)/python -m compileall -q mdpdsl

setup: $(STAMP) $(TM_STAMP) bytecode

demo: $(STAMP) bytecode
	@mkdir -p out
	$(BIN)/mdpdsl solve examples/rover_visit.mdp --at x=6,y=7
	$(BIN)/mdpdsl solve examples/rover_visit.mdp --bilevel -o out/mission.npz --force
	$(BIN)/mdpdsl plan examples/rover_visit.mdp --policy out/mission.npz --from x=2,y=9,t=5,visited[2]=true

# The suite runs on TEST_WORKERS pytest-xdist workers (CI's machine has 2 cores; `make test TEST_WORKERS=0` runs it
# in one process).  loadgroup keeps the tests that share a module's fixture on one worker (tests/conftest.py).
TEST_WORKERS ?= 2

test: $(STAMP) $(TM_STAMP) bytecode
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadgroup

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m slow

docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

reproduce: $(STAMP)
	bench/reproduce_paper.sh

clean:
	rm -rf $(VENV) build dist *.egg-info .pytest_cache $(TM_TEST)/node_modules
