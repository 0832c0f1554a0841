"""Packaging (issue 13 item 7): the version written once, the licence, the
optional extras the README names. Building the wheel and installing it into
a throwaway venv takes minutes, so that is scripts/check_wheel.sh (run by
CI), not a test here."""
import importlib.metadata
import pathlib
import re
import subprocess
import sys

import pytest

import flowmotion
from flowmotion import cli

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _header_version():
    text = (ROOT / "libflowmotion" / "include" / "flowmotion.h").read_text()
    parts = [re.search(rf"^#define FM_VERSION_{p} (\d+)$", text, re.M).group(1)
             for p in ("MAJOR", "MINOR", "PATCH")]
    return ".".join(parts)


def test_one_version_everywhere(capsys):
    """flowmotion.h's FM_VERSION_* = fm_version() = flowmotion.__version__ =
    the installed metadata = `flowmotion --version`; no other file spells it."""
    from flowmotion._flowmotion_cffi import ffi, lib

    v = _header_version()
    assert v == "0.2.0"
    assert ffi.string(lib.fm_version()).decode() == v
    assert flowmotion.__version__ == v
    assert importlib.metadata.version("flowmotion") == v
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"flowmotion {v}"
    # the version is read, not repeated: pyproject and CMakeLists carry no number
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert re.search(r'^dynamic = \["version"\]$', pyproject, re.M)
    assert not re.search(r"^version\s*=", pyproject, re.M)
    cmake = (ROOT / "CMakeLists.txt").read_text()
    assert re.search(r"project\(flowmotion VERSION \$\{FM_VERSION_MAJOR\}", cmake)
    assert v not in (ROOT / "python" / "flowmotion" / "__init__.py").read_text()


def test_the_metadata_regex_reads_the_header():
    """pyproject's regex provider (scikit-build-core) on the real header."""
    tomllib = pytest.importorskip("tomllib")   # Python 3.11+
    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())
    meta = conf["tool"]["scikit-build"]["metadata"]["version"]
    assert meta["provider"] == "scikit_build_core.metadata.regex"
    text = (ROOT / meta["input"]).read_text()
    m = re.search(meta["regex"], text, re.MULTILINE)
    assert m and meta["result"].format(*m.groups(), **m.groupdict()) == _header_version()


def test_licence():
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n")
    assert "Copyright (c) 2026 the libflowmotion authors" in text
    md = importlib.metadata.metadata("flowmotion")
    assert md["License-Expression"] == "MIT"
    files = [str(f) for f in importlib.metadata.files("flowmotion")]
    assert any(f.endswith(".dist-info/licenses/LICENSE") for f in files), files


def test_extras_named_in_the_readme():
    md = importlib.metadata.metadata("flowmotion")
    extras = set(md.get_all("Provides-Extra"))
    assert {"plot", "video", "distributed", "dist", "all", "test"} <= extras
    req = md.get_all("Requires-Dist")

    def of(extra):
        return sorted(r.split(";")[0].replace(" ", "") for r in req
                      if re.search(rf"extra\s*==\s*['\"]{extra}['\"]", r))

    assert of("dist") == of("distributed")
    assert any(r.startswith("matplotlib") for r in of("plot"))
    assert any(r.startswith("av") for r in of("video"))
    readme = (ROOT / "README.md").read_text()
    for extra in ("plot", "video", "dist", "all"):
        assert f"'.[{extra}]'" in readme, extra


def test_check_wheel_script_is_valid_bash():
    done = subprocess.run(["bash", "-n", str(ROOT / "scripts" / "check_wheel.sh")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    path = ROOT / "scripts" / "check_wheel_deps.py"
    compile(path.read_text(), str(path), "exec")


def test_check_wheel_deps_finds_a_build_time_file(tmp_path):
    """The runtime-closure check of check_wheel.sh fails on a file of a -dev
    package (liblapacke-dev's header) and passes on the runtime library."""
    import shutil

    if not (shutil.which("dpkg-query") and shutil.which("apt-cache")):
        pytest.skip("not a Debian system")
    header = pathlib.Path("/usr/include/lapacke.h")
    if not header.exists():
        header = pathlib.Path("/usr/include/x86_64-linux-gnu/lapacke.h")
    runtime = ["liblapacke"]
    (tmp_path / "depends").write_text(subprocess.run(
        ["apt-cache", "depends", "--recurse", "--no-recommends", "--no-suggests",
         "--no-conflicts", "--no-breaks", "--no-replaces", "--no-enhances", *runtime],
        capture_output=True, text=True, timeout=120).stdout)
    lib = pathlib.Path("/usr/lib/x86_64-linux-gnu/liblapacke.so.3")
    if not (header.exists() and lib.exists()):
        pytest.skip("liblapacke-dev / liblapacke not installed here")
    script = ROOT / "scripts" / "check_wheel_deps.py"
    for opened, status, words in ((lib, 0, "all in the closure of liblapacke"),
                                  (header, 1, "outside the runtime set: liblapacke-dev")):
        (tmp_path / "trace").write_text(
            f'123 openat(AT_FDCWD, "{opened}", O_RDONLY|O_CLOEXEC) = 3\n'
            f'123 openat(AT_FDCWD, "/usr/lib/x86_64-linux-gnu/nothing.so", O_RDONLY) = -1 '
            f'ENOENT (No such file or directory)\n')
        done = subprocess.run([sys.executable, str(script), str(tmp_path), *runtime],
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == status, done.stdout + done.stderr
        assert words in done.stdout + done.stderr
