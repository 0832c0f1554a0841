#!/usr/bin/env bash
# setup.sh - install what a fresh Debian 12 machine lacks, build, then run.
#
#   bash scripts/setup.sh demo    # set up, then estimate a built-in synthetic scene
#   bash scripts/setup.sh test    # set up, then run every test (ctest + pytest)
#   bash scripts/setup.sh build   # set up only
#
# System packages come from apt (as root; otherwise the missing ones are
# named and the script stops); Python packages go into .venv/ at the root.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
what=${1:-build}

pkgs="pocl-opencl-icd ocl-icd-opencl-dev opencl-headers liblapacke-dev cmake make gcc pkg-config python3 python3-venv"
missing=""
for p in $pkgs; do
  dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"
done
if [ -n "$missing" ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "== installing:$missing"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing >/dev/null
  else
    echo "missing Debian packages:$missing" >&2
    echo "install them with: sudo apt-get install$missing" >&2
    exit 1
  fi
fi

py=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "== creating .venv with $($py --version)"
  "$py" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
# the package's dependencies (pyproject.toml): imagecodecs (PNG, 16-bit TIFF), pillow (JPEG,
# TIFF, BMP, WebP, ...), PyYAML (calibration files), tqdm (progress bar); and pytest
.venv/bin/python -m pip install -q numpy cffi imagecodecs pillow pyyaml tqdm pytest

echo "== building the C library and tests (build/)"
cmake -S . -B build -DCMAKE_BUILD_TYPE=RelWithDebInfo >/dev/null
cmake --build build -j"$(nproc)" >/dev/null

echo "== installing the Python package into .venv"
.venv/bin/python -m pip install -q .

# PoCL's compiled-kernel cache, per checkout
export POCL_CACHE_DIR=${POCL_CACHE_DIR:-$root/build/pocl-cache}

case "$what" in
  demo)
    shift || true
    exec .venv/bin/python -m flowmotion.demo "$@" ;;
  test)
    # optional dependencies, so that their tests run instead of skipping
    # (opencv-python-headless: OpenCV's distortion model, the reference of test_camera.py)
    echo "== optional test dependencies (matplotlib, av, dask[distributed], pandas, evo, scikit-image, opencv-python-headless)"
    .venv/bin/python -m pip install -q matplotlib av "dask[distributed]" pandas evo scikit-image \
      opencv-python-headless
    echo "== C tests (ctest)"
    (cd build && ctest --output-on-failure)
    echo "== Python tests (pytest)"
    cd tests/python && exec ../../.venv/bin/python -m pytest -q ;;
  build) ;;
  *) echo "usage: $0 [demo|test|build]" >&2; exit 2 ;;
esac
