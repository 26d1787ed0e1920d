"""Pinhole cameras: the camera JSON of a session, projection, and a VTK camera from it.

Convention (OpenCV): a world point ``X`` (mm, the marker lab frame) maps to
camera coordinates ``Xc = R X + t`` (x right, y down, z forward), then to
pixels ``u = fx xc/zc + cx``, ``v = fy yc/zc + cy``; pixel (0, 0) is the
top-left corner of the top-left pixel, so its centre is (0.5, 0.5).  No lens
distortion is modelled (``distortion`` must be all zero).

A camera can also be estimated from 6 or more 3D-2D correspondences
(:func:`calibrate_dlt`: normalized DLT, RQ decomposition, then nonlinear
refinement of the reprojection error), for example from marker positions
picked in video frames (:func:`read_points2d`, :func:`marker_correspondences`).
Rendering (:meth:`Camera.apply_to_vtk`) needs the principal point at the
image centre; a calibrated camera with another principal point still
projects, and ``calibrate_dlt(..., centre_principal_point=True)`` gives one
that renders.
"""

from __future__ import annotations

import csv
import json
import math
import numbers
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from facevis.errors import FileFormatError, InputError
from facevis.files import atomic_path, read_regular_file

__all__ = ["MAX_CAMERA_FILE_BYTES", "MAX_IMAGE_SIZE", "MAX_POINTS2D_BYTES", "Camera", "calibrate_dlt",
           "camera_from_json", "check_camera", "marker_correspondences", "read_camera", "read_points2d",
           "write_camera"]

_FORMAT = "facevis-camera"
_VERSION = 1
#: The largest camera JSON read (bytes); a camera file is a few hundred bytes.
MAX_CAMERA_FILE_BYTES = 1 << 20
#: The largest image side (pixels) a camera may have.
MAX_IMAGE_SIZE = 100_000
#: The largest 2D points CSV read (bytes).
MAX_POINTS2D_BYTES = 256 << 20
#: OpenCV's distortion vectors have 4, 5, 8, 12 or 14 coefficients.
_MAX_DISTORTION = 14
#: How far from orthonormal ``R`` may be.
_ROTATION_ATOL = 1e-6


def _read_text(path: Path, what: str, limit: int) -> str:
    """The text of a regular UTF-8 file of at most ``limit`` bytes, or a FileFormatError naming it.

    A FIFO or a device (``/dev/zero``) is refused before it is opened (:func:`facevis.files.read_regular_file`),
    so a read never blocks or runs on.
    """
    data = read_regular_file(path, f"a {what}", missing=f"{what} not found", limit=limit)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise FileFormatError(path, f"{what} is not UTF-8 text (byte {exc.start})") from None


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


@dataclass(frozen=True)
class Camera:
    """A pinhole camera (see the module docstring for the convention).

    ``source`` is the file it was read from (named in error messages), or ``""``.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    R: np.ndarray
    t: np.ndarray
    source: str = field(default="", compare=False)

    @property
    def K(self) -> np.ndarray:
        """The 3 x 3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates."""
        return -np.asarray(self.R).T @ np.asarray(self.t)

    def project(self, points) -> np.ndarray:
        """Pixel coordinates ``(..., 2)`` of world points ``(..., 3)``."""
        pc = np.asarray(points, dtype=np.float64) @ np.asarray(self.R).T + self.t
        return np.stack([self.fx * pc[..., 0] / pc[..., 2] + self.cx, self.fy * pc[..., 1] / pc[..., 2] + self.cy],
                        axis=-1)

    def to_json(self) -> dict:
        """The camera as the JSON object of the camera file format."""
        return {
            "format": _FORMAT, "version": _VERSION,
            "convention": "OpenCV pinhole: Xc = R X + t (x right, y down, z forward); u = fx xc/zc + cx, "
                          "v = fy yc/zc + cy; pixel (0,0) is the top-left corner of the image",
            "world_frame": "marker lab frame (mm)",
            "width": int(self.width), "height": int(self.height),
            "K": self.K.tolist(), "distortion": [0.0, 0.0, 0.0, 0.0, 0.0],
            "R": np.asarray(self.R).tolist(), "t": np.asarray(self.t).tolist(),
        }

    def apply_to_vtk(self, vtk_camera) -> None:
        """Set a ``vtkCamera`` so that a render of ``width x height`` pixels matches this camera.

        The principal point must be the image centre (within 1e-6 px); VTK's
        window centre then is the principal point.
        """
        if abs(self.cx - self.width / 2) > 1e-6 or abs(self.cy - self.height / 2) > 1e-6:
            problem = (f"rendering needs the principal point at the image centre ({self.width / 2:g}, "
                       f"{self.height / 2:g}), got ({self.cx:g}, {self.cy:g}) (calibrate with "
                       f"--centre-principal-point)")
            if self.source:
                raise FileFormatError(self.source, problem)
            raise InputError(f"camera: {problem}")
        R = np.asarray(self.R)
        c = self.center
        forward = R[2]
        up = -R[1]
        vtk_camera.SetPosition(*c)
        vtk_camera.SetFocalPoint(*(c + 1000.0 * forward))
        vtk_camera.SetViewUp(*up)
        vtk_camera.SetViewAngle(float(np.degrees(2.0 * np.arctan(0.5 * self.height / self.fy))))

    def apply_to_plotter(self, plotter, *, clipping_range=(10.0, 1.0e5)) -> None:
        """Set a PyVista plotter's camera to this one (and stop PyVista from resetting it on render)."""
        self.apply_to_vtk(plotter.camera)
        plotter.camera.clipping_range = clipping_range
        plotter.camera_set = True


def check_camera(camera: Camera) -> str | None:
    """What is wrong with a camera's values, or None when it is a valid pinhole camera.

    Checked: an image size of 1 .. :data:`MAX_IMAGE_SIZE` pixels (integers),
    positive finite focal lengths, a finite principal point, ``R`` a finite
    rotation (orthonormal to 1e-6, determinant +1) and ``t`` three finite
    numbers.
    """
    for name in ("width", "height"):
        v = getattr(camera, name)
        if not (isinstance(v, numbers.Integral) and not isinstance(v, bool)) or not 1 <= v <= MAX_IMAGE_SIZE:
            return f"{name} must be a whole number of pixels in 1..{MAX_IMAGE_SIZE}, got {v!r}"
    for name, entry in (("fx", "K[0][0]"), ("fy", "K[1][1]")):
        v = getattr(camera, name)
        if not (_is_number(v) and math.isfinite(v) and v > 0):
            return f"the focal length {name} ({entry}) must be a positive finite number of pixels, got {v!r}"
    for name in ("cx", "cy"):
        v = getattr(camera, name)
        if not (_is_number(v) and math.isfinite(v)):
            return f"the principal point {name} must be a finite number of pixels, got {v!r}"
    R = np.asarray(camera.R)
    t = np.asarray(camera.t)
    if R.shape != (3, 3) or t.shape != (3,):
        return f"R must be 3 x 3 and t of length 3, got shapes {R.shape} and {t.shape}"
    if not (np.issubdtype(R.dtype, np.number) and np.issubdtype(t.dtype, np.number)):
        return "R and t must hold numbers"
    R, t = R.astype(np.float64), t.astype(np.float64)
    if not np.all(np.isfinite(R)):
        return "R holds a non-finite number (NaN or infinity)"
    if not np.all(np.isfinite(t)):
        return "t holds a non-finite number (NaN or infinity)"
    err = float(np.abs(R @ R.T - np.eye(3)).max())
    if err > _ROTATION_ATOL:
        return f"R is not a rotation matrix (R R^T differs from the identity by {err:.3g}; expected orthonormal " \
               f"to {_ROTATION_ATOL:g})"
    if np.linalg.det(R) < 0:
        return "R is not a rotation matrix (determinant -1: a reflection)"
    return None


def write_camera(camera: Camera, path: str | os.PathLike) -> Path:
    """Write the camera JSON atomically.

    Raises
    ------
    InputError
        When the camera is not valid (:func:`check_camera`); nothing is written.
    """
    problem = check_camera(camera)
    if problem:
        raise InputError(f"{path}: will not write an invalid camera: {problem}")
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(camera.to_json(), indent=2, allow_nan=False) + "\n")
    return Path(path)


def _matrix(d: dict, key: str, shape: tuple[int, ...], path) -> np.ndarray:
    """``d[key]`` as a float array of exactly ``shape`` (nested JSON lists of numbers), else a FileFormatError."""
    what = " x ".join(map(str, shape))
    expected = f"expected {'a list of ' + str(shape[0]) if len(shape) == 1 else 'a ' + what + ' array of'} numbers"

    def walk(v, depth, where):
        if depth == len(shape):
            if not _is_number(v):
                raise FileFormatError(path, f"{where} must be a number, got {type(v).__name__} {_short(v)} "
                                            f"({expected})")
            try:
                return float(v)
            except OverflowError:
                raise FileFormatError(path, f"{where} = {_short(v)} is out of range") from None
        if not isinstance(v, list) or len(v) != shape[depth]:
            got = f"a list of {len(v)}" if isinstance(v, list) else f"{type(v).__name__} {_short(v)}"
            raise FileFormatError(path, f"{where} must be a list of {shape[depth]}, got {got} ({expected})")
        return [walk(x, depth + 1, f"{where}[{i}]") for i, x in enumerate(v)]

    a = np.array(walk(d[key], 0, key), dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise FileFormatError(path, f"{key} holds a non-finite number (NaN or infinity)")
    return a


def _listing(items, limit: int = 10) -> str:
    """Up to ``limit`` items, comma-separated, and how many more."""
    items = [str(i) for i in items]
    more = f" and {len(items) - limit} more" if len(items) > limit else ""
    return ", ".join(items[:limit]) + more


def _short(v) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _image_side(d: dict, key: str, path) -> int:
    v = d[key]
    if isinstance(v, float) and v.is_integer():
        v = int(v)
    if not (isinstance(v, int) and not isinstance(v, bool)) or not 1 <= v <= MAX_IMAGE_SIZE:
        raise FileFormatError(path, f"{key} must be a whole number of pixels in 1..{MAX_IMAGE_SIZE}, got "
                                    f"{_short(v)}")
    return v


def camera_from_json(doc, path: str | os.PathLike = "<camera>") -> Camera:
    """Validate the JSON object of a camera file and return its :class:`Camera`.

    The checks of :func:`read_camera` without reading a file; ``path`` is
    the file named in the error messages.

    Raises
    ------
    FileFormatError
        Naming ``path`` and the field that is missing, of the wrong type or
        out of range.
    """
    if not isinstance(doc, dict):
        raise FileFormatError(path, f"a camera file holds a JSON object, got {type(doc).__name__}")
    if "format" in doc and doc["format"] != _FORMAT:
        raise FileFormatError(path, f"format {_short(doc['format'])} is not {_FORMAT!r}")
    if "version" in doc and (isinstance(doc["version"], bool) or doc["version"] != _VERSION):
        raise FileFormatError(path, f"camera format version {_short(doc['version'])}; this facevis reads "
                                    f"{_VERSION}")
    missing = [k for k in ("width", "height", "K", "R", "t") if k not in doc]
    if missing:
        raise FileFormatError(path, f"the camera JSON lacks {', '.join(missing)} (it needs width, height, K, R "
                                    f"and t)")
    w, h = _image_side(doc, "width", path), _image_side(doc, "height", path)
    K = _matrix(doc, "K", (3, 3), path)
    R = _matrix(doc, "R", (3, 3), path)
    t = _matrix(doc, "t", (3,), path)
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise FileFormatError(path, f"K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    if K[0, 1] != 0:
        raise FileFormatError(path, f"a skewed K is not supported (K[0][1] must be 0, got {K[0, 1]:g})")
    dist = doc.get("distortion")
    if dist is not None:
        if not isinstance(dist, list) or len(dist) > _MAX_DISTORTION or not all(_is_number(c) for c in dist):
            raise FileFormatError(path, f"distortion must be a list of at most {_MAX_DISTORTION} numbers (all "
                                        f"zero), got {_short(dist)}")
        if any(c != 0 for c in dist):
            raise FileFormatError(path, "lens distortion is not supported (distortion must be all zero)")
    camera = Camera(width=w, height=h, fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]), cy=float(K[1, 2]),
                    R=R, t=t, source=os.fspath(path))
    problem = check_camera(camera)
    if problem:
        raise FileFormatError(path, problem)
    return camera


def read_camera(path: str | os.PathLike) -> Camera:
    """Read and validate a camera JSON written by :func:`write_camera` (or by hand, same keys).

    This is the one validating reader of a camera file (a session check can
    call it): every field is checked, see ``docs/formats/camera.rst``.

    Raises
    ------
    FileFormatError
        Naming the file and what is wrong: missing, not a regular file,
        larger than :data:`MAX_CAMERA_FILE_BYTES`, not UTF-8 JSON, a key
        missing or of the wrong type, a non-finite number, an image size or
        focal length that is not positive, a skewed ``K``, an ``R`` that is not
        a rotation, non-zero distortion.
    """
    path = Path(path)
    text = _read_text(path, "camera file", MAX_CAMERA_FILE_BYTES)
    try:
        doc = json.loads(text)
    except RecursionError:
        raise FileFormatError(path, "not valid camera JSON (nested too deeply)") from None
    except ValueError as exc:  # json.JSONDecodeError, or an integer of more than 4300 digits
        raise FileFormatError(path, f"not valid JSON ({str(exc)[:100]})") from None
    return camera_from_json(doc, path)


# --------------------------------------------------------------------------------------------
# Calibration from 3D-2D correspondences
# --------------------------------------------------------------------------------------------

def _normalizer(points: np.ndarray) -> np.ndarray:
    """Hartley's similarity: centroid to the origin, mean distance sqrt(dim)."""
    dim = points.shape[1]
    centroid = points.mean(axis=0)
    mean_dist = np.linalg.norm(points - centroid, axis=1).mean()
    s = math.sqrt(dim) / mean_dist
    T = np.eye(dim + 1)
    T[:dim, :dim] *= s
    T[:dim, dim] = -s * centroid
    return T


def _rms_max(camera: Camera, X: np.ndarray, uv: np.ndarray) -> tuple[float, float]:
    err = np.linalg.norm(camera.project(X) - uv, axis=1)
    return float(np.sqrt(np.mean(err**2))), float(err.max())


def calibrate_dlt(points3d, points2d, *, width: int, height: int, refine: bool = True,
                  square_pixels: bool = False, centre_principal_point: bool = False) -> tuple[Camera, dict]:
    """Estimate a pinhole camera from 3D-2D point correspondences.

    The direct linear transform (DLT) solves for the 3 x 4 projection matrix
    ``P`` on Hartley-normalized coordinates (both point sets moved to their
    centroid and scaled to a mean distance of sqrt(3) and sqrt(2)); ``P`` is
    split into ``K [R | t]`` by an RQ decomposition with the signs fixed
    (positive focal lengths, ``det R = +1``, points in front).  The skew of
    ``K`` is dropped.  Nonlinear least squares (:func:`scipy.optimize.least_squares`)
    then refines ``fx, fy, cx, cy``, the rotation vector and ``t`` to minimize
    the reprojection error in pixels.

    Parameters
    ----------
    points3d : array_like, shape (n, 3)
        World points (mm, the marker lab frame), n >= 6, not all in one plane.
    points2d : array_like, shape (n, 2)
        Their pixel positions (OpenCV convention, (0, 0) the top-left corner
        of the image).
    width, height : int
        Image size in pixels.
    refine : bool, optional
        Run the nonlinear refinement (default True).
    square_pixels : bool, optional
        Refine one focal length ``fx = fy`` (default False: two).
    centre_principal_point : bool, optional
        Hold the principal point at the image centre ``(width/2, height/2)``
        during refinement, so that the camera renders
        (:meth:`Camera.apply_to_vtk`); needs ``refine``.

    Returns
    -------
    camera : Camera
    report : dict
        ``n_points``; ``dlt_rms_px``, ``dlt_max_px`` (reprojection error of the
        DLT camera, skew dropped); ``rms_px``, ``max_px`` (of the returned
        camera); ``dlt_skew`` (the skew the DLT found, dropped);
        ``refined``; ``square_pixels``; ``centre_principal_point``.

    Raises
    ------
    InputError
        For fewer than 6 (distinct) correspondences, mismatched shapes, NaN or
        infinite values, all 2D points one pixel or on one line, 3D points that
        are one point, collinear or coplanar, a rank-deficient system, points
        behind the estimated camera, or an image size outside
        1..:data:`MAX_IMAGE_SIZE`.  Degeneracy is detected before the DLT.

    Examples
    --------
    >>> import numpy as np
    >>> truth = Camera(width=640, height=480, fx=1000.0, fy=1000.0, cx=320.0, cy=240.0,
    ...                R=np.eye(3), t=np.array([0.0, 0.0, 500.0]))
    >>> X = np.random.default_rng(0).uniform(-50, 50, (20, 3))
    >>> cam, report = calibrate_dlt(X, truth.project(X), width=640, height=480)
    >>> round(cam.fx, 3), report["rms_px"] < 1e-6
    (1000.0, True)
    """
    from scipy.linalg import rq

    X, uv = _check_correspondences(points3d, points2d)
    n = X.shape[0]
    if centre_principal_point and not refine:
        raise InputError("centre_principal_point needs refine=True")
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, float) and v.is_integer():
            v = int(v)
        if not (isinstance(v, numbers.Integral) and not isinstance(v, bool)) or not 1 <= v <= MAX_IMAGE_SIZE:
            raise InputError(f"calibration: the image {name} must be a whole number of pixels in "
                             f"1..{MAX_IMAGE_SIZE}, got {v!r}")
    width, height = int(width), int(height)

    try:
        T3, T2 = _normalizer(X), _normalizer(uv)
        Xn = (np.c_[X, np.ones(n)] @ T3.T)
        un = (np.c_[uv, np.ones(n)] @ T2.T)[:, :2]
        A = np.zeros((2 * n, 12))
        A[0::2, 0:4] = Xn
        A[0::2, 8:12] = -un[:, :1] * Xn
        A[1::2, 4:8] = Xn
        A[1::2, 8:12] = -un[:, 1:2] * Xn
        _, sv, vt = np.linalg.svd(A, full_matrices=False)
        if not (np.all(np.isfinite(sv)) and sv[0] > 0) or sv[-2] / sv[0] < 1e-8:
            raise InputError("the correspondences do not determine a camera (the linear system is rank "
                             "deficient: the points are degenerate, e.g. coplanar or repeated)")
        P = np.linalg.inv(T2) @ vt[-1].reshape(3, 4) @ T3
        K, R = rq(P[:, :3])
        if abs(K[2, 2]) < 1e-12 * np.abs(K).max() or np.any(np.diag(K) == 0):
            raise np.linalg.LinAlgError("singular K")
        D = np.diag(np.where(np.diag(K) < 0, -1.0, 1.0))
        K, R = K @ D, D @ R
        if np.linalg.det(R) < 0:  # P is defined up to sign: -P has the same projections
            P, R = -P, -R
        t = np.linalg.solve(K, P[:, 3])  # P = lambda K R [I | t] and the RQ factor is lambda K
        K = K / K[2, 2]
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise InputError(f"the correspondences do not determine a camera (the DLT failed: {exc}); check that "
                         f"the 2D points match their markers") from None
    depth = (X @ R.T + t)[:, 2]
    if np.median(depth) < 0:
        raise InputError("the points lie behind the estimated camera: the 2D points may be mirrored or "
                         "matched to the wrong markers")
    if np.any(depth <= 0):
        raise InputError(f"{int(np.sum(depth <= 0))} of the {n} points lie behind the estimated camera: some 2D "
                         f"points are matched to the wrong markers")
    dlt = Camera(width=width, height=height, fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]),
                 cy=float(K[1, 2]), R=R, t=t)
    problem = check_camera(dlt)
    if problem:
        raise InputError(f"the correspondences give no valid camera ({problem})")
    dlt_rms, dlt_max = _rms_max(dlt, X, uv)
    report = {"n_points": n, "dlt_rms_px": dlt_rms, "dlt_max_px": dlt_max, "dlt_skew": float(K[0, 1]),
              "refined": bool(refine), "square_pixels": bool(square_pixels),
              "centre_principal_point": bool(centre_principal_point)}
    camera = dlt
    if refine:
        camera = _refine(dlt, X, uv, square_pixels=square_pixels, centre=centre_principal_point)
    report["rms_px"], report["max_px"] = _rms_max(camera, X, uv)
    if not (math.isfinite(report["rms_px"]) and math.isfinite(report["max_px"])):
        raise InputError("the calibration diverged (non-finite reprojection error): the correspondences do not "
                         "determine a camera")
    return camera, report


#: Coordinates beyond this (mm or pixels) are refused: squares of them would overflow.
_MAX_COORDINATE = 1e12


def _check_correspondences(points3d, points2d) -> tuple[np.ndarray, np.ndarray]:
    """The correspondences as float arrays, or an InputError saying why they cannot determine a camera.

    Degenerate sets are refused before the DLT (whose SVD would otherwise
    run on NaN or meet a rank-deficient system): fewer than 6 distinct
    correspondences; all 2D points one pixel or on one line; all 3D points
    one point, on one line or in one plane.
    """
    try:
        X = np.asarray(points3d, dtype=np.float64)
        uv = np.asarray(points2d, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"calibration needs arrays of numbers ({exc})") from None
    if X.ndim != 2 or X.shape[1] != 3 or uv.ndim != 2 or uv.shape[1] != 2:
        raise InputError(f"calibration needs points3d of shape (n, 3) and points2d of shape (n, 2), "
                         f"got {X.shape} and {uv.shape}")
    if X.shape[0] != uv.shape[0]:
        raise InputError(f"calibration needs one 2D point per 3D point, got {X.shape[0]} and {uv.shape[0]}")
    n = X.shape[0]
    if n < 6:
        raise InputError(f"calibration needs at least 6 correspondences, got {n}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(uv))):
        raise InputError("calibration points must be finite (no NaN: drop the missing markers first)")
    big = max(float(np.abs(X).max()), float(np.abs(uv).max()))
    if big > _MAX_COORDINATE:
        raise InputError(f"calibration points reach {big:.3g}, beyond the {_MAX_COORDINATE:g} (mm or pixels) "
                         f"accepted")
    distinct = np.unique(np.c_[X, uv], axis=0).shape[0]
    if distinct < 6:
        raise InputError(f"calibration needs at least 6 distinct correspondences, got {distinct} (of {n}: the "
                         f"others repeat them)")
    s2 = np.linalg.svd(uv - uv.mean(axis=0), compute_uv=False)
    scale2 = max(1.0, float(np.abs(uv).max()))
    if s2[0] <= 1e-9 * scale2 * math.sqrt(n):
        u0, v0 = uv[0]
        raise InputError(f"all {n} 2D points are the same pixel ({u0:g}, {v0:g}): the camera is not determined; "
                         f"the points must be spread over the image")
    if s2[1] / s2[0] < 1e-6:
        raise InputError(f"all {n} 2D points lie on one line in the image: the camera is not determined; the "
                         f"points must be spread over the image")
    s3 = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
    scale3 = max(1.0, float(np.abs(X).max()))
    hint = "the DLT needs points spread in depth, for example markers from several frames of a moving head"
    if s3[0] <= 1e-9 * scale3 * math.sqrt(n):
        raise InputError(f"all {n} 3D points are the same point (so coplanar and collinear): {hint}")
    if s3[1] / s3[0] < 1e-6:
        raise InputError(f"the 3D points are collinear (so coplanar): {hint}")
    if s3[2] / s3[0] < 1e-6:
        raise InputError(f"the 3D points are coplanar: {hint}")
    return X, uv


def _refine(start: Camera, X: np.ndarray, uv: np.ndarray, *, square_pixels: bool, centre: bool) -> Camera:
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    w, h = start.width, start.height
    f0 = [0.5 * (start.fx + start.fy)] if square_pixels else [start.fx, start.fy]
    c0 = [] if centre else [start.cx, start.cy]
    x0 = np.r_[f0, c0, Rotation.from_matrix(start.R).as_rotvec(), start.t]
    nf = len(f0)

    def unpack(x):
        fx, fy = (x[0], x[0]) if square_pixels else (x[0], x[1])
        cx, cy = (w / 2, h / 2) if centre else (x[nf], x[nf + 1])
        k = nf + len(c0)
        return fx, fy, cx, cy, Rotation.from_rotvec(x[k:k + 3]).as_matrix(), x[k + 3:k + 6]

    def residuals(x):
        fx, fy, cx, cy, R, t = unpack(x)
        pc = X @ R.T + t
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            r = np.concatenate([fx * pc[:, 0] / pc[:, 2] + cx - uv[:, 0],
                                fy * pc[:, 1] / pc[:, 2] + cy - uv[:, 1]])
        return np.where(np.isfinite(r), r, 1e12)  # a point at the camera plane: a huge (finite) error

    fail = "the refinement of the reprojection error failed"
    try:
        sol = least_squares(residuals, x0, method="lm" if X.shape[0] * 2 >= x0.size else "trf", x_scale="jac",
                            xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=200 * x0.size)
        fx, fy, cx, cy, R, t = unpack(sol.x)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise InputError(f"{fail} ({exc}); try --no-refine, or check the 2D points") from None
    camera = Camera(width=w, height=h, fx=float(fx), fy=float(fy), cx=float(cx), cy=float(cy), R=R,
                    t=np.asarray(t, dtype=np.float64))
    problem = check_camera(camera)
    if problem is None and np.any((X @ camera.R.T + camera.t)[:, 2] <= 0):
        problem = "points behind the refined camera"
    if problem:
        raise InputError(f"{fail}: it reached an invalid camera ({problem}); try --no-refine, or check the 2D "
                         f"points")
    return camera


# --------------------------------------------------------------------------------------------
# 2D marker positions in video frames
# --------------------------------------------------------------------------------------------

_POINTS2D_COLUMNS = ("frame", "marker", "u", "v")


def read_points2d(path: str | os.PathLike) -> dict[int, dict[str, tuple[float, float]]]:
    """Read a CSV of 2D marker positions picked in video frames.

    The file has a header row naming at least the columns ``frame``,
    ``marker``, ``u``, ``v`` (any order; other columns are ignored); lines
    starting with ``#`` are comments; every row ends with a line break.  ``frame`` is the video frame index
    (0 = the first frame), ``marker`` a marker name of the session, ``u``,
    ``v`` the pixel position (OpenCV convention, (0, 0) the top-left corner
    of the image).  An empty ``u`` or ``v`` (or ``nan``) means "not visible"
    and is skipped.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    dict of int to dict of str to (float, float)
        ``{frame: {marker: (u, v)}}``.

    Raises
    ------
    FileFormatError
        When the file is missing, not a regular file, larger than
        :data:`MAX_POINTS2D_BYTES`, not UTF-8, lacks a column, or a row is
        malformed (a frame that is not a whole number >= 0, an unnamed
        marker, an infinite ``u`` or ``v``, only one of them given), the
        last row has no line end (a file cut short: a row cut in a number
        would still parse) or a (frame, marker) pair is repeated; the message
        names the line.
    """
    path = Path(path)
    text = _read_text(path, "2D points file", MAX_POINTS2D_BYTES)
    lines = [(i, line) for i, line in enumerate(text.splitlines(), start=1)
             if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise FileFormatError(path, "empty; expected a header row frame,marker,u,v and one row per point")
    try:
        rows = list(csv.reader([line for _, line in lines]))
    except csv.Error as exc:
        raise FileFormatError(path, f"not a readable CSV ({exc})") from None
    header = [c.strip().lower() for c in rows[0]]
    missing = [c for c in _POINTS2D_COLUMNS if c not in header]
    if missing:
        raise FileFormatError(path, f"line {lines[0][0]}: header lacks the column(s) {', '.join(missing)} "
                                    f"(expected frame,marker,u,v)")
    col = {c: header.index(c) for c in _POINTS2D_COLUMNS}
    last = text.splitlines()[-1] if text else ""
    if len(lines) > 1 and not text.endswith(("\n", "\r")) and last == lines[-1][1]:
        # a row cut in a number still parses: only the missing line end tells a truncated file
        raise FileFormatError(path, f"line {lines[-1][0]}, the last, has no line end: the file looks cut short "
                                    f"(every row ends with a line break)")
    out: dict[int, dict[str, tuple[float, float]]] = {}
    seen: set[tuple[int, str]] = set()
    for (lineno, _), row in zip(lines[1:], rows[1:], strict=True):
        if len(row) < len(header):
            raise FileFormatError(path, f"line {lineno}: {len(row)} fields for {len(header)} columns")
        frame_text = row[col["frame"]].strip()
        u_text, v_text = row[col["u"]].strip(), row[col["v"]].strip()
        try:
            frame = int(frame_text)
            u = float(u_text) if u_text else math.nan
            v = float(v_text) if v_text else math.nan
        except ValueError:
            raise FileFormatError(path, f"line {lineno}: frame must be an integer and u, v numbers, got "
                                        f"{_short(frame_text)}, {_short(u_text)}, {_short(v_text)}") from None
        marker = row[col["marker"]].strip()
        if frame < 0 or not marker:
            raise FileFormatError(path, f"line {lineno}: frame must be >= 0 and the marker named")
        if math.isinf(u) or math.isinf(v):
            raise FileFormatError(path, f"line {lineno}: u, v must be finite (or both empty for a marker not "
                                        f"visible), got {_short(u_text)}, {_short(v_text)}")
        if math.isnan(u) != math.isnan(v):
            raise FileFormatError(path, f"line {lineno}: u and v must both be given or both be empty (not "
                                        f"visible), got {_short(u_text)}, {_short(v_text)}")
        if max(abs(u), abs(v)) > _MAX_COORDINATE:
            raise FileFormatError(path, f"line {lineno}: u, v = {u:g}, {v:g} px is not a pixel position")
        if (frame, marker) in seen:
            raise FileFormatError(path, f"line {lineno}: frame {frame}, marker {marker} given twice")
        seen.add((frame, marker))
        out.setdefault(frame, {})
        if not math.isnan(u):
            out[frame][marker] = (u, v)
    return out


def marker_correspondences(markers, points2d: dict, *, fps: float, video_start_s: float,
                           frames=None, source: str = "", n_video_frames: int | None = None,
                           image_size: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Pair 2D marker positions in video frames with the 3D markers at the same time.

    Video frame ``k`` is at marker-clock time ``video_start_s + k / fps``;
    the 3D position there is interpolated linearly between the two nearest
    marker frames.  A marker missing (NaN) in either of them is skipped, and
    so is a video frame outside the marker recording.

    Parameters
    ----------
    markers : MarkerData
        3D markers (lab frame, mm).
    points2d : dict
        ``{frame: {marker: (u, v)}}`` as from :func:`read_points2d`.
    fps : float
        Video frame rate.
    video_start_s : float
        Marker-clock time of video frame 0 (a session's ``video_start_s``).
    frames : iterable of int, optional
        Use only these video frames (default: all in ``points2d``).
    source : str, optional
        The 2D points file, named in error messages.
    n_video_frames : int, optional
        The frames of the video: a 2D point in a later frame is an error.
    image_size : (int, int), optional
        ``(width, height)`` of the video: a 2D point outside the image
        ``[0, width] x [0, height]`` is an error.

    Returns
    -------
    points3d : ndarray, shape (n, 3)
    points2d : ndarray, shape (n, 2)
    info : dict
        ``frames_used`` (list of int), ``frames_outside_markers`` (list of
        int), ``points_missing_3d`` (int), ``n_points``.

    Raises
    ------
    FileFormatError
        (Naming ``source``; InputError without it.)  When a marker name is
        unknown (they are listed), a frame is beyond the video or a point
        outside the image.
    InputError
        When a requested frame is negative or has no 2D points, or the frame
        rate or the video start is not finite (the rate positive).
    """
    def bad(problem):
        return FileFormatError(source, problem) if source else InputError(problem)

    try:
        fps_ok = math.isfinite(float(fps)) and float(fps) > 0
        start_ok = math.isfinite(float(video_start_s))
    except (TypeError, ValueError):
        fps_ok = start_ok = False
    if not fps_ok:
        raise InputError(f"{source + ': ' if source else ''}video frame rate must be a positive number, got {fps!r}")
    if not start_ok:
        raise InputError(f"the video start must be a finite number of seconds, got {video_start_s!r}")
    index = {name: j for j, name in enumerate(markers.names)}
    unknown = sorted({m for pts in points2d.values() for m in pts if m not in index})
    if unknown:
        of = f" of {markers.source}" if markers.source else ""
        raise bad(f"unknown marker(s) {_listing(unknown)}; the markers{of} are {_listing(markers.names, 30)}")
    if n_video_frames is not None:
        beyond = sorted(k for k in points2d if k >= n_video_frames)
        if beyond:
            raise bad(f"video frame(s) {_listing(beyond)} beyond the video's {n_video_frames} frames "
                      f"(0..{n_video_frames - 1})")
    if image_size is not None:
        w, h = image_size
        off = [(k, m, uv) for k in sorted(points2d) for m, uv in points2d[k].items()
               if not (0 <= uv[0] <= w and 0 <= uv[1] <= h)]
        if off:
            k, m, (u, v) = off[0]
            raise bad(f"{len(off)} point(s) outside the {w} x {h} image, the first frame {k}, marker {m} at "
                      f"({u:g}, {v:g}) px (expected 0 <= u <= {w}, 0 <= v <= {h})")
    if frames is None:
        keys = sorted(points2d)
    else:
        try:
            keys = sorted({int(f) for f in frames})
        except (TypeError, ValueError, OverflowError):
            raise InputError(f"frames must be whole numbers, got {_short(frames)}") from None
        if keys and keys[0] < 0:
            raise InputError(f"video frames are numbered from 0, got {keys[0]}")
    absent = [k for k in keys if k not in points2d]
    if absent:
        raise InputError(f"{source + ': ' if source else ''}no 2D points for video frame(s) {_listing(absent)}")
    pos = markers.positions
    X, U, used, outside, missing = [], [], [], [], 0
    for k in keys:
        f = (video_start_s + k / float(fps) - markers.start_time_s) * markers.rate_hz
        if f < -1e-9 or f > markers.n_frames - 1 + 1e-9:
            outside.append(k)
            continue
        f = min(max(f, 0.0), markers.n_frames - 1.0)
        i0 = min(int(math.floor(f + 1e-9)), markers.n_frames - 1)
        a = f - i0
        i1 = min(i0 + 1, markers.n_frames - 1)
        any_used = False
        for name, (u, v) in points2d[k].items():
            j = index[name]
            p = pos[i0, j] if a < 1e-9 else (1.0 - a) * pos[i0, j] + a * pos[i1, j]
            if np.isnan(p).any():
                missing += 1
                continue
            X.append(p)
            U.append((u, v))
            any_used = True
        if any_used:
            used.append(k)
    info = {"frames_used": used, "frames_outside_markers": outside, "points_missing_3d": missing,
            "n_points": len(X)}
    return np.asarray(X, dtype=np.float64).reshape(-1, 3), np.asarray(U, dtype=np.float64).reshape(-1, 2), info
