"""The layers of the package, checked over its import graph.

Every import of every module of ``tpsmc`` and ``plant_models`` (module level and inside
functions) is read from the source with :mod:`ast`.  The layers, lowest first, are the
folders of the package (``tpsmc/runtime/`` ... ``tpsmc/sweep/``) and the modules at its top;
an import may only go to the same or a lower layer, the module graph has no cycle, the
run-time layer (what the PythonFMU units bundle) imports only the standard library, numpy
and itself, no layer below the co-simulation imports FMI code, and no module imports a
private name (``_x``) of another.
"""

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: The layers, lowest first: module-name prefixes (a module belongs to the longest prefix).
LAYERS = (
    ("runtime", ("tpsmc.runtime", "plant_models.base", "plant_models.disturbance")),
    ("files", ("tpsmc.output", "tpsmc.cache", "tpsmc.files")),
    ("plants", ("plant_models",)),
    ("design", ("tpsmc.design", "tpsmc.tp", "tpsmc.pdc")),
    ("simulation", ("tpsmc.result", "tpsmc.simulate")),
    ("scenarios", ("tpsmc.scenario",)),
    ("export", ("tpsmc.export",)),
    ("cosim", ("tpsmc.cosim",)),
    ("studies", ("tpsmc.sweep", "tpsmc.plotting", "tpsmc.report")),
    ("cli", ("tpsmc.cli", "tpsmc.__main__")),
)
#: The packages themselves (their ``__init__``), which hold no more than their layer allows.
ROOT_PACKAGES = {"tpsmc": "runtime", "plant_models": "plants"}
#: Third-party packages that are FMI code: only the co-simulation layer and above (and the
#: export layer, which builds FMUs) may import them.
FMI_PACKAGES = {"fmpy", "pythonfmu"}
#: What the run-time layer may import besides itself: the FMUs bundle it with numpy only.
RUNTIME_ALLOWED = set(sys.stdlib_module_names) | {"numpy"}


def module_files():
    for pkg in ("tpsmc", "plant_models"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            is_pkg = parts[-1] == "__init__"
            if is_pkg:
                parts.pop()
            yield ".".join(parts), is_pkg, path


def imports_of(name, is_pkg, path):
    """``[(line, imported module, imported names)]`` of a module, relative imports resolved
    (``from pkg import mod`` counts as an import of ``pkg.mod`` where that is a module)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name, ()) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level and node.level > len(base):
                # above plant_models: the bundle, where plant_models sits inside the copy
                # of the run-time layer and this names a module of that layer
                target = ".".join(["tpsmc", "runtime"] + ([node.module] if node.module else []))
            elif node.level:
                up = base[:len(base) - node.level + 1]
                target = ".".join(up + ([node.module] if node.module else []))
            else:
                target = node.module
            out.append((node.lineno, target, tuple(a.name for a in node.names)))
    return out


MODULES = {name: (is_pkg, path) for name, is_pkg, path in module_files()}


def layer_of(module: str):
    if module in ROOT_PACKAGES:
        return [n for n, _ in LAYERS].index(ROOT_PACKAGES[module])
    best = None
    for rank, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if module == p or module.startswith(p + "."):
                if best is None or len(p) > best[1]:
                    best = (rank, len(p))
    return None if best is None else best[0]


def edges():
    """``[(module, line, imported module)]`` of the imports between our modules."""
    out = []
    for name, (is_pkg, path) in MODULES.items():
        for line, target, names in imports_of(name, is_pkg, path):
            subs = [f"{target}.{n}" for n in names if f"{target}.{n}" in MODULES]
            for t in subs or [target]:
                if t in MODULES:
                    out.append((name, line, t))
    return out


def test_every_module_has_a_layer():
    assert [m for m in MODULES if layer_of(m) is None] == []


def test_imports_run_down_the_layers():
    bad = [f"{m}:{line} imports {t} ({LAYERS[layer_of(t)][0]} is above "
           f"{LAYERS[layer_of(m)][0]})"
           for m, line, t in edges() if layer_of(t) > layer_of(m)]
    assert bad == []


def test_no_import_cycle():
    graph = {}
    for m, _, t in edges():
        if t != m and not m.startswith(t + "."):  # a module's own package runs first anyway
            graph.setdefault(m, set()).add(t)
    seen, stack, cycles = set(), [], []

    def visit(node, path):
        if node in path:
            cycles.append(" -> ".join(path[path.index(node):] + [node]))
            return
        if node in seen:
            return
        seen.add(node)
        for nxt in sorted(graph.get(node, ())):
            visit(nxt, path + [node])

    for node in sorted(graph):
        visit(node, stack)
    assert cycles == []


@pytest.mark.parametrize("layer", ["runtime", "files", "plants", "design", "simulation",
                                   "scenarios"])
def test_numerical_core_imports_no_fmi_code(layer):
    rank = [n for n, _ in LAYERS].index(layer)
    bad = []
    for name, (is_pkg, path) in MODULES.items():
        if layer_of(name) != rank:
            continue
        for line, target, _ in imports_of(name, is_pkg, path):
            if target and target.split(".")[0] in FMI_PACKAGES:
                bad.append(f"{name}:{line} imports {target}")
    assert bad == []


def test_runtime_imports_only_the_standard_library_numpy_and_itself():
    bad = []
    for name, (is_pkg, path) in MODULES.items():
        if layer_of(name) != 0:
            continue
        for line, target, _ in imports_of(name, is_pkg, path):
            top = target.split(".")[0]
            if not (top in RUNTIME_ALLOWED or (target in MODULES and layer_of(target) == 0)):
                bad.append(f"{name}:{line} imports {target}")
    assert bad == []


def test_no_private_name_crosses_modules():
    bad = []
    for name, (is_pkg, path) in MODULES.items():
        for line, target, names in imports_of(name, is_pkg, path):
            if target in MODULES and target != name:
                bad += [f"{name}:{line} imports {target}.{n}" for n in names
                        if n.startswith("_") and not n.startswith("__")]
    assert bad == []


def test_the_pythonfmu_units_bundle_the_runtime_folder():
    """The bundle is the folder: every module of tpsmc/runtime/, nothing else of tpsmc."""
    from tpsmc.export.pythonfmu import RUNTIME_DIR, runtime_modules

    folder = sorted(p.stem for p in (ROOT / "tpsmc" / "runtime").glob("*.py")
                    if p.name != "__init__.py")
    assert RUNTIME_DIR == ROOT / "tpsmc" / "runtime"
    assert list(runtime_modules()) == folder and "control" in folder and "tp" not in folder


def test_every_error_a_user_can_meet_is_a_tpsmc_error():
    """Each exception class the package defines derives from TPSMCError (one ``except``
    catches them all), but for private ones that never leave their module."""
    import importlib
    import inspect

    from tpsmc.runtime.errors import TPSMCError

    bad = []
    for name in MODULES:
        if name.endswith("__main__"):
            continue
        module = importlib.import_module(name)
        for cname, cls in inspect.getmembers(module, inspect.isclass):
            if (cls.__module__ == name and issubclass(cls, BaseException)
                    and not cname.startswith("_") and not issubclass(cls, TPSMCError)):
                bad.append(f"{name}.{cname}")
    assert bad == []
