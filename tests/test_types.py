"""The type checker passes over the whole package (mypy, configured in pyproject.toml).

CI runs it through the README's test command; locally ``python3 -m mypy`` from the repository
root gives the same report. mypy comes with the test extra; without it this test fails (it
does not skip), so a CI that lost it cannot pass silently.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_mypy_passes_over_the_package() -> None:
    out = subprocess.run([sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True,
                         text=True, check=False, timeout=600)
    assert out.returncode == 0, f"mypy failed:\n{out.stdout}{out.stderr}"
