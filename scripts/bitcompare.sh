#!/usr/bin/env bash
# bitcompare.sh BASE_BUILD_DIR [NEW_BUILD_DIR]: build scripts/bitcompare.c
# against two builds of libflowmotion (each a cmake build dir holding
# libflowmotion.so; NEW defaults to ./build) and diff their outputs. Exit 0
# when every result is byte-identical (docs/redesign.md). A base build of
# main: git archive main | tar -x -C /tmp/fm_base; cmake -S /tmp/fm_base
# -B /tmp/fm_base/build -DFM_BUILD_TESTS=OFF -DFM_BUILD_EXAMPLES=OFF; cmake
# --build /tmp/fm_base/build
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
base="$(cd "$1" && pwd)"
new="$(cd "${2:-$here/build}" && pwd)"
out="$(mktemp -d)"
export POCL_CACHE_DIR="${POCL_CACHE_DIR:-$here/build/pocl-cache}"
for side in base new; do
    dir="${!side}"
    gcc -O1 -std=c11 -I"$here/libflowmotion/include" "$here/scripts/bitcompare.c" \
        -L"$dir" -Wl,-rpath,"$dir" -lflowmotion -lm -o "$out/bc_$side"
    "$out/bc_$side" > "$out/$side.txt"
    [ "$side" = new ] && awk -F"|" "{print \$2}" "$out/new.txt" | awk "{print \"status\", \$1}" | sort | uniq -c
done
if diff "$out/base.txt" "$out/new.txt" > "$out/diff.txt"; then
    echo "bitcompare: $(wc -l < "$out/new.txt") results identical"
else
    echo "bitcompare: results differ:"; head -40 "$out/diff.txt"; exit 1
fi
