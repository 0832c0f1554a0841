cmake_minimum_required(VERSION 3.18)
# The version is written once, in flowmotion.h (FM_VERSION_MAJOR/MINOR/PATCH);
# pyproject.toml reads the same lines, and fm_version() returns them.
file(STRINGS ${CMAKE_CURRENT_SOURCE_DIR}/libflowmotion/include/flowmotion.h FM_VERSION_LINES
     REGEX "^#define FM_VERSION_(MAJOR|MINOR|PATCH) +[0-9]+ *$")
foreach(part MAJOR MINOR PATCH)
  if(NOT FM_VERSION_LINES MATCHES "FM_VERSION_${part} +([0-9]+)")
    message(FATAL_ERROR "flowmotion.h: no '#define FM_VERSION_${part} N' line")
  endif()
  set(FM_VERSION_${part} ${CMAKE_MATCH_1})
endforeach()
project(flowmotion VERSION ${FM_VERSION_MAJOR}.${FM_VERSION_MINOR}.${FM_VERSION_PATCH}
        LANGUAGES C)
if(DEFINED SKBUILD_PROJECT_VERSION AND NOT SKBUILD_PROJECT_VERSION VERSION_EQUAL PROJECT_VERSION)
  message(FATAL_ERROR "pyproject.toml's version ${SKBUILD_PROJECT_VERSION} is not "
                      "flowmotion.h's ${PROJECT_VERSION}")
endif()

# Layout: kernels/ (OpenCL C, embedded at build time), libflowmotion/
# (public header + host C sources), python/ (cffi binding, built when
# scikit-build-core drives this file), tests/, examples/, bench/.

option(FM_BUILD_TESTS "Build the C tests" ON)
option(FM_BUILD_EXAMPLES "Build the example programs" ON)
option(FM_BUILD_PYTHON "Build the cffi extension module" OFF)
if(DEFINED SKBUILD)
  set(FM_BUILD_PYTHON ON)
  set(FM_BUILD_TESTS OFF)
  set(FM_BUILD_EXAMPLES OFF)
endif()

set(CMAKE_C_STANDARD 11)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()
include(GNUInstallDirs)

# AddressSanitizer + UndefinedBehaviorSanitizer on every target (library,
# tests, examples, Python extension): scripts/sanitize.sh, issue 7. Any UB
# report aborts; tests/sanitizers/ holds the suppressions and their reasons.
option(FM_SANITIZE "Build with -fsanitize=address,undefined" OFF)
if(FM_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=undefined
                      -fno-omit-frame-pointer -g)
  add_link_options(-fsanitize=address,undefined)
endif()

# The variants of method "auto" measured in bench/results/README.md, chosen
# at run time by FM_AUTO_EXPERIMENT (src/auto.c); off in every normal build.
option(FM_AUTO_EXPERIMENTS "Let FM_AUTO_EXPERIMENT select auto's measured variants" OFF)

find_package(OpenCL REQUIRED)
find_library(LAPACKE_LIBRARY NAMES lapacke REQUIRED)
find_path(LAPACKE_INCLUDE_DIR NAMES lapacke.h PATH_SUFFIXES lapacke REQUIRED)

# ---- kernels -> C source -------------------------------------------------
# Order matters: common.cl defines what the others use.
set(FM_KERNELS
  ${CMAKE_CURRENT_SOURCE_DIR}/kernels/common.cl
  ${CMAKE_CURRENT_SOURCE_DIR}/kernels/moments.cl
  ${CMAKE_CURRENT_SOURCE_DIR}/kernels/depth.cl
  ${CMAKE_CURRENT_SOURCE_DIR}/kernels/constraints.cl
  ${CMAKE_CURRENT_SOURCE_DIR}/kernels/given_t.cl
  ${CMAKE_CURRENT_SOURCE_DIR}/kernels/robust.cl
  ${CMAKE_CURRENT_SOURCE_DIR}/kernels/covariance.cl
  ${CMAKE_CURRENT_SOURCE_DIR}/kernels/hs.cl)
set(FM_KERNELS_C ${CMAKE_CURRENT_BINARY_DIR}/fm_kernels.c)
string(REPLACE ";" "|" FM_KERNELS_ARG "${FM_KERNELS}")
add_custom_command(
  OUTPUT ${FM_KERNELS_C}
  COMMAND ${CMAKE_COMMAND} -DOUTPUT=${FM_KERNELS_C} "-DSOURCES=${FM_KERNELS_ARG}"
          -P ${CMAKE_CURRENT_SOURCE_DIR}/cmake/embed_kernels.cmake
  DEPENDS ${FM_KERNELS} ${CMAKE_CURRENT_SOURCE_DIR}/cmake/embed_kernels.cmake
  COMMENT "Embedding OpenCL kernels"
  VERBATIM)
add_custom_target(fm_kernels_embed DEPENDS ${FM_KERNELS_C})

# ---- the library ---------------------------------------------------------
set(FM_SOURCES
  libflowmotion/src/status.c
  libflowmotion/src/version.c
  libflowmotion/src/context.c
  libflowmotion/src/plan.c
  libflowmotion/src/passes.c
  libflowmotion/src/solve.c
  libflowmotion/src/bh.c
  libflowmotion/src/masks.c
  libflowmotion/src/subspace.c
  libflowmotion/src/sphere.c
  libflowmotion/src/given_t.c
  libflowmotion/src/general.c
  libflowmotion/src/subspace_optimized.c
  libflowmotion/src/robust.c
  libflowmotion/src/select.c
  libflowmotion/src/auto.c
  libflowmotion/src/covariance.c
  libflowmotion/src/methods.c
  libflowmotion/src/estimate.c
  libflowmotion/src/flow_hs.c
  ${FM_KERNELS_C})

function(fm_configure_library tgt)
  target_include_directories(${tgt}
    PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/libflowmotion/include>
           $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>
    PRIVATE ${LAPACKE_INCLUDE_DIR} ${CMAKE_CURRENT_SOURCE_DIR}/libflowmotion/src)
  target_compile_definitions(${tgt} PRIVATE CL_TARGET_OPENCL_VERSION=120)
  if(FM_AUTO_EXPERIMENTS)
    target_compile_definitions(${tgt} PRIVATE FM_AUTO_EXPERIMENTS=1)
  endif()
  target_link_libraries(${tgt} PRIVATE OpenCL::OpenCL ${LAPACKE_LIBRARY} m)
  set_target_properties(${tgt} PROPERTIES C_VISIBILITY_PRESET hidden POSITION_INDEPENDENT_CODE ON)
  if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
    target_compile_options(${tgt} PRIVATE -Wall -Wextra -Wno-unused-parameter)
  endif()
endfunction()

add_library(flowmotion SHARED ${FM_SOURCES})
fm_configure_library(flowmotion)
add_dependencies(flowmotion fm_kernels_embed)
set_target_properties(flowmotion PROPERTIES VERSION ${PROJECT_VERSION} SOVERSION ${PROJECT_VERSION_MAJOR})

# A static copy linked into the Python extension, so the wheel is self-contained.
add_library(flowmotion_static STATIC ${FM_SOURCES})
fm_configure_library(flowmotion_static)
add_dependencies(flowmotion_static fm_kernels_embed)
target_link_libraries(flowmotion_static INTERFACE OpenCL::OpenCL ${LAPACKE_LIBRARY} m)

# ---- install: header, library, CMake package, pkg-config -----------------
if(NOT DEFINED SKBUILD)
  include(CMakePackageConfigHelpers)
  install(TARGETS flowmotion EXPORT flowmotionTargets
    LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
    ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
    RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
  install(FILES libflowmotion/include/flowmotion.h DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  install(EXPORT flowmotionTargets NAMESPACE flowmotion::
    DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/flowmotion)
  configure_package_config_file(cmake/flowmotionConfig.cmake.in
    ${CMAKE_CURRENT_BINARY_DIR}/flowmotionConfig.cmake
    INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/flowmotion)
  write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/flowmotionConfigVersion.cmake
    COMPATIBILITY SameMajorVersion)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/flowmotionConfig.cmake
                ${CMAKE_CURRENT_BINARY_DIR}/flowmotionConfigVersion.cmake
    DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/flowmotion)
  configure_file(cmake/flowmotion.pc.in ${CMAKE_CURRENT_BINARY_DIR}/flowmotion.pc @ONLY)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/flowmotion.pc
    DESTINATION ${CMAKE_INSTALL_LIBDIR}/pkgconfig)
endif()

# ---- examples and tests --------------------------------------------------
if(FM_BUILD_EXAMPLES)
  add_executable(fm_example examples/estimate_synthetic.c)
  target_link_libraries(fm_example PRIVATE flowmotion m)
  add_executable(fm_estimate_raw examples/estimate_raw.c)
  target_link_libraries(fm_estimate_raw PRIVATE flowmotion)
  # the bandwidth bound of bench/run.py (plain OpenCL, no libflowmotion)
  add_executable(fm_bandwidth bench/bandwidth.c)
  target_link_libraries(fm_bandwidth PRIVATE OpenCL::OpenCL m)
endif()

if(FM_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests/c)
endif()

# ---- Python extension (cffi, API mode, out of line) ---------------------
if(FM_BUILD_PYTHON)
  add_subdirectory(python)
endif()
