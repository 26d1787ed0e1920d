"""The whole run and the figure set: fit, solve, animate, compare, figures, report.

:func:`run_pipeline` is ``facevis run``: every stage on a session into one
folder (documented in ``docs/run.rst``); :func:`make_figures` is
``facevis figures``.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from pathlib import Path

import numpy as np

from facevis.errors import InputError

__all__ = ["compress_run", "make_figures", "run_pipeline"]

log = logging.getLogger(__name__)


def _error_figures(session, result, fig_dir, phonemes) -> dict[str, Path]:
    """The error figures: the marker-based heatmap of the worst-fitted frame, and the estimate against the truth.

    The frame is the worst-fitted one at a lip closure when the timeline is
    known (the digital speaker), else over the whole recording; on the
    digital speaker the estimate is also held against the true error.
    """
    from facevis.render.animation import animation_scale, load_animation, marker_field
    from facevis.render.errors import render_error_comparison, render_error_heatmap

    data = load_animation(session, result)
    res = result.marker_errors()
    seen = np.isfinite(res)
    n = seen.sum(axis=1)
    sum_sq = (np.where(seen, res, 0.0) ** 2).sum(axis=1)
    rms = np.full(len(res), np.nan)
    rms[n > 0] = np.sqrt(sum_sq[n > 0] / n[n > 0])
    window = np.zeros(len(data.times), bool)
    for ph, a, b in phonemes or []:
        if ph in ("b", "m"):
            window |= (data.times >= a) & (data.times <= b)
    pick = np.where(window & np.isfinite(rms), rms, -np.inf) if window.any() else np.where(np.isfinite(rms), rms, -1)
    k = int(np.argmax(pick))
    vmax = animation_scale(data)
    mesh = data.basis_meshes[0].copy(deep=True)
    mesh.points = data.points(k, frame="head")
    figs = {}
    render_error_heatmap(mesh, marker_field(data, k), markers_measured=np.asarray(data.markers.positions[k]),
                         markers_synth=mesh.points[data.marker_nodes], labels=list(data.markers.names), vmax=vmax,
                         title=f"marker-based error at t = {data.times[k]:.2f} s", window_size=(1200, 1500),
                         path=fig_dir / "error_heatmap.png")
    figs[f"Marker-based error field at t = {data.times[k]:.2f} s (white: measured markers, black: synthesized)"] = (
        fig_dir / "error_heatmap.png")
    if session.truth_applies(result.recording) and (session.truth / "model.json").is_file():
        from facevis.evaluation.fields import speaker_error_frames

        e = speaker_error_frames(session, result, frames=[k])[0]
        render_error_comparison(e["mesh"], e["estimate"], e["held_out"], e["truth"],
                                markers_measured=e["markers_measured"], markers_synth=e["markers_synth"],
                                vmax=vmax, path=fig_dir / "error_comparison.png",
                                title=f"the marker-based estimate against the truth, t = {e['time_s']:.2f} s")
        figs["Error estimate, held-out estimate and true error (digital speaker)"] = fig_dir / "error_comparison.png"
    return figs


def make_figures(session, out: str | os.PathLike, *, times=None, dest: str | os.PathLike | None = None,
                 show_progress=None) -> dict[str, Path]:
    """The figure set of a solved run in ``out/figures/`` (PNG at 300 dpi; plots also as PDF).

    ``out`` must hold ``solve/`` (and ``fit/`` for the fit heatmaps).  ``times``
    are the marker-clock times of the frame grid (default the paper's
    0.00, 1.17, 2.43, 3.20 s when the recording spans them, else four frames
    spread over it).  ``dest``: write ``figures/`` there instead of into
    ``out`` (a staging folder).  Returns caption -> PNG path.
    """
    from facevis.figures.timeseries import (
        PAPER_TIMES_S,
        frame_grid,
        plot_lip_gap,
        plot_marker_errors,
        plot_waveform,
        plot_weights,
        read_phonemes,
    )
    from facevis.io.audio import read_wav
    from facevis.io.video import VideoSource
    from facevis.kinematics.solve import read_solve
    from facevis.pipeline.validate import check_times
    from facevis.render.animation import render_frames

    out = Path(out)
    solve_dir = out / "solve"
    result = read_solve(solve_dir, session=session)
    t_rec = result.times
    if times is None:
        inside = all(t_rec[0] - 1e-9 <= tt <= t_rec[-1] + 1e-9 for tt in PAPER_TIMES_S)
        times_grid = list(PAPER_TIMES_S) if inside else [float(t_rec[k]) for k in
                                                          np.linspace(0, t_rec.size - 1, 4).round().astype(int)]
    else:
        times_grid = [float(tt) for tt in times]
    times_grid = check_times(times_grid, float(t_rec[0]), float(t_rec[-1]))
    fig_dir = Path(out if dest is None else dest) / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    phonemes = None
    truth_applies = session.truth_applies(result.recording)
    if truth_applies and (session.truth / "phonemes.csv").is_file():
        phonemes = read_phonemes(session.truth / "phonemes.csv")
    figs: dict[str, Path] = {}

    def both(fn, name, *args, **kw):
        for ext in (".png", ".pdf"):
            fn(*args, fig_dir / f"{name}{ext}", **kw)
        return fig_dir / f"{name}.png"

    if session.audio is not None:
        samples, rate = read_wav(session.audio)
        figs["Audio waveform (Fig. 9)"] = both(plot_waveform, "waveform", samples, rate,
                                               start_time_s=session.audio_start_s, phonemes=phonemes)
    figs["Blend weights of the basis shapes (Fig. 10)"] = both(plot_weights, "weights", result.times, result.weights,
                                                                list(result.shapes), phonemes=phonemes)
    t, names = result.times, list(result.names)
    synth, measured = result.synthesized_markers(), np.asarray(result.markers.positions)
    err, held = result.marker_errors(), result.held_out
    figs["Marker error over time, fit and held out"] = both(plot_marker_errors, "marker_errors", t, err, names,
                                                             held_out=held, phonemes=phonemes)
    if "ULC" in names and "LLC" in names:
        u, lo = names.index("ULC"), names.index("LLC")
        figs["Lip gap: measured and synthesized"] = both(
            plot_lip_gap, "lip_gap", t, np.linalg.norm(measured[:, u] - measured[:, lo], axis=1),
            np.linalg.norm(synth[:, u] - synth[:, lo], axis=1), phonemes=phonemes)
    if session.video is not None:
        video = VideoSource.from_session(session)
        originals = [video.frame_at(tt)[1] for tt in times_grid]
        synthesized = render_frames(session, result, times_grid)
        frame_grid(originals, synthesized, times_grid, fig_dir / "frames.png")
        figs["Original frames against synthesized ones (Fig. 11)"] = fig_dir / "frames.png"
    figs.update(_error_figures(session, result, fig_dir, phonemes))
    if (out / "fit" / "heatmaps.png").is_file():
        shutil.copyfile(out / "fit" / "heatmaps.png", fig_dir / "fit_heatmaps.png")
        figs["Fit: scans coloured by their distance to the fitted meshes"] = fig_dir / "fit_heatmaps.png"
    return figs


def compress_run(session, out, tol: float, *, components=None, solve_options: dict | None = None,
                 show_progress=None) -> dict:
    """Compress the recording to via points and solve it again; how far the face moves from the uncompressed one.

    Needs ``out/fit`` and ``out/solve`` (the uncompressed solve).  Writes
    ``out/compress/`` (see :func:`run_pipeline`) and returns the numbers.
    """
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
                  truth_of=source, show_progress=show_progress, **options)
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
                 show_progress=None) -> dict:
    """Every stage on a session into ``out``: fit, solve, animate, compare, figures, report.

    Writes ``out/fit/``, ``out/solve/``, ``out/animation.mp4`` (H.264 + AAC,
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
    from facevis.files import atomic_path
    from facevis.fit.stage import fit_session
    from facevis.kinematics.solve import solve_session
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
    t1 = time.perf_counter()
    solve_report = solve_session(session, out, show_progress=show_progress, **(solve_options or {}))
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
    with atomic_path(out / "report.json") as tmp:
        tmp.write_text(json.dumps(report, indent=1, allow_nan=False) + "\n")
    write_report_html(report, figs, out / "report.html", title=f"facevis run: {session.name}",
                      sentence=session.sentence or None)
    return report
