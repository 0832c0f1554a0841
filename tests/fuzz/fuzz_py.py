#!/usr/bin/env python3
"""atheris (libFuzzer for Python) harness of the flowmotion Python API
(issue 10): random shapes, dtypes, strides, cameras, options and
lifetimes, from two threads. The operations and what counts as a finding
are in tests/fuzz/pyapi.py (shared with tests/python/test_py_fuzz.py).

    python fuzz_py.py [libFuzzer options] CORPUS_DIR...   (scripts/fuzz.sh runs it)

Seeds: ``python pyapi.py --write-seeds DIR`` (the seeded pytest's inputs);
libFuzzer grows them from there.

Needs flowmotion installed in the running interpreter (fuzz.sh installs the
worktree into its fuzzing venv) and atheris. flowmotion's Python modules are
instrumented for coverage; the C library is not (fuzz_api covers it, with
the sanitizers).
"""
import os
import pathlib
import sys
import warnings

import atheris

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
with atheris.instrument_imports(include=["flowmotion", "pyapi"]):
    import flowmotion  # noqa: F401
    import flowmotion.flow  # noqa: F401
    import pyapi


def TestOneInput(data: bytes):
    pyapi.run_case(data)


def main():
    warnings.simplefilter("ignore")  # numpy's cast warnings on extreme inputs
    os.environ.setdefault("POCL_CACHE_DIR", str(pathlib.Path.home() / ".cache" / "pocl"))
    atheris.Setup(sys.argv, TestOneInput)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
