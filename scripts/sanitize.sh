#!/usr/bin/env bash
# sanitize.sh - the AddressSanitizer + UndefinedBehaviorSanitizer job (issue 7).
#
#   bash scripts/sanitize.sh [c|python|all]      (default: all)
#
# c       builds the library and the C tests with -DFM_SANITIZE=ON (gcc) in
#         build-asan/ and runs ctest there: every test but example_installed,
#         which builds a fresh, uninstrumented project against the installed
#         library (a packaging test: an instrumented library cannot be loaded
#         by an uninstrumented executable without LD_PRELOAD).
# python  builds the cffi extension with -C cmake.define.FM_SANITIZE=ON into
#         the venv build-asan/venv (scikit-build dir build-asan/py) and runs
#         pytest with libasan preloaded (python itself is not instrumented).
#
# Leaks: LeakSanitizer is on for the C tests, with tests/sanitizers/lsan.supp
# (PoCL's own allocations; the file explains each entry). It is off for the
# Python run: CPython does not free its own objects at exit, so LSan would
# report the interpreter; the library's leaks are the C tests' job, and
# heap-use-after-free / overflows / UB are still caught in the Python run.
# Any UBSan report aborts (-fno-sanitize-recover=undefined).
#
# Environment: FM_ASAN_BUILD (default build-asan), POCL_CACHE_DIR (default
# FM_ASAN_BUILD/pocl-cache), PYTHON (default python3).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
what=${1:-all}
build=${FM_ASAN_BUILD:-$root/build-asan}
py=${PYTHON:-python3}
mkdir -p "$build"
export POCL_CACHE_DIR=${POCL_CACHE_DIR:-$build/pocl-cache}
libasan=$(gcc -print-file-name=libasan.so)
[ -e "$libasan" ] || { echo "sanitize.sh: gcc's libasan not found (apt-get install gcc)" >&2; exit 1; }

# fast_unwind_on_malloc=0: PoCL and LLVM have no frame pointers, and the
# suppressions match frames deep inside them
asan_common="fast_unwind_on_malloc=0:malloc_context_size=30:strict_string_checks=1"
asan_common="$asan_common:detect_stack_use_after_return=1:check_initialization_order=1"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1"
export LSAN_OPTIONS="suppressions=$root/tests/sanitizers/lsan.supp:print_suppressions=0"

t0=$(date +%s)
if [ "$what" = c ] || [ "$what" = all ]; then
  echo "== sanitize: C library and tests (ASan + UBSan, LSan) in $build"
  cmake -S "$root" -B "$build" -DCMAKE_BUILD_TYPE=RelWithDebInfo -DFM_SANITIZE=ON >/dev/null
  cmake --build "$build" -j"$(nproc)" >/dev/null
  # LeakSanitizer's stop-the-world tracer itself sometimes dies at exit
  # ("Tracer caught signal 11 ... LeakSanitizer has encountered a fatal error")
  # after the test has passed: a known sanitizer flake with many threads
  # (google/sanitizers#1353; here PoCL's worker threads), seen once in CI on
  # c_methods and not in 8 reruns. It is neither a leak report nor a test failure,
  # but it leaves the leak check undone, so such a test (and only such a test:
  # any other failure, or a sanitizer report in the same output, fails the job)
  # is run again, up to twice, and must then pass with its leak check done.
  junit=$build/ctest-asan.xml
  if ! (cd "$build" && ASAN_OPTIONS="detect_leaks=1:$asan_common" \
          ctest --output-on-failure -E '^example_installed$' --output-junit "$junit"); then
    rerun=$("$py" - "$junit" <<'PYEOF'
import sys
import xml.etree.ElementTree as ET
flake, other = [], []
for case in ET.parse(sys.argv[1]).getroot().iter("testcase"):
    if case.get("status") == "run" and case.find("failure") is None:
        continue
    if case.get("status") in ("notrun", "disabled"):
        continue
    out = "".join(e.text or "" for e in case.iter("system-out"))
    tracer = ("Tracer caught signal" in out
              and "LeakSanitizer has encountered a fatal error" in out)
    report = any(m in out for m in ("ERROR: AddressSanitizer", "ERROR: LeakSanitizer",
                                    "runtime error:", "SUMMARY: UndefinedBehaviorSanitizer"))
    (flake if tracer and not report else other).append(case.get("name"))
if other or not flake:
    sys.exit(1)
print(" ".join(flake))
PYEOF
) || { echo "== sanitize: C tests FAILED" >&2; exit 1; }
    for t in $rerun; do
      echo "== sanitize: $t: LeakSanitizer's tracer crashed at exit (no report); running it again"
      ok=0
      for attempt in 1 2; do
        if (cd "$build" && ASAN_OPTIONS="detect_leaks=1:$asan_common" \
              ctest --output-on-failure -R "^$t\$"); then ok=1; break; fi
      done
      [ "$ok" = 1 ] || { echo "== sanitize: $t failed again" >&2; exit 1; }
    done
  fi
  echo "== sanitize: C done in $(( $(date +%s) - t0 )) s"
fi

if [ "$what" = python ] || [ "$what" = all ]; then
  t1=$(date +%s)
  venv=$build/venv
  echo "== sanitize: Python extension (ASan + UBSan) into $venv"
  [ -x "$venv/bin/python" ] || "$py" -m venv "$venv"
  "$venv/bin/python" -m pip install -q --upgrade pip >/dev/null
  "$venv/bin/python" -m pip install -q numpy cffi pytest scikit-build-core
  "$venv/bin/python" -m pip install -q --no-build-isolation -C build-dir="$build/py" \
    -C cmake.define.FM_SANITIZE=ON "$root"
  # (found without importing flowmotion: the instrumented module cannot load
  # before libasan is preloaded)
  site=$("$venv/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['platlib'])")
  ext=$(ls "$site"/flowmotion/_flowmotion_cffi*.so)
  # (grep without -q: under pipefail, grep -q's exit at the first match can kill
  # ldd with SIGPIPE and fail the pipeline although the library is there)
  ldd "$ext" | grep libasan >/dev/null || { echo "sanitize.sh: $ext is not instrumented" >&2; exit 1; }
  echo "== sanitize: pytest with $libasan preloaded (detect_leaks=0, see the header)"
  # Left out here, for CI time: the tests of statistics only, thousands of
  # seeded estimates each whose C paths the other tests run too - the
  # covariance calibration (2,400 estimates, ~65 s natively), the predicted
  # moments of [EB] 3 against simulation (~22 s), the CRLB comparison (~12 s),
  # Earnshaw's bias table (~10 s) and the Yosemite scale ratios (~9 s); under
  # ASan they would take 10-20 minutes of the 90.
  # use_sigaltstack=0: with an alternate signal stack per thread, a test child
  # that creates and drops hundreds of plans from two threads (test_lifetimes'
  # cache race) died in ASan's own thread teardown ("unable to unmap" the
  # alternate stack: CHECK failed in sanitizer_posix.cpp), not in this code;
  # without them the child passes ASan-clean (17 s here, against 159 s to the crash)
  (cd "$root/tests/python" && LD_PRELOAD="$libasan" \
     ASAN_OPTIONS="detect_leaks=0:use_sigaltstack=0:$asan_common" \
     "$venv/bin/python" -m pytest -q -p no:cacheprovider \
       -k "not test_covariance_is_calibrated and not test_predicted_statistics_agree_with_simulation and not test_crlb_below_every_estimator_and_approached and not test_earnshaw_blostein_bias and not test_yosemite_scale_ratios_are_one")
  echo "== sanitize: Python done in $(( $(date +%s) - t1 )) s"
fi
echo "== sanitize: all done in $(( $(date +%s) - t0 )) s"
