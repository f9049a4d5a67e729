"""The package's layers: what each folder may import, and core/ is pure numerics.

Imports only go down: ``cli`` and ``server`` -> ``app`` -> ``io`` -> ``core``; inside
``core``, each role imports only the roles below it (``LAYERS``). ``core`` has no server, UI,
files, threads, sockets, printing or global random state.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "trackdesigner"
CORE = PACKAGE / "core"
FORBIDDEN_MODULES = {"viser", "fastapi", "uvicorn", "threading", "socket", "asyncio",
                     "subprocess", "multiprocessing", "pathlib", "shutil", "tempfile"}
FORBIDDEN_CALLS = {"print", "open", "input"}
ALLOWED_NP_RANDOM = {"default_rng", "Generator"}

# What each part may import from the package (besides itself and the package root's
# __version__). A name is the first component(s) after ``trackdesigner.``.
LAYERS: dict[str, set[str]] = {
    "core.errors": set(),
    "core.geometry": {"core.errors"},
    "core.track": {"core.errors", "core.geometry"},
    "core.vehicle": {"core.errors", "core.geometry"},
    "core.planning": {"core.errors", "core.geometry", "core.track", "core.vehicle"},
    "core.control": {"core.errors", "core.geometry", "core.vehicle"},
    "core.sim": {"core.errors", "core.geometry", "core.track", "core.vehicle", "core.planning",
                 "core.control"},
    "io": {"core"},
    "app": {"core", "io"},
    "server": {"core", "io", "app"},
    "cli": {"core", "io", "app", "server"},
}


def part_of(module: str) -> str | None:
    """The ``LAYERS`` key a ``trackdesigner.…`` module belongs to (None: the package root)."""
    rest = module.split(".")[1:]
    for depth in (2, 1):
        key = ".".join(rest[:depth])
        if key in LAYERS:
            return key
    return None


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path) -> Iterator[tuple[str, ast.AST]]:
    """Every imported module of ``path``, absolute, with its node."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                yield ".".join(base + ([node.module] if node.module else [])), node
            else:
                yield node.module or "", node


def allowed(importer: str | None, imported: str | None) -> bool:
    if imported is None or importer is None:  # the package root: __version__, the cache set-up
        return True
    if imported == importer or imported.startswith(importer + ".") \
            or importer.startswith(imported + "."):
        return True
    return any(imported == a or imported.startswith(a + ".") for a in LAYERS[importer])


def test_every_import_goes_down() -> None:
    files = sorted(PACKAGE.rglob("*.py"))
    assert len(files) > 40
    checked = 0
    for f in files:
        importer = part_of(module_name(f))
        for name, _ in imports(f):
            if not (name == "trackdesigner" or name.startswith("trackdesigner.")):
                continue
            imported = part_of(name)
            assert allowed(importer, imported), f"{module_name(f)} imports {name}"
            checked += 1
    assert checked > 100


def test_the_layer_rules_catch_an_upward_import() -> None:
    assert not allowed("core.planning", "core.control")
    assert not allowed("core.planning", "core.sim")
    assert not allowed("core.vehicle", "core.planning")
    assert not allowed("io", "app") and not allowed("app", "server")
    assert not allowed("server", "cli") and not allowed("core.track", "io")
    assert allowed("core.sim", "core.control") and allowed("cli", "server")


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
    files = sorted(CORE.rglob("*.py"))
    assert len(files) > 20
    for f in files:
        tree = ast.parse(f.read_text(), filename=str(f))
        for name, _ in imports(f):
            parts = name.split(".")
            assert parts[0] not in FORBIDDEN_MODULES, f"{f.name} imports {name}"
            assert parts[0] != "trackdesigner" or parts[1] == "core", \
                f"{f.name} reaches outside core: {name}"
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
                assert node.func.id not in FORBIDDEN_CALLS, f"{f.name} calls {node.func.id}"
            assert _global_rng_use(node) is None, f"{f.name} uses the global numpy RNG"


def test_the_public_api_is_re_exported_lazily() -> None:
    import subprocess
    import sys

    code = ("import sys, trackdesigner as t\n"
            "assert 'trackdesigner.core.sim.simulation' not in sys.modules\n"
            "from trackdesigner import plan_trajectory, simulate, load_track, get_vehicle\n"
            "assert set(t._EXPORTS) <= set(t.__all__) and set(dir(t)) >= set(t._EXPORTS)\n"
            "for name in t._EXPORTS: getattr(t, name)\n"
            "print(simulate.__module__)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "trackdesigner.core.sim.simulation"
