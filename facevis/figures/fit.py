"""Figures of fit quality: histograms of the scan-to-mesh distances, with their statistics.

:func:`plot_fit_histograms` draws the distributions of the signed
distances that :func:`facevis.render.fit.render_fit_heatmaps` colours the
scans by, one small panel per scan, in the colours of the heatmaps and the
style of :mod:`facevis.figures.style`.  The measures themselves are in
:mod:`facevis.fit.quality`.  matplotlib is imported only when the function
is called.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from facevis.errors import InputError
from facevis.figures.style import check_dpi, check_figure_path, figure_style, new_figure, save_figure
from facevis.fit.quality import distance_statistics
from facevis.render.colors import distance_colormap, nice_ceil

__all__ = ["plot_fit_histograms", "plot_fold_conflict", "plot_generic_adaptation"]

log = logging.getLogger(__name__)


def plot_fit_histograms(distances: dict, path: str | os.PathLike, *, vmax: float | None = None, bins: int = 61,
                        ncols: int = 4, cmap="coolwarm", tolerance: float | None = None, title: str | None = None,
                        dpi: int = 200) -> Path:
    """Histograms of signed scan-to-mesh distances, one small panel per scan, with their statistics.

    Parameters
    ----------
    distances : dict of str to array_like
        Label -> signed distances (mm), e.g. of
        :func:`facevis.fit.quality.scan_to_mesh_distance` over the face region.
    path : str or os.PathLike
        ``.png`` (at ``dpi``), ``.pdf`` or ``.svg``; written atomically.
    vmax : float, optional
        All panels span ``[-vmax, vmax]`` mm; values beyond go to the end
        bins and are counted in the panel.  Default: as
        :func:`facevis.render.fit.render_fit_heatmaps` (the 99th percentile
        of ``|d|``, rounded up by :func:`facevis.render.colors.nice_ceil`).
    bins : int
        Bins per panel.
    ncols : int
        Panels per row.
    cmap : str or matplotlib.colors.Colormap
        Bars are coloured like the heatmaps.
    tolerance : float, optional
        The neutral band of the heatmaps, shaded in the panels.
    title : str, optional
        A figure title.
    dpi : int
        Resolution of a PNG.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        No data, an empty distance array, a tolerance outside ``(0, vmax)``,
        a bad dpi or an unknown extension.

    Examples
    --------
    >>> import numpy as np, tempfile, pathlib
    >>> d = {"neutral": np.random.default_rng(0).normal(0.0, 0.2, 1000)}
    >>> plot_fit_histograms(d, pathlib.Path(tempfile.mkdtemp()) / "h.png").suffix
    '.png'
    """
    who = "plot_fit_histograms"
    path = check_figure_path(path, who)
    dpi = check_dpi(dpi, who)
    if not distances:
        raise InputError(f"{who}: no distances to plot")
    data = {}
    for label, d in distances.items():
        d = np.asarray(d, dtype=np.float64).ravel()
        d = d[np.isfinite(d)]
        if d.size == 0:
            raise InputError(f"{who}: {label}: no finite distances")
        data[str(label)] = d
    if vmax is None:
        p99 = float(np.percentile(np.abs(np.concatenate(list(data.values()))), 99.0))
        vmax = nice_ceil(p99) if p99 > 0 else 0.1
    vmax = float(vmax)
    if tolerance is not None and not 0 < tolerance < vmax:
        raise InputError(f"tolerance must be > 0 and below the scale's {vmax:g} mm, got {tolerance:g}")
    lut = distance_colormap(cmap, vmax=vmax, tolerance=tolerance, n_colors=256)

    n = len(data)
    ncols = max(1, min(int(ncols), n))
    nrows = -(-n // ncols)
    edges = np.linspace(-vmax, vmax, int(bins) + 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    with figure_style():
        fig = new_figure((3.1 * ncols, 2.5 * nrows + (0.4 if title else 0.0)))
        axes = fig.subplots(nrows, ncols, sharex=True, squeeze=False)
        for k, (label, d) in enumerate(data.items()):
            ax = axes[k // ncols][k % ncols]
            counts, _ = np.histogram(np.clip(d, -vmax, vmax), bins=edges)
            ax.bar(centres, counts, width=np.diff(edges), color=lut((centres + vmax) / (2 * vmax)),
                   edgecolor="none", align="center")
            ax.axvline(0.0, color="0.25", lw=0.5, ls=":")
            if tolerance is not None:
                ax.axvspan(-tolerance, tolerance, color="0.5", alpha=0.12, lw=0)
            s = distance_statistics(d)
            beyond = int(np.count_nonzero(np.abs(d) > vmax))
            text = (f"RMS {s['rms']:.3f} mm\nmean {s['mean']:+.3f}\np95 |d| {s['p95']:.3f}\n"
                    f"max |d| {s['max']:.3f}\nn = {s['n_samples']}")
            if beyond:
                text += f"\n{beyond} beyond $\\pm${vmax:g}"
            ax.text(0.98, 0.96, text, transform=ax.transAxes, ha="right", va="top", fontsize=7,
                    bbox={"boxstyle": "round,pad=0.3", "fc": "white", "ec": "0.8", "alpha": 0.9})
            ax.set_title(label)
            ax.set_xlim(-vmax, vmax)
            if k % ncols == 0:
                ax.set_ylabel("samples")
            if k // ncols == nrows - 1 or k + ncols >= n:
                ax.set_xlabel("signed distance (mm)")
                ax.tick_params(labelbottom=True)
        for k in range(n, nrows * ncols):
            axes[k // ncols][k % ncols].set_visible(False)
        if title:
            fig.suptitle(title)
        save_figure(fig, path, dpi, who=who)
    log.debug("wrote %s (%d panels)", path, n)
    return path


def plot_fold_conflict(conflict, path: str | os.PathLike, *, texture=None, theta=None, height=None,
                       dpi: int = 150) -> Path:
    """A picture of marks that fold the mesh: the marks over the scan, and the fold up close.

    Left: the scan's texture in the (theta, height) plane with every mark
    (contours as lines, markers as dots) and a box around the fold.  Right:
    the box enlarged: the warped mesh's edges, the flipped triangles in red,
    the marks, and the features around the fold named.

    Parameters
    ----------
    conflict : facevis.fit.morph.FoldConflict
        From the :class:`~facevis.fit.morph.FoldError` of the fit.
    path : str or os.PathLike
        ``.png``, ``.pdf`` or ``.svg``; written atomically.
    texture : ndarray (nlg, nlt, 3) uint8, optional
        The scan's texture on its grid, with ``theta`` (nlg,) rad and
        ``height`` (nlt,) mm, its axes.
    dpi : int

    Returns
    -------
    pathlib.Path
    """
    import matplotlib
    from matplotlib.collections import LineCollection, PolyCollection

    who = "plot_fold_conflict"
    path = check_figure_path(path, who)
    dpi = check_dpi(dpi, who)
    th_h = np.asarray(conflict.theta_height, dtype=np.float64)
    deg = np.column_stack([np.degrees(th_h[:, 0]), th_h[:, 1]])
    tri = np.asarray(conflict.triangles, dtype=np.int64)
    flipped = np.asarray(conflict.flipped, dtype=np.int64)
    marks = conflict.marks
    centre = deg[np.unique(tri[flipped])].mean(axis=0)
    around = np.array(sorted(conflict.labels), dtype=np.int64)
    box_pts = deg[np.unique(np.concatenate([tri[flipped].ravel(), around]))]
    half = np.maximum(np.abs(box_pts - centre).max(axis=0) * 1.6, [3.0, 6.0])
    lo, hi = centre - half, centre + half

    def draw_marks(ax, *, names: bool):
        if marks is None:
            return
        tab = matplotlib.colormaps["tab20"]
        colours = [tab(i) for i in range(20) if i not in (6, 7)]      # no reds: red is the fold's
        for k, (cname, pts) in enumerate(marks.contours.items()):
            p = np.asarray(pts, dtype=np.float64)
            ax.plot(np.degrees(p[:, 0]), p[:, 1], "-", color=colours[k % len(colours)], lw=1.0, label=cname)
        for mname, p in marks.markers.items():
            x, y = np.degrees(p[0]), p[1]
            ax.plot(x, y, "o", ms=3.5, mfc="#1f5fbf", mec="white", mew=0.5)
            if names and lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]:
                ax.annotate(mname, (x, y), xytext=(3, 3), textcoords="offset points", fontsize=7, color="#1f5fbf")

    from facevis.fit.sampler import ARC_RADIUS

    aspect = 180.0 / (np.pi * ARC_RADIUS)          # one degree of theta is this many mm of arc: no distortion
    with figure_style():
        fig = new_figure((11.0, 6.4))
        ax0, ax1 = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.15, 1.0]})
        if texture is not None and theta is not None and height is not None:
            th = np.degrees(np.asarray(theta, dtype=np.float64))
            hh = np.asarray(height, dtype=np.float64)
            img = np.asarray(texture)
            img = np.transpose(img, (1, 0, 2))            # rows along height, columns along theta
            if hh[0] > hh[-1]:
                img, hh = img[::-1], hh[::-1]
            if th[0] > th[-1]:
                img, th = img[:, ::-1], th[::-1]
            ax0.imshow(img, origin="lower", extent=(th[0], th[-1], hh[0], hh[-1]), aspect=aspect,
                       interpolation="bilinear")
        draw_marks(ax0, names=False)
        feats = deg[np.unique(tri)]
        pad = np.array([8.0, 15.0])
        ax0.set_xlim(feats[:, 0].min() - pad[0], feats[:, 0].max() + pad[0])
        ax0.set_ylim(feats[:, 1].min() - pad[1], feats[:, 1].max() + pad[1])
        ax0.add_patch(__import__("matplotlib.patches", fromlist=["Rectangle"]).Rectangle(
            lo, *(hi - lo), fill=False, ec="red", lw=1.5))
        ax0.set_xlabel("theta (deg)")
        ax0.set_ylabel("height (mm)")
        ax0.set_aspect(aspect)
        ax0.set_title(f"scan {conflict.scan}: the marks" if conflict.scan else "the marks")
        handles, labels = ax0.get_legend_handles_labels()
        fig.legend(handles, labels, fontsize=7, ncol=7, loc="outside lower center", frameon=False)

        seg = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
        ax1.add_collection(LineCollection(deg[seg], colors="0.6", linewidths=0.5))
        ax1.add_collection(PolyCollection(deg[tri[flipped]], facecolors=(0.85, 0.1, 0.1, 0.45),
                                          edgecolors="red", linewidths=1.2))
        draw_marks(ax1, names=True)
        for k, name in conflict.labels.items():
            if name.startswith("marker"):
                continue
            x, y = deg[k]
            if lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1]:
                ax1.plot(x, y, "s", ms=2.5, color="0.2")
        ax1.set_xlim(lo[0], hi[0])
        ax1.set_ylim(lo[1], hi[1])
        ax1.set_aspect(aspect, adjustable="box")
        ax1.set_ylabel("height (mm)")
        arc = (th_h - th_h[np.unique(tri[flipped])].mean(axis=0)) * [ARC_RADIUS, 1.0]
        nearest = sorted(conflict.labels, key=lambda k: float(np.hypot(*arc[k])))
        names = list(dict.fromkeys(conflict.labels[k] for k in nearest))
        plural = "s" if len(flipped) != 1 else ""
        ax1.set_title(f"{len(flipped)} flipped triangle{plural} (red) at theta {centre[0]:.1f} deg, "
                      f"height {centre[1]:.1f} mm",
                      fontsize=9)
        shown = [", ".join(names[i:i + 2]) for i in range(0, min(len(names), 6), 2)]
        more = f" and {len(names) - 6} more" if len(names) > 6 else ""
        ax1.set_xlabel("theta (deg)\nfeatures around the fold: " + ",\n".join(shown) + more)
        title = "The marks fold the generic mesh"
        if conflict.marks_file:
            title += f": {Path(conflict.marks_file).name}"
        fig.suptitle(title)
        save_figure(fig, path, dpi, who=who)
    return path


def plot_generic_adaptation(generic, adapted, report, path: str | os.PathLike, *, dpi: int = 150) -> Path:
    """The generic mesh before and after :func:`facevis.fit.adapt.adapt_generic`, in its (theta, height) plane.

    Both meshes' edges (before in light grey, after in dark grey), the contours,
    the marker nodes before (grey crosses, with their names) and after (blue
    dots: moved nodes; orange: new nodes from a split triangle), named.

    Parameters
    ----------
    generic, adapted : facevis.fit.generic.GenericMesh
    report : facevis.fit.adapt.Adaptation
    path : str or os.PathLike
        ``.png``, ``.pdf`` or ``.svg``; written atomically.

    Returns
    -------
    pathlib.Path
    """
    from matplotlib.collections import LineCollection

    from facevis.fit.sampler import ARC_RADIUS

    who = "plot_generic_adaptation"
    path = check_figure_path(path, who)
    dpi = check_dpi(dpi, who)
    aspect = 180.0 / (np.pi * ARC_RADIUS)

    def plane(mesh):
        p = np.asarray(mesh.points, dtype=np.float64)
        return np.column_stack([np.degrees(p[:, 0]), p[:, 1]])

    def edges(mesh):
        t = np.asarray(mesh.regular_faces)
        e = np.unique(np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1), axis=0)
        return plane(mesh)[e]

    before, after = plane(generic.mesh), plane(adapted.mesh)
    with figure_style():
        fig = new_figure((8.5, 8.0))
        ax = fig.subplots()
        ax.add_collection(LineCollection(edges(generic.mesh), colors="0.85", linewidths=0.5))
        ax.add_collection(LineCollection(edges(adapted.mesh), colors="0.45", linewidths=0.5))
        for k, (nodes, closed) in enumerate(adapted.contours.contours.values()):
            idx = list(nodes) + ([nodes[0]] if closed else [])
            ax.plot(after[idx, 0], after[idx, 1], "-", color=f"C{k % 10}", lw=1.2)
        for name, node in generic.contours.markers.items():
            x, y = before[node]
            ax.plot(x, y, "x", ms=5, color="0.5")
            if name not in adapted.contours.markers:
                ax.annotate(name, (x, y), xytext=(-3, -9), textcoords="offset points", fontsize=6, color="0.45")
        inserted = set(report.inserted)
        for name, node in adapted.contours.markers.items():
            x, y = after[node]
            ax.plot(x, y, "o", ms=4.5, mec="white", mew=0.6, mfc="#e07b00" if name in inserted else "#1f5fbf")
            ax.annotate(name, (x, y), xytext=(3, 3), textcoords="offset points", fontsize=7,
                        color="#e07b00" if name in inserted else "#1f5fbf")
        ax.autoscale()
        ax.set_aspect(aspect)
        ax.set_xlabel("theta (deg)")
        ax.set_ylabel("height (mm)")
        ax.set_title(f"Generic mesh adapted to {len(adapted.contours.markers)} markers, placed from the marks of "
                     f"scan {report.reference_scan}\n{len(report.added)} placed (blue: a node moved, orange: a new "
                     f"node), {len(report.kept)} kept, {len(report.dropped)} dropped (grey crosses: before)",
                     fontsize=9)
        save_figure(fig, path, dpi, who=who)
    return path
