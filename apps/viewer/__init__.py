"""The facevis browser viewer: a run inspected in the browser, in sync with its video and audio.

A trame application (trame-vtk for the 3D views, rendered on the server
with VTK and streamed as images, trame-vuetify for the page).  Three tabs:

Animation
    The synthesized face (textured, or the marker-based error heatmap with
    its colour bar; marker glyphs and error vectors on demand; colormap and
    scale), the original video frame of the same time beside it, the
    weights of the basis shapes and the audio waveform with a time cursor,
    and the timeline: a slider, frame stepping, a jump to a time, play and
    pause with the recording's audio playing in the browser (the audio
    clock drives the frames).
Scans
    The basis scans, each coloured by its signed distance to its fitted
    mesh (the fit heatmap, one scale), and the run's heatmap grid.
Marks
    The feature-mark editor: a scan's texture unwrapped in (theta, height)
    with its feature contours and marker points; drag them, save the marks
    (the same file format, into ``RUN/view/marks/``: the session's files are
    never overwritten), refit that scan and see its fit heatmap change.
    Points of a low confidence (automatic marks) are drawn hollow and
    counted in the editor's note; a point dragged gets confidence 1.

Export: the current 3D view as PNG and the figure set, into
``RUN/view/exports/``, offered as downloads.

Safety: the server binds 127.0.0.1 unless told otherwise; the only folder
it serves is ``RUN/view/`` (media it writes itself: the audio, exports);
everything else reaches the page through the trame state; names from the
page (a scan) are checked against the session; a damaged file shows an
error in the page and the server stays up.

The package, by concern:

:mod:`facevis_apps.viewer.data`
    Everything that is not the page: the run folder of a path (made when
    incomplete), images and figures as ``data:`` URLs, the weights and
    waveform plots, the mark editor's unwrapped texture and the conversions
    between marks and the editor's points.  No trame: tested on its own.
:mod:`facevis_apps.viewer.ui`
    :class:`FaceViewer`, the trame application: its state, its 3D scenes,
    its page and the callbacks of its controls.
``playback.js``
    The page's own JavaScript (package data, read when the page is built):
    the audio clock drives the frames while the recording plays, and the
    server's play, pause and seek requests reach the audio element.

The names the command line (``facevis view``), the tools and the tests use
are imported here: ``from facevis_apps.viewer import FaceViewer, resolve_run``.
"""

from .data import (
    contour_polylines,
    drop_point,
    dropped_point,
    editor_image,
    low_confidence_count,
    marks_to_points,
    missing_run_files,
    points_to_marks,
    resolve_run,
    time_plots,
)
from .ui import COLORMAPS, VIEW_SIZE, FaceViewer

__all__ = ["COLORMAPS", "VIEW_SIZE", "FaceViewer", "contour_polylines", "drop_point", "dropped_point", "editor_image",
           "low_confidence_count", "marks_to_points", "missing_run_files", "points_to_marks", "resolve_run",
           "time_plots"]
