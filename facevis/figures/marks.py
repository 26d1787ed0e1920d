"""The figure of a scan's feature marks over its colour map (automatic marks: check it before fitting).

The colour map is shown in the (theta, height) plane as a person facing the
speaker sees the face: theta decreasing to the right (the speaker's right
on the left), one degree of theta as wide as its arc at the fitting's
nominal radius, so the face is not stretched.  Contours are lines of
distinct colours, markers dots; points below the low-confidence threshold
are hollow orange rings (as in the mark editor); reference marks (the
truth or hand marks) are thin black lines when given.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from facevis.figures.style import check_dpi, check_figure_path, figure_style, new_figure, save_figure

__all__ = ["plot_marks"]

LOW_COLOUR = "#e69f00"


def plot_marks(scan, marks, path: str | os.PathLike, *, reference=None, errors: dict | None = None,
               closed: dict | None = None, title: str | None = None, dpi: int = 130) -> Path:
    """Draw ``marks`` (:class:`facevis.fit.marks.Marks`) over the colour map of ``scan``.

    Parameters
    ----------
    scan : facevis.io.scan.CylindricalScan
        With its texture (else the radius is shown in grey).
    marks : facevis.fit.marks.Marks
    path : path-like
        ``.png``, ``.pdf`` or ``.svg``.
    reference : dict, optional
        ``{"contours": {name: (n, 2)}, "markers": {name: (2,)}}`` drawn thin
        and black beneath (the marks measured against).
    errors : dict of str to float, optional
        Median error (mm) per contour (and ``"markers"``), shown in the legend.
    closed : dict of str to bool, optional
        Which contours are closed (the generic contours' flags); default none.
    title : str, optional
    dpi : int
    """
    import matplotlib

    from facevis.fit.marks import LOW_CONFIDENCE
    from facevis.fit.sampler import ARC_RADIUS

    who = "plot_marks"
    path = check_figure_path(path, who)
    dpi = check_dpi(dpi, who)
    pts = np.concatenate([*marks.contours.values(), *[p[None] for p in marks.markers.values()]])
    if reference is not None:
        pts = np.concatenate([pts, *[np.asarray(v, float).reshape(-1, 2) for v in reference["contours"].values()]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = np.array([0.12, 12.0])
    lo, hi = lo - pad, hi + pad
    th = np.asarray(scan.theta, dtype=np.float64)
    hh = np.asarray(scan.height, dtype=np.float64)
    aspect = 1.0 / ARC_RADIUS                     # one radian of theta is ARC_RADIUS mm of arc
    with figure_style():
        w = (hi[0] - lo[0]) * ARC_RADIUS
        h = hi[1] - lo[1]
        fig = new_figure((8.0, 5.0 * h / w + 1.0))     # the map takes 5 in of the width, the legend the rest
        ax, lax = fig.subplots(1, 2, gridspec_kw={"width_ratios": [5.0, 2.3]})
        lax.axis("off")
        if scan.texture is not None:
            img = np.transpose(np.asarray(scan.texture), (1, 0, 2))
        else:
            r = np.asarray(scan.radius, dtype=np.float64).T
            img = np.nan_to_num((r - np.nanmin(r)) / max(np.nanmax(r) - np.nanmin(r), 1e-9))
        dth, dh = th[1] - th[0], hh[1] - hh[0]
        ax.imshow(img, origin="lower", extent=(th[0] - dth / 2, th[-1] + dth / 2, hh[0] - dh / 2, hh[-1] + dh / 2),
                  aspect=aspect, interpolation="bilinear", cmap="gray")
        if reference is not None:
            for k, p in reference["contours"].items():
                p = np.asarray(p, float)
                ax.plot(p[:, 0], p[:, 1], "-", color="black", lw=0.6, alpha=0.8,
                        label="reference" if k == next(iter(reference["contours"])) else None)
            for p in reference.get("markers", {}).values():
                ax.plot(p[0], p[1], "+", color="black", ms=5, mew=0.8)
        tab = matplotlib.colormaps["tab20"]
        colours = [tab(i) for i in range(0, 20, 2)] + [tab(i) for i in range(1, 20, 2)]
        n_low = 0
        for k, (name, p) in enumerate(marks.contours.items()):
            p = np.asarray(p, float)
            q = np.vstack([p, p[:1]]) if (closed or {}).get(name, False) else p
            label = name if errors is None or name not in errors else f"{name} ({errors[name]:.2f} mm)"
            ax.plot(q[:, 0], q[:, 1], "-", color=colours[k % len(colours)], lw=1.1, label=label)
            c = marks.contour_confidence[name]
            low = c < LOW_CONFIDENCE
            n_low += int(low.sum())
            ax.plot(p[~low, 0], p[~low, 1], "o", ms=2.4, color=colours[k % len(colours)])
            ax.plot(p[low, 0], p[low, 1], "o", ms=5, mfc="none", mec=LOW_COLOUR, mew=1.2)
        for name, p in marks.markers.items():
            low = marks.marker_confidence[name] < LOW_CONFIDENCE
            n_low += int(low)
            if low:
                ax.plot(p[0], p[1], "o", ms=6, mfc="none", mec=LOW_COLOUR, mew=1.3)
            else:
                ax.plot(p[0], p[1], "o", ms=4, mfc="#0072b2", mec="white", mew=0.6)
            ax.annotate(name, (p[0], p[1]), xytext=(3, 3), textcoords="offset points", fontsize=6, color="#0072b2")
        ax.plot([], [], "o", ms=5, mfc="none", mec=LOW_COLOUR, mew=1.2,
                label=f"confidence < {LOW_CONFIDENCE:g} ({n_low}): check")
        if errors is not None and "markers" in errors:
            ax.plot([], [], "o", ms=4, mfc="#0072b2", mec="white", label=f"markers ({errors['markers']:.2f} mm)")
        ax.set_xlim(hi[0], lo[0])                 # theta decreasing to the right: the face as seen from the front
        ax.set_ylim(lo[1], hi[1])
        ax.set_xlabel("theta (rad), decreasing to the right: the speaker's right on the left")
        ax.set_ylabel("height (mm)")
        handles, labels = ax.get_legend_handles_labels()
        lax.legend(handles, labels, fontsize=7, loc="upper left", frameon=False,
                   title="median error against the reference" if errors else None, title_fontsize=7)
        who_marked = f" ({marks.marked_by})" if marks.marked_by else ""
        ax.set_title(title or f"scan {marks.scan}: feature marks{who_marked}", fontsize=9)
        save_figure(fig, path, dpi, who=who)
    return Path(path)
