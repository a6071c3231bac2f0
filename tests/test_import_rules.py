"""The layering rules of docs/ARCHITECTURE.md, checked on the source (AST), so that a violation fails here first.

The module graph is built from every import statement of every module, at the top and inside functions: no
cycle, no import up the layers, ``rt_pipeline`` never imports ``hw_emulators`` (the real lab has no emulator),
the emulators use only rt_pipeline's errors, wire and rt, pure packages do no I/O, and an import inside a
function says why it is there (a comment on its line or the line above).
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rt_pipeline", "hw_emulators")
#: the layers, lowest first; a module belongs to the longest prefix that names it and may import only from
#: its own layer or those before it
LAYERS: tuple[tuple[str, ...], ...] = (
    ("rt_pipeline.errors",),
    ("rt_pipeline.wire",),
    ("rt_pipeline.core.model", "rt_pipeline.core.metrics", "rt_pipeline.core.vision"),
    ("rt_pipeline.core.design",),
    ("rt_pipeline.core.observers",),
    ("rt_pipeline.core",),
    ("rt_pipeline.rt",),
    ("rt_pipeline.io",),
    ("rt_pipeline.experiment",),
    ("rt_pipeline.nodes",),
    ("rt_pipeline.faults",),
    ("rt_pipeline.launch",),
    ("rt_pipeline.study",),
    ("rt_pipeline.cli", "rt_pipeline.__main__", "rt_pipeline"),
    ("hw_emulators.models",),
    ("hw_emulators.control",),
    ("hw_emulators.scene",),
    ("hw_emulators.lab",),
    ("hw_emulators.devices", "hw_emulators"),
)
EMULATORS_MAY_USE = ("rt_pipeline.errors", "rt_pipeline.wire", "rt_pipeline.rt")
PURE_PACKAGES = ("rt_pipeline.core", "rt_pipeline.wire", "hw_emulators.models", "hw_emulators.control",
                 "hw_emulators.scene")
# I/O, concurrency, clocks and plotting: none of it belongs in a pure module.
FORBIDDEN_IN_PURE = {"zenoh", "serial", "threading", "multiprocessing", "subprocess", "socket", "asyncio",
                     "selectors", "signal", "matplotlib", "rich", "mcap", "tomllib", "queue", "sched"}
# Pure modules may time themselves (ruckig-style counters) but may not read or wait on a clock.
ALLOWED_TIME_NAMES = {"perf_counter", "perf_counter_ns", "process_time", "process_time_ns"}


# -- the graph ----------------------------------------------------------------------------------------------
def module_files(root: Path = ROOT, packages: Iterable[str] = PACKAGES) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the packages (a package is its __init__)."""
    out = {}
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def imports_of(path: Path, module: str = "", known: Iterable[str] = ()) -> list[tuple[str, int, bool]]:
    """(imported module, line, inside a function) for every import statement of the file. ``from a import b``
    names the module a.b when that is one of ``known``, else a; relative imports are resolved from ``module``."""
    known = set(known)
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inside = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
            if isinstance(child, ast.Import):
                found.extend((alias.name, child.lineno, inside) for alias in child.names)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    package = module.split(".")[: len(module.split(".")) - child.level + (path.stem == "__init__")]
                    base = ".".join([*package, *([base] if base else [])])
                for alias in child.names:
                    target = f"{base}.{alias.name}"
                    found.append((target if target in known else base, child.lineno, inside))
            visit(child, inside)

    visit(tree, False)
    return found


def import_graph(files: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the project's modules it imports (anywhere in the file)."""
    graph: dict[str, set[str]] = {m: set() for m in files}
    for module, path in files.items():
        for target, _, _ in imports_of(path, module, files):
            while target and target not in files:  # a name inside a module: the module
                target = target.rpartition(".")[0]
            if target and target != module:
                graph[module].add(target)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def strongconnect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)
    return out


def layer(module: str) -> int:
    best, rank = -1, -1
    for k, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best:
                best, rank = len(prefix), k
    return rank


FILES = module_files()
GRAPH = import_graph(FILES)


def _ids(modules: Iterable[str]) -> list[str]:
    return sorted(modules)


# -- the rules ------------------------------------------------------------------------------------------------
def test_the_rules_see_the_packages() -> None:
    assert "rt_pipeline.core.design.lmi" in FILES and "hw_emulators.devices.camera" in FILES
    assert "rt_pipeline.core.design.lmi" in GRAPH["rt_pipeline.core.design.polytopic"]
    assert all(layer(m) >= 0 for m in FILES), [m for m in FILES if layer(m) < 0]


def test_no_import_cycles() -> None:
    found = cycles(GRAPH)
    assert not found, "import cycles: " + "; ".join(" <-> ".join(c) for c in found)


@pytest.mark.parametrize("module", _ids(FILES))
def test_imports_go_down_the_layers(module: str) -> None:
    up = sorted(t for t in GRAPH[module] if layer(t) > layer(module))
    assert not up, f"{module} (layer {layer(module)}) imports from higher layers: {up}"


@pytest.mark.parametrize("module", _ids(m for m in FILES if m.startswith("rt_pipeline")))
def test_rt_pipeline_never_imports_hw_emulators(module: str) -> None:
    bad = [t for t, line, _ in imports_of(FILES[module], module, FILES) if t.split(".")[0] == "hw_emulators"]
    assert not bad, f"{module} imports the emulators (the real lab has none): {bad}"


@pytest.mark.parametrize("module", _ids(m for m in FILES if m.startswith("hw_emulators")))
def test_hw_emulators_import_only_errors_wire_and_rt(module: str) -> None:
    bad = [t for t in GRAPH[module] if t.startswith("rt_pipeline") and not t.startswith(EMULATORS_MAY_USE)]
    assert not bad, f"{module} may import only {', '.join(EMULATORS_MAY_USE)} of rt_pipeline: {bad}"


@pytest.mark.parametrize("module", _ids(m for m in FILES if m.startswith(PURE_PACKAGES)))
def test_pure_modules_do_no_io(module: str) -> None:
    path = FILES[module]
    bad = [(m, line) for m, line, _ in imports_of(path) if m.split(".")[0] in FORBIDDEN_IN_PURE]
    assert not bad, f"{module} is pure but imports {bad}"
    tree = ast.parse(path.read_text())
    clock_reads = [
        (f"time.{node.attr}", node.lineno) for node in ast.walk(tree)
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "time"
        and node.attr not in ALLOWED_TIME_NAMES
    ]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module == "time":
            clock_reads += [(f"time.{a.name}", node.lineno) for a in node.names if a.name not in ALLOWED_TIME_NAMES]
    assert not clock_reads, f"{module} reads or waits on a clock: {clock_reads}"


def unexplained_function_imports(path: Path) -> list[int]:
    """Lines of imports inside functions with no comment on their line or the line above (a run of such imports
    shares the comment of its first)."""
    lines = path.read_text().splitlines()
    tree = ast.parse("\n".join(lines))
    statements = sorted({(n.lineno, n.end_lineno) for f in ast.walk(tree)
                         if isinstance(f, ast.FunctionDef | ast.AsyncFunctionDef)
                         for n in ast.walk(f) if isinstance(n, ast.Import | ast.ImportFrom)})
    explained: set[int] = set()
    bad = []
    for start, end in statements:
        own = any("#" in lines[k - 1] for k in range(start, end + 1))
        above = lines[start - 2].strip() if start > 1 else ""
        if own or above.startswith("#") or (start - 1) in explained:
            explained.update(range(start, end + 1))
        else:
            bad.append(start)
    return bad


@pytest.mark.parametrize("module", _ids(FILES))
def test_an_import_inside_a_function_says_why(module: str) -> None:
    bad = unexplained_function_imports(FILES[module])
    assert not bad, f"{module}: imports inside functions without a reason (a comment) at lines {bad}"


# -- the checker itself ---------------------------------------------------------------------------------------
def test_the_checker_finds_a_cycle_through_a_function_level_import(tmp_path: Path) -> None:
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg.b import f\n")
    (pkg / "b.py").write_text("def f():\n    from pkg import a\n    import zenoh\n")
    (pkg / "c.py").write_text("from . import a\n")
    files = module_files(tmp_path, ("pkg",))
    graph = import_graph(files)
    assert graph["pkg.b"] == {"pkg.a"} and graph["pkg.c"] == {"pkg.a"}
    assert cycles(graph) == [["pkg.a", "pkg.b"]]
    assert unexplained_function_imports(pkg / "b.py") == [2, 3]
    (pkg / "b.py").write_text("def f():\n    # here: why\n    from pkg import a\n    import zenoh\n")
    assert unexplained_function_imports(pkg / "b.py") == []
    assert layer("rt_pipeline.core.observers.uio") > layer("rt_pipeline.core.design.lmi") > layer("rt_pipeline.wire")
