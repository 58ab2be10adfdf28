"""The architecture as contracts: which package may import which (import-linter style).

The library is layered ::

    cli/, benchmarks/          combine stages
    loop                       the closed loop: the one library layer combining stages and sim
    strategic  vision  riskmap  tactical     the paper's stages: independent of each other
    sim                        the simulator: a world with ground truth, never used by the product
    io                         every file format, once
    core                       errors, geo, grid, fileio, objectives (uavnav/*.py)

Every import is parsed from the source (function-level imports included), so a lazy
import cannot slip past the rules.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIB = ROOT / "uavnav"
STAGES = {"strategic", "vision", "riskmap", "tactical"}
# the largest module / class a reader should have to hold in their head (issue 13: ~600 / ~300)
MAX_MODULE_LINES = 650
MAX_CLASS_LINES = 320


def _layer(path: Path) -> str:
    rel = path.relative_to(LIB)
    return rel.parts[0] if len(rel.parts) > 1 else "core"


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module name) of every ``import`` / ``from ... import`` in a file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    pkg = ".".join(("uavnav",) + path.relative_to(LIB).parent.parts)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((node.lineno, mod))
            # ``from uavnav import sim`` imports a package too
            if mod == "uavnav":
                out += [(node.lineno, f"uavnav.{a.name}") for a in node.names]
    return out


def _target_layer(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "uavnav" or len(parts) < 2:
        return None
    return parts[1] if (LIB / parts[1]).is_dir() else "core"


ALLOWED = {
    "core": {"core"},
    "io": {"core", "io"},
    "sim": {"core", "io", "sim"},
    **{s: {"core", "io", s} for s in STAGES},
    # application layer: one map from a fleet's logs (vision + risk map)
    "fleet": {"core", "io", "fleet", *STAGES},
    # the closed loop (uavnav fly): the one library layer that combines the stages and the simulator
    "loop": {"core", "io", "sim", "loop", *STAGES},
}


def _library_files() -> list[Path]:
    return sorted(p for p in LIB.rglob("*.py") if "__pycache__" not in p.parts)


def test_every_library_file_belongs_to_a_known_layer():
    assert {_layer(p) for p in _library_files()} <= set(ALLOWED)


@pytest.mark.parametrize("path", _library_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_respect_the_layers(path):
    layer = _layer(path)
    bad = []
    for line, mod in _imports(path):
        target = _target_layer(mod)
        if target is not None and target not in ALLOWED[layer]:
            bad.append(f"{path.relative_to(ROOT)}:{line} ({layer}) imports {mod} ({target})")
        if mod.split(".")[0] == "click":
            bad.append(f"{path.relative_to(ROOT)}:{line}: the library does not use click")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("path", _library_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_the_library_does_not_print(path):
    tree = ast.parse(path.read_text())
    calls = [n.lineno for n in ast.walk(tree)
             if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == "print"]
    assert not calls, f"{path.relative_to(ROOT)}: print() at lines {calls}; the CLI prints"


@pytest.mark.parametrize("path", _library_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_modules_and_classes_stay_readable(path):
    text = path.read_text()
    assert text.count("\n") <= MAX_MODULE_LINES, f"{path.relative_to(ROOT)}: split it"
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.ClassDef):
            n = node.end_lineno - node.lineno + 1
            assert n <= MAX_CLASS_LINES, f"{path.relative_to(ROOT)}: class {node.name} has {n} lines"


def test_cli_has_one_module_per_command():
    from uavnav.cli.main import _COMMANDS

    for name, (module, _) in _COMMANDS.items():
        assert (ROOT / "cli" / f"{module}.py").exists(), name


def test_the_layer_rules_catch_a_violation(tmp_path, monkeypatch):
    """The checker itself: a product stage importing the simulator is reported."""
    fake = tmp_path / "uavnav"
    (fake / "tactical").mkdir(parents=True)
    (fake / "sim").mkdir()
    (fake / "vision").mkdir()
    bad = fake / "tactical" / "x.py"
    bad.write_text("def f():\n    from uavnav.sim.world import World\n    from ..vision import depth\n")
    monkeypatch.setitem(globals(), "LIB", fake)
    found = [(_target_layer(m)) for _, m in _imports(bad)]
    assert found == ["sim", "vision"]
