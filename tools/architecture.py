"""The architecture of facevis as its code has it: modules, layers and the imports between them.

    python tools/architecture.py                 # the package imports and any broken rule, as text
    python tools/architecture.py --figure F.png  # the diagram of docs/architecture.rst

Every import of every module is read from its source with :mod:`ast` (module level and inside
functions alike), so a lazy import counts as much as a top-level one.  tests/test_architecture.py
checks the rules with these functions and the docs draw their diagram with them, so the page and
the test always describe the code as it is.
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: The layers of facevis, lowest first; a module may import its own layer and the layers below.
LAYERS = ("core", "io", "landmarks", "fit", "kinematics", "evaluation", "render", "figures", "pipeline", "speaker")
#: The core modules: what every layer may use.
CORE = ("facevis", "facevis._version", "facevis.errors", "facevis.conventions", "facevis.files",
        "facevis.progress", "facevis.vtkfilter")
#: What each layer is for (the diagram's second line).
ROLE = {
    "core": "units, frames, errors, safe files",
    "io": "scans, markers, audio, video, session",
    "fit": "generic mesh onto every scan",
    "kinematics": "markers to blend weights",
    "evaluation": "error fields, reference, camera",
    "render": "VTK images and videos",
    "figures": "matplotlib figures",
    "pipeline": "run, figures, report",
    "speaker": "the digital speaker (sample data)",
}


def module_name(path: Path) -> str:
    """The dotted name of a source file of the repository (``apps/`` is installed as ``facevis_apps``)."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[0] == "apps":
        parts[0] = "facevis_apps"
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def sources(*folders: str) -> dict[str, Path]:
    """``{module name: path}`` of every ``.py`` file below ``folders``."""
    return {module_name(p): p for f in folders for p in sorted((ROOT / f).rglob("*.py"))
            if ".hypothesis" not in p.parts and "__pycache__" not in p.parts}


LIBRARY = sources("facevis")
EVERYTHING = {**LIBRARY, **sources("apps", "benchmarks", "tools", "tests", "docs")}


def imports(name: str, path: Path) -> list[tuple[str, str | None, int]]:
    """``(module, imported name or None, line)`` of every import of a file, relative ones resolved."""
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
    """The module of the repository that a dotted import name belongs to (None: a library's)."""
    while module and module not in EVERYTHING:
        module = module.rpartition(".")[0]
    return module or None


def layer_of(module: str) -> str:
    """The layer of a facevis module (``"core"``, ``"io"`` ...); ValueError for a module outside them."""
    if module in CORE:
        return "core"
    part = module.split(".")[1] if module.startswith("facevis.") else ""
    if part not in LAYERS:
        raise ValueError(f"{module} is in no layer of {LAYERS}")
    return part


def module_graph(names=None) -> dict[str, set[str]]:
    """``{module: the facevis modules it imports}`` over the library (or ``names``)."""
    graph = {}
    for name in LIBRARY if names is None else names:
        graph[name] = {o for mod, _, _ in imports(name, EVERYTHING[name])
                       if (o := owner(mod)) is not None and o != name and o.split(".")[0] == "facevis"}
    return graph


def layer_graph() -> dict[str, dict[str, int]]:
    """``{layer: {imported layer: number of module imports}}``, the arrows of the diagram."""
    out: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    for name, deps in module_graph().items():
        if name == "facevis":
            continue
        a = layer_of(name)
        for d in deps:
            b = layer_of(d)
            if a != b:
                out[a][b] += 1
    return {k: dict(v) for k, v in out.items()}


def layer_violations() -> list[str]:
    """Every import of a higher layer by a lower one, as ``file:line: text``."""
    bad = []
    for name, path in LIBRARY.items():
        if name == "facevis":       # the package exports CylindricalScan and the exceptions
            continue
        for mod, _, line in imports(name, path):
            o = owner(mod)
            if o is None or o.split(".")[0] != "facevis" or o == "facevis":
                continue
            a, b = layer_of(name), layer_of(o)
            if LAYERS.index(b) > LAYERS.index(a):
                bad.append(f"{path.relative_to(ROOT)}:{line}: {name} ({a}) imports {o} ({b})")
    return bad


#: What may import the digital speaker besides itself and the tests: the verb that writes its session,
#: and the docs, which describe it (its numbers and its manifest come from the code).
SPEAKER_USERS = ("facevis_apps.cmd_sample", "docs.conf", "docs._ext.clihelp")


def speaker_imports(allowed=SPEAKER_USERS) -> list[str]:
    """Every import of :mod:`facevis.speaker` from outside it (tests and ``allowed`` modules aside)."""
    return [f"{path.relative_to(ROOT)}:{line}: {name} imports {mod}"
            for name, path in EVERYTHING.items()
            if not name.startswith(("facevis.speaker", "tests.")) and name not in allowed
            for mod, _, line in imports(name, path) if (owner(mod) or "").startswith("facevis.speaker")]


def private_imports() -> list[str]:
    """Every ``_private`` name, or private module of another package, imported across modules (tests aside)."""
    bad = []
    for name, path in EVERYTHING.items():
        if name.startswith("tests."):       # a test may reach into the module it tests
            continue
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for mod, what, line in imports(name, path):
            o = owner(mod)
            if o is None or o == name:
                continue
            private_module = any(p.startswith("_") and not p.startswith("__") for p in o.split(".")[1:])
            if private_module and o.rpartition(".")[0] != package:
                bad.append(f"{path.relative_to(ROOT)}:{line}: {name} imports the private module {o}")
            if what and what.startswith("_") and not what.startswith("__"):
                bad.append(f"{path.relative_to(ROOT)}:{line}: {name} imports the private name {o}.{what}")
    return bad


def cycles(graph=None) -> list[list[str]]:
    """The import cycles of the library: strongly connected components of more than one module (Tarjan)."""
    graph = module_graph() if graph is None else graph
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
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
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def draw(path: Path) -> Path:
    """The diagram of docs/architecture.rst: the layers bottom-up, their modules and the imports between them."""
    import matplotlib

    matplotlib.use("Agg")
    import textwrap

    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

    modules = defaultdict(set)
    for name in LIBRARY:
        parts = name.split(".")
        if name == "facevis" or len(parts) < 2:
            continue
        if name in CORE:
            modules["core"].add(parts[1])
        elif len(parts) > 2:        # a module of a layer, or a package inside it (shown as "markers/")
            modules[parts[1]].add(parts[2] + ("/" if len(parts) > 3 else ""))
    for lay, names in modules.items():
        modules[lay] = {n for n in names if (n + "/") not in names}
    arrows = layer_graph()
    stages = ["io", "fit", "kinematics", "evaluation", "render", "figures", "pipeline"]
    w, gap, h, y0 = 1.55, 0.14, 2.95, 2.45
    span = 7 * w + 6 * gap
    fig, ax = plt.subplots(figsize=(12, 7.8), dpi=150)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=1)       # one data unit is about one inch
    ax.set_xlim(-0.05, span + 0.15)
    ax.set_ylim(-0.1, 8.0)
    ax.axis("off")
    pos = {lay: (0.05 + i * (w + gap), y0) for i, lay in enumerate(stages)}
    pos["core"], pos["speaker"] = (0.05, 0.0), (0.05, 6.75)
    colours = {"core": "#e8e8e8", "speaker": "#f6e3c8"}
    for lay, (x, y) in pos.items():
        wide = lay in ("core", "speaker")
        bw, bh = (span, 1.05) if wide else (w, h)
        ax.add_patch(FancyBboxPatch((x, y), bw, bh, boxstyle="round,pad=0.02,rounding_size=0.08",
                                    fc=colours.get(lay, "#dbe9f6"), ec="#333333", lw=1.0))
        title = "facevis (core)" if lay == "core" else (f"facevis.{lay}" if wide else lay)
        ax.text(x + bw / 2, y + bh - 0.12, title, ha="center", va="top", fontsize=10, weight="bold")
        role = ROLE[lay] if wide else "\n".join(textwrap.wrap(ROLE[lay], 19))
        ax.text(x + bw / 2, y + bh - 0.42, role, ha="center", va="top", fontsize=7.2, style="italic")
        names = sorted(modules[lay])
        if wide:
            ax.text(x + bw / 2, y + bh - 0.7, ",  ".join(names), ha="center", va="top", fontsize=7.5,
                    family="monospace")
        else:
            ax.text(x + bw / 2, y + bh - 0.95, "\n".join(names), ha="center", va="top", fontsize=7.5,
                    family="monospace", linespacing=1.2)
    for i in range(len(stages) - 1):        # the data flow, left to right
        x0 = pos[stages[i]][0] + w
        ax.add_patch(FancyArrowPatch((x0 - 0.02, y0 + h + 0.25), (x0 + gap + 0.3, y0 + h + 0.25),
                                     arrowstyle="-|>", mutation_scale=10, color="#1f5fa8", lw=1.4))
    ax.text(span / 2, y0 + h + 0.42, "data flow: scans -> fit -> kinematics -> evaluation -> render, figures -> "
            "pipeline.   A layer imports only the layers to its left and the core.", ha="center", fontsize=8.5,
            color="#1f5fa8")
    ax.text(span / 2, 6.58, "facevis.speaker may import every layer; nothing outside it imports it "
            "(only the 'facevis sample' verb, and the docs that describe it)", ha="center", va="top", fontsize=8,
            color="#8a5a1c")
    # imports that skip a neighbour: arcs under the boxes, as thick as they are many
    for a, deps in arrows.items():
        for b, n in deps.items():
            if a in stages and b in stages and stages.index(a) - stages.index(b) > 1:
                xa, xb = pos[a][0] + w * 0.6, pos[b][0] + w * 0.4
                ax.add_patch(FancyArrowPatch((xa, y0 - 0.03), (xb, y0 - 0.03), connectionstyle="arc3,rad=-0.18",
                                             arrowstyle="-|>", mutation_scale=7, color="#777777",
                                             lw=0.5 + 0.2 * min(n, 8), alpha=0.75))
    ax.text(span / 2, 1.12, "grey arcs: imports that skip a layer (thicker: more modules); every layer also "
            "imports the core", ha="center", fontsize=7.5, color="#555555")
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def main(argv=None) -> int:
    """Print the layer imports and every broken rule; exit status 1 when any rule is broken."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--figure", type=Path, help="write the diagram to this PNG")
    args = ap.parse_args(argv)
    for a, deps in sorted(layer_graph().items(), key=lambda kv: LAYERS.index(kv[0])):
        print(f"{a:>10} imports " + ", ".join(f"{b} ({n})" for b, n in
                                               sorted(deps.items(), key=lambda kv: LAYERS.index(kv[0]))))
    problems = layer_violations() + speaker_imports() + private_imports() + [f"cycle: {c}" for c in cycles()]
    for p in problems:
        print(p)
    if args.figure:
        print(f"wrote {draw(args.figure)}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
