"""The lock (requirements.lock) and pyproject's ranges agree: every dependency is pinned, the
pins satisfy the ranges, and every range has an upper bound (a new major release cannot break
a fresh install of the package)."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest
import tomllib
from packaging.requirements import Requirement
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from lock import canonical, read_lock  # noqa: E402

PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
LOCK = read_lock(ROOT / "requirements.lock")


def _requirements() -> list[Requirement]:
    """Base dependencies, every extra's, and the build system's (self-references dropped)."""
    proj = PYPROJECT["project"]
    reqs = [Requirement(r) for r in proj["dependencies"]]
    for extra in proj["optional-dependencies"].values():
        reqs += [Requirement(r) for r in extra]
    reqs += [Requirement(r) for r in PYPROJECT["build-system"]["requires"]]
    return [r for r in reqs if canonical(r.name) != "spodify"]


@pytest.mark.parametrize("req", _requirements(), ids=str)
def test_locked_version_satisfies_the_range(req: Requirement) -> None:
    name = canonical(req.name)
    assert name in LOCK, f"{req.name} is a dependency but not in requirements.lock"
    assert req.specifier.contains(Version(LOCK[name]), prereleases=True), f"lock has {name}=={LOCK[name]}, pyproject wants {req}"
    for extra in req.extras:  # dask[distributed] needs distributed pinned too
        assert canonical(extra) in LOCK or extra == "complete", f"{req} needs {extra} in the lock"


@pytest.mark.parametrize("req", _requirements(), ids=str)
def test_every_range_has_an_upper_bound(req: Requirement) -> None:
    assert any(s.operator in ("<", "<=", "==", "~=") for s in req.specifier), f"{req} has no upper bound"


def test_lock_pins_the_installer_and_torch_for_this_machine() -> None:
    assert {"pip", "setuptools", "torch"} <= LOCK.keys()
    assert "+" not in LOCK["torch"], "local labels (+cpu) are dropped so a CUDA build of the same release fits"


def test_read_lock_names_a_bad_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.lock"
    bad.write_text("numpy==2.0.0\nscipy>=1.10\n")
    with pytest.raises(ValueError, match=re.escape(f"{bad}:2") + ".*scipy>=1.10"):
        read_lock(bad)
