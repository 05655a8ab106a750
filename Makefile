PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
BASE_STAMP := $(VENV)/.installed-base
DEMO_DIR ?= demo_output

.PHONY: venv test demo bench lint clean

# The library and its commands (what make demo needs), then the test tools and export runtimes.
$(BASE_STAMP): setup.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e .
	touch $(BASE_STAMP)

$(STAMP): $(BASE_STAMP)
	$(PY) -m pip install --quiet -e '.[dev,deploy]'
	touch $(STAMP)

venv: $(STAMP)

# pytest exits 5 when it collects nothing; that must not pass as green. The test files run on
# TEST_WORKERS processes (pytest-xdist; one file stays on one process, so module fixtures are built
# once); TEST_WORKERS=0 runs them in this process. The slowest tests are listed at the end.
TEST_WORKERS ?= 2
test: $(STAMP)
	TF_CPP_MIN_LOG_LEVEL=3 $(PY) -m pytest -q -ra -n $(TEST_WORKERS) --dist loadfile --durations=15 tests; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "no tests collected: failing"; exit 1; fi; exit $$rc

demo: $(BASE_STAMP)
	TF_CPP_MIN_LOG_LEVEL=3 bash scripts/demo.sh $(PY) $(DEMO_DIR)

bench: $(STAMP)
	TF_CPP_MIN_LOG_LEVEL=3 $(PY) -m pytest -q -m large tests

# The layout check (shared/DESIGN.md's rules: no cycles, no library imports of a command, sizes)
# comes with the steering repository's shared/ folder beside the checkout.
STRUCTURE_CHECK ?= ../shared/tools/structure_check.py
lint: $(STAMP)
	$(PY) -m ruff check .
	if [ -f $(STRUCTURE_CHECK) ]; then $(PY) $(STRUCTURE_CHECK); else echo "no $(STRUCTURE_CHECK): layout check skipped"; fi

clean:
	rm -rf $(VENV) $(DEMO_DIR)
