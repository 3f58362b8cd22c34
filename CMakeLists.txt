cmake_minimum_required(VERSION 3.18)
project(dnd VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "build type" FORCE)
endif()

option(DND_BUILD_TESTS "build the Catch2 unit tests" ON)
option(DND_REQUIRE_TCMALLOC "fail when tcmalloc is missing (else fall back to tuned glibc malloc)" ON)
option(DND_BUILD_GLIBC_BASELINE "build dnd-glibc, the same program without tcmalloc, for allocator benchmarks" ON)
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

# One library per folder; dependencies point one way: core <- models, datasets <- filters <- train <- eval
# <- experiments <- dnd.
add_library(dnd_core STATIC
  src/core/atomic_file.cpp
  src/core/checkpoint.cpp
  src/core/config.cpp
  src/core/config/diffusion_config.cpp
  src/core/config/disk_config.cpp
  src/core/config/kitti_config.cpp
  src/core/config/model_config.cpp
  src/core/config/runtime_config.cpp
  src/core/config/toy_config.cpp
  src/core/config/validate.cpp
  src/core/ddpm_scheduler.cpp
  src/core/ema.cpp
  src/core/jobs_ahead.cpp
  src/core/processes.cpp
  src/core/progress.cpp
  src/core/rng.cpp
  src/core/run_lock.cpp
  src/core/runtime.cpp
  src/core/side_thread.cpp)
target_include_directories(dnd_core PUBLIC ${CMAKE_SOURCE_DIR})
target_link_libraries(dnd_core PUBLIC torch yaml-cpp::yaml-cpp fmt::fmt PRIVATE ${CMAKE_DL_LIBS})
if(DND_TCMALLOC_INCLUDE)
  target_include_directories(dnd_core PRIVATE ${DND_TCMALLOC_INCLUDE})
endif()

add_library(dnd_models STATIC
  models/conditional_unet1d.cpp
  models/diffusion_update.cpp
  models/disk_model.cpp
  models/efficientnet_b0.cpp
  models/cpu_kernels.cpp
  models/heatmap_fusion.cpp
  models/kitti_baselines.cpp
  models/kitti_cnn.cpp
  models/kitti_model.cpp
  models/state_fusion.cpp
  models/unet_inference.cpp
  models/vint.cpp)
target_link_libraries(dnd_models PUBLIC dnd_core)
# Lets the compiler vectorise the clamps and floor of its exponential (results unchanged: no FP traps are used).
set_source_files_properties(models/cpu_kernels.cpp PROPERTIES COMPILE_OPTIONS -fno-trapping-math)

add_library(dnd_datasets STATIC
  datasets/disk_dataset.cpp
  datasets/disk_generator.cpp
  datasets/kitti_dataset.cpp
  datasets/kitti_reader.cpp
  datasets/kitti_generator.cpp
  datasets/toy_conditional.cpp)
target_link_libraries(dnd_datasets PUBLIC dnd_core ${OpenCV_LIBS})

add_library(dnd_filters STATIC
  src/filters/dead_reckoning.cpp
  src/filters/disk_sensor.cpp
  src/filters/dnd_disk_filter.cpp
  src/filters/dnd_kitti_filter.cpp
  src/filters/filter.cpp
  src/filters/heatmap_token_table.cpp
  src/filters/kalman.cpp
  src/filters/kalman_disk_filter.cpp
  src/filters/kitti_filter_math.cpp
  src/filters/kitti_gaussian_filters.cpp
  src/filters/kitti_learned_filter.cpp
  src/filters/kitti_lstm_filters.cpp
  src/filters/kitti_particle_filter.cpp
  src/filters/kitti_smoother.cpp
  src/filters/process_models.cpp
  src/filters/registry.cpp
  src/filters/sequence_disk_filter.cpp)
target_link_libraries(dnd_filters PUBLIC dnd_models dnd_datasets)

add_library(dnd_train STATIC
  train/disk_task.cpp
  train/kitti_task.cpp
  train/task_registry.cpp
  train/toy_task.cpp
  train/trainer.cpp)
target_link_libraries(dnd_train PUBLIC dnd_filters)

add_library(dnd_eval STATIC
  eval/benchmark.cpp
  eval/disk_benchmark.cpp
  eval/disk_eval.cpp
  eval/evaluate.cpp
  eval/kitti_eval.cpp
  eval/periodic_eval.cpp
  eval/plots.cpp)
target_link_libraries(dnd_eval PUBLIC dnd_train nlohmann_json::nlohmann_json)

add_library(dnd_experiments STATIC
  experiments/crossval.cpp
  experiments/disk_table.cpp
  experiments/kitti_table.cpp
  experiments/table_preset.cpp
  experiments/table_runs.cpp)
target_link_libraries(dnd_experiments PUBLIC dnd_eval)

# Every executable links tcmalloc first (so it interposes malloc) and keeps it even though no symbol is
# referenced: the runtime finds it with dlsym.
function(dnd_link_allocator target)
  if(DND_TCMALLOC_LIBRARY)
    target_link_libraries(${target} PRIVATE -Wl,--no-as-needed ${DND_TCMALLOC_LIBRARY} -Wl,--as-needed)
  endif()
endfunction()

add_library(dnd_cli_main OBJECT
  src/cli/bench_command.cpp
  src/cli/cli_support.cpp
  src/cli/crossval_command.cpp
  src/cli/eval_command.cpp
  src/cli/generate_commands.cpp
  src/cli/main.cpp
  src/cli/table_command.cpp
  src/cli/train_command.cpp)
target_link_libraries(dnd_cli_main PUBLIC dnd_experiments CLI11::CLI11)
target_compile_definitions(dnd_cli_main PRIVATE DND_VERSION="${PROJECT_VERSION}")

add_executable(dnd $<TARGET_OBJECTS:dnd_cli_main>)
dnd_link_allocator(dnd)
target_link_libraries(dnd PRIVATE dnd_experiments CLI11::CLI11)

if(DND_BUILD_GLIBC_BASELINE)
  add_executable(dnd-glibc $<TARGET_OBJECTS:dnd_cli_main>)
  target_link_libraries(dnd-glibc PRIVATE dnd_experiments CLI11::CLI11)
endif()

if(DND_BUILD_TESTS)
  include(CTest)
  include(Catch)
  add_executable(dnd_tests
    tests/main.cpp
    tests/core/test_checkpoint.cpp
    tests/core/test_config.cpp
    tests/core/test_mutations.cpp
    tests/core/test_ddpm_ema.cpp
    tests/core/test_side_thread.cpp
    tests/datasets/test_disk_data.cpp
    tests/datasets/test_kitti_data.cpp
    tests/eval/test_benchmark.cpp
    tests/experiments/test_disk_table.cpp
    tests/experiments/test_kitti_table.cpp
    tests/filters/test_filters.cpp
    tests/filters/test_heatmap_table.cpp
    tests/filters/test_kitti_baselines.cpp
    tests/models/test_cpu_kernels.cpp
    tests/models/test_unet_golden.cpp
    tests/models/test_vint_golden.cpp
    tests/train/test_disk_filter.cpp
    tests/train/test_kitti_filter.cpp
    tests/train/test_kitti_training.cpp
    tests/train/test_training.cpp)
  dnd_link_allocator(dnd_tests)
  target_link_libraries(dnd_tests PRIVATE dnd_experiments Catch2::Catch2)
  target_compile_definitions(dnd_tests PRIVATE
    DND_GOLDEN_DIR_DEFAULT="${DND_GOLDEN_DIR}"
    DND_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
  # A test that cannot run here (e.g. no golden folder) prints this tag and is reported as skipped.
  catch_discover_tests(dnd_tests PROPERTIES SKIP_REGULAR_EXPRESSION "\\[dnd-skipped\\]")
endif()
