# `make demo` and `make test` work on a fresh machine with only Python >= 3.11:
# they create .venv when it is missing and install the project with its dev extras.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.formsafe-installed
OUT    ?= demo-out
# pytest-xdist workers for make test: one per core plus one: the subprocess tests (the README tour, the
# CLI) and the few real-time flight tests wait on other processes (the lockstep flights do not)
JOBS   ?= $(shell echo $$(( $$(nproc 2>/dev/null || echo 1) + 1 )))

.PHONY: demo test bench install clean chromium kernels mutation

# Python caches compiled modules in __pycache__ (git ignores it) even where the environment says
# not to: make test starts ~250 Python processes, and without the cache each compiles formsafe's
# modules again and every pytest worker rewrites every test module again (collection 8.5 s → 3.4 s
# of CPU per worker, each formsafe process ≈ 0.15 s less).
unexport PYTHONDONTWRITEBYTECODE

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "formsafe needs Python >= 3.11 (set PYTHON=...)")'
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

install: $(STAMP)

# Numba compiles the kernels at first use into its cache beside the sources: once here, in one
# process, and not in every pytest worker at once (a fresh clone: ~40 s of CPU once, not three times).
kernels: $(STAMP)
	@$(BIN)/python -m analysis.kernels

demo: $(STAMP) kernels
	$(BIN)/formsafe demo --out $(OUT) --overwrite
	@echo "open $(OUT)/index.html"

# The certification report test opens report.html in headless Chromium: installed here when
# missing and possible (Debian's package, as root), else `make test` stops with the one command to run.
chromium:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    echo "installing Debian's chromium for the report test"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; \
	  else echo "make test needs Chromium for the report test: run  sudo apt-get install -y chromium"; exit 1; fi; }

test: $(STAMP) chromium kernels
	$(BIN)/python -m pytest -q -n $(JOBS) --dist worksteal

bench: $(STAMP) kernels
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

# Mutation testing (not part of make test or CI: minutes per module on 2 cores): mutmut makes one
# deliberate error at a time in each module of mutation/modules.toml and runs the tests that cover
# it; prints killed/total per module.  make mutation MODULES=analysis/monitor.py runs one module;
# results are kept in build/mutation/ (a rerun only tests what is new; MUTATION_ARGS=--fresh forgets them).
MODULES ?=
MUTATION_ARGS ?=
mutation: $(STAMP) kernels
	$(BIN)/python mutation/run.py --jobs $$(nproc 2>/dev/null || echo 1) $(MUTATION_ARGS) $(MODULES)

clean:
	rm -rf $(OUT) build *.egg-info .pytest_cache
