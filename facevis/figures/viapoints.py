"""Figures of the via-point analysis: the tolerance sweep and a trajectory with its via points.

Both in the style of :mod:`facevis.figures.style` (PNG at 300 dpi, PDF or SVG),
written atomically by :func:`facevis.figures.style.save_figure`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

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

__all__ = ["FINE_POINTS", "SWEEP_MM", "plot_tolerance_sweep", "plot_via_trajectory", "write_compression_figures"]

#: Tolerances (mm) of the sweep of :func:`write_compression_figures`.
SWEEP_MM = (0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.75, 1.0)
#: The most points of the reconstruction drawn by :func:`plot_via_trajectory`.
FINE_POINTS = 20_001


def plot_tolerance_sweep(sweeps: dict, path: str | os.PathLike, *, target=None, title: str | None = None,
                         dpi: int = 300, size=(WIDTH_IN * 0.55, 2.6)) -> Path:
    """Compression ratio against the RMS error reached, one line per mode, over a tolerance sweep.

    Parameters
    ----------
    sweeps : dict of str to list of dict
        Per mode (the legend), the rows of :func:`facevis.kinematics.viapoints.tolerance_sweep`.
    target : (float, float), optional
        A target ``(rms_mm, ratio)`` drawn as a dotted cross: the region to reach is right of the
        ratio line and left of the error line.
    """
    who = "plot_tolerance_sweep"
    path = check_figure_path(path, who)
    dpi = check_dpi(dpi, who)
    if not sweeps or not all(rows for rows in sweeps.values()):
        raise InputError(f"{who}: no sweep to draw")
    with figure_style():
        fig = new_figure(size)
        ax = fig.add_subplot()
        for (label, rows), color in zip(sweeps.items(), OKABE_ITO):
            e = np.array([r["rms_mm"] for r in rows])
            q = np.array([r["ratio"] for r in rows])
            ax.plot(e, q, "o-", color=color, ms=3, label=label)
        if target is not None:
            ax.axhline(target[1], color="0.35", ls=":", lw=0.8)
            ax.axvline(target[0], color="0.35", ls=":", lw=0.8)
            ax.annotate(f"target: {target[1]:g}x at {target[0]:g} mm", (target[0], target[1]), xytext=(4, 4),
                        textcoords="offset points", fontsize=6.5, color="0.25")
        ax.set_xlabel("RMS error of the reconstruction (mm, 3D)")
        ax.set_ylabel("compression ratio (numbers in / kept)")
        ax.set_ylim(bottom=0)
        ax.set_xlim(left=0)
        ax.legend(loc="upper left")
        if title:
            ax.set_title(title)
        return save_figure(fig, path, dpi, who=who)


def plot_via_trajectory(markers, via, marker: str, path: str | os.PathLike, *, title: str | None = None,
                        dpi: int = 300, size=(WIDTH_IN, 3.6)) -> Path:
    """One marker's x, y and z over time: the recording, the reconstruction and the via points.

    ``markers`` is the :class:`~facevis.io.markers.MarkerData` that was
    compressed, ``via`` its :class:`~facevis.kinematics.viapoints.ViaPoints`.  The
    reconstruction is drawn at 10 times the frame rate (the spline between
    the frames); via points as dots on it (their times and the spline's
    positions there: with principal components or least-squares positions
    they need not sit on a sample).
    """
    who = "plot_via_trajectory"
    path = check_figure_path(path, who)
    dpi = check_dpi(dpi, who)
    if marker not in markers.names:
        raise InputError(f"{who}: no marker {marker!r} among {', '.join(markers.names)}")
    j = markers.names.index(marker)
    track = next(tr for tr in via.tracks if marker in tr.markers)
    # the spline between the frames: at 10 times the frame rate, at most FINE_POINTS points, and only the
    # drawn marker's track (the figure of a long recording costs no more than a few megabytes)
    span = (via.n_frames - 1) / via.rate_hz
    rate = via.rate_hz * 10
    if span * rate + 1 > FINE_POINTS:
        rate = (FINE_POINTS - 1) / span
    k = int(np.floor(span * rate + 1e-9)) + 1
    fine_t = via.start_time_s + np.arange(k) / rate
    fine = via.evaluate_track(track, fine_t)[:, track.markers.index(marker)]
    at_via = via.evaluate_track(track, track.times)[:, track.markers.index(marker)]
    y = np.asarray(markers.positions)[:, j]
    t = markers.times
    with figure_style():
        fig = new_figure(size)
        axes = fig.subplots(3, 1, sharex=True)
        for c, (ax, axis) in enumerate(zip(axes, "xyz")):
            ax.plot(t, y[:, c], ".", ms=1.8, color="0.55", label="recording (frames)")
            ax.plot(fine_t, fine[:, c], color=OKABE_ITO[0], lw=0.9,
                    label="minimum-jerk reconstruction")
            ax.plot(track.times, at_via[:, c], "o", ms=2.6, color=OKABE_ITO[1], label="via points")
            ax.set_ylabel(f"{axis} (mm)")
        time_axis(axes[-1], float(t[0]), float(t[-1]))
        s = via.stats
        axes[0].legend(loc="lower left", bbox_to_anchor=(0.0, 1.02), ncol=3)
        ratio, rms = s.get("ratio"), s.get("rms_mm")
        head = f"{marker}: {track.times.size} via points, ratio {_fmt(ratio, '.1f')}x, " \
               f"RMS {_fmt(rms, '.2f')} mm (all markers)"
        fig.suptitle(title or head)
        return save_figure(fig, path, dpi, who=who)


def _fmt(value, spec: str) -> str:
    """A statistic for a title: formatted when it is a number, else ``?``."""
    return format(value, spec) if isinstance(value, (int, float)) and not isinstance(value, bool) else "?"


def write_compression_figures(markers, via, out: Path, *, show_progress=None, **kwargs) -> dict:
    """The figures of a compression: the tolerance sweep and a trajectory with its via points.

    Writes ``out/sweep.png``, ``.pdf`` and ``.json`` (joint, per-marker and
    principal-component modes over :data:`SWEEP_MM`) and
    ``out/trajectory.png`` and ``.pdf`` (``marker=``, default the one with
    the quickest motion).
    """
    from facevis.files import write_json
    from facevis.kinematics.viapoints import tolerance_sweep

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    common = {"ends": kwargs.get("ends", "natural")}
    sweeps = {
        "joint": tolerance_sweep(markers, SWEEP_MM, joint=True, show_progress=show_progress, **common),
        "per marker": tolerance_sweep(markers, SWEEP_MM, joint=False, show_progress=show_progress, **common),
        "joint, principal components": tolerance_sweep(markers, SWEEP_MM, components="auto",
                                                       show_progress=show_progress, **common),
    }
    paths = {}
    for ext in ("png", "pdf"):
        paths[f"sweep.{ext}"] = plot_tolerance_sweep(sweeps, out / f"sweep.{ext}", target=(0.3, 6.0),
                                                     title="Via-point compression over a tolerance sweep")
    name = kwargs.get("marker")
    if name is None:  # the marker with the quickest motion (largest second differences): the hardest to follow
        y = np.asarray(markers.positions)
        with np.errstate(invalid="ignore"):
            motion = np.nanstd(np.diff(y, 2, axis=0), axis=0).sum(axis=1)
        name = markers.names[int(np.nanargmax(motion))]
    for ext in ("png", "pdf"):
        paths[f"trajectory.{ext}"] = plot_via_trajectory(markers, via, name, out / f"trajectory.{ext}")
    write_json(out / "sweep.json", sweeps)
    return paths
