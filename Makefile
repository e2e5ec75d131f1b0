# The two commands: `make demo` (set up .venv, reproduce the paper into results/) and `make test`.
#
# fbmm has a compiled part (fbmm._engine, C++17 on Pinocchio, see CMakeLists.txt). pip's default build isolation
# would build it in a new temporary environment every time, reconfiguring and recompiling everything; here the
# build requirements of pyproject.toml are installed into .venv once and the package is installed with
# --no-build-isolation, so the persistent build/<wheel tag>/ directory is reused and editing one .cpp recompiles
# that unit only. On a fresh machine this is still a build from nothing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
BUILD_REQS := $(VENV)/.build-requires
STAMP := $(VENV)/.installed
# Every native source, header and folder (a folder's time changes when a file is added or removed).
NATIVE := $(shell find fbmm/native controllers/native 2>/dev/null)
# The Python modules. The editable install maps every module to its file, so a module added, removed or renamed
# (sims/cli.py becoming the package sims/cli/) needs a reinstall; the list is rewritten only when it changes.
PYFILES := $(VENV)/.python-files
$(shell mkdir -p $(VENV) && find fbmm controllers sims -name '*.py' -not -path '*/__pycache__/*' | LC_ALL=C sort \
	> $(PYFILES).new && (cmp -s $(PYFILES).new $(PYFILES) || mv $(PYFILES).new $(PYFILES)); rm -f $(PYFILES).new)
# Print the build requirements: pyproject's [build-system] requires (`static`), or what the backend adds on this
# machine for an editable build (`editable`: CMake or Ninja from PyPI if the machine's are missing or too old).
PRINT_REQUIRES := import sys, build; b = build.ProjectBuilder("."); \
	r = b.get_requires_for_build("editable") if sys.argv[1] == "editable" else b.build_system_requires; \
	print("\n".join(sorted(r)))

.PHONY: demo test fuzz lint bench clean venv

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip

$(BUILD_REQS): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install build
	$(BIN)/python -c '$(PRINT_REQUIRES)' static > $@.txt
	$(BIN)/python -m pip install -r $@.txt
	$(BIN)/python -c '$(PRINT_REQUIRES)' editable > $@.txt
	$(BIN)/python -m pip install -r $@.txt
	touch $@

$(STAMP): $(BUILD_REQS) pyproject.toml CMakeLists.txt $(NATIVE) $(PYFILES)
	$(BIN)/python -m pip install --no-build-isolation -e '.[all]'
	touch $@

# Bytecode for the checkout's modules, as pip writes it for a regular (non-editable) install: an environment that
# sets PYTHONDONTWRITEBYTECODE (CI images often do) would otherwise compile every module again in every process
# (~0.3 s of each `fbmm` command's start). Only changed files are recompiled.
BYTECODE := $(BIN)/python -m compileall -q fbmm controllers sims

venv: $(STAMP)
	$(BYTECODE)

demo: $(STAMP)
	$(BYTECODE)
	$(BIN)/fbmm reproduce --out results

test: $(STAMP)
	$(BYTECODE)
	$(BIN)/python -m pytest

# Random exploration: every Hypothesis test (pytest's `hypothesis` marker) with new random examples,
# FBMM_FUZZ_SCALE (default 10) times as many as `make test` runs (tests/hypothesis_profiles.py).
fuzz: $(STAMP)
	$(BYTECODE)
	FBMM_HYPOTHESIS_PROFILE=fuzz $(BIN)/python -m pytest -m hypothesis

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

bench: $(STAMP)
	$(BYTECODE)
	$(BIN)/fbmm bench --json benchmarks/results.json

clean:
	rm -rf $(VENV) results build *.egg-info
