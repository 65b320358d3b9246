"""The package architecture (docs/architecture.md), checked on the source text: nothing imported.

Every ``import`` and ``from ... import`` statement in a module counts, wherever it stands (module
level, inside a function, under ``if TYPE_CHECKING:``); relative imports are resolved; an
``__init__.py`` is its package. The rules:

1. no import cycles among the vgrav modules;
2. layers: a module imports only from its own layer or the layers below it (:data:`MAY_IMPORT`);
3. no GTSAM in the earth model (``factors.earth``) or in ``surveys``;
4. every package folder is listed in pyproject's ``[tool.setuptools] packages`` (a wheel holds
   only what is listed) and every listed package has a folder;
5. every module is shorter than :data:`MAX_LINES` lines.
"""

from __future__ import annotations

import ast
import itertools
import tomllib
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 650

#: The layers, lowest first (docs/architecture.md). ``pipeline_stage`` is every pipeline
#: sub-package plus the shared pipeline modules below; ``cli`` the commands and the run
#: orchestration at pipeline/'s top level.
LAYERS = ("earth", "surveys", "factors", "pipeline_stage", "reports", "cli")
#: What each layer may import (its own layer always). The survey simulator needs normal gravity
#: and geodesy, so surveys sits on the earth model; the factors know physics and GTSAM, not files.
MAY_IMPORT = {
    "earth": {"earth"},
    "surveys": {"earth", "surveys"},
    "factors": {"earth", "factors"},
    "pipeline_stage": {"earth", "surveys", "factors", "pipeline_stage"},
    "reports": {"earth", "surveys", "factors", "pipeline_stage", "reports"},
    "cli": set(LAYERS),
}
#: pipeline/'s top-level modules: shared stage code, and the commands with the run orchestration.
PIPELINE_SHARED = {"config", "forking", "solution"}
PIPELINE_CLI = {"cli", "run", "check", "demo", "simulate", "report", "evaluate", "calibrate",
                "export", "campaign_command"}
NO_GTSAM = ("factors.earth", "surveys")


@cache
def pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


@cache
def modules() -> dict[str, Path]:
    """vgrav module name (without the ``vgrav.`` prefix) -> file; packages by their __init__."""
    out = {}
    for package, folder in pyproject()["tool"]["setuptools"]["package-dir"].items():
        top = package.removeprefix("vgrav.")
        base = ROOT / folder
        for path in sorted(base.rglob("*.py")):
            parts = list(path.relative_to(base).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([top, *parts])] = path
    return out


def _is_package(name: str) -> bool:
    return modules()[name].name == "__init__.py"


def _resolve(module: str, node: ast.ImportFrom | ast.Import) -> list[tuple[str, int]]:
    """The vgrav modules an import statement names, with its line (absolute names)."""
    mods = modules()
    found = []
    if isinstance(node, ast.Import):
        for alias in node.names:
            if alias.name == "vgrav" or alias.name.startswith("vgrav."):
                found.append(alias.name.removeprefix("vgrav").lstrip("."))
        return [(f, node.lineno) for f in found]
    if node.level:
        package = module if _is_package(module) else module.rpartition(".")[0]
        for _ in range(node.level - 1):
            package = package.rpartition(".")[0]
        base = ".".join(p for p in (package, node.module or "") if p)
    elif node.module and (node.module == "vgrav" or node.module.startswith("vgrav.")):
        base = node.module.removeprefix("vgrav").lstrip(".")
    else:
        return []
    for alias in node.names:
        sub = f"{base}.{alias.name}" if base else alias.name
        found.append(sub if sub in mods else base)
    return [(f, node.lineno) for f in dict.fromkeys(found)]


@cache
def imports() -> dict[str, dict[str, int]]:
    """module -> {imported vgrav module: first line of such an import}."""
    out = {}
    for name, path in modules().items():
        edges: dict[str, int] = {}
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import | ast.ImportFrom):
                for target, line in _resolve(name, node):
                    if target != name:
                        edges.setdefault(target, line)
        out[name] = edges
    return out


def layer(name: str) -> str | None:
    top, _, rest = name.partition(".")
    if top == "factors":
        return "earth" if rest == "earth" or rest.startswith("earth.") else "factors"
    if top == "surveys":
        return "surveys"
    if top == "reports":
        return "reports"
    if top == "pipeline":
        head = rest.partition(".")[0]
        if not rest or head in PIPELINE_CLI:
            return "cli"
        if head in PIPELINE_SHARED or "." in rest or _is_package(f"pipeline.{head}"):
            return "pipeline_stage"
    return None


def _where(module: str, line: int) -> str:
    return f"{modules()[module].relative_to(ROOT)}:{line}"


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (a list of modules, first repeated at the end) per strongly connected component
    with more than one module (Tarjan, iterative)."""
    index, low, on_stack, stack, components = {}, {}, set(), [], []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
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
                        components.append(set(comp))
    return [_shortest_cycle(min(comp), graph, comp) for comp in components]


def _shortest_cycle(start: str, graph: dict[str, set[str]], comp: set[str]) -> list[str]:
    """A shortest cycle from ``start`` back to itself within ``comp`` (breadth first)."""
    queue, seen = [[start]], {start}
    while queue:
        path = queue.pop(0)
        for w in sorted(graph[path[-1]] & comp):
            if w == start:
                return [*path, start]
            if w not in seen:
                seen.add(w)
                queue.append([*path, w])
    raise AssertionError(f"{start} is in a strongly connected component but on no cycle")


def test_every_import_names_an_existing_module():
    mods = modules()
    bad = [f"{_where(m, line)}: vgrav.{target}" for m, edges in imports().items()
           for target, line in edges.items() if target not in mods]
    assert not bad, "imports of vgrav modules that do not exist:\n" + "\n".join(sorted(bad))


def test_no_import_cycles():
    graph = {m: set(e) & set(modules()) for m, e in imports().items()}
    cycles = _cycles(graph)
    lines = []
    for cycle in cycles:
        steps = [f"{a} -> {b} ({_where(a, imports()[a][b])})"
                 for a, b in itertools.pairwise(cycle)]
        lines.append("cycle: " + "; ".join(steps))
    assert not cycles, "import cycles among vgrav modules:\n" + "\n".join(lines)


def test_every_module_has_a_layer():
    unknown = sorted(m for m in modules() if layer(m) is None)
    assert not unknown, ("modules outside every layer (pipeline/'s top level holds only the "
                         f"commands, config and solution; docs/architecture.md): {unknown}")


def test_imports_go_down_the_layers():
    bad = []
    for m, edges in imports().items():
        lm = layer(m)
        for target, line in edges.items():
            lt = layer(target) if target in modules() else None
            if lm is not None and lt is not None and lt not in MAY_IMPORT[lm]:
                bad.append(f"{_where(m, line)}: {m} ({lm}) imports {target} ({lt})")
    assert not bad, ("imports against the layers (earth < surveys, factors < pipeline stages < "
                     "reports < cli; docs/architecture.md):\n" + "\n".join(sorted(bad)))


def test_no_gtsam_in_the_earth_model_or_surveys():
    bad = []
    for m, path in modules().items():
        if not any(m == p or m.startswith(p + ".") for p in NO_GTSAM):
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level
                     else [])
            if any(n == "gtsam" or n.startswith("gtsam.") for n in names):
                bad.append(f"{_where(m, node.lineno)}: {m} imports gtsam")
    assert not bad, "GTSAM imported below the factors:\n" + "\n".join(bad)


def test_every_package_folder_is_listed_in_pyproject():
    listed = set(pyproject()["tool"]["setuptools"]["packages"])
    folders = {"vgrav." + m for m in modules() if _is_package(m)}
    missing, extra = sorted(folders - listed), sorted(listed - folders)
    assert not missing and not extra, (
        f"pyproject [tool.setuptools] packages: missing {missing} (a non-editable install would "
        f"leave them out), listed without a package folder {extra}")


def test_modules_are_small():
    big = {str(p.relative_to(ROOT)): n for p in modules().values()
           if (n := len(p.read_text(encoding="utf-8").splitlines())) >= MAX_LINES}
    assert not big, f"modules of {MAX_LINES} lines or more (split them by idea): {big}"


def test_the_rules_see_a_planted_cycle_and_an_upward_import():
    """The checks themselves: a cycle and an upward import in a small graph are found."""
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(graph) == [["a", "b", "c", "a"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
    assert layer("factors.earth.geodesy") == "earth" and layer("factors.grid") == "factors"
    assert layer("pipeline.cli") == "cli" and layer("pipeline.config") == "pipeline_stage"
    assert "reports" not in MAY_IMPORT["pipeline_stage"]
    assert "surveys" not in MAY_IMPORT["factors"]
