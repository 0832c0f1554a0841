#!/usr/bin/env bash
# test_avx2.sh - run every test (ctest + pytest) as on a CPU with AVX2 but no
# AVX-512 (e.g. an AMD EPYC), on this machine: PoCL compiles the kernels for
# haswell with its AVX2 kernel library, numpy's dispatcher leaves out its
# AVX-512 loops and OpenBLAS uses its Haswell kernels. The suite must pass
# both ways (issue 10): tolerances follow from the maths, not the machine.
#
#   bash scripts/test_avx2.sh     # after `bash scripts/setup.sh test` (or build)
#
# Uses its own PoCL kernel cache (build/pocl-cache-avx2), so that kernels
# compiled for the two targets never mix.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
if [ ! -x .venv/bin/python ] || [ ! -d build ]; then
  echo "run 'bash scripts/setup.sh build' first" >&2
  exit 2
fi
export POCL_LLVM_CPU_NAME=haswell
export POCL_KERNELLIB_NAME=avx2
# numpy < 2.3 names its AVX-512 dispatch targets AVX512F ... AVX512_ICL;
# numpy >= 2.3 groups them as X86_V4 (plus AVX512_ICL, AVX512_SPR), and the
# old names alone leave its AVX-512 loops on: give both
export NPY_DISABLE_CPU_FEATURES="AVX512F AVX512CD AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL AVX512_SPR X86_V4"
export OPENBLAS_CORETYPE=Haswell
export POCL_CACHE_DIR=$root/build/pocl-cache-avx2
mkdir -p "$POCL_CACHE_DIR"
echo "== emulated AVX2 target: $(.venv/bin/python -c 'import flowmotion; print(flowmotion.Context().device_name)')"
.venv/bin/python - <<'PY'
import numpy as np
try:
    from numpy._core._multiarray_umath import __cpu_features__ as f  # numpy >= 2
except ImportError:
    from numpy.core._multiarray_umath import __cpu_features__ as f
assert not f.get("X86_V4") and not f.get("AVX512_SKX"), "numpy still dispatches AVX-512 loops"
print("== numpy", np.__version__, "without AVX-512 dispatch")
PY
echo "== C tests (ctest), AVX2 target"
(cd build && ctest --output-on-failure)
echo "== Python tests (pytest), AVX2 target"
cd tests/python && exec ../../.venv/bin/python -m pytest -q -p no:cacheprovider
