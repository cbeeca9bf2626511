"""The lock of exact versions (requirements.lock) that `make` and CI install from.

    python scripts/lock.py write [LOCK]   # write LOCK from the packages installed in this interpreter
    python scripts/lock.py diff  [LOCK]   # what this interpreter has that differs from LOCK (exit 0)

Run it with the interpreter of the environment to freeze (e.g. `.venv-latest/bin/python`
after `make test-latest` passed; see the README, "Dependencies"). spodify itself is left
out; local version labels are dropped (torch 2.13.0+cpu is locked as torch==2.13.0, which
a CUDA build of the same release also satisfies).
"""

from __future__ import annotations

import re
import sys
from importlib.metadata import distributions
from pathlib import Path

HEADER = """\
# Exact versions of every package in the known-good environment, transitive ones, pip and
# setuptools included. Every Makefile target and CI install from this file:
#   pip install -r requirements.lock && pip install --no-deps --no-build-isolation -e .
# pyproject.toml keeps ranges (tests/test_lock.py checks that this set satisfies them).
# Refresh: `make test-latest` (newest releases the ranges allow; must pass), then `make lock`.
# GPU users: install your own torch build first, then this file without its torch line
# (README, "Dependencies").
"""


def canonical(name: str) -> str:
    """PEP 503 normalised distribution name."""
    return re.sub(r"[-_.]+", "-", name).lower()


def installed() -> dict[str, str]:
    """{canonical name: version without local label} of this interpreter's distributions."""
    out: dict[str, str] = {}
    for dist in distributions():
        name = dist.metadata["Name"]
        if not name or canonical(name) == "spodify":
            continue
        out[canonical(name)] = dist.version.split("+", 1)[0]
    return dict(sorted(out.items()))


def read_lock(path: Path) -> dict[str, str]:
    """{canonical name: version} of a lock file; raises ValueError naming a bad line."""
    pins: dict[str, str] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;]+)", line)
        if m is None:
            raise ValueError(f"{path}:{n}: not an exact pin 'name==version': {line!r}")
        pins[canonical(m.group(1))] = m.group(2)
    return pins


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("write", "diff"):
        print(__doc__, file=sys.stderr)
        return 2
    lock = Path(argv[1] if len(argv) > 1 else Path(__file__).resolve().parents[1] / "requirements.lock")
    now = installed()
    if argv[0] == "write":
        tmp = lock.with_name(lock.name + ".tmp")
        tmp.write_text(HEADER + "".join(f"{k}=={v}\n" for k, v in now.items()))
        tmp.replace(lock)
        print(f"wrote {lock}: {len(now)} packages")
        return 0
    old = read_lock(lock)
    changed = [f"  {k}: {old[k]} -> {now[k]}" for k in now if k in old and old[k] != now[k]]
    added = [f"  {k}=={now[k]} (not in the lock)" for k in now if k not in old]
    removed = [f"  {k}=={old[k]} (locked, not installed)" for k in old if k not in now]
    print(f"drift from {lock.name}: {len(changed)} upgraded/downgraded, {len(added)} new, {len(removed)} gone")
    print("\n".join(changed + added + removed) or "  none")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
