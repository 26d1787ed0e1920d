"""Triangulated material sheets of the digital speaker: the skin (with the mouth slit) and the oral cavity.

The skin sheet is a regular grid in material coordinates whose rows are bent
so that one grid row follows the mouth slit exactly; along that row, between
the corners, every vertex exists twice (one copy per lip), so the lips part
when the face articulates.  The oral cavity is a second sheet, recessed
behind the lips, that the scanner and the camera see only through the open
mouth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .articulation import Articulation, deform, jaw_angle, rotate_about_hinge, side_of, smoothstep
from .head import ARC_RADIUS, MOUTH_HALF_WIDTH, radius0, slit_height
from .warp import MaterialWarp, place

__all__ = ["MaterialSheet", "cavity_sheet", "skin_sheet", "true_surface"]

_SLIT_ROW_H = -32.0


@dataclass(frozen=True)
class MaterialSheet:
    """A triangulated sheet of material points.

    Attributes
    ----------
    s, h : ndarray (n,)
        Material coordinates (mm).
    side : ndarray (n,) int8
        Mouth-slit side of every vertex (see :func:`~facevis.speaker.articulation.side_of`).
    triangles : ndarray (m, 3) int64
        Vertex indices, counter-clockwise seen from outside the head.
    kind : str
        ``"skin"`` or ``"cavity"``.
    warp : MaterialWarp or None
        Where the neutral material points are placed (:mod:`facevis.speaker.warp`); None: today's speaker.
    """

    s: np.ndarray
    h: np.ndarray
    side: np.ndarray
    triangles: np.ndarray
    kind: str
    warp: MaterialWarp | None = None

    def __post_init__(self):
        object.__setattr__(self, "_r0", radius0(self.s, self.h))

    def positions(self, art: Articulation) -> np.ndarray:
        """Head-frame positions ``(n, 3)`` under articulation ``art``."""
        if self.kind == "skin":
            return deform(self.s, self.h, self.side, art, neutral_radius=self._r0, warp=self.warp)
        return _cavity_positions(self.s, self.h, art, self._r0, self.warp)


def _grid_triangles(idx: np.ndarray) -> np.ndarray:
    """Two triangles per quad of a vertex-id grid ``idx[column, row]``.

    Columns run toward -x (s grows with theta) and rows up, so this vertex
    order makes the normals point out of the head.
    """
    a = idx[:-1, :-1]
    b = idx[1:, :-1]
    c = idx[1:, 1:]
    d = idx[:-1, 1:]
    t1 = np.stack([a, d, b], axis=-1).reshape(-1, 3)
    t2 = np.stack([b, d, c], axis=-1).reshape(-1, 3)
    return np.concatenate([t1, t2])


def skin_sheet(*, ds: float = 0.5, dh: float = 0.4, s_max: float = 1.7 * ARC_RADIUS,
               h_min: float = -128.0, h_max: float = 118.0, warp: MaterialWarp | None = None) -> MaterialSheet:
    """The skin as a material grid with spacing ``ds`` x ``dh`` mm and a cut along the mouth slit.

    ``warp`` places the material points (:mod:`facevis.speaker.warp`); the grid itself is material.
    """
    ncol = int(round(2 * s_max / ds)) + 1
    s_col = np.linspace(-s_max, s_max, ncol)
    j_lo = int(np.ceil((_SLIT_ROW_H - h_min) / dh))
    j_hi = int(np.ceil((h_max - _SLIT_ROW_H) / dh))
    v_row = _SLIT_ROW_H + dh * np.arange(-j_lo, j_hi + 1)
    j_slit = j_lo
    S, V = np.meshgrid(s_col, v_row, indexing="ij")
    # bend the rows near the slit so that row j_slit follows slit_height(s) exactly
    H = V + (slit_height(S) - _SLIT_ROW_H) * np.exp(-0.5 * ((V - _SLIT_ROW_H) / 6.0) ** 2)
    nrow = v_row.size
    idx = np.arange(ncol * nrow).reshape(ncol, nrow)
    inside = np.abs(s_col) < MOUTH_HALF_WIDTH
    n_dup = int(inside.sum())
    idx_below = idx.copy()
    idx_below[inside, j_slit] = ncol * nrow + np.arange(n_dup)

    s = np.concatenate([S.ravel(), S[inside, j_slit]])
    h = np.concatenate([H.ravel(), H[inside, j_slit]])
    side = side_of(s, h)
    side[: ncol * nrow].reshape(ncol, nrow)[inside, j_slit] = 1
    side[ncol * nrow:] = -1

    # the band below the slit row uses the lower copies of that row, the band above the originals
    below = idx_below[:, : j_slit + 1]
    above = idx[:, j_slit:]
    tri_parts = [_grid_triangles(below), _grid_triangles(above)]
    tris = np.concatenate(tri_parts).astype(np.int64)
    return MaterialSheet(s=s, h=h, side=side, triangles=tris, kind="skin", warp=warp)


_CAV_S = 30.0
_CAV_H = (-54.0, -14.0)
_CAV_DEPTH = 7.0


def cavity_sheet(*, ds: float = 1.0, dh: float = 1.0, warp: MaterialWarp | None = None) -> MaterialSheet:
    """The oral cavity: a dark sheet 7 mm behind the lips, stretched by the jaw."""
    s_col = np.arange(-_CAV_S, _CAV_S + ds / 2, ds)
    h_row = np.arange(_CAV_H[0], _CAV_H[1] + dh / 2, dh)
    S, H = np.meshgrid(s_col, h_row, indexing="ij")
    idx = np.arange(S.size).reshape(S.shape)
    tris = _grid_triangles(idx).astype(np.int64)
    return MaterialSheet(s=S.ravel(), h=H.ravel(), side=np.zeros(S.size, np.int8), triangles=tris,
                         kind="cavity", warp=warp)


def _cavity_positions(s, h, art, r0, warp=None):
    r = r0 - _CAV_DEPTH
    p = place(s, h, r, warp)
    w = smoothstep((slit_height(s) + 4.0 - h) / 8.0)
    return rotate_about_hinge(p, jaw_angle(art.jaw, warp) * w)


def true_surface(art: Articulation, *, resolution: float = 1.0, warp: MaterialWarp | None = None):
    """The true skin surface (a :class:`pyvista.PolyData`, head frame) for articulation ``art``.

    ``resolution`` scales the material grid spacing (1.0: 0.5 x 0.4 mm);
    ``warp`` is the variant's material warp (None: today's speaker).  Point
    data ``s``, ``h`` (material coordinates) and ``side`` come along.
    """
    import pyvista as pv

    sheet = skin_sheet(ds=0.5 * resolution, dh=0.4 * resolution, warp=warp)
    pts = sheet.positions(art)
    mesh = pv.PolyData.from_regular_faces(pts, sheet.triangles)
    mesh.point_data["s"] = sheet.s
    mesh.point_data["h"] = sheet.h
    mesh.point_data["side"] = sheet.side
    return mesh
