"""The layering rule of the package (README, Architecture): a module imports only its own layer or the layers
below it, and no two modules import each other, directly or round a circle (lazy imports inside functions count:
a circle is a design fault whether or not Python tolerates it at import time).

Layers, lowest first: ``common`` (``warpdem.errors``) → ``kernels`` → ``geometry`` → ``engine`` → ``io`` →
``scenes`` → ``calibration`` → ``tools`` → ``cli``; ``warpdem/__init__`` (the public API) sits on top."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DIRS = {"warpdem": ROOT / "warpdem", "warpdem.kernels": ROOT / "kernels",
                "warpdem.scenes": ROOT / "scenes", "warpdem.calibration": ROOT / "calibration"}
LAYERS = ["common", "kernels", "geometry", "engine", "io", "scenes", "calibration", "tools", "cli", "api"]


def layer_of(module: str) -> str:
    """The layer a module of the package belongs to."""
    if module == "warpdem":
        return "api"
    parts = module.split(".")
    sub = parts[1] if len(parts) > 1 else ""
    if sub in ("errors",):
        return "common"
    if sub in ("kernels", "geometry", "engine", "io", "scenes", "calibration", "tools", "cli"):
        return sub
    raise AssertionError(f"module {module} is in no layer: put it in one of warpdem's subpackages")


def modules() -> dict[str, Path]:
    """Every module of the package by dotted name."""
    out = {}
    for pkg, base in PACKAGE_DIRS.items():
        for path in base.rglob("*.py"):
            rel = path.relative_to(base).with_suffix("")
            if pkg == "warpdem" and rel.parts[0] in ("kernels", "scenes", "calibration"):
                continue
            parts = [p for p in rel.parts if p != "__init__"]
            out[".".join([pkg, *parts])] = path
    return out


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """The package modules that ``name`` imports anywhere in its body (module level or lazily)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    is_pkg = path.name == "__init__.py"
    base = name if is_pkg else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(tree):
        targets = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                mod = ".".join(anchor + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
        for t in targets:
            while t and t not in known:
                t = t.rsplit(".", 1)[0] if "." in t else ""
            if t and t != name:
                found.add(t)
    return found


GRAPH = None


def graph() -> dict[str, set[str]]:
    global GRAPH
    if GRAPH is None:
        mods = modules()
        GRAPH = {n: imports_of(n, p, set(mods)) for n, p in mods.items()}
    return GRAPH


def test_every_module_has_a_layer():
    for name in graph():
        assert layer_of(name) in LAYERS


def test_no_module_imports_a_layer_above_it():
    bad = []
    for name, deps in graph().items():
        rank = LAYERS.index(layer_of(name))
        for d in deps:
            if d == "warpdem":  # the package root's lazy public names are not a layer dependency
                continue
            if LAYERS.index(layer_of(d)) > rank:
                bad.append(f"{name} ({layer_of(name)}) imports {d} ({layer_of(d)})")
    assert not bad, "imports against the layering rule:\n" + "\n".join(sorted(bad))


def test_no_import_circles():
    g = {n: {d for d in deps if d != "warpdem" and not n.startswith(d + ".") and not d.startswith(n + ".")}
         for n, deps in graph().items()}
    cycles = []
    state = {}

    def visit(n, stack):
        state[n] = 1
        stack.append(n)
        for d in sorted(g.get(n, ())):
            if state.get(d) == 1:
                cycles.append(" -> ".join(stack[stack.index(d):] + [d]))
            elif d not in state:
                visit(d, stack)
        stack.pop()
        state[n] = 2

    for n in sorted(g):
        if n not in state:
            visit(n, [])
    assert not cycles, "import circles:\n" + "\n".join(cycles)


def test_argparse_only_in_the_cli_layer():
    bad = [name for name, path in modules().items()
           if layer_of(name) != "cli" and "import argparse" in path.read_text(encoding="utf-8")]
    assert not bad, f"argparse outside warpdem.cli: {bad}"


@pytest.mark.parametrize("probe", ["warpdem.engine.solver", "warpdem.kernels.broadphase"])
def test_layer_of_names_engine_and_kernels(probe):
    assert layer_of(probe) in ("engine", "kernels")
