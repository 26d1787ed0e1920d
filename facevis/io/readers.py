"""Scan files as VTK pipeline sources and PyVista datasets (docs: conventions).

:class:`CylindricalScanReader` is a VTK source for the scan files that
:func:`facevis.io.scans.read_scan` reads (``.echo``, and ``.exr``/``.tif``/
``.tiff`` range images with their JSON sidecar).  It has two output ports:

port 0, the **scan grid** (``vtkImageData``)
    The (theta, height) plane: dimensions ``(nlg, nlt, 1)``, spacing
    ``(lgincr rad, ltincr mm, 1)``, origin ``(0, -(nlt // 2) * ltincr, 0)``,
    so point ``(x, y)`` of the image is ``(theta, height)`` of
    :mod:`facevis.conventions`.  Point ``lg + lt * nlg`` is sample
    ``(lg, lt)`` (VTK images run x fastest).  Point data: ``radius``
    (float64 mm, NaN where void, the active scalars), ``valid`` (uint8),
    texture coordinates ``(lt / (NLT-1), lg / (NLG-1))`` (active), ``rgb``
    (uint8, 3 components) when a texture is given.  Field data: ``name``,
    ``lgincr`` (rad), ``ltincr`` (mm), ``rshift``, ``lg_window``,
    ``lt_window`` and ``header`` (``KEY=VALUE`` strings in file order).
port 1, the **scan surface** (``vtkPolyData``)
    Exactly :func:`facevis.io.scans.scan_to_mesh` of the scan.

The friendly functions :func:`read_scan_grid`, :func:`scan_to_grid` and
:func:`grid_to_scan` go between scans and grids; :func:`pyvista_read_scan`
is registered with PyVista's ``pyvista.readers`` entry point for ``.echo``,
so ``pyvista.read("scan.echo")`` returns the scan surface.  Range images are
not registered: PyVista already reads ``.exr`` and ``.tif`` as ordinary
images, so read them with :func:`read_scan_grid` or
:func:`facevis.io.scans.read_scan`.  The files are described in
``docs/formats/echo.rst`` and ``docs/formats/range_image.rst``; the scan grid
as the fitting stage samples it in ``docs/fitting.rst``.

Examples
--------
>>> from pathlib import Path
>>> import facevis
>>> from vtkmodules.vtkFiltersCore import vtkThreshold
>>> fran = Path(facevis.__file__).parents[1] / "sample_data" / "fran"
>>> reader = CylindricalScanReader()
>>> reader.SetFileName(fran / "fran_cut.echo")
>>> threshold = vtkThreshold()
>>> threshold.SetInputConnection(reader.GetOutputPort(0))
>>> threshold.SetUpperThreshold(100.0)           # keep the cells with radius >= 100 mm
>>> threshold.SetThresholdFunction(vtkThreshold.THRESHOLD_UPPER)
>>> _ = threshold.Update()
>>> threshold.GetOutput().GetNumberOfCells() > 0
True
"""

from __future__ import annotations

import logging
import os

import numpy as np
from vtkmodules.util.numpy_support import numpy_to_vtk
from vtkmodules.util.vtkAlgorithm import VTKPythonAlgorithmBase
from vtkmodules.vtkCommonCore import vtkStringArray
from vtkmodules.vtkCommonDataModel import vtkDataObject, vtkImageData, vtkPolyData
from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline

from facevis.errors import FacevisError, FileFormatError, InputError
from facevis.io.scan import CylindricalScan

__all__ = ["CylindricalScanReader", "grid_to_scan", "pyvista_read_scan", "read_scan_grid", "scan_to_grid"]

log = logging.getLogger(__name__)

#: Name of the texture-coordinate array (PyVista's, as on :func:`facevis.io.scans.scan_to_mesh` meshes).
TCOORDS_NAME = "Texture Coordinates"


# --------------------------------------------------------------------------------------------- kernels

def _string_array(name: str, values) -> vtkStringArray:
    arr = vtkStringArray()
    arr.SetName(name)
    for v in values:
        arr.InsertNextValue(str(v))
    return arr


def _fill_grid(image: vtkImageData, scan: CylindricalScan) -> None:
    """Make ``image`` the scan grid of ``scan`` (arrays deep-copied into VTK)."""
    nlg, nlt = scan.nlg, scan.nlt
    image.Initialize()
    image.SetExtent(0, nlg - 1, 0, nlt - 1, 0, 0)
    image.SetSpacing(float(scan.lgincr), float(scan.ltincr), 1.0)
    image.SetOrigin(0.0, -(nlt // 2) * float(scan.ltincr), 0.0)
    pd = image.GetPointData()
    # point k of the image is (lg, lt) = (k % nlg, k // nlg): the transposed (nlt, nlg) arrays, in C order
    radius_t = np.ascontiguousarray(np.asarray(scan.radius, dtype=np.float64).T)
    r = numpy_to_vtk(radius_t.reshape(-1), deep=True)
    r.SetName("radius")
    pd.AddArray(r)
    pd.SetActiveScalars("radius")
    v = numpy_to_vtk(np.isfinite(radius_t).reshape(-1).view(np.uint8), deep=True)
    v.SetName("valid")
    pd.AddArray(v)
    tcoords = np.empty((nlt, nlg, 2), dtype=np.float32)
    tcoords[:, :, 0] = (np.arange(nlt) / max(nlt - 1, 1)).astype(np.float32)[:, None]
    tcoords[:, :, 1] = (np.arange(nlg) / max(nlg - 1, 1)).astype(np.float32)[None, :]
    tc = numpy_to_vtk(tcoords.reshape(-1, 2), deep=True)
    tc.SetName(TCOORDS_NAME)
    pd.SetTCoords(tc)
    if scan.texture is not None:
        tex = np.ascontiguousarray(np.asarray(scan.texture, dtype=np.uint8).transpose(1, 0, 2)).reshape(-1, 3)
        rgb = numpy_to_vtk(tex, deep=True)
        rgb.SetName("rgb")
        pd.AddArray(rgb)
    fd = image.GetFieldData()
    fd.AddArray(_string_array("name", [scan.name]))
    for key, values, dtype in (("lgincr", [scan.lgincr], np.float64), ("ltincr", [scan.ltincr], np.float64),
                               ("rshift", [scan.rshift], np.int64), ("lg_window", scan.lg_window, np.int64),
                               ("lt_window", scan.lt_window, np.int64)):
        arr = numpy_to_vtk(np.asarray(values, dtype=dtype), deep=True)
        arr.SetName(key)
        fd.AddArray(arr)
    fd.AddArray(_string_array("header", [f"{k}={v}" for k, v in scan.header.items()]))


# --------------------------------------------------------------------------------------------- VTK algorithm

class CylindricalScanReader(VTKPythonAlgorithmBase):
    """A VTK source that reads a cylindrical scan file: the scan grid (port 0) and surface (port 1).

    Set the file with :meth:`SetFileName` and, optionally, its colour map
    with :meth:`SetTextureFileName`; the read happens when the pipeline
    updates.  The outputs are described in :mod:`facevis.io.readers`.

    A file that cannot be read does not raise inside the pipeline (VTK
    would swallow the exception): the reader keeps it in :attr:`error`
    and both outputs come out empty.  :meth:`raise_error` raises it; the
    friendly functions of this module do that after every update.

    Attributes
    ----------
    error : FacevisError or Exception or None
        What went wrong in the last execution, or None.

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> fran = Path(facevis.__file__).parents[1] / "sample_data" / "fran"
    >>> reader = CylindricalScanReader()
    >>> reader.SetFileName(fran / "fran_cut.echo")
    >>> _ = reader.Update()
    >>> reader.raise_error()
    >>> reader.GetOutputDataObject(0).GetDimensions(), reader.GetOutputDataObject(1).GetNumberOfPoints()
    ((512, 512, 1), 115164)
    """

    def __init__(self):
        super().__init__(nInputPorts=0, nOutputPorts=2, outputType="vtkImageData")
        self._file_name: str | None = None
        self._texture_file_name: str | None = None
        self.error: Exception | None = None

    # ------------------------------------------------------------------ properties

    def SetFileName(self, path: str | os.PathLike | None) -> None:  # noqa: N802 (VTK naming)
        """Set the scan file (``.echo``, ``.exr``, ``.tif``, ``.tiff``); Modified() only on a change."""
        value = None if path is None else os.fspath(path)
        if value != self._file_name:
            self._file_name = value
            self.Modified()

    def GetFileName(self) -> str | None:  # noqa: N802
        """The scan file, or None."""
        return self._file_name

    def SetTextureFileName(self, path: str | os.PathLike | None) -> None:  # noqa: N802
        """Set the colour map image (None for none); Modified() only on a change."""
        value = None if path is None else os.fspath(path)
        if value != self._texture_file_name:
            self._texture_file_name = value
            self.Modified()

    def GetTextureFileName(self) -> str | None:  # noqa: N802
        """The colour map image, or None."""
        return self._texture_file_name

    def raise_error(self) -> None:
        """Raise the error of the last execution, if there was one.

        Raises
        ------
        FacevisError
            The scan or texture file could not be read (any other exception
            of the last execution is raised as it was).
        """
        if self.error is not None:
            raise self.error

    # ------------------------------------------------------------------ pipeline

    def FillOutputPortInformation(self, port, info):  # noqa: N802
        """Port 0 makes a ``vtkImageData``, port 1 a ``vtkPolyData``."""
        info.Set(vtkDataObject.DATA_TYPE_NAME(), "vtkImageData" if port == 0 else "vtkPolyData")
        return 1

    def _record(self, exc: Exception) -> None:
        if isinstance(exc, OSError) and not isinstance(exc, FacevisError):
            exc = FileFormatError(exc.filename or self._file_name or "", exc.strerror or str(exc))
        self.error = exc
        log.debug("CylindricalScanReader: %s", exc)

    def RequestInformation(self, request, inInfo, outInfo):  # noqa: N802, N803
        """Set port 0's whole extent, spacing and origin from the file's header."""
        from facevis.io.scans import read_scan_shape  # loads OpenImageIO: only when a file is read

        self.error = None
        info = outInfo.GetInformationObject(0)
        extent, spacing, origin = (0, -1, 0, -1, 0, -1), (1.0, 1.0, 1.0), (0.0, 0.0, 0.0)
        try:
            if self._file_name is None:
                raise InputError("CylindricalScanReader: no file name set (SetFileName)")
            nlg, nlt, lgincr, ltincr = read_scan_shape(self._file_name)
            extent = (0, nlg - 1, 0, nlt - 1, 0, 0)
            spacing = (lgincr, ltincr, 1.0)
            origin = (0.0, -(nlt // 2) * ltincr, 0.0)
        except Exception as exc:  # noqa: BLE001 -- kept and re-raised by raise_error()
            self._record(exc)
        info.Set(vtkStreamingDemandDrivenPipeline.WHOLE_EXTENT(), extent, 6)
        info.Set(vtkDataObject.SPACING(), spacing, 3)
        info.Set(vtkDataObject.ORIGIN(), origin, 3)
        return 1

    def RequestData(self, request, inInfo, outInfo):  # noqa: N802, N803
        """Read the scan and fill both outputs (empty ones when the read fails)."""
        from facevis.io.scans import read_scan, scan_to_mesh

        image = vtkImageData.GetData(outInfo, 0)
        surface = vtkPolyData.GetData(outInfo, 1)
        image.Initialize()
        surface.Initialize()
        if self.error is not None:
            return 1
        try:
            scan = read_scan(self._file_name, texture=self._texture_file_name)
            grid = vtkImageData()
            _fill_grid(grid, scan)
            mesh = scan_to_mesh(scan)
        except Exception as exc:  # noqa: BLE001 -- kept and re-raised by raise_error()
            self._record(exc)
            return 1
        image.ShallowCopy(grid)
        surface.DeepCopy(mesh)
        return 1


# --------------------------------------------------------------------------------------------- functions

def _run(reader: CylindricalScanReader, port: int):
    """Update the reader, raise its error, and return a PyVista copy of one output."""
    import pyvista as pv

    reader.Update()
    reader.raise_error()
    out = reader.GetOutputDataObject(port)
    result = pv.ImageData() if port == 0 else pv.PolyData()
    result.shallow_copy(out)
    return result


def read_scan_grid(path: str | os.PathLike, *, texture: str | os.PathLike | None = None):
    """Read a scan file as its grid in the (theta, height) plane.

    Parameters
    ----------
    path : str or os.PathLike
        ``.echo``, or a ``.exr``/``.tif``/``.tiff`` range image with its
        JSON sidecar.
    texture : str or os.PathLike, optional
        The scan's colour map (:func:`facevis.io.texture.read_texture`), kept
        as point data ``rgb``.

    Returns
    -------
    pyvista.ImageData
        The scan grid of :mod:`facevis.io.readers` (port 0 of
        :class:`CylindricalScanReader`).

    Raises
    ------
    FileFormatError
        The file (or the texture) is missing, damaged or of an unknown
        kind; the message names it.

    Examples
    --------
    >>> from pathlib import Path
    >>> import facevis
    >>> fran = Path(facevis.__file__).parents[1] / "sample_data" / "fran"
    >>> grid = read_scan_grid(fran / "fran_cut.echo", texture=fran / "fran_cut.ppm")
    >>> grid.dimensions, int(grid.point_data["valid"].sum()), grid.point_data["rgb"].shape
    ((512, 512, 1), 115164, (262144, 3))
    """
    reader = CylindricalScanReader()
    reader.SetFileName(path)
    reader.SetTextureFileName(texture)
    return _run(reader, 0)


def pyvista_read_scan(path: str | os.PathLike, *, texture: str | os.PathLike | None = None):
    """Read a scan file as its surface mesh: the ``pyvista.read`` entry point for ``.echo``.

    Parameters
    ----------
    path : str or os.PathLike
        The scan file.
    texture : str or os.PathLike, optional
        The scan's colour map, kept as point data ``rgb``
        (``pyvista.read("scan.echo", texture="scan.ppm")`` passes it on).
        No colour map is looked for unless it is named.

    Returns
    -------
    pyvista.PolyData
        :func:`facevis.io.scans.scan_to_mesh` of the scan (port 1 of
        :class:`CylindricalScanReader`).

    Raises
    ------
    FileFormatError
        As :func:`read_scan_grid`.

    Examples
    --------
    >>> from pathlib import Path
    >>> import pyvista, facevis
    >>> fran = Path(facevis.__file__).parents[1] / "sample_data" / "fran"
    >>> pyvista.read(fran / "fran_cut.echo").n_points
    115164
    """
    reader = CylindricalScanReader()
    reader.SetFileName(path)
    reader.SetTextureFileName(texture)
    return _run(reader, 1)


def scan_to_grid(scan: CylindricalScan):
    """A scan as its grid in the (theta, height) plane.

    Parameters
    ----------
    scan : CylindricalScan

    Returns
    -------
    pyvista.ImageData
        The scan grid of :mod:`facevis.io.readers`, with copies of the scan's
        arrays (the scan is not modified and shares no memory with it).

    Examples
    --------
    >>> import numpy as np
    >>> from facevis import CylindricalScan
    >>> scan = CylindricalScan(np.full((8, 4), 100.0), lgincr=2 * np.pi / 8, ltincr=0.8)
    >>> grid = scan_to_grid(scan)
    >>> grid.dimensions, grid.origin[1]
    ((8, 4, 1), -1.6)
    """
    import pyvista as pv

    if not isinstance(scan, CylindricalScan):
        raise InputError(f"scan_to_grid: expected a CylindricalScan, got {type(scan).__name__}")
    image = vtkImageData()
    _fill_grid(image, scan)
    return pv.wrap(image)


def _field_strings(image, name: str) -> list[str] | None:
    arr = image.GetFieldData().GetAbstractArray(name)
    if arr is None:
        return None
    return [arr.GetValue(i) for i in range(arr.GetNumberOfValues())]


def _field_numbers(image, name: str):
    arr = image.GetFieldData().GetArray(name)
    if arr is None:
        return None
    from vtkmodules.util.numpy_support import vtk_to_numpy

    return vtk_to_numpy(arr).copy()


def grid_to_scan(image, *, copy: bool = True) -> CylindricalScan:
    """The scan a grid holds: the inverse of :func:`scan_to_grid`.

    Parameters
    ----------
    image : pyvista.ImageData or vtkImageData
        A scan grid (:func:`scan_to_grid`, :func:`read_scan_grid`): point
        data ``radius`` and, optionally, ``rgb``; field data as described
        in :mod:`facevis.io.readers`.  Missing field data fall back to the
        image's spacing (``lgincr``, ``ltincr``), the whole grid
        (windows), an empty header and name, and ``rshift = 0``.
    copy : bool
        Copy the arrays (default).  With False, radius and texture are
        views of the image's arrays where their types allow it: cheaper,
        for a caller that only reads the scan while the image lives.

    Returns
    -------
    CylindricalScan
        New arrays (radius float64, texture uint8) unless ``copy=False``; the round trip
        ``grid_to_scan(scan_to_grid(scan))`` gives back radius, texture,
        windows, header, name, rshift and the steps exactly.

    Raises
    ------
    InputError
        Not an image with ``(nlg, nlt, 1)`` points and a ``radius`` array.

    Examples
    --------
    >>> import numpy as np
    >>> from facevis import CylindricalScan
    >>> scan = CylindricalScan(np.arange(12.0).reshape(4, 3), lgincr=0.5, ltincr=1.0, header={"NAME": "x"})
    >>> back = grid_to_scan(scan_to_grid(scan))
    >>> bool((back.radius == scan.radius).all()), back.header
    (True, {'NAME': 'x'})
    """
    from vtkmodules.util.numpy_support import vtk_to_numpy

    if not isinstance(image, vtkImageData):
        raise InputError(f"grid_to_scan: expected a vtkImageData scan grid, got {type(image).__name__}")
    nlg, nlt, nz = image.GetDimensions()
    if nz != 1 or nlg < 1 or nlt < 1:
        raise InputError(f"grid_to_scan: a scan grid has dimensions (nlg, nlt, 1), got {(nlg, nlt, nz)}")
    pd = image.GetPointData()
    r = pd.GetArray("radius")
    if r is None or r.GetNumberOfComponents() != 1:
        raise InputError("grid_to_scan: the image has no one-component point data 'radius'")
    radius = vtk_to_numpy(r).reshape(nlt, nlg).T
    radius = np.array(radius, dtype=np.float64, order="C") if copy else radius.astype(np.float64, copy=False)
    texture = None
    rgb = pd.GetArray("rgb")
    if rgb is not None:
        if rgb.GetNumberOfComponents() != 3:
            raise InputError("grid_to_scan: point data 'rgb' must have 3 components")
        texture = vtk_to_numpy(rgb).reshape(nlt, nlg, 3).transpose(1, 0, 2)
        texture = np.array(texture, dtype=np.uint8, order="C") if copy else texture.astype(np.uint8, copy=False)
    spacing = image.GetSpacing()
    lgincr = _field_numbers(image, "lgincr")
    ltincr = _field_numbers(image, "ltincr")
    rshift = _field_numbers(image, "rshift")
    lg_window = _field_numbers(image, "lg_window")
    lt_window = _field_numbers(image, "lt_window")
    name = _field_strings(image, "name")
    header_lines = _field_strings(image, "header") or []
    header = {}
    for line in header_lines:
        key, eq, value = line.partition("=")
        if not eq:
            raise InputError(f"grid_to_scan: header field {line!r} is not KEY=VALUE")
        header[key] = value
    return CylindricalScan(
        radius=radius,
        lgincr=float(lgincr[0]) if lgincr is not None and lgincr.size else float(spacing[0]),
        ltincr=float(ltincr[0]) if ltincr is not None and ltincr.size else float(spacing[1]),
        lg_window=tuple(int(v) for v in lg_window) if lg_window is not None and lg_window.size == 2 else None,
        lt_window=tuple(int(v) for v in lt_window) if lt_window is not None and lt_window.size == 2 else None,
        header=header, texture=texture, name=name[0] if name else "",
        rshift=int(rshift[0]) if rshift is not None and rshift.size else 0,
    )
