"""Figures for papers: waveform, weights, marker errors, lip gap and frame grids.

Every function takes arrays (no files are read here), draws one matplotlib
figure in the style of :mod:`facevis.figures.style` (labelled axes with
units) and writes it with :func:`facevis.figures.style.save_figure`: PNG at
``dpi`` (300 by default), PDF or SVG when the extension says so.  Time axes
are in seconds on the marker clock; phoneme intervals (``(label, start_s,
end_s)``, e.g. from :func:`facevis.io.annotations.read_phonemes`) are drawn
along the top of a time axis when given.

matplotlib is imported only when a function is called.  All checks happen
before anything is drawn, so bad input raises
:class:`~facevis.errors.InputError` and writes nothing.

Examples
--------
>>> import numpy as np, tempfile, pathlib
>>> t = np.arange(120) / 60.0
>>> out = pathlib.Path(tempfile.mkdtemp()) / "w.png"
>>> plot_weights(t, np.c_[np.sin(t), np.cos(t)], ["a", "i"], out).name
'w.png'
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from facevis.conventions import BILABIALS
from facevis.errors import InputError
from facevis.figures.style import (
    OKABE_ITO,
    WIDTH_IN,
    check_dpi,
    check_figure_path,
    figure_style,
    new_figure,
    save_figure,
    time_axis,
)
from facevis.render.colors import nice_ceil

__all__ = [
    "PAPER_TIMES_S",
    "default_frame_times",
    "frame_grid",
    "plot_lip_gap",
    "plot_marker_errors",
    "plot_waveform",
    "plot_weights",
]

log = logging.getLogger(__name__)

#: The times of the paper's Fig. 11 (s).
PAPER_TIMES_S = (0.0, 1.17, 2.43, 3.20)

_ERROR_CMAP = "viridis"  # perceptually uniform, for unsigned errors
_MISSING_COLOR = "0.80"  # NaN cells (no evidence)


def default_frame_times(times, n: int = 4) -> list[float]:
    """The frame-grid times of a recording: the paper's when they all lie in it, else ``n`` frames spread over it.

    Parameters
    ----------
    times : array_like, shape (n_frames,)
        The recording's frame times (s, marker clock), increasing.
    n : int
        How many frames without the paper's times: the first, the last and
        evenly spaced ones between.

    Returns
    -------
    list of float
        :data:`PAPER_TIMES_S` when every one lies within
        ``[times[0], times[-1]]``, else the times of ``n`` frames.

    Raises
    ------
    InputError
        No frame time.

    Examples
    --------
    >>> default_frame_times([0.0, 1.0, 2.0, 3.0, 4.0])
    [0.0, 1.17, 2.43, 3.2]
    >>> default_frame_times([0.0, 0.5, 1.0, 1.5, 2.0])
    [0.0, 0.5, 1.5, 2.0]
    """
    t = np.asarray(times, dtype=np.float64).ravel()
    if t.size == 0:
        raise InputError("default_frame_times: the recording has no frame")
    if all(t[0] - 1e-9 <= tt <= t[-1] + 1e-9 for tt in PAPER_TIMES_S):
        return list(PAPER_TIMES_S)
    return [float(t[k]) for k in np.linspace(0, t.size - 1, int(n)).round().astype(int)]


# --------------------------------------------------------------------------------------------
# Checks
# --------------------------------------------------------------------------------------------

def _check_times(times, who: str, *, name: str = "times") -> np.ndarray:
    t = np.asarray(times, dtype=np.float64)
    if t.ndim != 1 or t.size < 2:
        raise InputError(f"{who}: {name} must be a 1-D array of at least 2 values, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise InputError(f"{who}: {name} contain NaN or infinite values")
    if np.any(np.diff(t) <= 0):
        raise InputError(f"{who}: {name} must increase strictly")
    return t


def _check_series(values, n: int, who: str, name: str) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (n,):
        raise InputError(f"{who}: {name} has shape {v.shape}, expected ({n},) like the times")
    return v


def _check_names(names, n: int, who: str, what: str) -> list[str]:
    if isinstance(names, str):
        raise InputError(f"{who}: names must be a sequence of {what} names, not one string")
    names = [str(x) for x in names]
    if len(names) != n:
        raise InputError(f"{who}: {len(names)} names for {n} {what}s")
    return names


def _check_phonemes(phonemes, who: str) -> list[tuple[str, float, float]] | None:
    if phonemes is None:
        return None
    out = []
    for k, item in enumerate(phonemes):
        try:
            label, start, end = item
            start, end = float(start), float(end)
        except (TypeError, ValueError):
            raise InputError(f"{who}: phoneme {k} must be (label, start_s, end_s), got {item!r}") from None
        if not (math.isfinite(start) and math.isfinite(end) and start <= end):
            raise InputError(f"{who}: phoneme {k} ({label!r}) has start {start} s after end {end} s or a NaN")
        out.append((str(label), start, end))
    return out


# --------------------------------------------------------------------------------------------
# Drawing helpers
# --------------------------------------------------------------------------------------------

def _draw_phonemes(ax, phonemes, *, shade: Sequence[str] = (), shade_label: str | None = None,
                   lines: bool = True, text: bool = True) -> None:
    """Boundaries as faint lines, labels along the top of ``ax``; shade the intervals of ``shade``."""
    if not phonemes:
        return
    from matplotlib.transforms import blended_transform_factory

    lo, hi = ax.get_xlim()
    trans = blended_transform_factory(ax.transData, ax.transAxes)
    labelled = False
    for label, start, end in phonemes:
        if end < lo or start > hi:
            continue
        if label in shade:
            ax.axvspan(max(start, lo), min(end, hi), color="0.6", alpha=0.25, lw=0,
                       label=None if labelled else shade_label)
            labelled = True
        for x in (start, end) if lines else ():
            if lo < x < hi:
                ax.axvline(x, color="0.75", lw=0.4, ls=":", zorder=0.5)
        mid = 0.5 * (max(start, lo) + min(end, hi))
        if text and label.lower() not in ("sil", "sp", ""):
            ax.text(mid, 1.01, label, transform=trans, ha="center", va="bottom", fontsize=6, color="0.3",
                    clip_on=False)
    ax.set_xlim(lo, hi)


def _finite_rms(errors: np.ndarray, axis: int) -> np.ndarray:
    """RMS over ``axis`` of the finite values; NaN where there are none (no warnings)."""
    ok = np.isfinite(errors)
    sq = np.where(ok, errors, 0.0) ** 2
    n = ok.sum(axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.sqrt(sq.sum(axis=axis) / np.maximum(n, 1)), np.nan)


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------

def plot_waveform(samples, rate_hz: float, path: str | os.PathLike, *, start_time_s: float = 0.0,
                  phonemes=None, title: str | None = None, dpi: int = 300,
                  size: tuple[float, float] = (WIDTH_IN, 1.8)) -> Path:
    """The audio waveform over a time axis in seconds (the paper's Fig. 9).

    Parameters
    ----------
    samples : array_like, shape (n,) or (n, channels)
        Samples in ``[-1, 1]`` as :func:`facevis.io.audio.read_wav` gives
        them; several channels are averaged to one.
    rate_hz : float
        Samples per second.
    path : str or os.PathLike
        ``.png``, ``.pdf`` or ``.svg``; written atomically.
    start_time_s : float
        Time of the first sample on the marker clock (the manifest's
        ``[audio] start_time_s``).
    phonemes : sequence of (str, float, float), optional
        Phoneme intervals ``(label, start_s, end_s)``, labelled along the top.
    title : str, optional
        A title above the plot (for instance the sentence).
    dpi : int
        Resolution of a PNG (and of raster parts of a PDF/SVG).
    size : tuple of float
        Figure ``(width, height)`` in inches (default 7 x 1.8).

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        Fewer than 2 samples, a non-finite sample, a rate that is not
        positive, bad phonemes or an unknown extension.

    Notes
    -----
    Long recordings are drawn as their min/max envelope over about 4000
    columns (exact at any print resolution, and small as PDF/SVG).
    """
    who = "plot_waveform"
    path = check_figure_path(path, who)
    dpi = check_dpi(dpi, who)
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim == 2:
        x = x.mean(axis=1)
    if x.ndim != 1 or x.size < 2:
        raise InputError(f"{who}: samples must have shape (n,) or (n, channels) with n >= 2, got {np.shape(samples)}")
    if not np.all(np.isfinite(x)):
        raise InputError(f"{who}: samples contain NaN or infinite values")
    rate = float(rate_hz)
    if not (math.isfinite(rate) and rate > 0):
        raise InputError(f"{who}: rate_hz must be positive, got {rate_hz}")
    t0 = float(start_time_s)
    if not math.isfinite(t0):
        raise InputError(f"{who}: start_time_s must be finite, got {start_time_s}")
    phonemes = _check_phonemes(phonemes, who)

    n = x.size
    t1 = t0 + (n - 1) / rate
    with figure_style():
        fig = new_figure(size)
        ax = fig.add_subplot()
        columns = 4000
        if n > 2 * columns:
            edges = np.linspace(0, n, columns + 1).astype(int)
            lo = np.minimum.reduceat(x, edges[:-1])
            hi = np.maximum.reduceat(x, edges[:-1])
            tc = t0 + 0.5 * (edges[:-1] + edges[1:] - 1) / rate
            ax.fill_between(tc, lo, hi, color=OKABE_ITO[0], lw=0.3, edgecolor=OKABE_ITO[0])
        else:
            ax.plot(t0 + np.arange(n) / rate, x, color=OKABE_ITO[0], lw=0.5)
        peak = float(np.max(np.abs(x)))
        ax.set_ylim(-1.05 * peak if peak > 0 else -1, 1.05 * peak if peak > 0 else 1)
        ax.axhline(0.0, color="0.4", lw=0.4)
        time_axis(ax, t0, t1)
        ax.set_ylabel("amplitude (full scale)")
        _draw_phonemes(ax, phonemes)
        if title:
            ax.set_title(title, pad=12 if phonemes else 4)
        return save_figure(fig, path, dpi, who=who)


def plot_weights(times, weights, names, path: str | os.PathLike, *, phonemes=None, title: str | None = None,
                 dpi: int = 300, size: tuple[float, float] = (WIDTH_IN, 2.6)) -> Path:
    """The weights of all basis shapes over time, one line per shape (the paper's Fig. 10).

    Parameters
    ----------
    times : array_like, shape (n_frames,)
        Strictly increasing frame times (s).
    weights : array_like, shape (n_frames, n_shapes)
        Blend weights (dimensionless; may be negative; NaN for frames that
        were not solved, drawn as gaps), e.g. of
        :func:`facevis.io.tables.read_weights_csv`.
    names : sequence of str
        The shapes' names, in column order (the legend).
    path : str or os.PathLike
        ``.png``, ``.pdf`` or ``.svg``; written atomically.
    phonemes : sequence of (str, float, float), optional
        Phoneme intervals, labelled along the top.
    title : str, optional
        A title above the plot.
    dpi : int
        Resolution of a PNG.
    size : tuple of float
        Figure ``(width, height)`` in inches (default 7 x 2.6).

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        Times that are not strictly increasing, a weights array whose shape
        does not match the times and names, bad phonemes or an unknown
        extension.
    """
    who = "plot_weights"
    path = check_figure_path(path, who)
    dpi = check_dpi(dpi, who)
    t = _check_times(times, who)
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim == 1:
        w = w[:, None]
    if w.ndim != 2 or w.shape[0] != t.size:
        raise InputError(f"{who}: weights have shape {np.shape(weights)}, expected ({t.size}, n_shapes)")
    names = _check_names(names, w.shape[1], who, "shape")
    if np.any(np.isinf(w)):
        raise InputError(f"{who}: weights contain infinite values")
    phonemes = _check_phonemes(phonemes, who)

    with figure_style():
        fig = new_figure(size)
        ax = fig.add_subplot()
        ax.axhline(0.0, color="0.3", lw=0.6, zorder=1)
        for j, name in enumerate(names):
            ax.plot(t, w[:, j], label=name, zorder=2)
        time_axis(ax, float(t[0]), float(t[-1]))
        ax.set_ylabel("weight (dimensionless)")
        _draw_phonemes(ax, phonemes)
        fig.legend(loc="outside right upper", title="shape", title_fontsize=7)
        if title:
            ax.set_title(title, pad=12 if phonemes else 4)
        return save_figure(fig, path, dpi, who=who)


def plot_marker_errors(times, errors, names, path: str | os.PathLike, *, held_out=None, phonemes=None,
                       vmax: float | None = None, title: str | None = None, dpi: int = 300,
                       size: tuple[float, float] | None = None) -> Path:
    """Per-marker error over time as a heat strip (markers x time, colour bar in mm) over the RMS line.

    The top panel has one row per marker, coloured by its error in every
    frame (perceptually uniform ``viridis``, NaN in grey: no evidence);
    under it the RMS over the markers per frame.  With ``held_out`` (the
    leave-one-marker-out errors of :func:`facevis.kinematics.weights.held_out_errors`)
    a second column shows those beside, on the same colour scale and the
    same y-axis, with the first column's RMS line repeated dashed for
    comparison.

    Parameters
    ----------
    times : array_like, shape (n_frames,)
        Strictly increasing, evenly spaced frame times (s).
    errors : array_like, shape (n_frames, n_markers)
        Distances in mm (NaN where unknown).
    names : sequence of str
        Marker names, one per column of ``errors``.
    path : str or os.PathLike
        ``.png``, ``.pdf`` or ``.svg``; written atomically.
    held_out : array_like, shape (n_frames, n_markers), optional
        The honest (leave-one-marker-out) errors, in mm.
    phonemes : sequence of (str, float, float), optional
        Phoneme intervals, labelled along the top.
    vmax : float, optional
        Top of the colour scale (mm); larger errors take the end colour
        (the colour bar shows an arrow).  Default: the 99th percentile of
        all errors shown, rounded up to 1, 2, 2.5 or 5 times a power of ten.
    title : str, optional
        A figure title.
    dpi : int
        Resolution of a PNG (the heat strip is a raster in PDF/SVG too).
    size : tuple of float, optional
        Figure ``(width, height)`` in inches; default 7 inches wide.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        Shapes that do not match, negative or infinite errors, no finite
        error, unevenly spaced times, a non-positive ``vmax``, bad phonemes
        or an unknown extension.
    """
    from matplotlib.colors import Normalize

    who = "plot_marker_errors"
    path = check_figure_path(path, who)
    dpi = check_dpi(dpi, who)
    t = _check_times(times, who)
    step = np.diff(t)
    if np.ptp(step) > 1e-3 * float(np.mean(step)):
        raise InputError(f"{who}: times must be evenly spaced (frame steps {step.min():g} to {step.max():g} s)")
    panels = [("marker error", errors)]
    if held_out is not None:
        panels.append(("held-out error (leave one marker out)", held_out))
    arrays = []
    for label, e in panels:
        e = np.asarray(e, dtype=np.float64)
        if e.ndim != 2 or e.shape[0] != t.size:
            raise InputError(f"{who}: {label} has shape {e.shape}, expected ({t.size}, n_markers)")
        if arrays and e.shape != arrays[0].shape:
            raise InputError(f"{who}: held_out has shape {e.shape}, errors {arrays[0].shape}; they must match")
        if np.any(np.isinf(e)) or np.any(e[np.isfinite(e)] < 0):
            raise InputError(f"{who}: {label}: errors must be distances (>= 0, finite or NaN)")
        arrays.append(e)
    names = _check_names(names, arrays[0].shape[1], who, "marker")
    finite = np.concatenate([e[np.isfinite(e)] for e in arrays])
    if finite.size == 0:
        raise InputError(f"{who}: no finite error to plot")
    if vmax is None:
        p99 = float(np.percentile(finite, 99.0))
        vmax = nice_ceil(p99) if p99 > 0 else 1.0
    vmax = float(vmax)
    if not (math.isfinite(vmax) and vmax > 0):
        raise InputError(f"{who}: vmax must be positive, got {vmax}")
    phonemes = _check_phonemes(phonemes, who)

    m = arrays[0].shape[1]
    ncols = len(arrays)
    if size is None:
        size = (WIDTH_IN, 1.4 + 0.13 * m + 1.1)
    half = 0.5 * float(np.mean(step))
    extent = (float(t[0]) - half, float(t[-1]) + half, m - 0.5, -0.5)
    rms = [_finite_rms(e, axis=1) for e in arrays]
    rms_max = max(float(np.nanmax(r)) if np.any(np.isfinite(r)) else 0.0 for r in rms)
    import matplotlib as mpl

    cmap = mpl.colormaps[_ERROR_CMAP].with_extremes(bad=_MISSING_COLOR)
    norm = Normalize(0.0, vmax)
    with figure_style():
        fig = new_figure(size)
        axes = fig.subplots(2, ncols, squeeze=False, sharex=True, height_ratios=[max(m, 4) * 0.13, 0.9])
        image = None
        for c, ((label, _), e, r) in enumerate(zip(panels, arrays, rms)):
            top, bottom = axes[0][c], axes[1][c]
            image = top.imshow(e.T, aspect="auto", extent=extent, cmap=cmap, norm=norm, interpolation="nearest",
                               rasterized=True)
            top.grid(False)
            top.set_yticks(range(m), names if c == 0 else [""] * m, fontsize=max(4.5, min(7.0, 90.0 / m)))
            if c == 0:
                top.set_ylabel("marker")
            top.set_title(label, pad=12 if phonemes else 4)
            _draw_phonemes(top, phonemes, lines=False)
            if c > 0:
                bottom.plot(t, rms[0], color="0.5", ls="--", lw=0.7, label="marker error")
            bottom.plot(t, r, color=OKABE_ITO[1] if c else OKABE_ITO[0], label="held out" if c else "RMS over markers")
            bottom.set_ylim(0.0, 1.35 * rms_max if rms_max > 0 else 1.0)
            time_axis(bottom, extent[0], extent[1])
            _draw_phonemes(bottom, phonemes, text=False)
            if c == 0:
                bottom.set_ylabel("RMS (mm)")
            else:
                bottom.legend(loc="upper right", ncols=2, fontsize=6)
        fig.colorbar(image, ax=axes[0].tolist(), label="error (mm)", extend="max", fraction=0.03, pad=0.01)
        if title:
            fig.suptitle(title)
        return save_figure(fig, path, dpi, who=who)


def plot_lip_gap(times, measured, synthesized, path: str | os.PathLike, *, markers: Sequence[str] | None = None,
                 phonemes=None, extra=None, title: str | None = None, dpi: int = 300,
                 size: tuple[float, float] = (WIDTH_IN, 2.2)) -> Path:
    """The lip gap (distance of two lip markers) over time, measured against synthesized, lip closures shaded.

    Parameters
    ----------
    times : array_like, shape (n_frames,)
        Strictly increasing frame times (s).
    measured : array_like, shape (n_frames,)
        The measured distance between the upper and lower lip markers
        (mm; NaN where a marker is missing), e.g. the pair of a session's
        ``[markers] lips`` (``session.lip_markers``).
    synthesized : array_like, shape (n_frames,)
        The same distance on the synthesized face (mm).
    path : str or os.PathLike
        ``.png``, ``.pdf`` or ``.svg``; written atomically.
    markers : sequence of 2 str, optional
        The names of the two markers, for the axis label.
    phonemes : sequence of (str, float, float), optional
        Phoneme intervals; those of :data:`facevis.conventions.BILABIALS` (/p/ /b/ /m/, where
        the lips close) are shaded, all are labelled along the top.
    extra : dict of str to array_like, optional
        More curves of shape ``(n_frames,)`` by label (for instance the
        locally corrected face), drawn dashed.
    title : str, optional
        A title above the plot.
    dpi : int
        Resolution of a PNG.
    size : tuple of float
        Figure ``(width, height)`` in inches (default a strip of 7 x 2.2).

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        Series whose length differs from the times, infinite values, not
        two marker names, bad phonemes or an unknown extension.
    """
    who = "plot_lip_gap"
    path = check_figure_path(path, who)
    dpi = check_dpi(dpi, who)
    t = _check_times(times, who)
    if markers is not None:
        markers = _check_names(markers, 2, who, "lip marker")
    curves = [("measured", _check_series(measured, t.size, who, "measured")),
              ("synthesized", _check_series(synthesized, t.size, who, "synthesized"))]
    if extra is not None:
        if not isinstance(extra, dict):
            raise InputError(f"{who}: extra must be a dict of label -> series")
        for label, v in extra.items():
            curves.append((str(label), _check_series(v, t.size, who, f"extra[{label!r}]")))
    for label, v in curves:
        if np.any(np.isinf(v)):
            raise InputError(f"{who}: {label} contains infinite values")
    phonemes = _check_phonemes(phonemes, who)

    styles = [{"color": "0.1", "lw": 1.3}, {"color": OKABE_ITO[1], "lw": 1.0}]
    with figure_style():
        fig = new_figure(size)
        ax = fig.add_subplot()
        for k, (label, v) in enumerate(curves):
            style = styles[k] if k < 2 else {"color": OKABE_ITO[(k - 2) % 6 + 2 if k < 8 else 0], "ls": "--"}
            ax.plot(t, v, label=label, **style)
        time_axis(ax, float(t[0]), float(t[-1]))
        ax.set_ylabel("lip gap " + ("\u2013".join(markers) + " " if markers else "") + "(mm)")
        ax.set_ylim(bottom=min(0.0, ax.get_ylim()[0]))
        closures = " ".join(f"/{ph}/" for ph in BILABIALS)
        _draw_phonemes(ax, phonemes, shade=BILABIALS, shade_label=f"lip closure ({closures})")
        fig.legend(loc="outside right upper")
        if title:
            ax.set_title(title, pad=12 if phonemes else 4)
        return save_figure(fig, path, dpi, who=who)


def _check_image(image, who: str, what: str) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or a.shape[0] < 1 or a.shape[1] < 1:
        raise InputError(f"{who}: {what} has shape {np.shape(image)}, expected (height, width, 3 or 4) or a grey "
                         f"(height, width) image")
    if a.dtype == np.uint8:
        return a
    if np.issubdtype(a.dtype, np.floating) or a.dtype == bool:
        a = a.astype(np.float64)
        if not np.all(np.isfinite(a)) or a.min() < 0 or a.max() > 1:
            raise InputError(f"{who}: {what}: float images must hold values in [0, 1]")
        return a
    raise InputError(f"{who}: {what} has dtype {a.dtype}; expected uint8 or float in [0, 1]")


def frame_grid(originals, synthesized, times, path: str | os.PathLike, *,
               labels: tuple[str, str] = ("original video", "synthesized"), dpi: int = 300,
               width_in: float = WIDTH_IN, time_format: str = "t = {:.2f} s") -> Path:
    """Original video frames over synthesized ones at chosen times, in one labelled grid (the paper's Fig. 11).

    Row 0 holds ``originals``, row 1 ``synthesized``, one column per time,
    the time above each column and the row labels on the left.  Images are
    drawn at their own aspect ratio without resampling beyond what the
    ``dpi`` needs.

    Parameters
    ----------
    originals, synthesized : sequence of array_like
        RGB(A) images ``(height, width, 3 or 4)`` as uint8 or floats in
        ``[0, 1]`` (grey ``(height, width)`` images are accepted), one per
        time; all of one row should have the same size.
    times : sequence of float
        The time of every column (s), e.g. :data:`PAPER_TIMES_S`.
    path : str or os.PathLike
        ``.png``, ``.pdf`` or ``.svg``; written atomically.
    labels : tuple of str
        The two row labels.
    dpi : int
        Resolution of a PNG (at least 300 for print; lower only for screen copies).
    width_in : float
        Figure width in inches; the height follows from the images.
    time_format : str
        Format of the column labels.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        No images, rows and times of different lengths, an image that is not
        RGB(A) or grey, two labels not given, or an unknown extension.
    """
    who = "frame_grid"
    path = check_figure_path(path, who)
    dpi = check_dpi(dpi, who)
    originals, synthesized = list(originals), list(synthesized)
    t = np.asarray(times, dtype=np.float64).ravel()
    if not originals:
        raise InputError(f"{who}: no frames")
    if not (len(originals) == len(synthesized) == t.size):
        raise InputError(f"{who}: {len(originals)} original and {len(synthesized)} synthesized images for "
                         f"{t.size} times; expected one of each per time")
    if not np.all(np.isfinite(t)):
        raise InputError(f"{who}: times contain NaN or infinite values")
    if isinstance(labels, str) or len(labels) != 2:
        raise InputError(f"{who}: labels must be two strings (the row labels), got {labels!r}")
    rows = [[_check_image(im, who, f"original {k}") for k, im in enumerate(originals)],
            [_check_image(im, who, f"synthesized {k}") for k, im in enumerate(synthesized)]]

    n = t.size
    aspect = max(im.shape[0] / im.shape[1] for row in rows for im in row)
    label_w, top_h = 0.25, 0.22
    cell_w = (float(width_in) - label_w) / n
    height = top_h + 2 * cell_w * aspect
    with figure_style():
        fig = new_figure((float(width_in), height), layout=None)
        for r, row in enumerate(rows):
            for c, im in enumerate(row):
                x0 = (label_w + c * cell_w) / width_in
                y0 = (height - top_h - (r + 1) * cell_w * aspect) / height
                ax = fig.add_axes((x0 + 0.004, y0 + 0.004, cell_w / width_in - 0.008,
                                   cell_w * aspect / height - 0.008))
                ax.imshow(im, interpolation="antialiased", aspect="equal")
                ax.set_axis_off()
                if r == 0:
                    ax.set_title(time_format.format(float(t[c])), fontsize=8, pad=3)
            fig.text(0.5 * label_w / width_in, (height - top_h - (r + 0.5) * cell_w * aspect) / height,
                     str(labels[r]), rotation=90, ha="center", va="center", fontsize=8)
        return save_figure(fig, path, dpi, who=who)
