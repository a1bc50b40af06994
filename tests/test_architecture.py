"""The house rules of docs/architecture.md, checked on the source (ast only, nothing imported).

- USD (``pxr``) is imported only in ``usdibl/usd/`` (the one USD boundary), by the consumer
  (``usdibl_hydra``) and by the synthetic-capture generator (``usdibl_samples``);
- ``usdibl_hydra`` never imports ``usdibl`` (it proves what any renderer sees);
- nothing outside ``usdibl/cli`` imports the CLI, and nothing but the CLI imports the benchmark;
- no private name (``_x``) is imported from another room;
- no import cycles (module level, lazy imports inside functions included);
- the algorithms know nothing of USD: only ``usdibl/usd`` itself, the runners that compose
  stages and writers, and the rooms above them (cli, bench, demo, evaluation) import it;
- no function is longer than 80 lines unless its docstring says why ("longer than 80 lines").
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "usdibl"
MAX_FUNCTION_LINES = 80


def _modules(base: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every .py below ``base`` (its parent is the import root)."""
    out = {}
    for p in sorted(base.rglob("*.py")):
        rel = p.relative_to(base.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(name: str, path: Path) -> list[tuple[str, list[str]]]:
    """(absolute module imported, names taken from it) for every import in the file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    is_pkg = path.name == "__init__.py"
    here = name.split(".") if is_pkg else name.split(".")[:-1]
    # imports under `if TYPE_CHECKING:` are for annotations only: they run never, so they are no cycle
    typing_only = {id(n) for block in ast.walk(tree) if isinstance(block, ast.If)
                   and "TYPE_CHECKING" in ast.unparse(block.test) for n in ast.walk(block)}
    out = []
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            out.extend((a.name, []) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((mod, [a.name for a in node.names]))
    return out


def _room(module: str) -> str:
    """The room of a usdibl module: its first component below usdibl (usdibl.spatial.geom.fit -> spatial)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


MODULES = _modules(PKG)


def test_pxr_only_in_the_usd_room():
    offenders = [f"{m} imports {mod}" for m, p in MODULES.items() for mod, _ in _imports(m, p)
                 if mod.split(".")[0] == "pxr" and _room(m) != "usd" and m != "usdibl"]
    # usdibl/__init__ registers the schema plugin (Plug), before any stage is opened
    assert offenders == []


def test_hydra_never_imports_usdibl():
    hydra = _modules(ROOT / "hydra" / "usdibl_hydra")
    offenders = [f"{m} imports {mod}" for m, p in hydra.items() for mod, _ in _imports(m, p)
                 if mod.split(".")[0] == "usdibl"]
    assert offenders == []


@pytest.mark.parametrize("room, allowed", [("cli", {"cli"}), ("bench", {"bench", "cli"})])
def test_nothing_imports_the_cli_or_the_bench(room, allowed):
    offenders = [f"{m} imports {mod}" for m, p in MODULES.items() for mod, _ in _imports(m, p)
                 if mod.startswith(f"usdibl.{room}") and _room(m) not in allowed]
    assert offenders == []


def test_no_private_names_across_rooms():
    offenders = []
    for m, p in MODULES.items():
        for mod, names in _imports(m, p):
            if not mod.startswith("usdibl.") or _room(mod) == _room(m):
                continue
            offenders += [f"{m} takes {mod}.{n}" for n in names if n.startswith("_") and not n.startswith("__")]
            if any(part.startswith("_") and part != "_native" for part in mod.split(".")[1:]):
                offenders.append(f"{m} imports private module {mod}")
    assert offenders == []


def _module_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for m, p in MODULES.items():
        for mod, names in _imports(m, p):
            submodules = {f"{mod}.{n}" for n in names if f"{mod}.{n}" in MODULES}
            # `from pkg import submodule` needs the submodule, not what pkg/__init__ defines
            if mod in MODULES and mod != m and len(submodules) < len(names or [None]):
                graph[m].add(mod)
            graph[m].update(sm for sm in submodules if sm != m)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_no_import_cycles():
    """Module level, lazy imports inside functions included: a cycle there is one in the design."""
    assert _cycles(_module_graph()) == []


def test_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


#: modules that compose algorithms and writers (runners), and the rooms above them
COMPOSERS = ("usdibl.spatial.focal_stage", "usdibl.spatial.spatial_stage", "usdibl.temporal.run",
             "usdibl.temporal.clip_run", "usdibl.temporal.outputs")
ABOVE_USD = {"usd", "cli", "bench", "demo", "evaluation", "distributed"}


def test_algorithms_know_nothing_of_usd():
    offenders = [f"{m} imports {mod}" for m, p in MODULES.items() for mod, _ in _imports(m, p)
                 if mod.startswith("usdibl.usd") and _room(m) not in ABOVE_USD and m not in COMPOSERS]
    assert offenders == []


def test_functions_stay_short_or_say_why():
    long = []
    for base in (PKG, ROOT / "hydra" / "usdibl_hydra", ROOT / "samples" / "usdibl_samples"):
        for m, p in _modules(base).items():
            for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    n = node.end_lineno - node.lineno + 1
                    doc = ast.get_docstring(node) or ""
                    if n > MAX_FUNCTION_LINES and "longer than 80 lines" not in doc:
                        long.append(f"{m}.{node.name} ({n} lines)")
    assert long == []
