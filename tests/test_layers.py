"""The layering rules, checked from the imports of every module of ``rtctl``, ``hal`` and
``sim_hal`` (parsed with ``ast``: top-level imports, imports inside functions, and
``importlib.import_module`` of a literal name).

Layers, lowest first (a module may import its own layer and the ones below it):

* kernels: ``rtctl.model`` (imports only itself), then ``rtctl.control`` (model, config);
* ``rtctl.config``: model only, and the backends' settings only through ``hal.registry``;
* ``hal``: kernels and config; ``sim_hal``: kernels, config and ``hal``. Neither uses the
  analysis, the runtime, the bring-up or the cli; ``hal`` never uses ``sim_hal``;
* ``rtctl.analysis``: kernels, config and the simulated plant's kernel (``sim_hal.plant``);
* ``rtctl.runtime``: analysis and below, the backend contract ``hal.interface`` and the
  backend registry ``hal.registry`` (never a backend by name);
* ``rtctl.bringup``: the runtime and below, and ``hal`` (it brings up the real card);
* ``rtctl.cli``: anything.

No import cycle among modules. What is not yet so is listed in :data:`ALLOWED` (the
importer, the imported module and why), so the list shows what is left; an entry that no
longer matches an import fails the test, so a fixed violation leaves the list.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rtctl", "hal", "sim_hal")

#: importer layer -> the layers (and single modules) it may import
MAY_USE = {
    "rtctl": {"rtctl"},
    "model": {"rtctl", "model"},
    "config": {"rtctl", "model", "config", "hal.registry"},
    "control": {"rtctl", "model", "control", "config"},
    "hal": {"rtctl", "model", "control", "config", "hal"},
    "sim_hal": {"rtctl", "model", "control", "config", "hal", "sim_hal"},
    "analysis": {"rtctl", "model", "control", "config", "analysis", "sim_hal.plant"},
    "runtime": {"rtctl", "model", "control", "config", "analysis", "runtime", "hal.interface",
                "hal.registry"},
    "bringup": {"rtctl", "model", "control", "config", "analysis", "runtime", "hal", "bringup"},
    "cli": {"rtctl", "model", "control", "config", "analysis", "runtime", "bringup", "hal",
            "sim_hal", "cli"},
}

#: (importer, imported): reason. The violations that are left.
ALLOWED = {
}


def _layer(mod: str) -> str:
    parts = mod.split(".")
    if parts[0] == "rtctl":
        # a folder of rtctl/ is a layer; a module beside them (rtctl/logs.py) is the base
        return parts[1] if len(parts) > 1 and (ROOT / "rtctl" / parts[1]).is_dir() else "rtctl"
    return parts[0]


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            mods[".".join(parts)] = path
    return mods


MODULES = _modules()


def _target(name: str) -> str | None:
    """The project module ``name`` refers to (a module, or the module defining the name)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def imports_of(mod: str, path: Path) -> set[str]:
    """Project modules imported anywhere in ``path``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    found = set()
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = mod.split(".")
                base = base[:len(base) - node.level + (1 if is_pkg else 0)]
                head = ".".join(base + ([node.module] if node.module else []))
            else:
                head = node.module
            # `from pkg import sub` imports the submodule; `from mod import name` the module
            names = [f"{head}.{a.name}" if f"{head}.{a.name}" in MODULES else head
                     for a in node.names]
        elif (isinstance(node, ast.Call) and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
              and (getattr(node.func, "attr", None) == "import_module"
                   or getattr(node.func, "id", None) in ("import_module", "__import__"))):
            names = [node.args[0].value]
        for name in names:
            if name.split(".")[0] in PACKAGES:
                target = _target(name)
                if target and target != mod:
                    found.add(target)
    return found


GRAPH = {mod: imports_of(mod, path) for mod, path in MODULES.items()}


def _violations(graph) -> set[tuple[str, str]]:
    bad = set()
    for mod, deps in graph.items():
        allowed = MAY_USE[_layer(mod)]
        for dep in deps:
            if _layer(dep) not in allowed and dep not in allowed:
                bad.add((mod, dep))
    return bad


def _cycles(graph) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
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


def test_every_module_has_a_layer():
    for mod in MODULES:
        assert _layer(mod) in MAY_USE, mod


def test_the_scan_sees_imports_inside_functions_and_importlib(tmp_path):
    assert "rtctl.control.core" in GRAPH["rtctl.analysis.gaincheck"]
    assert ("rtctl.config.build" in GRAPH["rtctl.control.core"])          # inside from_config
    src = tmp_path / "probe.py"                                           # importlib of a literal
    src.write_text("import importlib\n\n\ndef f():\n"
                   "    importlib.import_module('hal.umac.settings')\n")
    assert imports_of("rtctl.config.probe", src) == {"hal.umac.settings"}


def test_layers_point_one_way():
    bad = _violations(GRAPH)
    new = sorted(bad - set(ALLOWED))
    assert not new, "imports against the layers:\n" + "\n".join(f"  {a} -> {b}" for a, b in new)


def test_the_allowed_list_holds_only_what_is_left():
    stale = sorted(set(ALLOWED) - _violations(GRAPH))
    assert not stale, f"fixed, remove from ALLOWED: {stale}"


def test_no_import_cycle():
    cycles = _cycles(GRAPH)
    assert not cycles, "import cycles:\n" + "\n".join("  " + " <-> ".join(c) for c in cycles)


@pytest.mark.parametrize("importer, imported", [
    ("rtctl.model.kinematics", "rtctl.runtime.telemetry"),
    ("hal.umac.backend", "sim_hal.plant"),
    ("rtctl.analysis.simulate", "sim_hal.emulator"),
    ("rtctl.runtime.loop", "rtctl.cli.plotting"),
])
def test_a_broken_rule_is_seen(importer, imported):
    graph = {k: set(v) for k, v in GRAPH.items()}
    graph[importer].add(imported)
    assert (importer, imported) in _violations(graph)
    graph = {k: set(v) for k, v in GRAPH.items()}
    graph[imported].add(importer)
    graph[importer].add(imported)
    assert _cycles(graph)
