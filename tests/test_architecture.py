"""core/ is pure numerics: no server, UI, files, threads, sockets, printing or global RNG."""

from __future__ import annotations

import ast
from pathlib import Path

CORE = Path(__file__).resolve().parents[1] / "trackdesigner" / "core"
FORBIDDEN_MODULES = {"viser", "fastapi", "uvicorn", "threading", "socket", "asyncio",
                     "subprocess", "multiprocessing", "pathlib", "shutil", "tempfile"}
FORBIDDEN_CALLS = {"print", "open", "input"}
ALLOWED_NP_RANDOM = {"default_rng", "Generator"}


def _imported(node: ast.AST) -> list[str]:
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if isinstance(node, ast.ImportFrom):
        return [("." * node.level) + (node.module or "")]
    return []


def _global_rng_use(node: ast.AST) -> str | None:
    """``np.random.<fn>`` other than default_rng/Generator (the global generator)."""
    if not (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Attribute)):
        return None
    base = node.value
    if isinstance(base.value, ast.Name) and base.value.id in ("np", "numpy") \
            and base.attr == "random" and node.attr not in ALLOWED_NP_RANDOM:
        return node.attr
    return None


def test_core_imports_and_calls_nothing_impure() -> None:
    files = sorted(CORE.glob("*.py"))
    assert len(files) > 5
    for f in files:
        tree = ast.parse(f.read_text(), filename=str(f))
        for node in ast.walk(tree):
            for name in _imported(node):
                parts = name.lstrip(".").split(".")
                assert parts[0] not in FORBIDDEN_MODULES, f"{f.name} imports {name}"
                assert "server" not in parts and "cli" not in parts, f"{f.name} imports {name}"
                assert name.startswith(".") or parts[0] != "trackdesigner", \
                    f"{f.name} reaches outside core: {name}"
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
                assert node.func.id not in FORBIDDEN_CALLS, f"{f.name} calls {node.func.id}"
            assert _global_rng_use(node) is None, f"{f.name} uses the global numpy RNG"
