"""Local Sphinx extension of the facevis docs.

``.. facevis-cli::``
    Imports :func:`facevis_apps.cli.build_parser` and emits the ``--help`` text of the
    top-level parser and of every verb and sub-verb, found by walking the argparse
    sub-parsers recursively, so verbs added later appear without editing the page.
    Each command gets its own section (``facevis``, ``facevis scan``,
    ``facevis scan info``, ...) with the help as a literal block.  The text is formatted at
    the fixed width ``facevis_cli_width`` (conf.py), whatever the terminal.
    Option ``:width:`` overrides that width for one directive.

``.. facevis-api::``
    The whole Python API, package by package in the order of the layers
    (tools/architecture.py): a section per package with its docstring, and in it an
    ``.. automodule::`` with ``:members:`` for every module found in the package's folder, so
    a module added later appears without editing the page.  A module that fails to import
    fails the build (with ``-W``) and names the module and the error: the page never
    silently loses a module.

The architecture diagram
    ``docs/_generated/architecture.png`` is drawn from the imports of the code
    (tools/architecture.py) when the build starts, so the architecture page cannot drift
    from the code.

``.. facevis-sample-manifest::``
    The digital speaker's ``session.toml`` as a TOML literal block: the shipped
    ``sample_data/digital_speaker/session.toml`` when it exists, else the text the generator
    writes (``facevis.speaker.build.session_toml``), so the example is never out of date.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import importlib.util
import os
import sys

from docutils import nodes
from docutils.parsers.rst import directives
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import nested_parse_with_titles


@contextlib.contextmanager
def _columns(width: int):
    """Fix the width argparse formats help at (it asks shutil.get_terminal_size, which reads COLUMNS).

    NO_COLOR keeps the colour codes of newer Pythons' argparse out of the text.
    """
    fixed = {"COLUMNS": str(width), "NO_COLOR": "1"}
    old = {k: os.environ.get(k) for k in fixed}
    os.environ.update(fixed)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def walk_parsers(parser: argparse.ArgumentParser, words: tuple[str, ...] = ()):
    """Yield ``(words, parser)`` for ``parser`` and every sub-parser below it, depth first.

    ``words`` are the verbs leading to the parser (empty for the top level).  Aliases of a
    verb (the same parser object under another name) are listed once, under its first name.
    """
    yield words, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            seen: set[int] = set()
            for name, sub in action.choices.items():
                if id(sub) in seen:
                    continue
                seen.add(id(sub))
                yield from walk_parsers(sub, (*words, name))


def cli_help(width: int) -> list[tuple[str, str]]:
    """``[(command, help text), ...]`` of the facevis CLI, top level first."""
    from facevis_apps.cli import build_parser

    with _columns(width):
        parser = build_parser()
        out = []
        for words, p in walk_parsers(parser):
            out.append((" ".join((parser.prog, *words)), p.format_help().rstrip() + "\n"))
    return out


def _cli_sources() -> list[str]:
    """Files of the CLI package, so that Sphinx re-reads the page when a verb changes."""
    mod = sys.modules.get("facevis_apps")
    if mod is None or not getattr(mod, "__path__", None):
        return []
    files = []
    for d in mod.__path__:
        with contextlib.suppress(OSError):
            files += [os.path.join(d, f) for f in sorted(os.listdir(d)) if f.endswith(".py")]
    return files


class FacevisCliDirective(SphinxDirective):
    has_content = False
    option_spec = {"width": directives.positive_int}

    def run(self):
        width = self.options.get("width", self.config.facevis_cli_width)
        try:
            helps = cli_help(width)
        except Exception as exc:  # report where, and let -W fail the build
            raise self.error(f"facevis-cli: cannot build the CLI parser: {type(exc).__name__}: {exc}") from exc
        for f in _cli_sources():
            self.env.note_dependency(f)
        result = []
        for command, text in helps:
            section = nodes.section()
            section["ids"].append(nodes.make_id(f"cli-{command}"))
            section["names"].append(nodes.fully_normalize_name(command))
            self.state.document.note_implicit_target(section, section)
            section += nodes.title(command, "", nodes.literal(command, command))
            block = nodes.literal_block(text, text)
            block["language"] = "text"
            section += block
            result.append(section)
        return result


def api_modules() -> list[tuple[str, str, list[str]]]:
    """``[(package, its docstring, [modules])]`` of facevis in layer order (modules from the folders)."""
    arch = _architecture()
    core = [m for m in arch.CORE if m in arch.LIBRARY and m != "facevis._version"]
    out = [("facevis", "The core modules: what every layer may import.", core)]
    for layer in arch.LAYERS[1:]:
        package = f"facevis.{layer}"
        mods = sorted(m for m in arch.LIBRARY if m.startswith(package + "."))
        doc = importlib.import_module(package).__doc__ or ""
        out.append((package, doc, mods))
    return out


def _architecture():
    spec = importlib.util.spec_from_file_location(
        "facevis_architecture_tool", os.path.join(os.path.dirname(__file__), "..", "..", "tools", "architecture.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class FacevisApiDirective(SphinxDirective):
    has_content = False

    def run(self):
        try:
            packages = api_modules()
        except Exception as exc:
            raise self.error(f"facevis-api: cannot list the modules: {type(exc).__name__}: {exc}") from exc
        lines = []
        for package, doc, mods in packages:
            title = f"``{package}``"
            lines += [title, "-" * len(title), ""]
            lines += [ln.strip() for ln in doc.strip().splitlines()] + [""]
            for m in mods:
                try:
                    importlib.import_module(m)
                except Exception as exc:  # report which module, and let -W fail the build
                    raise self.error(f"facevis-api: {m} does not import: {type(exc).__name__}: {exc}") from exc
                sub = f"``{m}``"
                lines += [sub, "~" * len(sub), "", f".. automodule:: {m}", "   :members:", ""]
        rst = StringList(lines, source=self.get_source_info()[0])
        container = nodes.section()
        container.document = self.state.document
        nested_parse_with_titles(self.state, rst, container)
        return container.children


def draw_architecture(app) -> None:
    """Draw docs/_generated/architecture.png from the code's imports (at ``builder-inited``)."""
    out = os.path.join(app.srcdir, "_generated")
    os.makedirs(out, exist_ok=True)
    _architecture().draw(os.path.join(out, "architecture.png"))


def sample_manifest() -> tuple[str, str]:
    """``(text, origin)`` of the digital speaker's manifest (see the module docstring)."""
    from pathlib import Path

    shipped = Path(__file__).resolve().parents[2] / "sample_data" / "digital_speaker" / "session.toml"
    if shipped.is_file():
        return shipped.read_text(encoding="utf-8"), str(shipped)
    from facevis.conventions import BASIS_SHAPES
    from facevis.speaker import build
    from facevis.speaker.layout import FACE_MARKERS, HEAD_MARKERS

    text = build.session_toml(list(BASIS_SHAPES), list(FACE_MARKERS), list(HEAD_MARKERS), True)
    return text, build.__file__


class FacevisSampleManifestDirective(SphinxDirective):
    has_content = False

    def run(self):
        try:
            text, origin = sample_manifest()
        except Exception as exc:
            raise self.error(f"facevis-sample-manifest: {type(exc).__name__}: {exc}") from exc
        self.env.note_dependency(origin)
        block = nodes.literal_block(text, text)
        block["language"] = "toml"
        return [block]


def setup(app):
    app.add_config_value("facevis_cli_width", 100, "env")
    app.add_directive("facevis-cli", FacevisCliDirective)
    app.add_directive("facevis-api", FacevisApiDirective)
    app.connect("builder-inited", draw_architecture)
    app.add_directive("facevis-sample-manifest", FacevisSampleManifestDirective)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
