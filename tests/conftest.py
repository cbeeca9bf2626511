"""Shared fixtures: real meshes from CGAL's data set (Debian libcgal-demo), tiny stores."""

from __future__ import annotations

import hashlib
import os
import shutil
import tarfile
from pathlib import Path

import pytest

from spodify.testing import cgal_cache_dir, cgal_tarball

ROOT = Path(__file__).resolve().parents[1]
CGAL_CACHE = cgal_cache_dir(ROOT)


# The CGAL meshes the tests and benchmarks read: (bytes, sha256 prefix) of Debian's libcgal-demo 5.5.
# Checked after every extraction and on every use of the cache, so a truncated download, a stale cache
# or another CGAL release is named instead of giving different numbers.
CGAL_EXPECTED: dict[str, tuple[int, str]] = {
    "cow.off": (182966, "1c5a25c3047fc6b1"),
    "elephant.off": (173779, "be4e1ea68f5f840a"),
    "elephant-with-holes.off": (156045, "0262a20c43353462"),
    "fandisk.off": (375752, "edffb263f037b023"),
    "fandisk_large.off": (1305785, "afd1fda7ca6b7175"),
    "bunny00.off": (2613072, "ab651cb04955c161"),
    "knot1.off": (202480, "13d9d2f345918963"),
    "mushroom.off": (144009, "03768b314714676d"),
    "anchor.off": (28912, "5009b3400b73ef19"),
    "pig.off": (25193, "7a164eee3a5c3630"),
    "blobby.off": (126496, "ab217f67fefdf8a8"),
    "eight.off": (17174, "58fa129fbd64d519"),
}
CGAL_MIN_MESHES = 140  # the data set has 143 OFF/PLY/STL meshes


def in_ci() -> bool:
    """True under CI (CI=true/1/yes): there a missing fixture is a failure, never a skip."""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def _cgal_problems(out: Path) -> list[str]:
    """What is wrong with an extracted CGAL mesh folder (empty list: all as expected)."""
    problems = []
    n = sum(1 for p in out.iterdir() if p.suffix in (".off", ".ply", ".stl")) if out.is_dir() else 0
    if n < CGAL_MIN_MESHES:
        problems.append(f"{n} meshes in {out}, expected at least {CGAL_MIN_MESHES}")
    for name, (size, digest) in CGAL_EXPECTED.items():
        p = out / name
        if not p.exists():
            problems.append(f"{name} missing")
            continue
        data = p.read_bytes()
        if len(data) != size or hashlib.sha256(data).hexdigest()[:16] != digest:
            problems.append(f"{name}: {len(data)} bytes sha256 {hashlib.sha256(data).hexdigest()[:16]}, expected {size} bytes {digest}")
    return problems


@pytest.fixture(scope="session")
def cgal_meshes() -> Path:
    """Directory with CGAL's meshes (elephant, elephant-with-holes, cow, fandisk, …), checked.

    Outside CI a machine without any package registry skips the tests that need them; under CI
    (the CI variable set) that is an error, as is any mesh that differs from CGAL_EXPECTED.
    """
    out = CGAL_CACHE / "meshes"
    if out.is_dir() and not _cgal_problems(out):
        return out
    tarball = cgal_tarball(CGAL_CACHE)
    if tarball is None:
        reason = "CGAL's mesh data is unavailable (no libcgal-demo and `apt-get download libcgal-demo` failed)"
        if in_ci():
            pytest.fail(reason + "; under CI this is an error, not a skip", pytrace=False)
        pytest.skip(reason)
    tmp = out.with_name("meshes.partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    with tarfile.open(tarball) as tar:
        for member in tar.getmembers():
            if member.isfile() and member.name.startswith("data/meshes/") and member.name.endswith((".off", ".ply", ".stl")):
                member.name = Path(member.name).name
                tar.extract(member, tmp, filter="data")
    problems = _cgal_problems(tmp)
    if problems:
        pytest.fail(f"CGAL meshes unpacked from {tarball} are not the expected ones: " + "; ".join(problems), pytrace=False)
    shutil.rmtree(out, ignore_errors=True)
    tmp.rename(out)  # whole folder or nothing: an interrupted extraction is never taken for the data set
    return out


@pytest.fixture(autouse=True, scope="session")
def _one_thread():
    import torch

    torch.set_num_threads(1)
