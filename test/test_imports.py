"""The package has no import cycles: every ``import`` of every module (top level or inside a
function: a deferred import is still a dependency) forms a graph with no cycle."""
import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
PKG = "uav_prognosis"


def import_graph(root: pathlib.Path = ROOT, pkg: str = PKG) -> dict[str, set[str]]:
    """module -> the package's modules it imports (``import a.b``, ``from .x import y``,
    ``from . import sub``), read from the source with ``ast``."""
    mods: dict[str, tuple[pathlib.Path, bool]] = {}
    for f in (root / pkg).rglob("*.py"):
        parts = list(f.relative_to(root).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        mods[".".join(parts)] = (f, is_pkg)
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for m, (f, is_pkg) in mods.items():
        here = m.split(".") if is_pkg else m.split(".")[:-1]
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if isinstance(node, ast.Import):
                graph[m] |= {a.name for a in node.names if a.name in mods}
            elif isinstance(node, ast.ImportFrom):
                base = here[:len(here) - (node.level - 1)] if node.level else []
                target = ".".join(base + ([node.module] if node.module else [])) if node.level else node.module
                if target in mods:
                    graph[m].add(target)
                graph[m] |= {f"{target}.{a.name}" for a in node.names if f"{target}.{a.name}" in mods}
        graph[m].discard(m)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_scanner_finds_cycles(tmp_path):
    pkg = tmp_path / "p"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .sub import b\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    from ..c import g\n")  # deferred: still an edge
    (pkg / "c.py").write_text("from . import a\n")
    (pkg / "d.py").write_text("import p.a\n")
    g = import_graph(tmp_path, "p")
    assert g["p.a"] == {"p.sub", "p.sub.b"} and g["p.sub.b"] == {"p.c"} and g["p.d"] == {"p.a"}
    assert cycles(g) == [["p.a", "p.c", "p.sub.b"]]


def test_the_package_has_no_import_cycle():
    g = import_graph()
    assert len(g) > 30 and "uav_prognosis.core.params" in g["uav_prognosis.core.battery"]
    found = cycles(g)
    assert not found, "import cycles: " + "; ".join(" <-> ".join(c) for c in found)
