"""``docs/update_figures.py`` loaded as a module (it is a script, not part of the package):
the doc tests share its parsers of transcripts, command lines and the figure registry."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

REPO = Path(__file__).resolve().parent.parent


def load_update_figures() -> ModuleType:
    """The module ``docs/update_figures.py``, loaded once per session."""
    if "update_figures" in sys.modules:
        return sys.modules["update_figures"]
    spec = importlib.util.spec_from_file_location("update_figures",
                                                  REPO / "docs" / "update_figures.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["update_figures"] = mod
    spec.loader.exec_module(mod)
    return mod
