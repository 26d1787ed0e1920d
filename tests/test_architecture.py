"""The architecture holds (docs: architecture): layers, no cycles, no private names across modules.

Every import of every module is read from its source (module level and inside functions alike),
so a lazy import that breaks a rule fails here as surely as a top-level one.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: The layers of facevis, lowest first; a module may import its own layer and the layers below.
LAYERS = ("core", "io", "fit", "kinematics", "evaluation", "render", "figures", "pipeline", "speaker")
CORE = {"facevis", "facevis._version", "facevis.errors", "facevis.conventions", "facevis.files",
        "facevis.progress", "facevis.vtkfilter"}
#: Libraries that ``import facevis`` must not load (rendering, video, GUI, plotting).
HEAVY = ("vtk", "vtkmodules", "pyvista", "matplotlib", "av", "OpenImageIO", "trame", "pymeshlab", "ezc3d")


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[0] == "apps":
        parts[0] = "facevis_apps"
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def sources(*folders: str) -> dict[str, Path]:
    return {module_name(p): p for f in folders for p in sorted((ROOT / f).rglob("*.py"))
            if ".hypothesis" not in p.parts}


LIBRARY = sources("facevis")
EVERYTHING = {**LIBRARY, **sources("apps", "benchmarks", "tools", "tests")}


def imports(name: str, path: Path) -> list[tuple[str, str | None, int]]:
    """``(module, imported name or None, line)`` of every import in a file, relative ones resolved."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, None, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:
                sub = f"{mod}.{a.name}"
                out.append((sub, None, node.lineno) if sub in EVERYTHING else (mod, a.name, node.lineno))
    return out


def owner(module: str) -> str | None:
    """The facevis module (or package) that an imported dotted name belongs to."""
    while module and module not in EVERYTHING:
        module = module.rpartition(".")[0]
    return module or None


def layer(module: str) -> int:
    if module in CORE:
        return 0
    return LAYERS.index(module.split(".")[1])


def edges(names) -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for name in names:
        graph[name] = {o for mod, _, _ in imports(name, EVERYTHING[name])
                       if (o := owner(mod)) is not None and o != name and o.startswith("facevis")}
    return graph


def test_every_library_module_sits_in_a_known_layer():
    strays = [m for m in LIBRARY if m not in CORE and (m.count(".") < 1 or m.split(".")[1] not in LAYERS)]
    assert not strays, f"modules outside the layers {LAYERS}: {strays}"


def test_a_module_imports_only_its_own_layer_and_the_layers_below():
    bad = []
    for name, path in LIBRARY.items():
        if name == "facevis":       # the package exports CylindricalScan and the exceptions
            continue
        for mod, _, line in imports(name, path):
            o = owner(mod)
            if o is None or not o.startswith("facevis.") and o != "facevis" or o in ("facevis",):
                continue
            if layer(o) > layer(name):
                bad.append(f"{path.relative_to(ROOT)}:{line}: {name} ({LAYERS[layer(name)]}) imports {o} "
                           f"({LAYERS[layer(o)]})")
    assert not bad, "imports against the layers:\n" + "\n".join(bad)


def test_nothing_outside_the_digital_speaker_imports_it():
    allowed = {"facevis_apps.cmd_sample"}           # `facevis sample` writes the digital speaker's session
    bad = [f"{path.relative_to(ROOT)}:{line}: imports {mod}"
           for name, path in EVERYTHING.items()
           if not name.startswith(("facevis.speaker", "tests.")) and name not in allowed
           for mod, _, line in imports(name, path) if (owner(mod) or "").startswith("facevis.speaker")]
    assert not bad, "\n".join(bad)


def test_no_private_name_is_imported_across_modules():
    bad = []
    for name, path in EVERYTHING.items():
        if name.startswith("tests."):       # a test may reach into the module it tests
            continue
        for mod, what, line in imports(name, path):
            o = owner(mod)
            if o is None or o == name:
                continue
            private_module = any(p.startswith("_") and not p.startswith("__") for p in o.split(".")[1:])
            package = name if path.name == "__init__.py" else name.rpartition(".")[0]
            same_package = o.rpartition(".")[0] == package
            if private_module and not same_package:
                bad.append(f"{path.relative_to(ROOT)}:{line}: {name} imports the private module {o}")
            if what and what.startswith("_") and not what.startswith("__"):
                bad.append(f"{path.relative_to(ROOT)}:{line}: {name} imports the private name {o}.{what}")
    assert not bad, "\n".join(bad)


def test_there_is_no_import_cycle():
    graph = edges(LIBRARY)
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):                   # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_every_package_says_what_it_is_for_and_what_it_may_import():
    for pkg in LAYERS[1:]:
        init = ROOT / "facevis" / pkg / "__init__.py"
        tree = ast.parse(init.read_text(encoding="utf-8"))
        doc = ast.get_docstring(tree) or ""
        assert doc and ("May import" in doc or pkg == "speaker"), f"{init}: no docstring with 'May import'"
        if pkg != "speaker":
            assert not any(isinstance(n, ast.Import | ast.ImportFrom) for n in tree.body), (
                f"{init} imports something: importing a package must load nothing")


def test_the_layer_checker_sees_a_violation():
    # the rules above must be able to fail: an io module that imported render would be caught
    assert layer("facevis.io.scan") < layer("facevis.render.scans")
    assert owner("facevis.render.scans.write_png") == "facevis.render.scans"
    assert [m for m, _, _ in imports("facevis.io.scan", LIBRARY["facevis.io.scan"])
            if owner(m) == "facevis.conventions"], "the import reader missed facevis.io.scan's imports"


@pytest.mark.parametrize("statement", ["import facevis", "import facevis.io.session"])
def test_import_facevis_stays_light(statement):
    code = (f"{statement}; import sys; print(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]", f"`{statement}` loads {out}"
