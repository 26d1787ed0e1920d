"""The architecture holds (docs: architecture): layers, no cycles, no private names across modules.

The rules are read from the sources by tools/architecture.py (every import, module level and inside
functions alike), the same code that draws the diagram of the architecture page.
"""

from __future__ import annotations

import ast
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("facevis_architecture_tool", ROOT / "tools" / "architecture.py")
arch = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(arch)

#: Libraries that ``import facevis`` must not load (rendering, video, GUI, plotting, C3D).
HEAVY = ("vtk", "vtkmodules", "pyvista", "matplotlib", "av", "OpenImageIO", "trame", "pymeshlab", "ezc3d")


def test_every_library_module_sits_in_a_layer():
    strays = []
    for m in arch.LIBRARY:
        try:
            arch.layer_of(m)
        except ValueError as exc:
            strays.append(str(exc))
    assert not strays


def test_a_module_imports_only_its_own_layer_and_the_layers_below():
    assert not arch.layer_violations(), "\n".join(arch.layer_violations())


def test_nothing_outside_the_digital_speaker_imports_it():
    assert not arch.speaker_imports(), "\n".join(arch.speaker_imports())


def test_no_private_name_is_imported_across_modules():
    assert not arch.private_imports(), "\n".join(arch.private_imports())


def test_there_is_no_import_cycle():
    assert not arch.cycles()


def test_the_checks_can_fail():
    # an analytic graph with a cycle and a module that imports upward: both are found
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert arch.cycles(graph) == [["a", "b", "c"]]
    low, high = arch.layer_of("facevis.io.scan"), arch.layer_of("facevis.render.scans")
    assert arch.LAYERS.index(low) < arch.LAYERS.index(high)
    assert arch.owner("facevis.io.scan.CylindricalScan") == "facevis.io.scan"
    assert [m for m, _, _ in arch.imports("facevis.io.scan", arch.LIBRARY["facevis.io.scan"])
            if arch.owner(m) == "facevis.conventions"], "the import reader missed facevis.io.scan's imports"
    with pytest.raises(ValueError, match="in no layer"):
        arch.layer_of("facevis.somewhere.else")


def test_every_package_says_what_it_is_for_and_what_it_may_import():
    for pkg in arch.LAYERS[1:]:
        init = ROOT / "facevis" / pkg / "__init__.py"
        tree = ast.parse(init.read_text(encoding="utf-8"))
        doc = ast.get_docstring(tree) or ""
        assert doc, f"{init}: no docstring"
        if pkg != "speaker":
            assert "May import" in doc, f"{init}: the docstring does not say what the package may import"
            assert not any(isinstance(n, ast.Import | ast.ImportFrom) for n in tree.body), (
                f"{init} imports something: importing a package must load nothing")


@pytest.mark.parametrize("statement", ["import facevis", "import facevis.io.session"])
def test_import_facevis_stays_light(statement):
    code = f"{statement}; import sys; print(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r})))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]", f"`{statement}` loads {out}"


def test_setup_cfg_installs_every_package():
    import configparser

    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    listed = set(cfg["options"]["packages"].split())
    folders = {arch.module_name(p.parent) for p in (ROOT / "facevis").rglob("__init__.py")
               if "__pycache__" not in p.parts}
    assert folders <= listed, f"packages missing from setup.cfg [options] packages: {sorted(folders - listed)}"
