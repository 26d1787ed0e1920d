"""Synthesis: the registered basis meshes blended by per-frame weights, with the paper's local correction.

:class:`BlendShapes` is a VTK algorithm with one *repeatable* input port
(the registered basis meshes, one topology, in the order of the weight
columns) that publishes the frame times as ``TIME_STEPS``, so the animation
plays in ParaView's time controls; at ``UPDATE_TIME_STEP`` it outputs the
blended mesh of the nearest frame.

Local correction (the paper's partial deformation), optional: the blended
mesh is warped so that its marker nodes meet the measured markers.  The
displacements at the markers are interpolated by a Gaussian radial basis
function (``scipy.interpolate.RBFInterpolator``, no polynomial part) of
shape parameter ``1 / radius``, so a marker's correction fades within about
``radius`` mm and vanishes far from every marker; ``smoothing`` (mm^2,
0 = exact interpolation) trades meeting the markers exactly for a smoother
warp.  Missing markers are left out.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.interpolate import RBFInterpolator
from vtkmodules.vtkCommonDataModel import vtkPolyData
from vtkmodules.vtkCommonExecutionModel import vtkAlgorithm, vtkStreamingDemandDrivenPipeline

from facevis.errors import InputError
from facevis.kinematics.weights import blend
from facevis.vtkfilter import FacevisFilter

__all__ = ["BlendShapes", "local_correction", "write_time_series"]

#: Default radius (mm) and smoothing of the local correction (30 mm: on the digital speaker the lip gap at
#: the closures, corrected toward every marker but the lip markers, is closest to the measured one there).
CORRECTION_RADIUS_MM = 30.0
CORRECTION_SMOOTHING = 0.0


def local_correction(points, marker_nodes, measured, *, radius: float = CORRECTION_RADIUS_MM,
                     smoothing: float = CORRECTION_SMOOTHING) -> np.ndarray:
    """Warp ``points`` (n, 3) so that ``points[marker_nodes]`` meet ``measured`` (m, 3; NaN rows skipped).

    See the module docstring for the radial basis function used.
    """
    points = np.asarray(points, dtype=np.float64)
    measured = np.asarray(measured, dtype=np.float64)
    nodes = np.asarray(marker_nodes, dtype=np.int64)
    ok = np.all(np.isfinite(measured), axis=1)
    if not ok.any():
        return points.copy()
    if radius <= 0:
        raise InputError(f"local correction radius must be positive, got {radius}")
    centres = points[nodes[ok]]
    disp = measured[ok] - centres
    f = RBFInterpolator(centres, disp, kernel="gaussian", epsilon=1.0 / radius, degree=-1, smoothing=smoothing)
    return points + f(points)


class BlendShapes(FacevisFilter):
    """Blend registered basis meshes by per-frame weights; a time-aware VTK algorithm.

    Connect every basis mesh to input port 0 (``AddInputConnection(0, ...)``
    or ``AddInputDataObject(0, mesh)``), in the order of the weight columns;
    set the weights with :meth:`SetWeights`.  The output is the blended mesh
    (the first basis mesh's cells and arrays, blended points) of the frame
    nearest ``UPDATE_TIME_STEP``, with field data ``time`` and ``frame``.
    With :meth:`SetCorrection` the output also meets the measured markers
    (see the module docstring).
    """

    def __init__(self):
        super().__init__(nInputPorts=1, inputType="vtkPolyData", nOutputPorts=1, outputType="vtkPolyData")
        self._times = None
        self._weights = None
        self._correction = None
        self._basis_cache = None

    def FillInputPortInformation(self, port, info):  # noqa: N802 - VTK's name
        """One repeatable port of vtkPolyData."""
        info.Set(vtkAlgorithm.INPUT_REQUIRED_DATA_TYPE(), "vtkPolyData")
        info.Set(vtkAlgorithm.INPUT_IS_REPEATABLE(), 1)
        return 1

    def SetWeights(self, times, weights):  # noqa: N802
        """Frame times ``(n,)`` (s, increasing) and weights ``(n, n_shapes)``."""
        times = np.asarray(times, dtype=np.float64).ravel()
        weights = np.asarray(weights, dtype=np.float64)
        if weights.ndim != 2 or weights.shape[0] != times.size or times.size == 0:
            raise InputError(f"weights must be (n_frames, n_shapes) with one time per frame, got {weights.shape} "
                             f"for {times.size} times")
        if np.any(np.diff(times) <= 0):
            raise InputError("frame times must increase")
        if (self._times is None or not np.array_equal(times, self._times)
                or not np.array_equal(weights, self._weights, equal_nan=True)):
            self._times, self._weights = times.copy(), weights.copy()
            self.Modified()

    def SetCorrection(self, marker_nodes=None, measured=None, *, radius=CORRECTION_RADIUS_MM,  # noqa: N802
                      smoothing=CORRECTION_SMOOTHING):
        """Local correction toward ``measured`` markers ``(n_frames, m, 3)`` at ``marker_nodes`` (m,); None: off."""
        new = None if marker_nodes is None else (np.asarray(marker_nodes, dtype=np.int64).copy(),
                                                 np.asarray(measured, dtype=np.float64).copy(), float(radius),
                                                 float(smoothing))
        old = self._correction
        same = (old is None and new is None) or (old is not None and new is not None and np.array_equal(old[0], new[0])
                                                 and np.array_equal(old[1], new[1], equal_nan=True)
                                                 and old[2:] == new[2:])
        if not same:
            self._correction = new
            self.Modified()

    @property
    def times(self) -> np.ndarray:
        """The frame times (s)."""
        return self._times

    def RequestInformation(self, request, inInfo, outInfo):  # noqa: N802
        """Publish the frame times as TIME_STEPS and their span as TIME_RANGE."""
        info = outInfo.GetInformationObject(0)
        if self._times is not None:
            info.Set(vtkStreamingDemandDrivenPipeline.TIME_STEPS(), self._times, self._times.size)
            info.Set(vtkStreamingDemandDrivenPipeline.TIME_RANGE(), [self._times[0], self._times[-1]], 2)
        return 1

    def execute(self, request, inInfo, outInfo):
        """Blend the frame nearest the requested time (a failure is raised by :meth:`update`)."""
        import pyvista as pv

        if self._weights is None:
            raise InputError("BlendShapes: set the weights first")
        n_in = inInfo[0].GetNumberOfInformationObjects()
        inputs = [vtkPolyData.GetData(inInfo[0], k) for k in range(n_in)]
        if n_in != self._weights.shape[1]:
            raise InputError(f"BlendShapes: {n_in} basis meshes connected for {self._weights.shape[1]} weight columns")
        key = tuple((m.GetAddressAsString("vtkObject"), m.GetMTime()) for m in inputs)
        if self._basis_cache is None or self._basis_cache[0] != key:
            # the basis changed (or this is the first frame): check it and stack its points once
            meshes = [pv.wrap(m) for m in inputs]
            ref = meshes[0]
            for k, m in enumerate(meshes[1:], 1):
                if m.n_points != ref.n_points or not np.array_equal(m.faces, ref.faces):
                    raise InputError(f"BlendShapes: basis mesh {k} has another topology than basis mesh 0 "
                                     f"({m.n_points} points vs {ref.n_points})")
            basis = np.stack([np.asarray(m.points, dtype=np.float64) for m in meshes])
            self._basis_cache = (key, basis, ref)
        _, basis, ref = self._basis_cache
        info = outInfo.GetInformationObject(0)
        t = self._times[0]
        if info.Has(vtkStreamingDemandDrivenPipeline.UPDATE_TIME_STEP()):
            t = info.Get(vtkStreamingDemandDrivenPipeline.UPDATE_TIME_STEP())
        frame = int(np.argmin(np.abs(self._times - t)))
        pts = blend(basis, self._weights[frame])
        if self._correction is not None:
            nodes, measured, radius, smoothing = self._correction
            pts = local_correction(pts, nodes, measured[frame], radius=radius, smoothing=smoothing)
        out = ref.copy(deep=False)  # cells and arrays shared with basis mesh 0 ...
        out.SetPoints(pv.vtk_points(pts, deep=True))  # ... and new points (never written into the input's)
        out.field_data["time"] = np.array([self._times[frame]])
        out.field_data["frame"] = np.array([frame])
        out.field_data["weights"] = self._weights[frame]
        vtkPolyData.GetData(outInfo).ShallowCopy(out)
        vtkPolyData.GetData(outInfo).GetInformation().Set(vtkPolyData.DATA_TIME_STEP(), float(self._times[frame]))

    def update(self, time: float | None = None):
        """Update at ``time`` (s; default the first frame) and re-raise a failure's exception."""
        if time is not None:
            self.UpdateInformation()
            self.GetOutputInformation(0).Set(vtkStreamingDemandDrivenPipeline.UPDATE_TIME_STEP(), float(time))
        return super().update()


def write_time_series(blend: BlendShapes, folder: str | os.PathLike, *, name: str = "face",
                      show_progress=None) -> Path:
    """Write every frame of ``blend`` as VTP files and a ParaView ``.pvd`` collection indexing them.

    The files go into ``folder/<name>/<name>_NNNNN.vtp`` and
    ``folder/<name>.pvd``; the frame folder is written beside and moved
    into place at the end, so a failure leaves no partial series.

    Returns
    -------
    Path
        The ``.pvd`` file.
    """
    import shutil

    import pyvista as pv

    from facevis.files import atomic_path, temporary_folder
    from facevis.progress import progress

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    times = blend.times
    if times is None:
        raise InputError("write_time_series: the blend has no weights")
    tmp = temporary_folder(folder, prefix=f".{name}.")
    try:
        entries = []
        for k in progress(range(times.size), desc="time series", enable=show_progress):
            blend.update(times[k])
            mesh = pv.wrap(blend.GetOutputDataObject(0))
            fname = f"{name}_{k:05d}.vtp"
            mesh.save(tmp / fname)
            entries.append(f'    <DataSet timestep="{times[k]:.9g}" group="" part="0" file="{name}/{fname}"/>')
        final = folder / name
        if final.exists():
            shutil.rmtree(final)
        tmp.rename(final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    pvd = folder / f"{name}.pvd"
    with atomic_path(pvd) as t:
        t.write_text('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
                     "  <Collection>\n" + "\n".join(entries) + "\n  </Collection>\n</VTKFile>\n")
    return pvd
