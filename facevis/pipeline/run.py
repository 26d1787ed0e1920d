"""The whole run: fit, solve, animate, compare, figures, report.

:func:`run_pipeline` is ``facevis run``: every stage on a session into one
folder (documented in ``docs/run.rst``); its figures are made by
:func:`facevis.pipeline.figures.make_figures` (``facevis figures``), and
:func:`compress_run` adds the via-point compression of its markers.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

import numpy as np

from facevis.errors import InputError

__all__ = ["compress_run", "run_pipeline"]

log = logging.getLogger(__name__)


def compress_run(session, out, tol: float, *, components=None, solve_options: dict | None = None,
                 show_progress=None) -> dict:
    """Compress the recording to via points and solve it again; how far the face moves from the uncompressed one.

    Needs ``out/fit`` and ``out/solve`` (the uncompressed solve).  Writes
    ``out/compress/`` (see :func:`run_pipeline`) and returns the numbers.
    """
    from facevis.evaluation.reference import evaluate_solution
    from facevis.figures.viapoints import write_compression_figures
    from facevis.io.markers import read_markers, write_markers
    from facevis.kinematics.solve import solve_session
    from facevis.kinematics.viapoints import compress_markers, write_via_points
    from facevis.render.animation import load_animation

    out = Path(out)
    options = dict(solve_options or {})
    source = options.pop("markers", None) or session.markers
    markers = read_markers(source)
    via = compress_markers(markers, tol=tol, components=components, show_progress=show_progress)
    folder = out / "compress"
    folder.mkdir(parents=True, exist_ok=True)
    write_via_points(via, folder / "via_points.json")
    write_markers(via.reconstruct(), folder / "reconstructed.trc")
    figs = write_compression_figures(markers, via, folder, show_progress=show_progress)
    solve_session(session, folder, markers=folder / "reconstructed.trc", fit_dir=out / "fit", time_series=False,
                  truth_of=source, evaluate=evaluate_solution, show_progress=show_progress, **options)
    plain, packed = load_animation(session, out / "solve"), load_animation(session, folder / "solve")
    d2 = []
    for k in range(plain.times.size):
        a, b = plain.points(k, frame="head"), packed.points(k, frame="head")
        if np.all(np.isfinite(a)) and np.all(np.isfinite(b)):
            d2.append(np.sum((a - b) ** 2, axis=1))
    d = np.sqrt(np.concatenate(d2)) if d2 else np.array([np.nan])
    dw = packed.weights - plain.weights
    s = via.stats
    result = {"tolerance_mm": float(tol), "components": s.get("components"), "ratio": s["ratio"],
              "n_via": s["n_via"], "numbers_in": s["numbers_in"], "numbers_kept": s["numbers_kept"],
              "trajectory_rms_mm": s["rms_mm"], "trajectory_max_mm": s["max_mm"],
              "face_difference_mm": {"rms": float(np.sqrt(np.mean(d ** 2))), "p95": float(np.percentile(d, 95)),
                                     "max": float(d.max()), "frames": len(d2)},
              "weights_difference_rms": float(np.sqrt(np.nanmean(dw ** 2))),
              "figures": {k: str(Path(v).relative_to(out)) for k, v in figs.items()}}
    log.info("compressed %s: %.1fx at %.3f mm RMS (%d via points); the face moves %.3f mm RMS from the "
             "uncompressed one", source, s["ratio"], s["rms_mm"], s["n_via"], result["face_difference_mm"]["rms"])
    return result


def run_pipeline(session, out: str | os.PathLike, *, fit_method: str = "beier-neely", crosscheck: bool = True,
                 solve_options: dict | None = None, times=None, video: bool = True, overlay: bool = False,
                 panels=None, compress: float | None = None, compress_components=None, check: bool = True,
                 tolerance: float | None = None, show_progress=None) -> dict:
    """Every stage on a session into ``out``: fit, solve, animate, compare, figures, report.

    Writes ``out/fit/`` (with its heatmaps and histograms of
    :func:`facevis.pipeline.figures.fit_figures`, ``tolerance`` their neutral
    band in mm), ``out/solve/``, ``out/animation.mp4`` (H.264 + AAC,
    at the marker rate), ``out/compare.mp4`` (side by side with the video,
    when the session has one; with ``overlay`` the video panel also shows the
    projected wireframe and markers; ``panels`` chooses its panels, see
    :func:`facevis.render.animation.render_compare`), ``out/figures/``, ``out/report.json``
    and ``out/report.html``.  Returns the report.

    With ``compress`` (a tolerance in mm) the recording's trajectories are
    also compressed to via points (:mod:`facevis.kinematics.viapoints`, joint mode,
    ``compress_components`` principal components or none) into
    ``out/compress/`` (``via_points.json``, ``reconstructed.trc``, the sweep
    and trajectory figures) and solved again from the reconstruction
    (``out/compress/solve/``, on the same fit); the two videos are then
    driven by the compressed trajectories, and the report's
    ``compression`` section gives the ratio, the trajectory error and the
    difference of the synthesized face to the uncompressed one (mm, over
    every vertex and frame).

    With ``check`` (the default) every input is read and checked first
    (:func:`facevis.pipeline.validate.check_session`, with the solve options and the
    figure times), so bad input fails before any stage writes anything.
    """
    from facevis.evaluation.reference import evaluate_solution
    from facevis.files import write_json
    from facevis.fit.stage import fit_session
    from facevis.kinematics.solve import solve_session
    from facevis.pipeline.figures import fit_figures, make_figures
    from facevis.pipeline.report import report_numbers, write_report_html
    from facevis.render.animation import render_animation, render_compare

    if check:
        from facevis.pipeline.validate import check_session, check_solve_options

        check_solve_options(n_shapes=len(session.shapes), **(solve_options or {}))
        check_session(session, stages=("fit", "solve", "video") if video else ("fit", "solve"),
                      markers=(solve_options or {}).get("markers"), times=times, show_progress=show_progress)
    if compress is not None and compress_components not in (None, "auto"):
        from facevis.io.markers import read_markers

        source = (solve_options or {}).get("markers") or session.markers
        available = 3 * read_markers(source).n_markers
        if not 1 <= int(compress_components) <= available:
            raise InputError(f"--compress-components {compress_components}: expected 'auto' or 1..{available} "
                             f"(3 per marker of {source})")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    timing = {}
    t0 = time.perf_counter()
    fit_report = fit_session(session, out, method=fit_method, crosscheck=crosscheck, show_progress=show_progress)
    timing["fit_s"] = time.perf_counter() - t0
    t6 = time.perf_counter()
    fit_figures(session, out, tolerance=tolerance)
    timing["fit_figures_s"] = time.perf_counter() - t6
    t1 = time.perf_counter()
    solve_report = solve_session(session, out, evaluate=evaluate_solution, show_progress=show_progress,
                                 **(solve_options or {}))
    timing["solve_s"] = time.perf_counter() - t1
    extra = {"outputs": {}}
    drive = out / "solve"
    if compress is not None:
        t5 = time.perf_counter()
        extra["compression"] = compress_run(session, out, compress, components=compress_components,
                                            solve_options=solve_options, show_progress=show_progress)
        timing["compress_s"] = time.perf_counter() - t5
        drive = out / "compress" / "solve"
    if video:
        t2 = time.perf_counter()
        extra["outputs"]["animation"] = render_animation(session, drive, out / "animation.mp4",
                                                         show_progress=show_progress)
        timing["animation_s"] = time.perf_counter() - t2
        if session.video is not None and session.camera is not None:
            t3 = time.perf_counter()
            extra["outputs"]["compare"] = render_compare(session, drive, out / "compare.mp4",
                                                         overlay=overlay, show_progress=show_progress,
                                                         **({"panels": panels} if panels else {}))
            timing["compare_s"] = time.perf_counter() - t3
    t4 = time.perf_counter()
    figs = make_figures(session, out, times=times, show_progress=show_progress)
    if compress is not None:
        figs = {**figs, "compression_sweep": out / "compress" / "sweep.png",
                "compression_trajectory": out / "compress" / "trajectory.png"}
    timing["figures_s"] = time.perf_counter() - t4
    extra["timing"] = timing
    extra["figures"] = {k: str(v.relative_to(out)) for k, v in figs.items()}
    report = report_numbers(fit_report, solve_report, extra=extra)
    write_json(out / "report.json", report)
    write_report_html(report, figs, out / "report.html", title=f"facevis run: {session.name}",
                      sentence=session.sentence or None)
    return report
