"""The package's layers stay layered: every import of a microbot module points down (or within its own layer, between
the pairs listed), no module imports in a cycle, and imports sit at the top of files except the optional heavy
dependencies. Read from the source with ``ast`` (nothing is imported), so the test is fast and exact."""
from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "microbot"

# bottom to top (DESIGN.md, "Layers"); a module belongs to the longest entry that is a prefix of its name
LAYERS: list[tuple[str, ...]] = [
    ("microbot", "microbot.spec", "microbot.errors", "microbot.config", "microbot.preflight", "microbot.files",
     "microbot._data"),
    ("microbot.magnetics",),
    ("microbot.sim", "microbot.planning", "microbot.hw", "microbot.vision", "microbot.logging", "microbot.live",
     "microbot.recording"),
    ("microbot.envs", "microbot.curriculum"),
    ("microbot.control",),
    ("microbot.recipes",),
    ("microbot.task", "microbot.runs"),
    ("microbot.virtual_rig",),  # a device beside hw/, standing on sim, hw, vision, the live view and envs' clock
    ("microbot.apps",),  # what several app groups share: figures, result helpers, choices, the rig session
    ("microbot.apps.training", "microbot.apps.evaluation", "microbot.apps.navigation"),
    ("microbot.apps.rig",),  # trains and evaluates on the rig: stands on training
    ("microbot.apps.reproduce",),  # the report: stands on every app group
    ("microbot.apps.zoo",),  # `policies add` evaluates a run as the report's base says
    ("microbot.commands", "microbot.__main__"),
]
# imports between different packages of one layer that are allowed (importer, imported); every other sibling pair is
# independent: curriculum knows nothing of sim vs rig, the logger nothing of the planner, the recorded MCAP code
# nothing of the live view, training nothing of evaluation or navigation ...
SIBLINGS = {
    ("microbot.envs", "microbot.sim"), ("microbot.envs", "microbot.hw"), ("microbot.envs", "microbot.vision"),
    ("microbot.vision", "microbot.sim"), ("microbot.live", "microbot.logging"),
    ("microbot.recording", "microbot.logging"), ("microbot.recording", "microbot.live"),
    ("microbot.task", "microbot.runs"), ("microbot.__main__", "microbot.commands"),
}
# the only modules a function may import (optional or slow, kept out of the sim and training import path)
LAZY = ("cv2", "serial", "matplotlib", "pypylon", "torch.utils.tensorboard", "jsonschema", "mcap_protobuf",
        "magpylib")


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _resolve(importer: str, is_package: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = importer.split(".") if is_package else importer.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def _imports(path: Path) -> list[tuple[str, int, bool]]:
    """(imported module, line, inside a function) for every import in ``path``; ``from a import b`` counts as
    ``a.b`` when that is a module of the package."""
    name = _module_name(path)
    tree = ast.parse(path.read_text())
    in_function = {id(sub) for node in ast.walk(tree) if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
                   for sub in ast.walk(node)}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno, id(node) in in_function) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = _resolve(name, path.name == "__init__.py", node)
            for a in node.names:
                sub = f"{mod}.{a.name}"
                known = MODULES.get(sub) is not None
                out.append((sub if known else mod, node.lineno, id(node) in in_function))
    return out


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}
EDGES = {m: _imports(p) for m, p in MODULES.items()}


def _package(module: str) -> str:
    """The layer entry a module belongs to (its longest matching prefix)."""
    best = ""
    for layer in LAYERS:
        for prefix in layer:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > len(best):
                best = prefix
    return best


def _layer(module: str) -> int:
    pkg = _package(module)
    return next(i for i, layer in enumerate(LAYERS) if pkg in layer)


def test_every_module_has_a_layer():
    assert all(_package(m) for m in MODULES), [m for m in MODULES if not _package(m)]


def test_imports_point_down():
    bad = []
    for m, imports in EDGES.items():
        for target, line, _ in imports:
            if not target.startswith("microbot") or target == m:
                continue
            a, b = _package(m), _package(target)
            up = _layer(target) > _layer(m)
            sideways = _layer(target) == _layer(m) > 0 and a != b and (a, b) not in SIBLINGS  # layer 0: foundations
            if up or sideways:
                bad.append(f"{MODULES[m].relative_to(PACKAGE.parent)}:{line} imports {target}")
    assert not bad, "imports against the layers:\n" + "\n".join(bad)


def test_no_import_cycles():
    graph = defaultdict(set)
    for m, imports in EDGES.items():
        for target, _, _ in imports:
            t = target
            while t and t not in MODULES:  # a name inside a module: the module itself
                t = t.rpartition(".")[0]
            if t and t != m and t.startswith("microbot"):
                graph[m].add(t)
    index, low, stack, on, cycles, counter = {}, {}, [], set(), [], [0]

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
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
                cycles.append(sorted(comp))

    for v in list(MODULES):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_imports_are_at_the_top_except_optional_heavy_ones():
    bad = [f"{MODULES[m].relative_to(PACKAGE.parent)}:{line} imports {target} inside a function"
           for m, imports in EDGES.items() for target, line, inside in imports
           if inside and not any(target == x or target.startswith(x + ".") for x in LAZY)]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("module", ["microbot.envs", "microbot.apps.training.train", "microbot.task"])
def test_the_sim_and_training_path_import_no_optional_package(module):
    import subprocess
    import sys

    code = (f"import sys, {module}; bad = [m for m in ('cv2', 'serial', 'matplotlib', 'pypylon') if m in sys.modules]; "
            "print(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "", f"{module} imports {out.stdout.strip()}"


def test_no_module_is_too_long():
    long = {str(p.relative_to(PACKAGE.parent)): n for p in MODULES.values()
            if (n := len(p.read_text().splitlines())) > 420}
    assert not long, f"modules over ~400 lines: {long}"
