"""Scan files by extension, scans as textured meshes, and mesh files.

One table maps scan extensions to their format (:data:`SCAN_FORMATS`):
``.echo`` (Cyberware, :mod:`facevis.io.echo`, ``docs/formats/echo.rst``) and
``.exr``/``.tif``/``.tiff`` (float range images, :mod:`facevis.io.rangeimage`,
``docs/formats/range_image.rst``); :func:`read_scan`, :func:`read_scan_shape`
and :func:`write_scan` choose by it.  :func:`scan_to_mesh` turns the valid
samples of a scan into a triangle mesh in the Cartesian frame of
:mod:`facevis.conventions`; :func:`write_mesh` writes it as VTP, VTK, PLY or
OBJ.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facevis.conventions import cylindrical_to_cartesian
from facevis.errors import FileFormatError, InputError
from facevis.files import atomic_path
from facevis.io.echo import read_echo, read_echo_shape, write_echo
from facevis.io.rangeimage import RANGE_IMAGE_EXTENSIONS, read_range_image, read_range_image_shape, write_range_image
from facevis.io.scan import CylindricalScan

__all__ = [
    "MESH_EXTENSIONS",
    "SCAN_EXTENSIONS",
    "SCAN_FORMATS",
    "ScanFormat",
    "covers_full_circle",
    "grid_triangles",
    "read_scan",
    "read_scan_shape",
    "scan_summary",
    "scan_to_mesh",
    "write_mesh",
    "write_scan",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ScanFormat:
    """One scan file format: the functions of its module that read and write it.

    Attributes
    ----------
    name : str
        The format's name (``"echo"``, ``"range image"``).
    read : callable
        ``read(path, *, texture=None) -> CylindricalScan``.
    read_shape : callable
        ``read_shape(path) -> (nlg, nlt, lgincr, ltincr)``, from the header alone.
    write : callable
        ``write(scan, path) -> Path``, atomically.
    """

    name: str
    read: Callable[..., CylindricalScan]
    read_shape: Callable[[Path], tuple[int, int, float, float]]
    write: Callable[[CylindricalScan, Path], Path]


_ECHO = ScanFormat("echo", read_echo, read_echo_shape, write_echo)
_RANGE_IMAGE = ScanFormat("range image", read_range_image, read_range_image_shape, write_range_image)
#: Scan file extension -> its format.
SCAN_FORMATS = {".echo": _ECHO, **{ext: _RANGE_IMAGE for ext in RANGE_IMAGE_EXTENSIONS}}
#: Extensions :func:`read_scan` and :func:`write_scan` know.
SCAN_EXTENSIONS = tuple(SCAN_FORMATS)
#: Extensions :func:`write_mesh` writes.
MESH_EXTENSIONS = (".vtp", ".vtk", ".ply", ".obj")


def _scan_format(path: Path, *, writing: bool = False) -> ScanFormat:
    """The format of ``path`` by its extension; an unknown one is a FileFormatError to read, an InputError to write."""
    fmt = SCAN_FORMATS.get(path.suffix.lower())
    if fmt is None:
        problem = f"unknown scan file extension {path.suffix!r}; expected one of {', '.join(SCAN_EXTENSIONS)}"
        if writing:
            raise InputError(f"{path}: {problem}")
        raise FileFormatError(path, problem)
    return fmt


def read_scan(path: str | os.PathLike, *, texture: str | os.PathLike | None = None) -> CylindricalScan:
    """Read a scan file, choosing the reader by extension.

    Parameters
    ----------
    path : str or os.PathLike
        ``.echo`` (Cyberware echo) or ``.exr``/``.tif``/``.tiff`` (float
        range image with its JSON sidecar).
    texture : str or os.PathLike, optional
        The colour map to attach, an image on the scan grid
        (:func:`facevis.io.texture.read_texture`).

    Returns
    -------
    CylindricalScan

    Raises
    ------
    FileFormatError
        Unknown extension, or whatever the reader refuses.

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> fran = Path(facevis.__file__).parents[1] / "sample_data" / "fran"
    >>> scan = read_scan(fran / "fran_cut.echo", texture=fran / "fran_cut.ppm")
    >>> scan.texture.shape
    (512, 512, 3)
    """
    path = Path(path)
    return _scan_format(path).read(path, texture=texture)


def read_scan_shape(path: str | os.PathLike) -> tuple[int, int, float, float]:
    """The grid of a scan file from its header (or sidecar) alone, choosing the format by extension.

    Parameters
    ----------
    path : str or os.PathLike
        As :func:`read_scan`.

    Returns
    -------
    tuple of (int, int, float, float)
        ``(nlg, nlt, lgincr, ltincr)``, as :func:`read_scan` would give them.

    Raises
    ------
    FileFormatError
        Unknown extension, or whatever the format refuses in the header.

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> read_scan_shape(Path(facevis.__file__).parents[1] / "sample_data" / "fran" / "fran_cut.echo")[:2]
    (512, 512)
    """
    path = Path(path)
    return _scan_format(path).read_shape(path)


def write_scan(scan: CylindricalScan, path: str | os.PathLike) -> Path:
    """Write a scan as an echo file or a range image, by extension (atomically).

    Examples
    --------
    >>> import numpy as np, tempfile, pathlib
    >>> from facevis import CylindricalScan
    >>> scan = CylindricalScan(np.full((8, 4), 100.0), lgincr=2 * np.pi / 8, ltincr=0.8)
    >>> write_scan(scan, pathlib.Path(tempfile.mkdtemp()) / "s.tif").suffix
    '.tif'
    """
    path = Path(path)
    return _scan_format(path, writing=True).write(scan, path)


def covers_full_circle(nlg: int, lgincr: float) -> bool:
    """Whether ``nlg`` longitudes of ``lgincr`` radians close the circle.

    True when ``nlg * lgincr`` is 2 pi to within half a step (echo files
    store LGINCR in whole microradians, so it is never exact) and there are
    at least 3 longitudes.

    Examples
    --------
    >>> covers_full_circle(512, 12272e-6), covers_full_circle(100, 12272e-6)
    (True, False)
    """
    return nlg >= 3 and abs(nlg * lgincr - 2.0 * math.pi) <= 0.5 * lgincr


def grid_triangles(valid: np.ndarray, *, wrap: bool = False) -> np.ndarray:
    """Triangles over the valid samples of a grid (kernel).

    Every grid quad ``a = (lg, lt)``, ``b = (lg+1, lt)``, ``c = (lg+1, lt+1)``,
    ``d = (lg, lt+1)`` whose four corners are valid gives the triangles
    ``(a, d, c)`` and ``(a, c, b)``; a quad with exactly three valid corners
    gives the one triangle of those corners, in the same cyclic order.  In
    the frame of :mod:`facevis.conventions` (theta grows with lg, height
    with lt) this order makes the triangle normals point away from the axis.

    Parameters
    ----------
    valid : ndarray of bool, shape (nlg, nlt)
    wrap : bool
        Also join longitude ``nlg - 1`` to longitude 0 (a scan covering the
        whole circle).

    Returns
    -------
    ndarray of int64, shape (n_triangles, 3)
        Indices into the valid samples in C order (``np.nonzero(valid)``).

    Examples
    --------
    >>> grid_triangles(np.ones((2, 2), bool))
    array([[0, 1, 3],
           [0, 3, 2]])
    """
    valid = np.asarray(valid, dtype=bool)
    if valid.ndim != 2:
        raise InputError(f"valid must be a 2-D grid, got shape {valid.shape}")
    nlg, nlt = valid.shape
    index = np.full(valid.shape, -1, dtype=np.int64)
    index[valid] = np.arange(np.count_nonzero(valid))
    if nlt < 2 or nlg < 2:
        return np.empty((0, 3), dtype=np.int64)
    nxt = np.roll(index, -1, axis=0) if wrap else index[1:]
    cur = index if wrap else index[:-1]
    a, d = cur[:, :-1].ravel(), cur[:, 1:].ravel()
    b, c = nxt[:, :-1].ravel(), nxt[:, 1:].ravel()
    va, vb, vc, vd = a >= 0, b >= 0, c >= 0, d >= 0
    count = va.astype(np.int8) + vb + vc + vd
    full = count == 4
    three = count == 3
    tris = [
        np.stack([a, d, c], axis=1)[full | (three & ~vb)],       # also: only b missing
        np.stack([a, c, b], axis=1)[full | (three & ~vd)],       # also: only d missing
        np.stack([d, c, b], axis=1)[three & ~va],
        np.stack([a, d, b], axis=1)[three & ~vc],
    ]
    return np.concatenate(tris, axis=0)


def _vertex_normals(points: np.ndarray, tris: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (float32, as VTK writers want); ``fallback`` for lone points."""
    p0, p1, p2 = points[tris[:, 0]], points[tris[:, 1]], points[tris[:, 2]]
    fn = np.cross(p1 - p0, p2 - p0)
    n = np.zeros_like(points)
    for k in range(3):
        for axis in range(3):
            n[:, axis] += np.bincount(tris[:, k], weights=fn[:, axis], minlength=len(points))
    norm = np.linalg.norm(n, axis=1)
    lonely = norm == 0
    n[lonely] = fallback[lonely]
    norm[lonely] = 1.0
    return (n / norm[:, None]).astype(np.float32)


def scan_to_mesh(scan: CylindricalScan):
    """The valid samples of a scan as a triangle mesh.

    Parameters
    ----------
    scan : CylindricalScan

    Returns
    -------
    pyvista.PolyData
        One float64 point per valid sample (isolated ones too), in C order
        of the grid, at ``x = r sin(theta)``, ``y = height``,
        ``z = -r cos(theta)``; the triangles of :func:`grid_triangles`
        (joined across longitude 0 when :func:`covers_full_circle`), wound
        so their normals point away from the axis.  Point data: ``lg``,
        ``lt`` (int32), ``radius`` (mm), ``Normals`` (area-weighted, active),
        texture coordinates ``(lt / (NLT-1), lg / (NLG-1))`` (active), and
        ``rgb`` (uint8, 3 components) when the scan has a texture.

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> from facevis.io.echo import read_echo
    >>> scan = read_echo(Path(facevis.__file__).parents[1] / "sample_data" / "fran" / "fran_cut.echo")
    >>> mesh = scan_to_mesh(scan)
    >>> mesh.n_points == scan.n_valid
    True
    """
    import pyvista as pv

    valid = scan.valid
    lg, lt = np.nonzero(valid)
    theta, height = scan.theta[lg], scan.height[lt]
    radius = np.asarray(scan.radius, dtype=np.float64)[lg, lt]
    points = cylindrical_to_cartesian(theta, height, radius)
    wrap = covers_full_circle(scan.nlg, scan.lgincr)
    tris = grid_triangles(valid, wrap=wrap)
    if len(tris):
        mesh = pv.PolyData.from_regular_faces(points, tris)
    else:
        mesh = pv.PolyData()        # points without cells, as the lone samples of a triangulated scan
        if len(points):
            mesh.points = points
    outward = np.stack([np.sin(theta), np.zeros_like(theta), -np.cos(theta)], axis=1)
    mesh.point_data["lg"] = lg.astype(np.int32)
    mesh.point_data["lt"] = lt.astype(np.int32)
    mesh.point_data["radius"] = radius
    if len(points):
        mesh.point_data.active_normals = _vertex_normals(points, tris, outward)
    tcoords = np.stack([lt / max(scan.nlt - 1, 1), lg / max(scan.nlg - 1, 1)], axis=1).astype(np.float32)
    mesh.active_texture_coordinates = tcoords
    if scan.texture is not None:
        mesh.point_data["rgb"] = np.ascontiguousarray(np.asarray(scan.texture, dtype=np.uint8)[lg, lt])
    mesh.field_data["scan_name"] = np.array([scan.name])
    log.debug("scan %r -> mesh: %d points, %d triangles (wrap=%s)", scan.name, len(points), len(tris), wrap)
    return mesh


def write_mesh(mesh, path: str | os.PathLike) -> Path:
    """Write a mesh by extension (atomically): ``.vtp``, ``.vtk``, ``.ply`` or ``.obj``.

    VTP and VTK keep every array; PLY keeps the ``rgb`` colours (as vertex
    red/green/blue) and the texture coordinates; OBJ (VTK's writer) keeps
    texture coordinates and normals.  The mesh is not modified.

    Parameters
    ----------
    mesh : pyvista.PolyData
    path : str or os.PathLike

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    InputError
        Unknown extension.

    Examples
    --------
    >>> import pyvista as pv, tempfile, pathlib
    >>> write_mesh(pv.Sphere(), pathlib.Path(tempfile.mkdtemp()) / "sphere.vtp").name
    'sphere.vtp'
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in MESH_EXTENSIONS:
        raise InputError(f"{path}: unknown mesh extension {path.suffix!r}; expected one of "
                         f"{', '.join(MESH_EXTENSIONS)}")
    out = mesh.copy(deep=False)
    with atomic_path(path) as tmp:
        if ext == ".ply" and "rgb" in out.point_data:
            out.save(tmp, texture="rgb", recompute_normals=False)
        else:
            out.save(tmp, recompute_normals=False)
    log.debug("wrote mesh %s: %d points, %d cells", path, mesh.n_points, mesh.n_cells)
    return path


def scan_summary(scan: CylindricalScan) -> dict:
    """A JSON-ready summary of a scan: grid, windows, valid samples, radius range, header.

    Returns
    -------
    dict
        ``name``, ``nlg``, ``nlt``, ``lgincr_rad``, ``ltincr_mm``,
        ``rshift``, ``lg_window``, ``lt_window`` (the header's data window),
        ``n_samples``, ``n_valid``, ``void_fraction``, ``valid_lg_range``,
        ``valid_lt_range`` (index bounds of the valid samples),
        ``theta_range_deg``, ``height_range_mm`` (of the valid samples),
        ``r_min_mm``, ``r_max_mm``, ``covers_full_circle``, ``texture``
        (``[nlg, nlt, 3]`` or None) and ``header`` (every field).  Ranges
        are None when no sample is valid.

    Examples
    --------
    >>> import numpy as np
    >>> from facevis import CylindricalScan
    >>> r = np.full((4, 3), np.nan); r[1, 2] = 80.0
    >>> s = scan_summary(CylindricalScan(r, lgincr=0.5, ltincr=1.0))
    >>> s["n_valid"], s["r_max_mm"], s["height_range_mm"]
    (1, 80.0, [1.0, 1.0])
    """
    valid = scan.valid
    lg, lt = np.nonzero(valid)
    n_valid = int(lg.size)
    any_valid = n_valid > 0

    def rng(values):
        return [float(values.min()), float(values.max())] if any_valid else None

    radius = np.asarray(scan.radius)[valid]
    return {
        "name": scan.name,
        "nlg": scan.nlg,
        "nlt": scan.nlt,
        "lgincr_rad": float(scan.lgincr),
        "ltincr_mm": float(scan.ltincr),
        "rshift": int(scan.rshift),
        "lg_window": [int(v) for v in scan.lg_window],
        "lt_window": [int(v) for v in scan.lt_window],
        "n_samples": int(valid.size),
        "n_valid": n_valid,
        "void_fraction": float(scan.void_fraction),
        "valid_lg_range": [int(lg.min()), int(lg.max())] if any_valid else None,
        "valid_lt_range": [int(lt.min()), int(lt.max())] if any_valid else None,
        "theta_range_deg": rng(np.degrees(scan.theta[lg])),
        "height_range_mm": rng(scan.height[lt]),
        "r_min_mm": float(radius.min()) if any_valid else None,
        "r_max_mm": float(radius.max()) if any_valid else None,
        "covers_full_circle": covers_full_circle(scan.nlg, scan.lgincr),
        "texture": list(np.shape(scan.texture)) if scan.texture is not None else None,
        "header": dict(scan.header),
    }
