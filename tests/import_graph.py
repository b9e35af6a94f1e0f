"""The import structure of floclab's packages: modules, layers, circles, upward imports.

Run ``python -m tests.import_graph [ROOT]`` (ROOT: a checkout, default this
one) for the summary; ``tests/test_layout.py`` holds the layout to it (no
circles, no upward import, no private name used outside its module, no
measured time in a comment or docstring).

It reads the source as text (``ast``), runs nothing. A module is a file under
``engine/`` or ``service/`` (``floclab.engine.*``, ``floclab.service.*``); an
import is any ``import``/``from ... import`` naming another of them, at the
top of a module or inside a function (``lazy``). A module's *layer* is the
room it sits in, lowest first (:data:`LAYERS`); an import from a lower room
to a higher one runs back up a layer. Modules of an older, flat layout are
put in the room their file was moved to (:data:`MOVED`), so a layout before
and after the move is measured against the same rooms.
"""

from __future__ import annotations

import ast
import io
import re
import sys
import tokenize
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

#: the rooms, lowest first; a module imports from its own room or a lower one
LAYERS: list[tuple[str, ...]] = [
    ("engine", "engine.dem", "engine.io"),
    ("engine.analysis", "engine.campaign"),
    ("engine.laws", "engine.calibration"),
    ("engine.plots", "engine.validation"),
    ("engine.bench", "engine.cli"),
    ("service", "service.settings"),
    ("service.store",),
    ("service.processes",),
    ("service.executors",),
    ("service.web",),
    ("service.cli", "service.bench"),
]

#: the flat layout's modules (before commit 32ef172) by the room they moved to
MOVED: dict[str, str] = {
    **dict.fromkeys(
        ["errors", "flocs", "flow", "forces", "integrate", "neighbors", "placement"], "engine.dem"
    ),
    **dict.fromkeys(["result", "runner", "scene"], "engine.dem"),
    **dict.fromkeys(["export", "h5md", "shipped"], "engine.io"),
    "analysis": "engine.analysis",
    **dict.fromkeys(["campaign", "sweep"], "engine.campaign"),
    **dict.fromkeys(["law_comparison", "law_forms"], "engine.laws"),
    **dict.fromkeys(["closures", "calibrate", "units"], "engine.calibration"),
    **dict.fromkeys(["plots", "plot_axes"], "engine.plots"),
    **dict.fromkeys(
        ["bench", "bench_accuracy", "bench_laws", "bench_stability", "hostspeed", "studies"],
        "engine.bench",
    ),
    **dict.fromkeys(["cli", "cli_analysis"], "engine.cli"),
}
MOVED_SERVICE: dict[str, str] = {
    **dict.fromkeys(
        [
            "queue",
            "db",
            "law_store",
            "calibration_store",
            "storage",
            "reuse",
            "sweep_results",
        ],
        "service.store",
    ),
    **dict.fromkeys(["executors", "workers", "dask_executor", "dask_task"], "service.executors"),
    **dict.fromkeys(
        ["app", "auth", "problems", "watch", "webworkers", "api", "html", "report"], "service.web"
    ),
    **dict.fromkeys(["cli", "cli_campaign", "client"], "service.cli"),
    **dict.fromkeys(
        ["bench_api", "bench_durability", "bench_dask", "bench_flatness"], "service.bench"
    ),
    "settings": "service.settings",
    "processes": "service.processes",
}


def layer_of(module: str) -> int:
    """The index in :data:`LAYERS` of a module's room (``engine.dem.forces`` -> 0)."""
    parts = module.split(".")
    if len(parts) > 1 and parts[0] == "engine" and parts[1] in MOVED:
        parts = MOVED[parts[1]].split(".") + parts[2:]
    elif len(parts) > 1 and parts[0] == "service" and parts[1] in MOVED_SERVICE:
        parts = MOVED_SERVICE[parts[1]].split(".") + parts[2:]
    for depth in range(len(parts), 0, -1):
        room = ".".join(parts[:depth])
        for index, rooms in enumerate(LAYERS):
            if room in rooms:
                return index
    raise KeyError(f"{module}: in no room of LAYERS")


@dataclass
class Import:
    source: str
    target: str
    line: int
    lazy: bool  # inside a function or method


@dataclass
class Structure:
    modules: dict[str, int] = field(default_factory=dict)  # module -> lines
    imports: list[Import] = field(default_factory=list)
    private_uses: list[tuple[str, str, int]] = field(default_factory=list)
    #: (module, line, excerpt): a measured time stated in a comment or docstring
    timings: list[tuple[str, int, str]] = field(default_factory=list)

    def graph(self, lazy: bool = True) -> dict[str, set[str]]:
        edges: dict[str, set[str]] = defaultdict(set)
        for imp in self.imports:
            if imp.source != imp.target and (lazy or not imp.lazy):
                edges[imp.source].add(imp.target)
        return edges

    def circles(self, lazy: bool = True) -> list[list[str]]:
        """The strongly connected components of more than one module (Tarjan)."""
        edges = self.graph(lazy)
        index: dict[str, int] = {}
        low: dict[str, int] = {}
        stack: list[str] = []
        on_stack: set[str] = set()
        found: list[list[str]] = []

        def visit(node: str) -> None:
            index[node] = low[node] = len(index)
            stack.append(node)
            on_stack.add(node)
            for nxt in sorted(edges.get(node, ())):
                if nxt not in index:
                    visit(nxt)
                    low[node] = min(low[node], low[nxt])
                elif nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
            if low[node] == index[node]:
                component = []
                while True:
                    top = stack.pop()
                    on_stack.discard(top)
                    component.append(top)
                    if top == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))

        sys.setrecursionlimit(10_000)
        for node in sorted(self.modules):
            if node not in index:
                visit(node)
        return sorted(found)

    def upward(self) -> list[Import]:
        """Imports from a module to one in a higher layer."""
        return [
            imp
            for imp in self.imports
            if imp.target in self.modules and layer_of(imp.target) > layer_of(imp.source)
        ]


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(name: str, known: set[str]) -> str | None:
    """``floclab.engine.dem.forces`` -> ``engine.dem.forces`` (or its package)."""
    if not name.startswith("floclab."):
        return None
    name = name.removeprefix("floclab.")
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


def measure(root: Path) -> Structure:
    """The modules of ``root``'s engine/ and service/, their imports and private uses."""
    structure = Structure()
    files = sorted(p for top in ("engine", "service") for p in (root / top).rglob("*.py"))
    trees = {}
    for path in files:
        name = _module_name(root, path)
        text = path.read_text()
        structure.modules[name] = text.count("\n")
        trees[name] = ast.parse(text)
        for first, prose in _prose(text, trees[name]):
            for offset in timing_figures(prose):
                line = first + prose.count("\n", 0, offset)
                excerpt = " ".join(prose[max(0, offset - 30) : offset + 40].split())
                structure.timings.append((name, line, excerpt))
    known = set(structure.modules)
    for name, tree in trees.items():
        package = name if (root / name.replace(".", "/") / "__init__.py").exists() else None
        package = package or name.rpartition(".")[0]
        for node, lazy in _walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    target = _resolve(alias.name, known)
                    if target:
                        structure.imports.append(Import(name, target, node.lineno, lazy))
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: from the package
                    up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = "floclab." + ".".join(up) + (f".{base}" if base else "")
                for alias in node.names:
                    target = _resolve(f"{base}.{alias.name}", known) or _resolve(base, known)
                    if not target:
                        continue
                    structure.imports.append(Import(name, target, node.lineno, lazy))
                    if _private(alias.name):
                        structure.private_uses.append((name, f"{target}.{alias.name}", node.lineno))
        # module._name: a private name read through a module imported under a name
        modules = {}
        for node, _ in _walk(tree):
            for alias in node.names:
                full = alias.name if isinstance(node, ast.Import) else f"{node.module}.{alias.name}"
                target = _resolve(full, known)
                if target and target == full.removeprefix("floclab."):
                    modules[alias.asname or alias.name.split(".")[-1]] = target
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and isinstance(node.value, ast.Name)
                and node.value.id in modules
                and _private(node.attr)
            ):
                target = modules[node.value.id]
                structure.private_uses.append((name, f"{target}.{node.attr}", node.lineno))
    return structure


#: a time: a number and a unit of time (``34 us``, ``~20 us``, ``2-5 s``, ``130 CPU-s``)
_TIME = re.compile(
    r"(?<![\w.])\d[\d.,]*(?:\s?(?:-|–|to)\s?\d[\d.,]*)?\s?"
    r"(?:ns|µs|us|ms|s|CPU-s|(?:CPU-)?(?:seconds?|minutes?|hours?)|min)(?![\w/])"
)
#: a speed ratio (``4x faster``, ``6 % faster``, ``1.2 times slower``)
_RATIO = re.compile(r"\d[\d.]*\s?(?:x|times|%)\s(?:faster|slower)")
#: words near a time that make it a measurement rather than a setting or a physical time
_MEASURED = re.compile(
    r"\b(?:costs?|took|takes|measured|a call|per call|p\d\d|median)\b|~|\babout\b", re.I
)
#: how far (characters) around a time its measurement words are looked for
_NEAR = 80


def timing_figures(text: str) -> list[int]:
    """Offsets in ``text`` of the measured times it states (a ratio, or a time near
    one of :data:`_MEASURED`'s words). A limit, a timeout or a physical time
    (``busy_timeout=30 s``, ``t0 = 60 s``) is not one."""
    found = [m.start() for m in _RATIO.finditer(text)]
    for m in _TIME.finditer(text):
        near = text[max(0, m.start() - _NEAR) : m.end() + _NEAR]
        if _MEASURED.search(near):
            found.append(m.start())
    return sorted(set(found))


def _prose(text: str, tree: ast.AST) -> list[tuple[int, str]]:
    """(first line, text) of each docstring and each block of consecutive comment lines."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                if isinstance(body[0].value.value, str):
                    out.append((body[0].lineno, body[0].value.value))
    block: list[str] = []
    start = last = 0
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        if tok.type != tokenize.COMMENT:
            continue
        line = tok.start[0]
        if block and line != last + 1:
            out.append((start, "\n".join(block)))
            block = []
        if not block:
            start = line
        block.append(tok.string.lstrip("#").strip())
        last = line
    if block:
        out.append((start, "\n".join(block)))
    return out


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _walk(tree: ast.AST):
    """Every import node of a module, with whether it sits inside a function."""

    def visit(node: ast.AST, lazy: bool):
        for child in ast.iter_child_nodes(node):
            inner = lazy or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                yield child, lazy
            yield from visit(child, inner)

    yield from visit(tree, False)


def summary(root: Path) -> str:
    s = measure(root)
    lines = []
    by_layer: dict[int, list[str]] = defaultdict(list)
    for module in s.modules:
        by_layer[layer_of(module)].append(module)
    total = sum(s.modules.values())
    lines.append(f"modules: {len(s.modules)} ({total} lines)")
    big = sorted(((n, m) for m, n in s.modules.items() if n > 500), reverse=True)
    lines.append("over 500 lines: " + (", ".join(f"{m} ({n})" for n, m in big) or "none"))
    lines.append("layers (lowest first): modules, lines")
    for index, rooms in enumerate(LAYERS):
        members = by_layer.get(index, [])
        lines.append(
            f"  {index:2d} {' '.join(rooms):42s} {len(members):3d} "
            f"{sum(s.modules[m] for m in members):6d}"
        )
    top, lazy = sum(not i.lazy for i in s.imports), sum(i.lazy for i in s.imports)
    lines.append(f"imports between modules: {top} at module level, {lazy} inside functions")
    for label, flag in (("module-level imports", False), ("all imports", True)):
        circles = s.circles(lazy=flag)
        lines.append(f"circles ({label}): {len(circles)}")
        for circle in circles:
            lines.append("  " + " <-> ".join(circle))
    upward = s.upward()
    lines.append(f"imports back up a layer: {len(upward)}")
    for imp in sorted(upward, key=lambda i: (i.source, i.line)):
        where = "inside a function" if imp.lazy else "module level"
        lines.append(f"  {imp.source}:{imp.line} -> {imp.target} ({where})")
    lines.append(f"private names imported from another module: {len(s.private_uses)}")
    for source, target, line in s.private_uses:
        lines.append(f"  {source}:{line} imports {target}")
    lines.append(f"measured times in comments and docstrings: {len(s.timings)}")
    for module, line, excerpt in sorted(s.timings):
        lines.append(f"  {module}:{line} ... {excerpt} ...")
    return "\n".join(lines)


if __name__ == "__main__":
    print(summary(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parents[1]))
