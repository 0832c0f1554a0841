#!/usr/bin/env bash
# check_wheel.sh - build the wheel with `pip wheel .` from scratch, install it into a
# throwaway venv and run it there, from outside the source tree, in a bare environment.
#
#   bash scripts/check_wheel.sh            # about 3 minutes here (compile, pip, cold kernels)
#   KEEP=1 bash scripts/check_wheel.sh     # keep the scratch folder (printed)
#
# Checks, each a failure if it does not hold:
#   1. the wheel: one extension module with the library linked in statically (no
#      libflowmotion.so, no RPATH/RUNPATH), whose NEEDED libraries are only the runtime ones
#      (libOpenCL.so.1, liblapacke.so.3, libm, libc, the loader); the licence file in its
#      .dist-info; the version of flowmotion.h in its metadata; no build-time files;
#   2. it installs with pip (its Python dependencies from the package index) into a new venv
#      made by the system's python3, and there: import, __version__ = fm_version() =
#      metadata, a Context, an estimate of a synthetic scene (T to 1e-4 rad), Horn-Schunck
#      flow, and the console script (`flowmotion --version`, `flowmotion estimate`);
#   3. what that run opens and executes (strace, with a cold PoCL kernel cache so that the
#      kernel compiler runs too) belongs only to the Debian runtime packages
#      pocl-opencl-icd, ocl-icd-libopencl1, liblapacke, python3, python3-venv and what they
#      depend on (apt-cache depends --recurse): nothing from a -dev package of the build
#      (liblapacke-dev, ocl-icd-opencl-dev, opencl-headers), cmake or the source tree.
#      Skipped with a note when strace or dpkg is missing.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
# the venv's interpreter: Debian's python3 (the runtime package python3), else PATH's
py=${PYTHON:-$( [ -x /usr/bin/python3 ] && echo /usr/bin/python3 || echo python3 )}
builder=${BUILD_PYTHON:-$root/.venv/bin/python}
[ -x "$builder" ] || builder=$py
work=$(mktemp -d "${TMPDIR:-/tmp}/flowmotion-wheel.XXXXXX")
if [ -n "${KEEP:-}" ]; then
  echo "== scratch folder: $work (kept)"
else
  trap 'rm -rf "$work"' EXIT
fi
fail() { echo "check_wheel: FAIL: $*" >&2; exit 1; }

echo "== 1. pip wheel . (fresh build folder)"
t0=$(date +%s)
"$builder" -m pip wheel "$root" --no-deps -w "$work/dist" \
  --config-settings=build-dir="$work/build" -q >"$work/wheel.log" 2>&1 \
  || { tail -30 "$work/wheel.log" >&2; fail "pip wheel failed"; }
whl=$(ls "$work"/dist/flowmotion-*.whl)
echo "   $(basename "$whl") ($(du -k "$whl" | cut -f1) kB) in $(( $(date +%s) - t0 )) s"

mkdir "$work/unpacked"
(cd "$work/unpacked" && "$py" -m zipfile -e "$whl" .)
version=$(sed -n 's/^#define FM_VERSION_\(MAJOR\|MINOR\|PATCH\) \([0-9]*\)$/\2/p' \
          "$root/libflowmotion/include/flowmotion.h" | paste -sd.)
grep -qx "Version: $version" "$work"/unpacked/flowmotion-*.dist-info/METADATA \
  || fail "the wheel's METADATA does not say Version: $version (flowmotion.h)"
grep -qx "License-Expression: MIT" "$work"/unpacked/flowmotion-*.dist-info/METADATA \
  || fail "the wheel's METADATA has no License-Expression: MIT"
[ -f "$work"/unpacked/flowmotion-*.dist-info/licenses/LICENSE ] || fail "no licenses/LICENSE"
for f in _build_ffi.py _cdef.h; do
  [ ! -e "$work/unpacked/flowmotion/$f" ] || fail "the wheel holds the build-time file $f"
done
sos=$(cd "$work/unpacked" && find . -name '*.so*' | sort)
[ "$(echo "$sos" | wc -l)" = 1 ] && [[ "$sos" == ./flowmotion/_flowmotion_cffi.*.so ]] \
  || fail "expected one extension module, found: $sos"
so="$work/unpacked/${sos#./}"
needed=$(readelf -d "$so" | sed -n 's/.*(NEEDED).*\[\(.*\)\]/\1/p' | sort | paste -sd' ')
for lib in $needed; do
  case "$lib" in
    libOpenCL.so.1|liblapacke.so.3|libm.so.6|libc.so.6|ld-linux-*.so.*) ;;
    *) fail "the extension needs $lib, not a runtime library of the list" ;;
  esac
done
if readelf -d "$so" | grep 'R\(UN\)\?PATH' >/dev/null; then  # (not grep -q: with pipefail its early exit can SIGPIPE readelf)
  fail "the extension has an RPATH/RUNPATH: $(readelf -d "$so" | grep 'R\(UN\)\?PATH')"
fi
glibc=$(objdump -T "$so" | sed -n 's/.*GLIBC_\([0-9.]*\).*/\1/p' | sort -V | tail -1)
echo "   extension: NEEDED $needed; no RPATH; newest glibc symbol $glibc"

echo "== 2. install into a new venv ($("$py" --version)), run from $work"
"$py" -m venv "$work/venv"
"$work/venv/bin/python" -m pip install -q "$whl" >"$work/install.log" 2>&1 \
  || { tail -30 "$work/install.log" >&2; fail "pip install of the wheel failed"; }
cat >"$work/smoke.py" <<'EOF'
import importlib.metadata, math, os, subprocess, sys
import numpy as np
import flowmotion
from flowmotion import io as fio

assert not any(p.startswith(os.environ["FM_SOURCE_ROOT"]) for p in sys.path if p), sys.path
assert flowmotion.__file__.startswith(sys.prefix), flowmotion.__file__
version = importlib.metadata.version("flowmotion")
assert flowmotion.__version__ == version == os.environ["FM_VERSION"], (flowmotion.__version__,
                                                                       version)
W, H = 160, 120
cam = flowmotion.Camera(150.0, 150.0, 79.5, 59.5)
cols, rows = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
x, y = (cols - cam.cx) / cam.fx, (rows - cam.cy) / cam.fy
T = np.array([0.3, -0.1, 1.0]) / math.sqrt(1.1)
wx, wy, wz = 0.002, -0.001, 0.003
Z = 2.0 + 3.0 * np.random.default_rng(1).random((H, W))
u = (-T[0] + x * T[2]) / Z + wx * x * y - wy * (1 + x * x) + wz * y      # [BH] eq. 8
v = (-T[1] + y * T[2]) / Z + wx * (1 + y * y) - wy * x * y - wz * x
flow = np.stack([u * cam.fx, v * cam.fy], axis=-1).astype(np.float32)
with flowmotion.Context() as ctx:
    with ctx.plan(W, H, cam) as plan:
        m = plan.estimate(flow, method="bh-general")
    err = math.acos(min(1.0, abs(float(np.dot(m.T, T)))))
    assert err < 1e-4, (m, err)
    assert np.max(np.abs(m.omega - [wx, wy, wz])) < 1e-5, m
    img = np.random.default_rng(2).random((H, W)).astype(np.float32)
    hs = flowmotion.flow.horn_schunck(img, np.roll(img, 1, axis=1), context=ctx)
    assert hs.shape == (H, W, 2) and np.isfinite(hs).all()
    print(f"   {ctx.device_name}: bh-general T error {err:.1e} rad; horn_schunck ok")
fio.write_flo("scene.flo", flow)
exe = os.path.join(os.path.dirname(sys.executable), "flowmotion")
out = subprocess.run([exe, "--version"], capture_output=True, text=True, check=True).stdout
assert out.strip() == f"flowmotion {version}", out
out = subprocess.run([exe, "estimate", "scene.flo", "--fx", "150", "--json"],
                     capture_output=True, text=True, check=True).stdout
assert '"T"' in out, out
print(f"   flowmotion {version}: import, Context, estimate, horn_schunck, console script")
EOF
run_smoke() {  # a bare environment: no variables of this shell, a cold PoCL kernel cache
  rm -rf "$work/pocl-cache" "$work/home"
  mkdir -p "$work/home"
  (cd "$work" && env -i PATH=/usr/bin:/bin HOME="$work/home" LANG=C.UTF-8 \
      POCL_CACHE_DIR="$work/pocl-cache" FM_SOURCE_ROOT="$root" FM_VERSION="$version" \
      "$@" "$work/venv/bin/python" -I smoke.py)
}

if command -v strace >/dev/null && command -v dpkg-query >/dev/null \
    && command -v apt-cache >/dev/null; then
  run_smoke strace -f -qq -o "$work/trace" -e trace=openat,open,execve \
    || fail "the smoke run failed"
  echo "== 3. what the run used belongs to the runtime packages"
  runtime="pocl-opencl-icd ocl-icd-libopencl1 liblapacke python3 python3-venv"
  apt-cache depends --recurse --no-recommends --no-suggests --no-conflicts --no-breaks \
      --no-replaces --no-enhances $runtime >"$work/depends" 2>/dev/null
  "$py" "$root/scripts/check_wheel_deps.py" "$work" $runtime || exit 1
else
  run_smoke || fail "the smoke run failed"
  echo "== 3. skipped: strace, dpkg-query or apt-cache missing"
fi
echo "check_wheel: ok ($(basename "$whl"))"
