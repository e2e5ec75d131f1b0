# The native part of fbmm, built by scikit-build-core during `pip install` (see pyproject.toml).
#
#   fbmm/native/include/fbmm/*.hpp   the engine's headers (the C++ interface other native code builds on)
#   fbmm/native/src/*.cpp            the engine: one static, position-independent library `fbmm_engine`
#   fbmm/native/bindings/*.cpp       the nanobind module `fbmm._engine`, linked to `fbmm_engine`
#   controllers/native/...           the same pattern for `controllers._kernels` (built once its bindings exist);
#                                    controller code includes the engine's headers, never the reverse
#
# Only Pinocchio's `pinocchio_default` target is linked: it carries PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION, so
# the algorithms Pinocchio instantiates in libpinocchio_default are linked instead of being compiled here. The
# parsers are not needed: the model comes from Python as Pinocchio's own serialization archive.
cmake_minimum_required(VERSION 3.18...3.31)
project(fbmm_native LANGUAGES CXX)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)

# Ask a Python package for a CMake location (nanobind's config dir, cmeel's prefix): never a fixed path, so the
# same lines work in pip's isolated build environment, in a developer's venv and for a plain `cmake` run.
function(fbmm_python_query out_var)
  execute_process(
    COMMAND "${Python_EXECUTABLE}" ${ARGN}
    OUTPUT_VARIABLE _out
    ERROR_VARIABLE _err
    RESULT_VARIABLE _rc
    OUTPUT_STRIP_TRAILING_WHITESPACE)
  if(NOT _rc EQUAL 0 OR _out STREQUAL "")
    string(JOIN " " _cmd ${ARGN})
    message(FATAL_ERROR "fbmm: `${Python_EXECUTABLE} ${_cmd}` failed (${_rc}): ${_err}\n"
                        "Install the build requirements of pyproject.toml into this Python first.")
  endif()
  set(${out_var} "${_out}" PARENT_SCOPE)
endfunction()

fbmm_python_query(nanobind_ROOT -m nanobind --cmake_dir)

# The pin wheel ships Pinocchio's headers, libraries and CMake config under site-packages/cmeel.prefix;
# `python -m cmeel cmake` lists those prefixes (os.pathsep-separated).
fbmm_python_query(_cmeel_prefixes -m cmeel cmake)
if(NOT WIN32)
  string(REPLACE ":" ";" _cmeel_prefixes "${_cmeel_prefixes}")
endif()
list(APPEND CMAKE_PREFIX_PATH ${_cmeel_prefixes})

# The build directory is persistent (pyproject.toml: build-dir) and caches the locations found here;
# scikit-build-core discards that cache when it runs from another environment (an isolated build's temporary
# one), so they are found again there instead of pointing into a deleted one.
find_package(nanobind CONFIG REQUIRED)
# Pinocchio's config finds Boost through CMake's FindBoost, which warns about releases newer than itself.
set(Boost_NO_WARN_NEW_VERSIONS ON)
find_package(pinocchio CONFIG REQUIRED)

# The build must not pick up another Pinocchio: the headers are the ones of the pin release that runs.
fbmm_python_query(_pin_runtime -c "print(__import__('importlib.metadata').metadata.version('pin'))")
if(NOT _pin_runtime VERSION_EQUAL pinocchio_VERSION)
  message(FATAL_ERROR "fbmm: found Pinocchio ${pinocchio_VERSION} headers (${pinocchio_DIR}) but the pin wheel "
                      "of this Python is ${_pin_runtime}")
endif()
message(STATUS "fbmm: Pinocchio ${pinocchio_VERSION} from ${pinocchio_DIR}")

# Options for every target compiled from our own sources (third-party headers come in as SYSTEM includes of
# imported targets, so their warnings stay out). -ffp-contract=off: no fused multiply-add contraction, so the
# engine's arithmetic (its noise generator above all) gives the same bits as its Python twin on every machine.
set(FBMM_CXX_OPTIONS -Wall -Wextra -ffp-contract=off)

# Checked builds (docs/design.md §8, "Sanitizers"; `make sanitize` builds one into its own venv). FBMM_SANITIZE is
# a -fsanitize= list, e.g. `address,undefined`: our sources are compiled and the modules linked with those
# sanitizers, frame pointers kept for the reports' stacks, and undefined behaviour fatal (no recovery). Python
# itself is not instrumented: the sanitizer runtimes must be preloaded (LD_PRELOAD) into the interpreter. A Debug
# build (CMAKE_BUILD_TYPE=Debug, no NDEBUG) keeps Eigen's size and index assertions and libstdc++'s
# (_GLIBCXX_ASSERTIONS) in the code compiled here; Pinocchio's algorithms instantiated in libpinocchio_default
# stay the wheel's Release build.
set(FBMM_SANITIZE "" CACHE STRING "Sanitizers for fbmm's own C++ (-fsanitize= list, e.g. address,undefined)")
set(FBMM_LINK_OPTIONS)
if(FBMM_SANITIZE)
  string(REPLACE ";" "," _sanitize "${FBMM_SANITIZE}")
  set(_sanitize_options -fsanitize=${_sanitize} -fno-omit-frame-pointer)
  if(_sanitize MATCHES "undefined")
    list(APPEND _sanitize_options -fno-sanitize-recover=undefined)
  endif()
  list(APPEND FBMM_CXX_OPTIONS ${_sanitize_options})
  list(APPEND FBMM_LINK_OPTIONS ${_sanitize_options})
  if(_sanitize MATCHES "address")
    # Under __SANITIZE_ADDRESS__ Eigen stops trusting glibc's malloc to align to 16 bytes and allocates its own
    # aligned blocks (the offset kept before each), while libpinocchio_default, built without it, uses malloc: a
    # pinocchio::Data made there and freed here read 8 bytes before its block (ASan's first report). Keep Eigen's
    # normal choice; ASan's malloc aligns to 16 bytes too, and Debug's Eigen asserts that it does.
    list(APPEND FBMM_CXX_OPTIONS -DEIGEN_MALLOC_ALREADY_ALIGNED=1)
  endif()
  message(STATUS "fbmm: sanitizers ${_sanitize}")
endif()
if(CMAKE_BUILD_TYPE STREQUAL "Debug")
  list(APPEND FBMM_CXX_OPTIONS -D_GLIBCXX_ASSERTIONS)
endif()

function(fbmm_target_options target)
  target_compile_features(${target} PUBLIC cxx_std_17)
  target_compile_options(${target} PRIVATE ${FBMM_CXX_OPTIONS})
  if(FBMM_LINK_OPTIONS)
    target_link_options(${target} PRIVATE ${FBMM_LINK_OPTIONS})  # no effect on the static libraries
  endif()
  set_target_properties(${target} PROPERTIES CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
endfunction()

# The extension is installed in site-packages/<package>/ next to site-packages/cmeel.prefix/lib, where the pin
# wheel keeps libpinocchio_*.so and the Boost libraries: one $ORIGIN-relative entry, nothing from the build
# environment (which pip deletes after an isolated build). fbmm.core.extension imports pinocchio first in any case.
set(FBMM_INSTALL_RPATH "$ORIGIN/../cmeel.prefix/lib")

# fbmm_native_package(<package> <module> <library> <dir> [LINK <targets>...])
#   <dir>/src/*.cpp       -> static PIC library <library> (public include dir <dir>/include), linked to LINK
#   <dir>/bindings/*.cpp  -> nanobind module <package>.<module>, linked to <library>, installed into <package>/
# File lists are globbed with CONFIGURE_DEPENDS: a new .cpp is picked up by the next build with no CMake edit.
function(fbmm_native_package package module library dir)
  cmake_parse_arguments(PARSE_ARGV 4 ARG "" "" "LINK")
  file(GLOB _sources CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/${dir}/src/*.cpp")
  file(GLOB _bindings CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/${dir}/bindings/*.cpp")
  if(NOT _bindings)
    message(FATAL_ERROR "fbmm: ${dir}/bindings/ has no .cpp for the module ${package}.${module}")
  endif()

  if(_sources)
    add_library(${library} STATIC ${_sources})
    fbmm_target_options(${library})
    set_target_properties(${library} PROPERTIES POSITION_INDEPENDENT_CODE ON)
    set(_scope PUBLIC)
  else()  # headers only so far
    add_library(${library} INTERFACE)
    set(_scope INTERFACE)
  endif()
  target_include_directories(${library} ${_scope} "${CMAKE_CURRENT_SOURCE_DIR}/${dir}/include")
  target_link_libraries(${library} ${_scope} ${ARG_LINK})

  # NOMINSIZE: nanobind's default -Os made a prototype step loop 7x slower than -O3.
  nanobind_add_module(${module} NOMINSIZE ${_bindings})
  fbmm_target_options(${module})
  if(FBMM_SANITIZE MATCHES "undefined")
    # nanobind's Eigen caster copies an empty array with memcpy(nullptr, nullptr, 0) (nanobind/eigen/dense.h),
    # which UBSan's nonnull-attribute check reports; the bindings alone go without that one check.
    target_compile_options(${module} PRIVATE -fno-sanitize=nonnull-attribute)
  endif()
  target_link_libraries(${module} PRIVATE ${library})
  target_compile_definitions(${module} PRIVATE
    FBMM_BUILD_TYPE="${CMAKE_BUILD_TYPE}"
    FBMM_CXX_COMPILER_ID="${CMAKE_CXX_COMPILER_ID}"
    FBMM_CXX_COMPILER_VERSION="${CMAKE_CXX_COMPILER_VERSION}")
  # The flags the compiler saw for our sources, as one string for build_info().
  string(TOUPPER "${CMAKE_BUILD_TYPE}" _bt)
  string(JOIN " " _flags ${CMAKE_CXX_FLAGS} ${CMAKE_CXX_FLAGS_${_bt}} ${FBMM_CXX_OPTIONS})
  target_compile_definitions(${module} PRIVATE FBMM_CXX_FLAGS="${_flags}")
  set_target_properties(${module} PROPERTIES INSTALL_RPATH "${FBMM_INSTALL_RPATH}" BUILD_WITH_INSTALL_RPATH OFF)
  install(TARGETS ${module} LIBRARY DESTINATION ${package})
endfunction()

fbmm_native_package(fbmm _engine fbmm_engine fbmm/native LINK pinocchio::pinocchio_default)

# Native controller kernels (a later issue): controllers/native/{include,src,bindings} builds
# controllers._kernels, linked to fbmm_engine (the engine's headers define the interface the kernels plug into).
# Each module then holds its own copy of the static engine code (hidden visibility): objects may cross between
# the two through the interface's virtual calls, but no engine-side global or static state is shared.
if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/controllers/native/bindings")
  fbmm_native_package(controllers _kernels controllers_kernels controllers/native LINK fbmm_engine)
endif()
