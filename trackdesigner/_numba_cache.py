"""Where numba keeps its compiled kernels: a per-user cache folder, never the installed package.

numba's default (``cache=True``) writes ``.nbi``/``.nbc`` files into ``__pycache__`` beside
the sources. In a non-editable install that is ``site-packages/trackdesigner/core``; pip's
uninstall leaves the folder behind, and the leftover ``trackdesigner/`` directory then
shadows a later editable install. So the package points ``NUMBA_CACHE_DIR`` at
``platformdirs.user_cache_dir("trackdesigner")/numba`` before any kernel module imports numba
(or updates ``numba.config`` if numba was imported first). A ``NUMBA_CACHE_DIR`` the user set
is kept.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ENV = "NUMBA_CACHE_DIR"


def numba_cache_dir() -> Path:
    """The folder numba caches the simulator's kernels in (it need not exist yet)."""
    if os.environ.get(ENV):
        return Path(os.environ[ENV])
    from platformdirs import user_cache_dir

    return Path(user_cache_dir("trackdesigner")) / "numba"


def configure() -> None:
    """Point numba's cache at :func:`numba_cache_dir` unless the user chose one."""
    if os.environ.get(ENV):
        return
    path = str(numba_cache_dir())
    os.environ[ENV] = path
    numba = sys.modules.get("numba")
    if numba is not None:  # imported before us: its config has read the environment already
        numba.config.CACHE_DIR = path
