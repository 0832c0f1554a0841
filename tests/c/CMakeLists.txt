# One test executable per feature, sharing test_util.h.
set(FM_C_TESTS api bad_input translation rotation validity moments_accuracy methods batch flow_hs auto
    numeric_limits overflow covariance)
foreach(t IN LISTS FM_C_TESTS)
  add_executable(test_${t} test_${t}.c)
  target_link_libraries(test_${t} PRIVATE flowmotion m)
  target_include_directories(test_${t} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  add_test(NAME c_${t} COMMAND test_${t})
endforeach()

# The order statistics of the robust fits (src/select.c, internal: compiled
# into the test) against a full sort.
add_executable(test_select test_select.c ${PROJECT_SOURCE_DIR}/libflowmotion/src/select.c)
target_include_directories(test_select PRIVATE ${PROJECT_SOURCE_DIR}/libflowmotion/src
                                               ${PROJECT_SOURCE_DIR}/libflowmotion/include)
target_compile_definitions(test_select PRIVATE CL_TARGET_OPENCL_VERSION=120)
target_link_libraries(test_select PRIVATE OpenCL::OpenCL m)
add_test(NAME c_select COMMAND test_select)

# The one-pass IRLS step of the robust fits (kernels/robust.cl fm_irls)
# against the three passes it replaces, bit for bit (internal: the static
# library and src/'s headers).
add_executable(test_irls_pass test_irls_pass.c)
target_link_libraries(test_irls_pass PRIVATE flowmotion_static m)
target_include_directories(test_irls_pass PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}
                                                  ${PROJECT_SOURCE_DIR}/libflowmotion/src
                                                  ${PROJECT_SOURCE_DIR}/libflowmotion/include)
target_compile_definitions(test_irls_pass PRIVATE CL_TARGET_OPENCL_VERSION=120)
add_test(NAME c_irls_pass COMMAND test_irls_pass)

# Hardening (issue 7): long runs, threads, driver faults. test_soak takes
# counts (ESTIMATES CONTEXTS ROUNDS); ctest runs a short copy, the full
# 100000 / 1000 / 300 run is scripts/harden.sh's. The fault tests interpose
# the OpenCL entry points (fault_inject.h), hence ENABLE_EXPORTS.
find_package(Threads REQUIRED)
add_executable(test_soak test_soak.c)
add_executable(test_threads test_threads.c)
add_executable(test_faults test_faults.c)
add_executable(test_known_findings test_known_findings.c)
# issue 12: nothing allocates per call after the first (OpenCL buffers by
# fault_inject.h, host memory by a counting malloc of its own)
add_executable(test_alloc test_alloc.c)
foreach(t soak threads faults known_findings alloc)
  target_link_libraries(test_${t} PRIVATE flowmotion m)
  target_include_directories(test_${t} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
endforeach()
target_link_libraries(test_threads PRIVATE Threads::Threads)
foreach(t faults known_findings alloc)
  target_link_libraries(test_${t} PRIVATE OpenCL::OpenCL ${CMAKE_DL_LIBS})
  set_target_properties(test_${t} PROPERTIES ENABLE_EXPORTS ON)
  target_compile_definitions(test_${t} PRIVATE CL_TARGET_OPENCL_VERSION=120)
endforeach()
add_test(NAME c_soak_quick COMMAND test_soak 5000 60 10)
add_test(NAME c_threads COMMAND test_threads)
add_test(NAME c_faults COMMAND test_faults)
add_test(NAME c_alloc COMMAND test_alloc)
# reproducers of the findings of the hardening work (K1-K4), all fixed: see
# test_known_findings.c (an open finding would get an entry running
# `test_known_findings open`, DISABLED until fixed)
add_test(NAME c_known_findings COMMAND test_known_findings)
set_tests_properties(c_known_findings PROPERTIES LABELS known)

# Issue 10: sizes that overflow (test_overflow, in FM_C_TESTS), context
# lifetimes (reference counts, threads), fork() after the OpenCL runtime
# started, and the PoCL environment (bad variables, unusable kernel caches:
# read-only and full file systems, mounted in a private mount namespace
# when the test runs as root, skipped otherwise). Each runs its cases in
# child processes (subprocess.h).
foreach(t lifetime fork env)
  add_executable(test_${t} test_${t}.c)
  target_link_libraries(test_${t} PRIVATE flowmotion m Threads::Threads)
  target_include_directories(test_${t} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  add_test(NAME c_${t} COMMAND test_${t})
endforeach()
# test_env's children create a dozen contexts; under LeakSanitizer with the
# slow unwinder (scripts/sanitize.sh) each takes ~15 s. Its code allocates
# nothing that lives on (leaks of contexts and plans are test_lifetime's
# job), so in the sanitizer build it runs with the leak check off.
set_tests_properties(c_env PROPERTIES ENVIRONMENT "ASAN_OPTIONS=detect_leaks=0")

# The example runs, and builds against an installed copy (find_package and
# pkg-config both).
add_test(NAME example_runs COMMAND fm_example 160 120)
add_test(NAME example_installed
  COMMAND ${CMAKE_COMMAND} -DSRC=${PROJECT_SOURCE_DIR} -DBIN=${PROJECT_BINARY_DIR}
          -DWORK=${CMAKE_CURRENT_BINARY_DIR}/install_test
          -P ${CMAKE_CURRENT_SOURCE_DIR}/install_test.cmake)

# The OpenCL program builds without a warning (issue 10), cold, on this CPU
# and for an AVX2 target (PoCL compiling for haswell); 77 = skipped.
# (the embedded kernels are generated in the top-level folder: mark them so
# here too, CMake < 3.20 policies keep GENERATED per directory)
set_source_files_properties(${FM_KERNELS_C} PROPERTIES GENERATED TRUE)
add_executable(test_kernel_build test_kernel_build.c ${FM_KERNELS_C})
add_dependencies(test_kernel_build fm_kernels_embed)
target_link_libraries(test_kernel_build PRIVATE OpenCL::OpenCL)
add_test(NAME c_kernel_build_native COMMAND test_kernel_build)
add_test(NAME c_kernel_build_avx2 COMMAND test_kernel_build)
set_tests_properties(c_kernel_build_native c_kernel_build_avx2 PROPERTIES SKIP_RETURN_CODE 77)
set_tests_properties(c_kernel_build_avx2 PROPERTIES
  ENVIRONMENT "POCL_LLVM_CPU_NAME=haswell;POCL_KERNELLIB_NAME=avx2")

# The version (issue 13): fm_version() = flowmotion.h's FM_VERSION_* = CMake's
# PROJECT_VERSION (read from the header); the Python side checks the wheel's
# metadata and flowmotion.__version__ against the same (test_packaging.py).
add_executable(test_version test_version.c)
target_link_libraries(test_version PRIVATE flowmotion m)
target_include_directories(test_version PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_definitions(test_version PRIVATE FM_TEST_PROJECT_VERSION="${PROJECT_VERSION}")
add_test(NAME c_version COMMAND test_version)
