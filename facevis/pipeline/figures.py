"""The figures of a run, made from the folders the stages wrote (the stages themselves render nothing).

:func:`fit_figures` draws ``fit/heatmaps.png`` and ``fit/histogram.png``
from a fit folder (:func:`facevis.fit.stage.fit_session`): ``facevis fit``
and ``facevis run`` chain it after the fit, so a fit needs no OpenGL unless
its pictures are asked for.  :func:`make_figures` writes the figure set of a
solved run (``facevis figures``, and the last step of ``facevis run``), with
:func:`error_figures` for its error heatmaps.
"""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

import numpy as np

__all__ = ["FIT_FIGURES", "FOLD_PICTURE", "error_figures", "fit_distances", "fit_figures", "fold_figure",
           "make_figures"]

log = logging.getLogger(__name__)

#: The files :func:`fit_figures` writes into the fit folder, by caption.
FIT_FIGURES = {"Fit: scans coloured by their distance to the fitted meshes": "heatmaps.png",
               "Fit: distributions of the scan-to-mesh distances": "histogram.png"}


def fit_distances(scan, fitted) -> np.ndarray:
    """The signed distances (mm) of a scan's face-region samples to its fitted mesh.

    The samples are those of :func:`facevis.fit.quality.face_region`, the
    distances :func:`facevis.fit.quality.scan_to_mesh_distance`: the numbers
    of the fit report and of the histograms.
    """
    from facevis.conventions import cylindrical_to_cartesian
    from facevis.fit.quality import face_region, scan_to_mesh_distance

    lg, lt = np.nonzero(face_region(scan, fitted))
    return scan_to_mesh_distance(cylindrical_to_cartesian(scan.theta[lg], scan.height[lt], scan.radius[lg, lt]),
                                 fitted)


#: The name of the picture of a fold, written into the output folder when the marks of ``<scan>`` fold the mesh.
FOLD_PICTURE = "fit_fold_{scan}.png"


def fold_figure(session, error, out: str | os.PathLike) -> Path | None:
    """The picture of a fit that folds: ``out/fit_fold_<scan>.png`` (:func:`facevis.figures.fit.plot_fold_conflict`).

    Parameters
    ----------
    session : Session
    error : facevis.fit.morph.FoldError
        As :func:`facevis.fit.stage.fit_session` raises it (with its ``conflict``).
    out : path-like
        The output folder of the run (created if needed).

    Returns
    -------
    pathlib.Path or None
        The picture, or None when the error carries no conflict to draw.
    """
    from facevis.figures.fit import plot_fold_conflict

    conflict = getattr(error, "conflict", None)
    if conflict is None or not conflict.scan:
        return None
    scan = session.read_scan(conflict.scan)
    path = Path(out) / FOLD_PICTURE.format(scan=conflict.scan)
    path.parent.mkdir(parents=True, exist_ok=True)
    return plot_fold_conflict(conflict, path, texture=scan.texture, theta=scan.theta, height=scan.height)


def fit_figures(session, out: str | os.PathLike, *, tolerance: float | None = None,
                show_progress=None) -> dict[str, Path]:
    """Draw the fit's heatmaps and histograms from ``out/fit/`` into the same folder.

    Reads the fitted mesh of every basis shape (``out/fit/<shape>.vtp``) and
    the session's scans, and writes ``out/fit/heatmaps.png``
    (:func:`facevis.render.fit.render_fit_heatmaps`: every scan's face region
    coloured by its signed distance to its fitted mesh, one shared scale)
    and ``out/fit/histogram.png`` (:func:`facevis.figures.fit.plot_fit_histograms`
    of the same distances), atomically.

    Parameters
    ----------
    session : Session
    out : str or os.PathLike
        The folder that holds ``fit/`` (a run folder, or its staging folder).
    tolerance : float, optional
        Draw ``|distance| <= tolerance`` mm in neutral grey (and shade it in the histograms).
    show_progress : bool, optional
        Progress bar over the scans.

    Returns
    -------
    dict of str to pathlib.Path
        Caption -> file (:data:`FIT_FIGURES`).

    Raises
    ------
    InputError
        A fitted mesh that is missing or unreadable, or a tolerance outside
        the colour scale.
    """
    from facevis.figures.fit import plot_fit_histograms
    from facevis.fit.stage import read_fitted_mesh
    from facevis.progress import progress
    from facevis.render.fit import render_fit_heatmaps

    folder = Path(out) / "fit"
    items, distances = [], {}
    for name in progress(session.shapes, desc="fit figures", enable=show_progress):
        scan = session.read_scan(name)
        fitted = read_fitted_mesh(folder / f"{name}.vtp")
        distances[name] = fit_distances(scan, fitted)
        items.append((name, scan, fitted))
    paths = {caption: folder / name for caption, name in FIT_FIGURES.items()}
    heatmaps, histogram = paths.values()
    render_fit_heatmaps(items, heatmaps, tolerance=tolerance)
    plot_fit_histograms(distances, histogram, tolerance=tolerance)
    log.debug("fit figures: %s, %s", heatmaps, histogram)
    return paths


def error_figures(session, result, fig_dir, phonemes) -> dict[str, Path]:
    """The error figures: the marker-based heatmap of the worst-fitted frame, and the estimate against the truth.

    The frame is the worst-fitted one at a lip closure when the session's
    phonemes mark any (:data:`facevis.conventions.BILABIALS`), else over the
    whole recording; when the session has a reference surface that describes
    the recording, the estimate is also held against the true error.
    """
    from facevis.conventions import BILABIALS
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
        if ph in BILABIALS:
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
                         front=data.front, up=data.up, path=fig_dir / "error_heatmap.png")
    figs[f"Marker-based error field at t = {data.times[k]:.2f} s (white: measured markers, black: synthesized)"] = (
        fig_dir / "error_heatmap.png")
    if session.truth_surface is not None and session.truth_applies(result.recording):
        from facevis.evaluation.reference import reference_error_frames

        e = reference_error_frames(session, result, frames=[k])[0]
        render_error_comparison(e["mesh"], e["estimate"], e["held_out"], e["truth"],
                                markers_measured=e["markers_measured"], markers_synth=e["markers_synth"],
                                vmax=vmax, front=data.front, up=data.up, path=fig_dir / "error_comparison.png",
                                title=f"the marker-based estimate against the truth, t = {e['time_s']:.2f} s")
        figs["Error estimate, held-out estimate and true error (the session's reference)"] = (
            fig_dir / "error_comparison.png")
    return figs


def make_figures(session, out: str | os.PathLike, *, times=None, dest: str | os.PathLike | None = None,
                 show_progress=None) -> dict[str, Path]:
    """The figure set of a solved run in ``out/figures/`` (PNG at 300 dpi; plots also as PDF).

    ``out`` must hold ``solve/`` (and ``fit/`` for the fit heatmaps).  ``times``
    are the marker-clock times of the frame grid (default
    :func:`facevis.figures.timeseries.default_frame_times`: the paper's 0.00,
    1.17, 2.43, 3.20 s when the recording spans them, else four frames spread
    over it).  The lip gap is drawn when the session names its two lip
    markers (``session.lip_markers``).  ``dest``: write ``figures/`` there instead of into
    ``out`` (a staging folder).  Returns caption -> PNG path.
    """
    from facevis.figures.timeseries import (
        default_frame_times,
        frame_grid,
        plot_lip_gap,
        plot_marker_errors,
        plot_waveform,
        plot_weights,
    )
    from facevis.io.annotations import recording_phonemes
    from facevis.io.audio import read_wav
    from facevis.io.session import check_times
    from facevis.io.video import VideoSource
    from facevis.kinematics.solve import read_solve
    from facevis.render.animation import render_frames

    out = Path(out)
    solve_dir = out / "solve"
    result = read_solve(solve_dir, session=session)
    t_rec = result.times
    times_grid = default_frame_times(t_rec) if times is None else [float(tt) for tt in times]
    times_grid = check_times(times_grid, float(t_rec[0]), float(t_rec[-1]))
    fig_dir = Path(out if dest is None else dest) / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    phonemes = recording_phonemes(session, result.recording)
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
    if len(session.lip_markers) == 2 and set(session.lip_markers) <= set(names):
        u, lo = (names.index(n) for n in session.lip_markers)
        figs["Lip gap: measured and synthesized"] = both(
            plot_lip_gap, "lip_gap", t, np.linalg.norm(measured[:, u] - measured[:, lo], axis=1),
            np.linalg.norm(synth[:, u] - synth[:, lo], axis=1), markers=session.lip_markers, phonemes=phonemes)
    if session.video is not None:
        video = VideoSource.from_session(session)
        originals = [video.frame_at(tt)[1] for tt in times_grid]
        synthesized = render_frames(session, result, times_grid)
        frame_grid(originals, synthesized, times_grid, fig_dir / "frames.png")
        figs["Original frames against synthesized ones (Fig. 11)"] = fig_dir / "frames.png"
    figs.update(error_figures(session, result, fig_dir, phonemes))
    if (out / "fit" / "heatmaps.png").is_file():
        shutil.copyfile(out / "fit" / "heatmaps.png", fig_dir / "fit_heatmaps.png")
        figs["Fit: scans coloured by their distance to the fitted meshes"] = fig_dir / "fit_heatmaps.png"
    return figs
