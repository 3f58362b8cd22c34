cmake_minimum_required(VERSION 3.18)
project(dnd VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
# Position-independent code throughout, so that the Python module (python/) links the same libraries.
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "build type" FORCE)
endif()

option(DND_BUILD_TESTS "build the Catch2 unit tests" ON)
option(DND_REQUIRE_TCMALLOC "fail when tcmalloc is missing (else fall back to tuned glibc malloc)" ON)
option(DND_BUILD_GLIBC_BASELINE "build dnd-glibc, the same program without tcmalloc, for allocator benchmarks" ON)
# .ci/fuzz: an address + undefined-behaviour sanitized build of everything, and (with clang) the fuzz targets.
option(DND_SANITIZE "build with -fsanitize=address,undefined (no tcmalloc)" OFF)
option(DND_FUZZ "build the libFuzzer targets of fuzz/ (clang; implies DND_SANITIZE)" OFF)
if(DND_FUZZ)
  set(DND_SANITIZE ON)
endif()
if(DND_SANITIZE)
  set(DND_REQUIRE_TCMALLOC OFF)
  set(DND_BUILD_GLIBC_BASELINE OFF)
endif()
set(DND_GOLDEN_DIR "${CMAKE_SOURCE_DIR}/../shared/golden" CACHE PATH
    "golden tensors of the official Python implementations (tests that need them are skipped when absent)")

# Build speed: ccache and mold when present (docs/performance.md).
find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM AND NOT CMAKE_CXX_COMPILER_LAUNCHER)
  set(CMAKE_CXX_COMPILER_LAUNCHER ${CCACHE_PROGRAM})
endif()
find_program(MOLD_PROGRAM mold)
if(MOLD_PROGRAM)
  add_link_options(-fuse-ld=mold)
endif()

include(third_party/dependencies.cmake)

add_compile_options(-Wall -Wextra)
if(DND_SANITIZE)
  # vptr is left out: LibTorch's classes come from a library built without the sanitizer's type info.
  set(DND_SANITIZERS -fsanitize=address,undefined -fno-sanitize=vptr -fno-omit-frame-pointer)
  add_compile_options(${DND_SANITIZERS})
  add_link_options(${DND_SANITIZERS})
  if(DND_FUZZ)
    add_compile_options(-fsanitize=fuzzer-no-link)
  endif()
  unset(DND_TCMALLOC_LIBRARY CACHE)
  set(DND_TCMALLOC_LIBRARY "")
endif()

# One library per folder, of every source in it (a new file needs no line here); dependencies point one way:
# core <- models, datasets <- filters <- train <- eval <- experiments <- dnd (checked by .ci/check_includes).
file(GLOB dnd_core_sources CONFIGURE_DEPENDS src/core/*.cpp src/core/config/*.cpp)
# DdpmScheduler::step's loop rounds after every operation as LibTorch's ops do (the same samples to the bit).
set_source_files_properties(src/core/ddpm_scheduler.cpp PROPERTIES COMPILE_OPTIONS -ffp-contract=off)
# The fused AdamW and EMA passes round where LibTorch's ops round (their FMAs explicit) and vectorise sqrt.
set_source_files_properties(src/core/fused_updates.cpp PROPERTIES COMPILE_OPTIONS "-O3;-ffp-contract=off;-fno-math-errno")
add_library(dnd_core STATIC ${dnd_core_sources})
target_include_directories(dnd_core PUBLIC ${CMAKE_SOURCE_DIR})
find_package(ZLIB REQUIRED)  # CRC-32 for the archives src/core/torch_archive.cpp rewrites
target_link_libraries(dnd_core PUBLIC torch yaml-cpp::yaml-cpp fmt::fmt PRIVATE ZLIB::ZLIB ${CMAKE_DL_LIBS})
# Data-parallel training (src/core/distributed.h) needs c10d's Gloo headers: Debian's libgloo-dev.
find_path(DND_GLOO_INCLUDE gloo/config.h)
if(DND_GLOO_INCLUDE)
  set_source_files_properties(src/core/distributed.cpp PROPERTIES COMPILE_DEFINITIONS "DND_HAVE_C10D_GLOO;USE_C10D_GLOO")
else()
  message(STATUS "gloo/config.h not found (libgloo-dev): data-parallel training is off in this build")
endif()
if(DND_TCMALLOC_INCLUDE)
  target_include_directories(dnd_core PRIVATE ${DND_TCMALLOC_INCLUDE})
endif()

file(GLOB dnd_models_sources CONFIGURE_DEPENDS models/*.cpp models/fast/*.cpp)
add_library(dnd_models STATIC ${dnd_models_sources})
target_link_libraries(dnd_models PUBLIC dnd_core)
# oneDNN's sgemm for EfficientNet-B0's 1x1 convolutions in inference (models/fast/inference_convolutions.cpp):
# Debian's libdnnl-dev, the oneDNN that Debian's LibTorch links. Without it those products run through LibTorch.
find_path(DND_DNNL_INCLUDE oneapi/dnnl/dnnl.h)
find_library(DND_DNNL_LIBRARY dnnl)
if(DND_DNNL_INCLUDE AND DND_DNNL_LIBRARY)
  set_property(SOURCE models/fast/inference_convolutions.cpp APPEND PROPERTY COMPILE_DEFINITIONS DND_HAVE_DNNL=1)
  target_include_directories(dnd_models PRIVATE ${DND_DNNL_INCLUDE})
  target_link_libraries(dnd_models PRIVATE ${DND_DNNL_LIBRARY})
else()
  message(STATUS "oneapi/dnnl/dnnl.h not found (libdnnl-dev): EfficientNet-B0's 1x1 convolutions use LibTorch's mm")
endif()
# Lets the compiler vectorise the clamps and floor of its exponential (results unchanged: no FP traps are used).
set_source_files_properties(models/fast/group_norm_kernels.cpp models/fast/linear_kernels.cpp PROPERTIES
                            COMPILE_OPTIONS -fno-trapping-math)
# LibTorch's at::parallel_for (a header template) shares its chunks over the intra-op threads only where the
# calling file is compiled with OpenMP; elsewhere it runs them all on the caller. The files that call it, each
# chunk computed as alone (the same results at every thread count):
find_package(OpenMP)
if(OpenMP_CXX_FOUND)
  separate_arguments(DND_OPENMP_FLAGS UNIX_COMMAND "${OpenMP_CXX_FLAGS}")
  set_property(SOURCE src/core/fused_updates.cpp datasets/kitti_reader.cpp models/fast/group_norm_kernels.cpp
               models/fast/depthwise_kernels.cpp APPEND PROPERTY COMPILE_OPTIONS ${DND_OPENMP_FLAGS})
  target_link_libraries(dnd_core PUBLIC ${OpenMP_CXX_LIBRARIES})
else()
  message(STATUS "OpenMP not found: the project's own at::parallel_for loops run on the calling thread")
endif()

file(GLOB dnd_datasets_sources CONFIGURE_DEPENDS datasets/*.cpp)
add_library(dnd_datasets STATIC ${dnd_datasets_sources})
target_link_libraries(dnd_datasets PUBLIC dnd_core ${OpenCV_LIBS})

file(GLOB dnd_filters_sources CONFIGURE_DEPENDS src/filters/*.cpp)
add_library(dnd_filters STATIC ${dnd_filters_sources})
target_link_libraries(dnd_filters PUBLIC dnd_models dnd_datasets)

file(GLOB dnd_train_sources CONFIGURE_DEPENDS train/*.cpp)
add_library(dnd_train STATIC ${dnd_train_sources})
target_link_libraries(dnd_train PUBLIC dnd_filters)

file(GLOB dnd_eval_sources CONFIGURE_DEPENDS eval/*.cpp)
add_library(dnd_eval STATIC ${dnd_eval_sources})
target_link_libraries(dnd_eval PUBLIC dnd_train nlohmann_json::nlohmann_json)

file(GLOB dnd_experiments_sources CONFIGURE_DEPENDS experiments/*.cpp)
add_library(dnd_experiments STATIC ${dnd_experiments_sources})
target_link_libraries(dnd_experiments PUBLIC dnd_eval)

# Every executable links tcmalloc first (so it interposes malloc) and keeps it even though no symbol is
# referenced: the runtime finds it with dlsym.
function(dnd_link_allocator target)
  if(DND_TCMALLOC_LIBRARY)
    target_link_libraries(${target} PRIVATE -Wl,--no-as-needed ${DND_TCMALLOC_LIBRARY} -Wl,--as-needed)
  endif()
endfunction()

file(GLOB dnd_cli_main_sources CONFIGURE_DEPENDS src/cli/*.cpp)
add_library(dnd_cli_main OBJECT ${dnd_cli_main_sources})
target_link_libraries(dnd_cli_main PUBLIC dnd_experiments CLI11::CLI11)
target_compile_definitions(dnd_cli_main PRIVATE DND_VERSION="${PROJECT_VERSION}")

add_executable(dnd $<TARGET_OBJECTS:dnd_cli_main>)
dnd_link_allocator(dnd)
target_link_libraries(dnd PRIVATE dnd_experiments CLI11::CLI11)

if(DND_BUILD_GLIBC_BASELINE)
  add_executable(dnd-glibc $<TARGET_OBJECTS:dnd_cli_main>)
  target_link_libraries(dnd-glibc PRIVATE dnd_experiments CLI11::CLI11)
endif()

if(DND_FUZZ)
  add_subdirectory(fuzz)
endif()

# The Python module dnd (python/): on by default where Debian's python3-torch and pybind11-dev are installed.
# Debian's python3-torch belongs to /usr/bin/python3: that interpreter is taken where it imports torch (another
# python3 first on the PATH, e.g. of pyenv, may lack it); -DPython3_EXECUTABLE=... chooses another.
if(NOT Python3_EXECUTABLE AND EXISTS /usr/bin/python3)
  execute_process(COMMAND /usr/bin/python3 -c "import torch" RESULT_VARIABLE DND_NO_SYSTEM_TORCH OUTPUT_QUIET ERROR_QUIET)
  if(DND_NO_SYSTEM_TORCH EQUAL 0)
    set(Python3_EXECUTABLE /usr/bin/python3)
  endif()
endif()
find_package(Python3 COMPONENTS Interpreter Development QUIET)
find_package(pybind11 CONFIG QUIET)
set(DND_TORCH_PYTHON_LIBRARY "")
if(Python3_Interpreter_FOUND)
  execute_process(
    COMMAND ${Python3_EXECUTABLE} -c
            "import os, torch; print(os.path.join(os.path.dirname(torch.__file__), 'lib', 'libtorch_python.so'))"
    OUTPUT_VARIABLE DND_TORCH_PYTHON_LIBRARY OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
endif()
set(DND_PYTHON AUTO CACHE STRING "build the Python module dnd (python/): ON, OFF or AUTO (where its packages are)")
set(DND_BUILD_PYTHON ${DND_PYTHON})
if(DND_SANITIZE)
  set(DND_BUILD_PYTHON OFF)  # an ASan-instrumented module cannot load into an uninstrumented python3
elseif(DND_PYTHON STREQUAL "AUTO")
  if(Python3_Development_FOUND AND pybind11_FOUND AND EXISTS "${DND_TORCH_PYTHON_LIBRARY}")
    set(DND_BUILD_PYTHON ON)
  else()
    set(DND_BUILD_PYTHON OFF)
    message(STATUS "python3-torch, pybind11-dev or python3-dev missing: the Python module is not built")
  endif()
endif()
if(DND_BUILD_PYTHON)
  pybind11_add_module(dnd_python MODULE NO_EXTRAS python/dnd_module.cpp)
  set_target_properties(dnd_python PROPERTIES OUTPUT_NAME dnd LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/python)
  target_link_libraries(dnd_python PRIVATE dnd_experiments ${DND_TORCH_PYTHON_LIBRARY})
endif()

if(DND_BUILD_TESTS)
  include(CTest)
  include(Catch)
  file(GLOB dnd_test_sources CONFIGURE_DEPENDS tests/main.cpp tests/*/*.cpp)
  add_executable(dnd_tests ${dnd_test_sources})
  dnd_link_allocator(dnd_tests)
  target_link_libraries(dnd_tests PRIVATE dnd_experiments Catch2::Catch2)
  target_compile_definitions(dnd_tests PRIVATE
    DND_GOLDEN_DIR_DEFAULT="${DND_GOLDEN_DIR}"
    DND_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
  # A test that cannot run here (e.g. no golden folder) prints this tag and is reported as skipped.
  catch_discover_tests(dnd_tests PROPERTIES SKIP_REGULAR_EXPRESSION "\\[dnd-skipped\\]")
  # oneDNN's sgemm picks its kernels by the CPU; the 1x1 convolutions' test once more with AVX2's at most.
  if(DND_DNNL_INCLUDE AND DND_DNNL_LIBRARY)
    add_test(NAME pointwise_conv_onednn_avx2
             COMMAND dnd_tests "[efficientnet][kernels]"
                     -c "pointwise_conv_for_inference equals conv2d at EfficientNet-B0's 1x1 shapes, batches 1 and 4")
    set_tests_properties(pointwise_conv_onednn_avx2 PROPERTIES
                         ENVIRONMENT "DNNL_MAX_CPU_ISA=AVX2")
  endif()
  # The layers include one way only (each layer folder's README.md says what it may include).
  add_test(NAME include_directions COMMAND bash ${CMAKE_SOURCE_DIR}/.ci/check_includes)
  # The Python module's tests (pytest), where python3-pytest is installed.
  if(DND_BUILD_PYTHON)
    execute_process(COMMAND ${Python3_EXECUTABLE} -c "import pytest" RESULT_VARIABLE DND_NO_PYTEST OUTPUT_QUIET ERROR_QUIET)
    if(DND_NO_PYTEST EQUAL 0)
      add_test(NAME python_module COMMAND ${Python3_EXECUTABLE} -m pytest -q -p no:cacheprovider
                                          ${CMAKE_SOURCE_DIR}/python/tests)
      set_tests_properties(python_module PROPERTIES ENVIRONMENT
        "PYTHONPATH=${CMAKE_BINARY_DIR}/python;DND_EXECUTABLE=$<TARGET_FILE:dnd>;DND_SOURCE_DIR=${CMAKE_SOURCE_DIR}")
    endif()
  endif()
endif()
