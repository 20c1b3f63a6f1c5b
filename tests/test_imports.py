"""The package's import structure: the graph of lbcs_jax's own imports is acyclic, and no module of
lbcs_jax takes another's private names or reads a private attribute it does not define itself.

Why: a cycle is what forced imports into function bodies (simulate ↔ plotting ↔ sweep ↔ lanes); a
private name taken across modules is a contract nobody documented. What two modules share is a public,
documented function of the lower one. The checks read the source with ``ast``: every ``import``
statement counts, at module level and inside functions (a lazy import is still an edge).
"""

import ast
from pathlib import Path

import pytest

PACKAGE = "lbcs_jax"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE
NAMEDTUPLE_API = {"_replace", "_asdict", "_fields", "_make", "_field_defaults"}


def module_name(path: Path, root: Path = ROOT, package: str = PACKAGE) -> str:
    """The dotted name of a source file of ``package`` (``__init__.py``: the package's own name)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join([package, *parts])


def sources(root: Path = ROOT, package: str = PACKAGE) -> dict:
    """``{module name: source text}`` of every ``.py`` file under ``root``."""
    return {module_name(p, root, package): p.read_text() for p in sorted(root.rglob("*.py"))}


def _base(module: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The absolute module a ``from … import`` names (relative imports resolved against ``module``)."""
    if not node.level:
        return node.module or ""
    parts = module.split(".")
    keep = len(parts) - node.level + (1 if is_package else 0)
    return ".".join(parts[:keep] + ([node.module] if node.module else []))


def imports(module: str, source: str, modules, *, package: str = PACKAGE):
    """``(target module, imported name or None, line)`` of every import of ``package`` in ``source``."""
    is_package = f"{module}.__init__" in modules or any(m.startswith(module + ".") for m in modules)
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(a.name, None, node.lineno) for a in node.names if a.name.split(".")[0] == package]
        elif isinstance(node, ast.ImportFrom):
            base = _base(module, is_package, node)
            if base.split(".")[0] != package:
                continue
            for a in node.names:
                sub = f"{base}.{a.name}"
                out.append((sub, None, node.lineno) if sub in modules else (base, a.name, node.lineno))
    return out


def import_graph(srcs: dict, *, package: str = PACKAGE) -> dict:
    """``{module: set of modules of the package it imports}``, module-level and function-level alike."""
    mods = set(srcs)
    graph = {m: set() for m in mods}
    for m, src in srcs.items():
        for target, _, _ in imports(m, src, mods, package=package):
            if target in mods and target != m:
                graph[m].add(target)
    return graph


def find_cycle(graph: dict) -> list | None:
    """One cycle of ``graph`` as a list of modules (first repeated at the end), or None."""
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == "open":
                return stack[stack.index(n) :] + [n]
            if n not in state:
                found = visit(n)
                if found:
                    return found
        state[m] = "done"
        stack.pop()
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def private_reaches(srcs: dict, *, package: str = PACKAGE) -> list:
    """Every ``from .x import _name`` of another module of the package, and every read of ``obj._name``
    whose private attribute the reading module does not assign itself (``self``/``cls`` and the
    namedtuple API excepted): ``["module:line what", ...]``."""
    mods = set(srcs)
    found = []
    for m, src in srcs.items():
        for target, name, line in imports(m, src, mods, package=package):
            if name and name.startswith("_") and not name.startswith("__") and target != m:
                found.append(f"{m}:{line} imports {target}.{name}")
        tree = ast.parse(src)
        own = {
            t.attr
            for node in ast.walk(tree)
            if isinstance(node, ast.Assign | ast.AugAssign | ast.AnnAssign)
            for t in (node.targets if isinstance(node, ast.Assign) else [node.target])
            if isinstance(t, ast.Attribute)
        }
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")):
                continue
            if node.attr in NAMEDTUPLE_API or node.attr in own:
                continue
            if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                continue
            found.append(f"{m}:{node.lineno} reads {ast.unparse(node)}")
    return found


def test_the_import_graph_of_lbcs_jax_is_acyclic():
    graph = import_graph(sources())
    assert len(graph) > 20 and "lbcs_jax.plotting" in graph["lbcs_jax.trajectory"]  # the lazy import counts
    assert find_cycle(graph) is None, f"import cycle: {' -> '.join(find_cycle(graph))}"


def test_no_module_of_lbcs_jax_reaches_a_private_name():
    assert private_reaches(sources()) == []


def test_plotting_imports_the_sweep_modules_never_the_reverse():
    graph = import_graph(sources())
    reach = {"lbcs_jax.plotting"}
    while True:  # everything plotting imports, directly or not
        more = set().union(*(graph[m] for m in reach)) - reach
        if not more:
            break
        reach |= more
    assert not reach & {"lbcs_jax.simulate", "lbcs_jax.sweep", "lbcs_jax.rows"}, sorted(reach)


SYNTHETIC = {
    "pkg": "",
    "pkg.a": "from .b import f\n",
    "pkg.b": "def g():\n    from . import c\n",  # a function-level import: still an edge
    "pkg.c": "import pkg.a\n",
    "pkg.d": "from pkg.a import _hidden\nfrom .b import public\n",
    "pkg.e": "import diffrax\n\ndef code(r):\n    return r._value + r._replace(x=1).x\n",
    "pkg.f": "class K:\n    def m(self):\n        self._own = 1\n        return self._own, K()._own\n",
}


def test_the_checks_catch_a_made_up_cycle_and_private_reaches():
    """Planted: a cycle through a function-level import, a private import and a private attribute."""
    graph = import_graph(SYNTHETIC, package="pkg")
    assert graph["pkg.b"] == {"pkg.c"} and graph["pkg.d"] == {"pkg.a", "pkg.b"}
    assert find_cycle(graph) == ["pkg.a", "pkg.b", "pkg.c", "pkg.a"]
    assert find_cycle({**graph, "pkg.c": set()}) is None
    assert private_reaches(SYNTHETIC, package="pkg") == ["pkg.d:1 imports pkg.a._hidden", "pkg.e:4 reads r._value"]


@pytest.mark.parametrize(
    ("module", "line", "want"),
    [
        ("pkg.sub.x", "from ..y import z", ("pkg.y", "z")),
        ("pkg.sub", "from .y import z", ("pkg.sub.y", "z")),
        ("pkg.x", "from . import y", ("pkg.y", None)),
    ],
)
def test_relative_imports_resolve(module, line, want):
    mods = {"pkg", "pkg.x", "pkg.y", "pkg.sub", "pkg.sub.x", "pkg.sub.y"}
    (got,) = imports(module, line, mods, package="pkg")
    assert got[:2] == want
