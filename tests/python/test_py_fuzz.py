"""The Python-API fuzzer's engine (tests/fuzz/pyapi.py, issue 10) on a few
hundred seeded random cases: random shapes, dtypes, strides, cameras,
options and lifetimes from two threads, each result checked against the
documented promises. In a subprocess, so that a crash or a hang is a failed
test with its exit status rather than a dead test run; the atheris harness
tests/fuzz/fuzz_py.py (scripts/fuzz.sh) runs the same engine on mutated
inputs."""
import os
import pathlib
import subprocess
import sys

import pytest

ENGINE = pathlib.Path(__file__).resolve().parents[1] / "fuzz" / "pyapi.py"


@pytest.mark.parametrize("seed", [20261214, 7])
def test_random_api_programs_from_two_threads(seed):
    proc = subprocess.run([sys.executable, str(ENGINE), "--seed", str(seed), "--cases", "200"],
                          capture_output=True, text=True, timeout=600,
                          env=dict(os.environ, FM_FUZZ_STRICT="0"))
    assert proc.returncode == 0, (f"exit {proc.returncode}\n{proc.stdout[-4000:]}\n"
                                  f"{proc.stderr[-3000:]}")
    assert "200 cases, 0 findings" in proc.stdout, proc.stdout[-2000:]


def test_fuzzer_findings_replayed():
    """The inputs that once broke a promise (tests/fuzz/regressions/py):
    an estimate_many failure whose pending iterator error formed a reference
    cycle holding the plan (fixed), rotation_given's n_valid (the harness's
    check was wrong: pixels at the focus of expansion carry no information),
    depth +-Inf on a denormal flow (known finding KP2, tolerated)."""
    inputs = sorted(str(p) for p in (ENGINE.parent / "regressions" / "py").iterdir())
    assert inputs
    proc = subprocess.run([sys.executable, str(ENGINE), "--replay", *inputs],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stdout}\n{proc.stderr[-3000:]}"
    assert f"{len(inputs)} inputs replayed, 0 findings" in proc.stdout
