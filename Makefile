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

.PHONY: demo test fuzz sanitize lint bench clean venv

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip

# The build requirements into the venv whose bin/ is $(1): pyproject's, then what the backend adds for an
# editable build here (both venvs, .venv and the checked build's, install them the same way).
define install_build_requires
	$(1)/python -m pip install build
	$(1)/python -c '$(PRINT_REQUIRES)' static > $@.txt
	$(1)/python -m pip install -r $@.txt
	$(1)/python -c '$(PRINT_REQUIRES)' editable > $@.txt
	$(1)/python -m pip install -r $@.txt
	touch $@
endef

$(BUILD_REQS): $(BIN)/python pyproject.toml
	$(call install_build_requires,$(BIN))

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

# A checked build of the C++ (docs/design.md §8, "Sanitizers"): Debug (Eigen's and libstdc++'s assertions on) at
# -O1 with the sanitizers of SANITIZE, installed editable into its own venv from its own build directory, so .venv
# and its extension are untouched; then the native tests and the boundary fuzz test run under it. Python is not
# instrumented, so the runtimes are preloaded; LeakSanitizer is off because CPython frees neither its interned
# objects nor its static types and modules at exit, on purpose (thousands of reports, none ours). --capture=sys:
# a report is written to file descriptor 2 by a process that then ends, so it must not go into pytest's capture.
SANITIZE ?= address,undefined
SAN_VENV := .venv-sanitize
SAN_BIN := $(SAN_VENV)/bin
SAN_STAMP := $(SAN_VENV)/.installed-$(SANITIZE)
SAN_TESTS ?= tests/test_native_build.py tests/test_native_engine.py tests/test_native_controllers.py \
	tests/test_step_equivalence.py tests/test_spring_damper.py tests/test_maxwell.py tests/test_fuzz_boundary.py \
	tests/test_native_linearise.py tests/test_identify.py::test_native_channel_pass_equals_the_python_replay_and_step \
	tests/test_identify.py::test_native_channel_pass_refuses_arrays_of_the_wrong_size \
	tests/test_identify.py::test_a_fit_on_two_threads_is_the_fit_on_one
SAN_PRELOAD := $(foreach lib,$(if $(findstring address,$(SANITIZE)),asan) $(if $(findstring undefined,$(SANITIZE)),ubsan),\
	$(shell $(CXX) -print-file-name=lib$(lib).so))

$(SAN_BIN)/python:
	$(PY) -m venv $(SAN_VENV)
	$(SAN_BIN)/python -m pip install --upgrade pip

$(SAN_VENV)/.build-requires: $(SAN_BIN)/python pyproject.toml
	$(call install_build_requires,$(SAN_BIN))

$(SAN_STAMP): $(SAN_VENV)/.build-requires pyproject.toml CMakeLists.txt $(NATIVE) $(PYFILES)
	rm -f $(SAN_VENV)/.installed-*
	nice -n 10 $(SAN_BIN)/python -m pip install --no-build-isolation -e '.[dev]' \
		-C 'build-dir=build/sanitize-{wheel_tag}' -C cmake.build-type=Debug \
		-C 'cmake.define.FBMM_SANITIZE=$(SANITIZE)' -C 'cmake.define.CMAKE_CXX_FLAGS_DEBUG=-g -O1'
	touch $@

sanitize: $(SAN_STAMP)
	$(SAN_BIN)/python -m compileall -q fbmm controllers sims
	LD_PRELOAD='$(strip $(SAN_PRELOAD))' PYTHONMALLOC=malloc FBMM_CHECKED_BUILD='$(SANITIZE)' \
		ASAN_OPTIONS=detect_leaks=0:halt_on_error=1 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
		$(SAN_BIN)/python -m pytest -p no:cacheprovider --capture=sys $(SAN_TESTS)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

bench: $(STAMP)
	$(BYTECODE)
	$(BIN)/fbmm bench --json benchmarks/results.json

clean:
	rm -rf $(VENV) $(SAN_VENV) results build *.egg-info
