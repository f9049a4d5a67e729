"""The README's two set-up commands, in order, in a throwaway venv: what CI itself does not do.

CI installs the package once, editable, into a machine that already has it. A user runs the
first command (``pip install .``, then a flight), then the second (``pip install -e
".[test]"``) into the same environment. This test does exactly that in a fresh venv, with a
fresh cache folder, and checks that the installed command works from another directory
afterwards: that nothing the first command left behind (numba's cache files once were) shadows
the editable install. Slow (two installs and a cold compile, a few minutes); it guards the
project's front door, so it stays in the suite.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
IGNORED = shutil.ignore_patterns(".git", "build", "dist", "*.egg-info", "__pycache__",
                                 ".pytest_cache", ".ruff_cache", ".mypy_cache", ".hypothesis")


def run(args: list[str], *, cwd: Path, env: dict[str, str], timeout_s: float = 900) -> str:
    proc = subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout_s, check=False)
    assert proc.returncode == 0, (f"{' '.join(args)} exited {proc.returncode}\n"
                                  f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc.stdout + proc.stderr


def test_the_two_setup_commands_in_a_fresh_venv(tmp_path: Path) -> None:
    src = tmp_path / "src"  # a copy: the build must not write into the checkout
    shutil.copytree(ROOT, src, ignore=IGNORED, symlinks=True)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    bindir = venv / "bin"
    python, command = str(bindir / "python"), str(bindir / "trackdesigner")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    # A fresh user cache folder (so the first flight compiles), but pip keeps its own cache.
    pip_cache = subprocess.run([sys.executable, "-m", "pip", "cache", "dir"], capture_output=True,
                               text=True, check=False).stdout.strip()
    env.update(PATH=f"{bindir}{os.pathsep}{env.get('PATH', '')}",
               PIP_DISABLE_PIP_VERSION_CHECK="1", XDG_CACHE_HOME=str(tmp_path / "cache"))
    if pip_cache:
        env["PIP_CACHE_DIR"] = pip_cache

    # The first command: install, then fly (a cold compile into the user's cache folder).
    run([python, "-m", "pip", "install", "-q", str(src)], cwd=src, env=env)
    out = run([command, "simulate", "--duration", "1"], cwd=elsewhere, env=env)
    assert "compiling the simulator (first run only" in out
    site = Path(run([python, "-c", "import trackdesigner, os; "
                     "print(os.path.dirname(trackdesigner.__file__))"],
                    cwd=elsewhere, env=env).strip())
    assert "site-packages" in str(site)
    assert not list(site.rglob("*.nb[ic]")), "numba wrote into the installed package"
    assert list((tmp_path / "cache" / "trackdesigner" / "numba").rglob("*.nbi"))
    assert (site / "static" / "index.html").is_file()  # the API's page ships
    again = run([command, "simulate", "--duration", "1"], cwd=elsewhere, env=env)
    assert "compiling the simulator" not in again  # warm: loaded from the cache

    # The second command's install over it, editable, with the test extras.
    run([python, "-m", "pip", "install", "-q", "-e", f"{src}[test]"], cwd=src, env=env)
    assert "usage: trackdesigner" in run([command, "--help"], cwd=elsewhere, env=env)
    where = run([python, "-c", "import trackdesigner; print(trackdesigner.__file__)"],
                cwd=Path("/"), env=env).strip()
    assert where == str(src / "trackdesigner" / "__init__.py")
    out = run([command, "simulate", "--duration", "0.5"], cwd=elsewhere, env=env)
    assert "controller     lqr:" in out
    assert not list((src / "trackdesigner").rglob("*.nb[ic]"))  # nor into the source tree
