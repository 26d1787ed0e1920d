"""Sphinx configuration of the facevis documentation (``make docs``; warnings are errors)."""

from __future__ import annotations

import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
# The package itself (when the docs are built from a checkout without `pip install -e .`)
# and the local extensions in docs/_ext.
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(DOCS / "_ext"))

from facevis import __version__  # noqa: E402

project = "facevis"
author = "the facevis authors"
copyright = "the facevis authors"
version = ".".join(__version__.split(".")[:2])
release = __version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
    "clihelp",
]

# numpydoc-style docstrings through napoleon
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_preprocess_types = False
# shape specs such as "(n_frames, n_shapes)" in parameter types are not references to attributes of the
# same name (MarkerData.n_frames, WeightSolution.n_frames ...)
suppress_warnings = ["ref.python"]

autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "show-inheritance": True}
# No autodoc_mock_imports: the documented modules import no rendering, video or GUI code at
# import time (docs: architecture), so autodoc imports them as they are.

nitpicky = False
exclude_patterns = ["_build"]
templates_path: list[str] = []

html_theme = "furo"
html_title = f"facevis {release}"
html_static_path = ["_static"]

# The CLI help is rendered at a fixed width so that the page does not depend on the terminal.
facevis_cli_width = 100

# Numbers the pages quote from the generator, taken from the code (and the shipped session) so
# that they cannot drift from it: |name| in any page.


def _speaker_facts() -> dict[str, str]:
    import json
    import math

    from facevis.speaker import build
    from facevis.speaker.scanner import ScannerModel

    m = ScannerModel()
    facts = {
        "scanner_nlg": m.nlg, "scanner_nlt": m.nlt,
        "scanner_lgincr_urad": m.lgincr_urad, "scanner_ltincr_um": m.ltincr_um,
        "scanner_rshift": m.rshift, "scanner_step_um": 2**m.rshift,
        "scanner_noise_mm": f"{m.noise_mm:g}",
        "scanner_elevation_deg": f"{math.degrees(m.camera_elevation):.0f}",
        "scanner_max_incidence_deg": f"{math.degrees(m.max_incidence):.0f}",
        "scanner_cut_half_width_rad": f"{m.cut_half_width:g}",
        "scanner_cut_half_width_deg": f"{math.degrees(m.cut_half_width):.0f}",
        "scanner_cut_height_lo": f"{m.cut_height[0]:g}", "scanner_cut_height_hi": f"{m.cut_height[1]:g}",
        "mark_error_mm": f"{build.MARK_ERROR_MM:g}", "marker_noise_mm": f"{build.MARKER_NOISE_MM:g}",
    }
    shipped = ROOT / "sample_data" / "digital_speaker" / "generic" / "contours.json"
    if shipped.is_file():
        contours = json.loads(shipped.read_text())
    else:  # before the session is generated: build the mesh (a few seconds)
        from facevis.speaker.generic import build_generic_mesh

        contours = build_generic_mesh().contours_json()
    features = {n for c in contours["contours"].values() for n in c["nodes"]} | set(contours["markers"].values())
    facts.update(generic_n_nodes=contours["n_nodes"], generic_n_triangles=contours["n_triangles"],
                 generic_n_features=len(features))
    return {k: str(v) for k, v in facts.items()}


rst_prolog = "\n".join(f".. |{k}| replace:: {v}" for k, v in _speaker_facts().items()) + "\n"
