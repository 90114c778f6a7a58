"""The kernel convention, checked on the source the way mujoco_warp's kernel analyser checks its own (our own
analyser, from the ``ast`` of every module in ``kernels/``):

- a kernel takes at most 12 parameters (what travels together is a typed ``@wp.struct``);
- its parameters sit under comment headings of one set: ``# Model:``, ``# State in:``, ``# State out:``,
  ``# State in/out:``, ``# Contacts in/out:`` (a heading may carry a note in parentheses before its colon,
  ``# State out (the bodies' reaction):``);
- an array parameter the kernel writes — assigned to, added to atomically, directly or through the
  ``@wp.func`` it is passed to, followed through every level of calls and through plain aliases (``a = p``,
  ``a = p.field``) — ends in ``_out`` and sits under an out or in/out heading; an array ending in ``_out`` is
  written; an array under ``# State in:`` ends in ``_in``; nothing under ``# Model:`` or ``# State in:`` is
  written (Model arrays, structs and scalars may stay unsuffixed; a struct the kernel writes into sits under an
  out or in/out heading);
- a call that receives an array or struct parameter is either a Warp builtin (``wp.*``: only ``wp.atomic_*``
  and ``wp.tile_store`` write) or a ``@wp.func`` of ``kernels/`` the analyser can follow, so nothing escapes it;
- every kernel is launched by a host function ``launch_…`` beside it in its module, which takes the kernel's
  arguments by keyword;
- no ``@wp.kernel`` or ``@wp.func`` outside ``kernels/`` (warpdem/, scenes/, calibration/);
- no function over 80 lines in ``kernels/`` and ``warpdem/engine/``.

The analyser is tested on crafted bad kernels (source strings) as well, so a check that stops working fails.
"""

from __future__ import annotations

import ast
import functools
import io
import re
import tokenize
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
KERNELS = ROOT / "kernels"
MAX_PARAMETERS = 12
MAX_FUNCTION_LINES = 80
HEADING = re.compile(r"# (?P<kind>Model|State in|State out|State in/out|Contacts in/out)(?: \(.*\))?:$")
WRITING_HEADINGS = ("State out", "State in/out", "Contacts in/out")
ARRAY_TYPES = ("array", "array1d", "array2d", "array3d", "array4d", "indexedarray", "fabricarray")
WRITING_BUILTINS = re.compile(r"atomic_\w+|tile_store|tile_atomic_\w+")


# -- the analyser ----------------------------------------------------------------------------------------------
@dataclass
class Module:
    """One parsed module: its ``@wp.func`` and ``@wp.kernel`` definitions, struct names, the names it imports
    from other kernel modules and its comment lines (number → text)."""

    name: str
    tree: ast.Module
    funcs: dict[str, list[ast.FunctionDef]] = field(default_factory=dict)
    kernels: list[ast.FunctionDef] = field(default_factory=list)
    structs: set[str] = field(default_factory=set)
    imports: dict[str, tuple[str, str]] = field(default_factory=dict)
    own_line_comments: dict[int, str] = field(default_factory=dict)


def _decorated(node, name: str) -> bool:
    """``@wp.<name>`` or ``@wp.<name>(...)``."""
    for d in node.decorator_list:
        d = d.func if isinstance(d, ast.Call) else d
        if isinstance(d, ast.Attribute) and d.attr == name and isinstance(d.value, ast.Name) and d.value.id == "wp":
            return True
    return False


def parse_module(name: str, source: str) -> Module:
    tree = ast.parse(source)
    module = Module(name, tree)
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and _decorated(node, "func"):
            module.funcs.setdefault(node.name, []).append(node)  # Warp overloads share a name
        elif isinstance(node, ast.FunctionDef) and _decorated(node, "kernel"):
            module.kernels.append(node)
        elif isinstance(node, ast.ClassDef) and _decorated(node, "struct"):
            module.structs.add(node.name)
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("warpdem.kernels."):
            for alias in node.names:
                module.imports[alias.asname or alias.name] = (node.module.rsplit(".", 1)[1], alias.name)
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT and not tok.line[: tok.start[1]].strip():
            module.own_line_comments[tok.start[0]] = tok.string.strip()
    return module


def _root(node) -> str | None:
    """The name an expression like ``p``, ``p[i]``, ``p.field[i][j]`` starts from (None for anything else)."""
    while isinstance(node, (ast.Subscript, ast.Attribute)):
        node = node.value
    return node.id if isinstance(node, ast.Name) else None


def _is_reference(node) -> bool:
    """``p`` or ``p.field.other`` (an alias of a parameter or of one of its fields; a subscript reads a value)."""
    while isinstance(node, ast.Attribute):
        node = node.value
    return isinstance(node, ast.Name)


class Catalogue:
    """The parsed kernel modules, and what each ``@wp.func`` writes of its parameters (followed through calls)."""

    def __init__(self, sources: dict[str, str]):
        self.modules = {name: parse_module(name, src) for name, src in sources.items()}
        self.structs = set().union(*(m.structs for m in self.modules.values())) if self.modules else set()
        self._writes: dict[int, set[str]] = {}
        self.unfollowed: list[str] = []

    def resolve(self, module: Module, call: ast.Call) -> list[ast.FunctionDef] | None:
        """The ``@wp.func`` definitions a call names (its own module's or one it imports), else None."""
        if not isinstance(call.func, ast.Name):
            return None
        name = call.func.id
        if name in module.funcs:
            return module.funcs[name]
        if name in module.imports:
            other, original = module.imports[name]
            if other in self.modules:
                return self.modules[other].funcs.get(original)
        return None

    def func_module(self, fn: ast.FunctionDef) -> Module:
        return next(m for m in self.modules.values() if any(fn in defs for defs in m.funcs.values()))

    def written(self, module: Module, fn: ast.FunctionDef) -> set[str]:
        """The parameters of ``fn`` it writes (an element or a field's element), directly or through the funcs
        it passes them to."""
        key = id(fn)
        if key in self._writes:
            return self._writes[key]
        self._writes[key] = set()  # a cycle (Warp has no recursion) adds nothing
        params = [a.arg for a in fn.args.args]
        alias = {p: p for p in params}
        for node in ast.walk(fn):  # plain aliases: a = p, a = p.field
            if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
                if _is_reference(node.value) and _root(node.value) in alias:
                    alias[node.targets[0].id] = alias[_root(node.value)]
        out: set[str] = set()
        for node in ast.walk(fn):
            targets = []
            if isinstance(node, ast.Assign):
                targets = node.targets
            elif isinstance(node, (ast.AugAssign, ast.AnnAssign)):
                targets = [node.target]
            for t in targets:
                for part in (t.elts if isinstance(t, ast.Tuple) else [t]):
                    if isinstance(part, (ast.Subscript, ast.Attribute)) and _root(part) in alias:
                        out.add(alias[_root(part)])
            if isinstance(node, ast.Call):
                out |= self._call_writes(module, fn, node, alias)
        self._writes[key] = out
        return out

    def _call_writes(self, module: Module, fn: ast.FunctionDef, call: ast.Call, alias: dict) -> set[str]:
        args = [(k, a) for k, a in enumerate(call.args)] + [(kw.arg, kw.value) for kw in call.keywords]
        passed = [(k, alias[_root(a)]) for k, a in args if _is_reference(a) and _root(a) in alias]
        if not passed:
            return set()
        f = call.func
        if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and f.value.id == "wp":
            return {p for k, p in passed if k == 0} if WRITING_BUILTINS.fullmatch(f.attr) else set()
        if isinstance(f, ast.Name) and f.id in ("len", "range", "int", "float", "bool", "min", "max", "abs"):
            return set()
        if isinstance(f, ast.Name) and f.id in self.structs:  # a struct constructor reads nothing it is given
            return set()
        defs = self.resolve(module, call)
        if defs is None:
            self.unfollowed.append(f"{module.name}:{fn.name} calls {ast.unparse(f)} with a parameter; the analyser "
                                   f"cannot follow it")
            return set()
        out = set()
        for d in defs:
            names = [a.arg for a in d.args.args]
            inner = self.written(self.func_module(d), d)
            for k, p in passed:
                target = names[k] if isinstance(k, int) and k < len(names) else k
                if target in inner:
                    out.add(p)
        return out

    # -- the kernels ------------------------------------------------------------------------------------------
    def kind(self, annotation) -> str:
        """'array', 'struct' or 'scalar' by a parameter's annotation."""
        node = annotation.func if isinstance(annotation, ast.Call) else annotation
        if isinstance(node, ast.Attribute) and node.attr in ARRAY_TYPES:
            return "array"
        name = node.attr if isinstance(node, ast.Attribute) else getattr(node, "id", None)
        return "struct" if name in self.structs else "scalar"

    def kernel_problems(self, module_name: str | None = None) -> list[str]:
        """What breaks the convention in every kernel (of one module: ``module_name``), and the calls the
        analyser could not follow."""
        problems = []
        for module in self.modules.values():
            if module_name in (None, module.name):
                for kernel in module.kernels:
                    problems += self._kernel_problems(module, kernel)
        return problems + [u for u in self.unfollowed if module_name in (None, u.split(":")[0])]

    def _kernel_problems(self, module: Module, kernel: ast.FunctionDef) -> list[str]:
        where = f"{module.name}:{kernel.name}"
        params = kernel.args.args
        problems = []
        if len(params) > MAX_PARAMETERS:
            problems.append(f"{where} takes {len(params)} parameters (at most {MAX_PARAMETERS}: group what travels "
                            f"together in a @wp.struct)")
        end = params[-1].end_lineno if params else kernel.lineno
        headings = {}
        for line in range(kernel.lineno, end + 1):
            text = module.own_line_comments.get(line)
            if text is None:
                continue
            match = HEADING.match(text)
            if match is None:
                problems.append(f"{where}: heading {text!r} is not one of # Model:, # State in:, # State out:, "
                                f"# State in/out:, # Contacts in/out: (a note may follow in parentheses)")
            headings[line] = match["kind"] if match else None  # a heading outside the set: reported above
        written = self.written(module, kernel)
        for p in params:
            above = [line for line in headings if line < p.lineno]
            heading = headings[max(above)] if above else None
            kind = self.kind(p.annotation)
            name = p.arg
            if not above:
                problems.append(f"{where}: parameter {name} sits under no heading")
                continue
            writes_allowed = heading in WRITING_HEADINGS
            if name in written and heading is not None and not writes_allowed:
                problems.append(f"{where}: {name} is written but sits under # {heading}:")
            if kind == "array":
                if name in written and not name.endswith("_out"):
                    problems.append(f"{where}: {name} is written: its name ends in _out")
                if name.endswith("_out") and name not in written:
                    problems.append(f"{where}: {name} ends in _out but the kernel never writes it")
                if writes_allowed and not name.endswith("_out"):
                    problems.append(f"{where}: {name} sits under # {heading}: its name ends in _out")
                if heading == "State in" and not name.endswith("_in"):
                    problems.append(f"{where}: {name} is read-only state: its name ends in _in")
            if name.endswith("_in") and name in written:
                problems.append(f"{where}: {name} ends in _in but the kernel writes it")
        return problems


def launch_problems(module: Module) -> list[str]:
    """Each kernel of ``module`` is named in a module-level host function ``launch_…`` of the same module (its
    launch, beside it), and every such function takes the kernel's arguments by keyword (``*``)."""
    launchers = [n for n in module.tree.body if isinstance(n, ast.FunctionDef) and n.name.startswith("launch_")
                 and not n.decorator_list]
    problems = [f"{module.name}:{fn.name} takes no keyword-only arguments (def {fn.name}(solver, key, *, …) or "
                f"(device, *, …))" for fn in launchers if not fn.args.kwonlyargs]
    named = [{n.id for n in ast.walk(fn) if isinstance(n, ast.Name)} for fn in launchers]
    for kernel in module.kernels:
        if not any(kernel.name in names for names in named):
            problems.append(f"{module.name}:{kernel.name} has no launch beside it (a host function "
                            f"launch_{kernel.name}(solver, key, *, …) or (device, *, …) in its module)")
    return problems


def kernel_sources() -> dict[str, str]:
    return {p.stem: p.read_text() for p in sorted(KERNELS.glob("*.py"))}


@functools.lru_cache(maxsize=1)
def repository_catalogue() -> Catalogue:
    return Catalogue(kernel_sources())


def warp_definitions_outside(path: str, source: str) -> list[str]:
    """``@wp.kernel`` / ``@wp.func`` definitions (and ``wp.kernel(...)`` calls) in a module outside kernels/."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.FunctionDef) and (_decorated(node, "kernel") or _decorated(node, "func")):
            found.append(f"{path}:{node.lineno} {node.name} (a Warp kernel or func: it belongs in kernels/)")
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in ("kernel", "func")
              and isinstance(node.func.value, ast.Name) and node.func.value.id == "wp" and node.args):
            found.append(f"{path}:{node.lineno} wp.{node.func.attr}(...) (it belongs in kernels/)")
    return found


def long_functions(path: str, source: str, limit: int = MAX_FUNCTION_LINES) -> list[str]:
    return [f"{path}:{node.lineno} {node.name} is {node.end_lineno - node.lineno + 1} lines (at most {limit})"
            for node in ast.walk(ast.parse(source))
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno + 1 > limit]


# -- the repository follows it ----------------------------------------------------------------------------------
# The slots branch (issue 27 for the particle-contact kernels) applies the convention to these modules: remove them
# once that branch is merged (strict: the test fails as soon as a module passes).
AWAITING_SLOTS_BRANCH: set[str] = set()
# The solver's own stages are launched from warpdem/engine/solver.py, not beside their kernels: a module leaves this
# set when its launches move into it as launch_… functions (strict, as above).
LAUNCHED_FROM_THE_SOLVER: set[str] = set()


def _per_module(pending: set[str], reason: str) -> list:
    return [pytest.param(p.stem, marks=pytest.mark.xfail(strict=True, reason=reason)) if p.stem in pending else p.stem
            for p in sorted(KERNELS.glob("*.py"))]


def test_the_analyser_sees_every_kernel():
    catalogue = repository_catalogue()
    kernels = sum(len(m.kernels) for m in catalogue.modules.values())
    assert kernels >= 30, f"the analyser found only {kernels} kernels in kernels/"


@pytest.mark.parametrize("module", _per_module(AWAITING_SLOTS_BRANCH, "the slots branch converts it"))
def test_every_kernel_follows_the_convention(module):
    problems = repository_catalogue().kernel_problems(module)
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("module", _per_module(LAUNCHED_FROM_THE_SOLVER, "launched from the solver"))
def test_every_kernel_is_launched_beside_it_by_name(module):
    problems = launch_problems(repository_catalogue().modules[module])
    assert not problems, "\n".join(problems)


def test_every_warp_kernel_lives_in_kernels():
    found = []
    for folder in ("warpdem", "scenes", "calibration"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            found += warp_definitions_outside(str(path.relative_to(ROOT)), path.read_text())
    assert not found, "\n".join(found)


def test_no_function_over_80_lines_anywhere_in_the_package():
    found = []
    for folder in ("kernels", "warpdem", "scenes", "calibration"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            found += long_functions(str(path.relative_to(ROOT)), path.read_text())
    assert not found, "\n".join(found)


# -- the analyser catches what it is for (crafted kernels) -------------------------------------------------------
GOOD = '''
import warp as wp
from warpdem.kernels.other import Pair, bump

@wp.func
def add_twice(target: wp.array(dtype=float), i: int, value: float):
    target[i] = target[i] + value
    bump(target, i)

@wp.kernel
def good(
    # Model:
    scale: float,
    pair: Pair,
    particle_radius: wp.array(dtype=float),
    # State in:
    particle_q_in: wp.array(dtype=wp.vec3),
    # State in/out (the pair's sums):
    sums: Pair,
    # State out (per particle):
    particle_force_out: wp.array(dtype=wp.vec3),
    total_out: wp.array(dtype=float),
    deep_out: wp.array(dtype=float),
):
    i = wp.tid()
    particle_force_out[i] = particle_q_in[i] * (scale * particle_radius[i])
    wp.atomic_add(total_out, 0, pair.weight[i])
    alias = sums.weight
    alias[i] = 1.0
    add_twice(deep_out, i, 1.0)
'''
OTHER = '''
import warp as wp

@wp.struct
class Pair:
    weight: wp.array(dtype=float)

@wp.func
def bump(values: wp.array(dtype=float), i: int):
    wp.atomic_add(values, i, 1.0)
'''


def problems_of(kernel_source: str) -> list[str]:
    return Catalogue({"crafted": kernel_source, "other": OTHER}).kernel_problems()


def test_a_kernel_that_follows_the_convention_passes():
    assert problems_of(GOOD) == []


@pytest.mark.parametrize("edit, expected", [
    # a written array without the suffix
    (("particle_force_out", "particle_force"), "particle_force is written: its name ends in _out"),
    # written through a @wp.func two levels down (add_twice → bump), renamed so the suffix is missing
    (("deep_out", "deep"), "deep is written: its name ends in _out"),
    # a read-only state array without _in
    (("particle_q_in", "particle_q"), "particle_q is read-only state: its name ends in _in"),
    # a heading outside the set
    (("# State in/out (the pair's sums):", "# Data out:"), "heading '# Data out:' is not one of"),
    # a struct written under a read-only heading (its own heading removed: it falls under # State in:)
    (("# State in/out (the pair's sums):\n    sums: Pair,", "sums: Pair,"), "sums is written but sits under # State in:"),
    # an array named _out that the kernel never writes
    (("    add_twice(deep_out, i, 1.0)\n", ""), "deep_out ends in _out but the kernel never writes it"),
])
def test_the_analyser_catches_a_bad_kernel(edit, expected):
    old, new = edit
    assert old in GOOD
    problems = problems_of(GOOD.replace(old, new))
    assert any(expected in p for p in problems), problems


def test_the_analyser_counts_parameters_and_follows_every_call():
    many = GOOD.replace("    # State in:\n", "    # State in:\n" + "".join(
        f"    extra{k}_in: wp.array(dtype=float),\n" for k in range(6)))
    assert any("takes 14 parameters" in p for p in problems_of(many))
    opaque = GOOD.replace("add_twice(deep_out, i, 1.0)", "mystery(deep_out, i)")
    problems = problems_of(opaque)
    assert any("calls mystery with a parameter; the analyser cannot follow it" in p for p in problems), problems
    assert any("deep_out ends in _out but the kernel never writes it" in p for p in problems)


def test_a_kernel_without_its_launch_is_found():
    launch = ("\ndef launch_good(solver, key, *, scale, pair, particle_radius):\n"
              "    solver.launch(key, good, 1, inputs=[scale, pair, particle_radius])\n")
    assert launch_problems(parse_module("crafted", GOOD + launch)) == []
    assert launch_problems(parse_module("crafted", GOOD)) == [
        "crafted:good has no launch beside it (a host function launch_good(solver, key, *, …) or (device, *, …) in "
        "its module)"]
    positional = launch.replace("key, *, scale", "key, scale")
    assert launch_problems(parse_module("crafted", GOOD + positional)) == [
        "crafted:launch_good takes no keyword-only arguments (def launch_good(solver, key, *, …) or (device, *, …))"]


def test_a_kernel_outside_kernels_is_found():
    source = "import warp as wp\n\n@wp.kernel\ndef stray(a: wp.array(dtype=float)):\n    a[wp.tid()] = 0.0\n"
    assert warp_definitions_outside("warpdem/engine/x.py", source) == [
        "warpdem/engine/x.py:4 stray (a Warp kernel or func: it belongs in kernels/)"]
    assert warp_definitions_outside("warpdem/engine/x.py", "import warp as wp\nk = wp.kernel(f)\n")
    assert long_functions("x.py", "def f():\n" + "    pass\n" * 80) == ["x.py:1 f is 81 lines (at most 80)"]
