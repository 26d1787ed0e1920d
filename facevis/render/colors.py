"""Colour scales of facevis: round scale maxima, one scale for a whole animation, the diverging distance map.

Every heatmap (VTK) and every histogram or strip (matplotlib) takes its
scale from here, so the pictures of one quantity agree.  matplotlib is
imported only by :func:`distance_colormap`.
"""

from __future__ import annotations

import math

import numpy as np

from facevis.errors import InputError

__all__ = ["distance_colormap", "fixed_scale", "nice_ceil"]


def nice_ceil(value: float) -> float:
    """The smallest of 1, 2, 2.5, 5 times a power of ten that is >= ``value``.

    Parameters
    ----------
    value : float
        A positive finite number.

    Returns
    -------
    float

    Raises
    ------
    InputError
        ``value`` is not positive and finite.

    Examples
    --------
    >>> nice_ceil(0.37), nice_ceil(1.0), nice_ceil(1.01), nice_ceil(2.2), nice_ceil(7)
    (0.5, 1.0, 2.0, 2.5, 10.0)
    """
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise InputError(f"nice_ceil: expected a positive finite value, got {value}")
    exp = math.floor(math.log10(value))
    for m in (1.0, 2.0, 2.5, 5.0):
        if m * 10.0**exp >= value * (1 - 1e-12):
            return float(f"{m * 10.0**exp:.12g}")
    return float(f"{10.0 ** (exp + 1):.12g}")


def fixed_scale(values, *, percentile: float = 99.0, vmax: float | None = None, nice: bool = True) -> float:
    """One colour-scale maximum for a whole animation.

    Parameters
    ----------
    values : array_like
        Every value that will be drawn (all frames); NaN is ignored and the
        absolute value is taken, so signed fields get a symmetric scale.
    percentile : float
        The scale is this percentile of ``|values|`` (0 < p <= 100) ...
    vmax : float, optional
        ... unless the user gives the scale (then returned as given).
    nice : bool
        Round the percentile up to 1, 2, 2.5 or 5 times a power of ten
        (:func:`nice_ceil`).

    Returns
    -------
    float
        A positive scale in the units of ``values``.

    Raises
    ------
    InputError
        A non-positive ``vmax``, a percentile outside ``(0, 100]``, or no
        finite value.

    Examples
    --------
    >>> fixed_scale([0.1, 0.5, 1.7, float("nan")], percentile=100)
    2.0
    >>> fixed_scale([0.1, 0.5], vmax=3.0)
    3.0
    """
    if vmax is not None:
        vmax = float(vmax)
        if not (math.isfinite(vmax) and vmax > 0):
            raise InputError(f"fixed_scale: vmax must be a positive number, got {vmax}")
        return vmax
    percentile = float(percentile)
    if not 0 < percentile <= 100:
        raise InputError(f"fixed_scale: percentile must be in (0, 100], got {percentile}")
    a = np.abs(np.asarray(values, dtype=np.float64))
    a = a[np.isfinite(a)]
    if a.size == 0:
        raise InputError("fixed_scale: no finite value to scale by")
    p = float(np.percentile(a, percentile))
    if p <= 0:
        p = float(a.max()) if a.max() > 0 else 1.0
    return nice_ceil(p) if nice else p


def distance_colormap(cmap="coolwarm", *, vmax: float, tolerance: float | None = None,
                      tolerance_color="lightgrey", n_colors: int = 256):
    """A diverging colour map over ``[-vmax, vmax]`` with an optional neutral tolerance band.

    Parameters
    ----------
    cmap : str or matplotlib.colors.Colormap
        The diverging map.
    vmax : float
        Half the range (mm); the map spans ``[-vmax, vmax]``.
    tolerance : float, optional
        Colours whose level centre has ``|d| <= tolerance`` become
        ``tolerance_color``.
    tolerance_color : color
        Any matplotlib colour.
    n_colors : int
        Number of levels.

    Returns
    -------
    matplotlib.colors.ListedColormap

    Raises
    ------
    InputError
        A tolerance outside ``(0, vmax)``.
    """
    import matplotlib as mpl
    from matplotlib.colors import ListedColormap, to_rgba

    base = mpl.colormaps[cmap] if isinstance(cmap, str) else cmap
    centres = (np.arange(n_colors) + 0.5) / n_colors                 # in [0, 1]
    colors = base(centres)
    if tolerance is not None:
        if not 0 < tolerance < vmax:
            raise InputError(f"tolerance must be > 0 and below the colour scale's {vmax:g} mm, got {tolerance:g}")
        band = np.abs((2.0 * centres - 1.0) * vmax) <= tolerance
        colors[band] = to_rgba(tolerance_color)
    return ListedColormap(colors, name=f"{getattr(base, 'name', 'cmap')}_distance")
