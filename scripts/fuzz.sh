#!/usr/bin/env bash
# fuzz.sh - bounded fuzzing runs (issue 7).
#
#   bash scripts/fuzz.sh [SECONDS]        (default: 60 per fuzzer)
#
# 1. fuzz_api (tests/fuzz/fuzz_api.c, libFuzzer + ASan + UBSan, clang): the
#    public C entry points, SECONDS long, leak detection off for speed (PoCL
#    and LLVM have no frame pointers: the suppressions need the slow
#    unwinder, ~4x fewer executions); then every input of the resulting
#    corpus is replayed once with LeakSanitizer on (lsan.supp).
# 2. fuzz_io (tests/fuzz/fuzz_io.py, atheris): the file readers of
#    python/flowmotion/io.py, SECONDS long, in a venv with numpy, atheris
#    and imagecodecs (the PNG codec of io.py, so that its path is fuzzed too).
# 3. fuzz_py (tests/fuzz/fuzz_py.py, atheris; the engine is
#    tests/fuzz/pyapi.py): the Python API from two threads (shapes, dtypes,
#    strides, cameras, options, lifetimes), SECONDS long, in the same venv
#    with this tree's flowmotion installed (pip, rebuilt when the sources
#    change). Seeds: pyapi.py --write-seeds.
# Seeds: tests/fuzz/corpus/{api,io} (tests/fuzz/make_corpus.py writes them)
# and tests/fuzz/regressions/{api,io} (inputs that once failed). New inputs
# go to FM_FUZZ_BUILD/corpus-*, crashes to FM_FUZZ_BUILD/artifacts/ (the
# run then fails). Prints one "fuzz: ..." summary line per fuzzer.
#
# Needs clang and libFuzzer (Debian: clang libclang-rt-14-dev), installed
# here when missing and running as root, as scripts/setup.sh does.
# Environment: FM_FUZZ_BUILD (default build-fuzz), POCL_CACHE_DIR, PYTHON.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
secs=${1:-60}
build=${FM_FUZZ_BUILD:-$root/build-fuzz}
py=${PYTHON:-python3}
mkdir -p "$build/artifacts"
export POCL_CACHE_DIR=${POCL_CACHE_DIR:-$build/pocl-cache}

missing=""
for p in clang libclang-rt-14-dev; do
  dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"
done
if [ -n "$missing" ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "== fuzz: installing:$missing"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing >/dev/null
  else
    echo "fuzz.sh: missing Debian packages:$missing (sudo apt-get install$missing)" >&2
    exit 1
  fi
fi

t0=$(date +%s)
echo "== fuzz: building tests/fuzz with clang in $build"
cmake -S "$root/tests/fuzz" -B "$build" -DCMAKE_C_COMPILER=clang >/dev/null
cmake --build "$build" -j"$(nproc)" >/dev/null

export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1"
export LSAN_OPTIONS="suppressions=$root/tests/sanitizers/lsan.supp"
summary() { # name log
  local execs rate cov units
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$2" | tail -1)
  rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$2" | tail -1)
  units=$(sed -n 's/^stat::new_units_added: *//p' "$2" | tail -1)
  cov=$(grep -oE 'cov: [0-9]+ ft: [0-9]+' "$2" | tail -1)
  echo "fuzz: $1: ${secs} s, ${execs:-?} executions (${rate:-?}/s), ${units:-?} new inputs, $cov"
}
status=0
seeds() { for d in "$@"; do if [ -d "$d" ]; then echo "$d"; fi; done; }

# -- 1. the C API ------------------------------------------------------------
mkdir -p "$build/corpus-api"
echo "== fuzz: fuzz_api for $secs s"
if ! ASAN_OPTIONS="detect_leaks=0" "$build/fuzz_api" -max_total_time="$secs" -max_len=2048 \
     -timeout=60 -rss_limit_mb=4096 -print_final_stats=1 -artifact_prefix="$build/artifacts/" \
     "$build/corpus-api" $(seeds "$root/tests/fuzz/corpus/api" "$root/tests/fuzz/regressions/api") \
     >"$build/fuzz_api.log" 2>&1; then
  echo "fuzz: fuzz_api FAILED (log $build/fuzz_api.log):" >&2
  grep -A12 -E 'broken promise|ERROR: ' "$build/fuzz_api.log" | head -40 >&2
  status=1
fi
grep 'known finding' "$build/fuzz_api.log" | sort -u || true
summary fuzz_api "$build/fuzz_api.log"
echo "== fuzz: replaying the fuzz_api corpus with LeakSanitizer"
if ! ASAN_OPTIONS="detect_leaks=1:fast_unwind_on_malloc=0" "$build/fuzz_api" -runs=0 \
     -max_len=2048 -timeout=120 -artifact_prefix="$build/artifacts/" "$build/corpus-api" \
     >"$build/fuzz_api_leaks.log" 2>&1; then
  echo "fuzz: the leak replay FAILED (log $build/fuzz_api_leaks.log):" >&2
  grep -A20 -E 'ERROR: ' "$build/fuzz_api_leaks.log" | head -40 >&2
  status=1
fi
echo "fuzz: fuzz_api leak replay: $(ls "$build/corpus-api" | wc -l) corpus inputs, $(grep -c 'ERROR: LeakSanitizer' "$build/fuzz_api_leaks.log" || true) leak reports"

# -- 2. the file readers -----------------------------------------------------
venv=$build/venv
[ -x "$venv/bin/python" ] || "$py" -m venv "$venv"
"$venv/bin/python" -m pip install -q numpy atheris imagecodecs pillow
mkdir -p "$build/corpus-io"
echo "== fuzz: fuzz_io for $secs s"
if ! "$venv/bin/python" "$root/tests/fuzz/fuzz_io.py" -max_total_time="$secs" -max_len=8192 \
     -rss_limit_mb=2048 -print_final_stats=1 -artifact_prefix="$build/artifacts/" \
     "$build/corpus-io" $(seeds "$root/tests/fuzz/corpus/io" "$root/tests/fuzz/regressions/io") \
     >"$build/fuzz_io.log" 2>&1; then
  echo "fuzz: fuzz_io FAILED (log $build/fuzz_io.log):" >&2
  grep -B2 -A25 'Uncaught Python exception' "$build/fuzz_io.log" | head -40 >&2
  status=1
fi
summary fuzz_io "$build/fuzz_io.log"

# -- 3. the Python API ---------------------------------------------------------
stamp=$(cd "$root" && find python libflowmotion kernels CMakeLists.txt pyproject.toml -type f \
          ! -name '*.pyc' -print0 | sort -z | xargs -0 sha256sum | sha256sum | cut -c1-16)
if [ "$(cat "$venv/.flowmotion-stamp" 2>/dev/null)" != "$stamp" ]; then
  echo "== fuzz: installing this tree's flowmotion into $venv"
  "$venv/bin/python" -m pip install -q "$root"
  echo "$stamp" >"$venv/.flowmotion-stamp"
fi
mkdir -p "$build/corpus-py"
"$venv/bin/python" "$root/tests/fuzz/pyapi.py" --write-seeds "$build/seeds-py" --cases 48
echo "== fuzz: fuzz_py for $secs s"
if ! "$venv/bin/python" "$root/tests/fuzz/fuzz_py.py" -max_total_time="$secs" -max_len=1024 \
     -timeout=120 -rss_limit_mb=4096 -print_final_stats=1 -artifact_prefix="$build/artifacts/" \
     "$build/corpus-py" "$build/seeds-py" $(seeds "$root/tests/fuzz/regressions/py") \
     >"$build/fuzz_py.log" 2>&1; then
  echo "fuzz: fuzz_py FAILED (log $build/fuzz_py.log):" >&2
  grep -B2 -A25 -E 'Uncaught Python exception|ERROR: ' "$build/fuzz_py.log" | head -40 >&2
  status=1
fi
grep 'known finding' "$build/fuzz_py.log" | sort -u || true
summary fuzz_py "$build/fuzz_py.log"
echo "== fuzz: done in $(( $(date +%s) - t0 )) s"
exit $status
