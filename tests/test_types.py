"""The type checker and the linter pass over the code, with the versions CI pins.

mypy (configured in pyproject.toml) over the package, ruff over the package and the tests.
CI runs them through the README's test command; locally ``python3 -m mypy`` and
``ruff check trackdesigner tests`` from the repository root give the same report. Both come
with the test extra; without them these tests fail (they do not skip), so a CI that lost them
cannot pass silently.

The test extra pins mypy, ruff and the stubs exactly, and numpy (whose bundled stubs mypy
reads) to one minor, so that a new release cannot turn CI red with no change of ours;
``.ci/check-latest`` is the check that tells when a newer version would.
"""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys
import tomllib
from pathlib import Path

from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]

EXACT = ("mypy", "ruff", "types-PyYAML", "types-tqdm")  # pinned with ==
BOUNDED = ("numpy",)  # an upper bound in the test extra


def _test_extra() -> dict[str, Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    reqs = [Requirement(r) for r in project["optional-dependencies"]["test"]]
    return {r.name.lower(): r for r in reqs}


def test_mypy_passes_over_the_package() -> None:
    out = subprocess.run([sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True,
                         text=True, check=False, timeout=600)
    assert out.returncode == 0, f"mypy failed:\n{out.stdout}{out.stderr}"


def test_ruff_passes_over_the_package_and_the_tests() -> None:
    out = subprocess.run([sys.executable, "-m", "ruff", "check", "trackdesigner", "tests"],
                         cwd=ROOT, capture_output=True, text=True, check=False, timeout=300)
    assert out.returncode == 0, f"ruff failed:\n{out.stdout}{out.stderr}"


def test_the_checkers_and_their_stubs_are_pinned() -> None:
    extra = _test_extra()
    for name in EXACT:
        req = extra.get(name.lower())
        assert req is not None, f"{name} is missing from the test extra"
        specs = list(req.specifier)
        assert len(specs) == 1 and specs[0].operator == "==" and "*" not in specs[0].version, (
            f"{name} must be pinned exactly in the test extra (got {req}); move the pin "
            "after .ci/check-latest passes with the new version")
    for name in BOUNDED:
        req = extra.get(name.lower())
        assert req is not None, f"{name} must be bounded in the test extra (it is not there)"
        assert any(s.operator in ("<", "<=", "==", "~=") for s in req.specifier), (
            f"{name} needs an upper bound in the test extra (got {req})")


def test_the_installed_checkers_are_the_pinned_ones() -> None:
    """The two tests above ran with what CI installs (else their verdict is not CI's)."""
    for name, req in _test_extra().items():
        if name not in {n.lower() for n in EXACT + BOUNDED}:
            continue
        installed = importlib.metadata.version(name)
        assert req.specifier.contains(installed, prereleases=True), (
            f"{name} {installed} is installed but the test extra asks for {req}: run "
            "python3 -m pip install -e \".[test]\"")
