"""check_wheel_deps.py WORK RUNTIME... - step 3 of check_wheel.sh.

Reads WORK/trace (strace -f -e trace=openat,open,execve of the smoke run) and
WORK/depends (apt-cache depends --recurse of the runtime packages) and checks
that every file the run opened or executed belongs to a Debian package of that
closure, or of the base system every Debian has (Essential: yes or Priority:
required). Exit status 1 naming the packages (and files) outside it."""
import os
import re
import subprocess
import sys


def closure(work):
    """Package names apt-cache lists (dependencies, virtual packages, their
    providers) and the base system."""
    names = set()
    with open(os.path.join(work, "depends")) as f:
        for line in f:
            m = re.match(r"^\s*\|?(?:[A-Za-z]+:)?\s*<?([a-z0-9][a-z0-9+.-]*)(?::[a-z0-9]+)?>?\s*$",
                         line)
            if m:
                names.add(m.group(1))
    base = subprocess.run(["dpkg-query", "-W", "-f", "${Package}\t${Essential}\t${Priority}\n"],
                          capture_output=True, text=True, check=True).stdout
    for line in base.splitlines():
        pkg, essential, priority = line.split("\t")
        if essential == "yes" or priority == "required":
            names.add(pkg)
    return names


def used_files(work):
    """Absolute paths the run opened or executed successfully, outside the
    scratch folder and the kernel's pseudo file systems; locale data is left
    out (optional: glibc goes on without it)."""
    used = set()
    with open(os.path.join(work, "trace")) as f:
        for line in f:
            m = re.search(r'(?:openat|open|execve)\((?:AT_FDCWD, )?"(/[^"]*)"', line)
            if not m or re.search(r"\) += -1 ", line):
                continue
            path = m.group(1)
            if (path.startswith(work + "/") or re.match(r"/(proc|sys|dev|tmp|run)/", path)
                    or re.match(r"/usr/(share|lib)/locale/", path)
                    or path == "/etc/ld.so.cache"):
                continue
            if not os.path.isdir(path):
                used.add(path)
    return used


def variants(path):
    """The path, its target, and both with and without /usr (Debian 12 merged
    /usr, but dpkg knows each file under the name its package ships)."""
    out = [path, os.path.realpath(path)]
    out += [v[4:] if v.startswith("/usr/") else "/usr" + v for v in list(out)]
    return list(dict.fromkeys(out))


def owners_of(paths):
    owners = {}
    queries = sorted({v for p in paths for v in variants(p)})
    for i in range(0, len(queries), 200):
        res = subprocess.run(["dpkg-query", "-S", *queries[i:i + 200]], capture_output=True,
                             text=True).stdout
        for line in res.splitlines():
            if line.startswith("diversion ") or ": " not in line:
                continue
            pkgs, path = line.split(": ", 1)
            owners.setdefault(path, set()).update(p.strip().split(":")[0]
                                                  for p in pkgs.split(","))
    return owners


def main(work, runtime):
    allowed = closure(work)
    used = used_files(work)
    owners = owners_of(used)
    bad, packages, unowned = {}, set(), []
    for path in sorted(used):
        pkgs = next((owners[v] for v in variants(path) if v in owners), None)
        if pkgs is None:
            if "/__pycache__/" not in path:  # byte code compiled on the machine
                unowned.append(path)
            continue
        packages |= pkgs
        for p in pkgs - allowed:
            bad.setdefault(p, []).append(path)
    for p, files in sorted(bad.items()):
        print(f"   {p}: {' '.join(files[:3])}", file=sys.stderr)
    if bad:
        print(f"check_wheel: FAIL: the run used files of packages outside the runtime set: "
              f"{' '.join(sorted(bad))}", file=sys.stderr)
        return 1
    pyc = sum("/__pycache__/" in p for p in used)
    print(f"   {len(used) - len(unowned) - pyc} files of {len(packages)} Debian packages, all in "
          f"the closure of {' '.join(runtime)} or the base system ({pyc} byte-code caches, "
          f"{len(unowned)} other files of no package)")
    print(f"   packages: {' '.join(sorted(packages))}")
    execs = set()
    with open(os.path.join(work, "trace")) as f:
        for line in f:
            m = re.search(r'execve\("(/[^"]*)"', line)
            if m and not m.group(1).startswith(work + "/") and " = -1 " not in line:
                execs.add(m.group(1))
    if execs:
        print(f"   programs run: {' '.join(sorted(execs))}")
    if unowned:
        shown = unowned[:8]
        more = f" and {len(unowned) - len(shown)} more" if len(unowned) > len(shown) else ""
        print(f"   files of no package (optional, or an interpreter not from Debian): "
              f"{' '.join(shown)}{more}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2:]))
