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
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._atomic import atomic_path
from .errors import FileFormatError, InputError

__all__ = ["Camera", "calibrate_dlt", "marker_correspondences", "read_camera", "read_points2d", "write_camera"]

_FORMAT = "facevis-camera"


@dataclass(frozen=True)
class Camera:
    """A pinhole camera (see the module docstring for the convention)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    R: np.ndarray
    t: np.ndarray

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
            "format": _FORMAT, "version": 1,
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
            raise FileFormatError("<camera>", "rendering needs the principal point at the image centre")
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


def write_camera(camera: Camera, path: str | os.PathLike) -> Path:
    """Write the camera JSON atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(camera.to_json(), indent=2) + "\n")
    return Path(path)


def read_camera(path: str | os.PathLike) -> Camera:
    """Read a camera JSON written by :func:`write_camera` (or by hand, same keys)."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileFormatError(path, "camera file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FileFormatError(path, f"not valid JSON ({exc})") from None
    try:
        K = np.asarray(d["K"], dtype=np.float64)
        R = np.asarray(d["R"], dtype=np.float64)
        t = np.asarray(d["t"], dtype=np.float64)
        w, h = int(d["width"]), int(d["height"])
    except (KeyError, TypeError, ValueError) as exc:
        raise FileFormatError(path, f"camera JSON needs width, height, K, R and t ({exc})") from None
    if K.shape != (3, 3) or R.shape != (3, 3) or t.shape != (3,):
        raise FileFormatError(path, f"K and R must be 3x3 and t of length 3, got {K.shape}, {R.shape}, {t.shape}")
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise FileFormatError(path, "R is not a rotation matrix")
    if np.any(np.asarray(d.get("distortion", [0.0]), dtype=float) != 0):
        raise FileFormatError(path, "lens distortion is not supported (distortion must be all zero)")
    return Camera(width=w, height=h, fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], R=R, t=t)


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
        For fewer than 6 points, mismatched shapes, NaN or infinite values,
        coplanar (or collinear) 3D points, a rank-deficient system, or points
        behind the estimated camera.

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

    X = np.asarray(points3d, dtype=np.float64)
    uv = np.asarray(points2d, dtype=np.float64)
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
    if centre_principal_point and not refine:
        raise InputError("centre_principal_point needs refine=True")
    width, height = int(width), int(height)
    if width <= 0 or height <= 0:
        raise InputError(f"image size must be positive, got {width} x {height}")
    spread = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
    if spread[0] == 0 or spread[2] / spread[0] < 1e-6:
        raise InputError("the 3D points are coplanar (or collinear): the DLT needs points spread in depth, "
                         "for example markers from several frames of a moving head")

    T3, T2 = _normalizer(X), _normalizer(uv)
    Xn = (np.c_[X, np.ones(n)] @ T3.T)
    un = (np.c_[uv, np.ones(n)] @ T2.T)[:, :2]
    A = np.zeros((2 * n, 12))
    A[0::2, 0:4] = Xn
    A[0::2, 8:12] = -un[:, :1] * Xn
    A[1::2, 4:8] = Xn
    A[1::2, 8:12] = -un[:, 1:2] * Xn
    _, sv, vt = np.linalg.svd(A, full_matrices=False)
    if sv[-2] / sv[0] < 1e-8:
        raise InputError("the correspondences do not determine a camera (the linear system is rank deficient: "
                         "points degenerate, e.g. coplanar or repeated)")
    P = np.linalg.inv(T2) @ vt[-1].reshape(3, 4) @ T3

    K, R = rq(P[:, :3])
    D = np.diag(np.where(np.diag(K) < 0, -1.0, 1.0))
    K, R = K @ D, D @ R
    if np.linalg.det(R) < 0:  # P is defined up to sign: -P has the same projections
        P, R = -P, -R
    t = np.linalg.solve(K, P[:, 3])  # P = lambda K R [I | t] and the RQ factor is lambda K
    K = K / K[2, 2]
    if np.median((X @ R.T + t)[:, 2]) < 0:
        raise InputError("the points lie behind the estimated camera: the 2D points may be mirrored or "
                         "matched to the wrong markers")
    dlt = Camera(width=width, height=height, fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], R=R, t=t)
    dlt_rms, dlt_max = _rms_max(dlt, X, uv)
    report = {"n_points": n, "dlt_rms_px": dlt_rms, "dlt_max_px": dlt_max, "dlt_skew": float(K[0, 1]),
              "refined": bool(refine), "square_pixels": bool(square_pixels),
              "centre_principal_point": bool(centre_principal_point)}
    camera = dlt
    if refine:
        camera = _refine(dlt, X, uv, square_pixels=square_pixels, centre=centre_principal_point)
    report["rms_px"], report["max_px"] = _rms_max(camera, X, uv)
    return camera, report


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
        return np.concatenate([fx * pc[:, 0] / pc[:, 2] + cx - uv[:, 0], fy * pc[:, 1] / pc[:, 2] + cy - uv[:, 1]])

    sol = least_squares(residuals, x0, method="lm" if X.shape[0] * 2 >= x0.size else "trf", x_scale="jac",
                        xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=200 * x0.size)
    fx, fy, cx, cy, R, t = unpack(sol.x)
    return Camera(width=w, height=h, fx=float(fx), fy=float(fy), cx=float(cx), cy=float(cy), R=R,
                  t=np.asarray(t, dtype=np.float64))


# --------------------------------------------------------------------------------------------
# 2D marker positions in video frames
# --------------------------------------------------------------------------------------------

_POINTS2D_COLUMNS = ("frame", "marker", "u", "v")


def read_points2d(path: str | os.PathLike) -> dict[int, dict[str, tuple[float, float]]]:
    """Read a CSV of 2D marker positions picked in video frames.

    The file has a header row naming at least the columns ``frame``,
    ``marker``, ``u``, ``v`` (any order; other columns are ignored); lines
    starting with ``#`` are comments.  ``frame`` is the video frame index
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
        When the file is missing, lacks a column, or a row is malformed or
        repeats a (frame, marker) pair; the message names the line.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileFormatError(path, "2D points file not found") from None
    except UnicodeDecodeError:
        raise FileFormatError(path, "not a UTF-8 text file") from None
    lines = [(i, line) for i, line in enumerate(text.splitlines(), start=1)
             if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        raise FileFormatError(path, "empty; expected a header row frame,marker,u,v and one row per point")
    rows = list(csv.reader([line for _, line in lines]))
    header = [c.strip().lower() for c in rows[0]]
    missing = [c for c in _POINTS2D_COLUMNS if c not in header]
    if missing:
        raise FileFormatError(path, f"line {lines[0][0]}: header lacks the column(s) {', '.join(missing)} "
                                    f"(expected frame,marker,u,v)")
    col = {c: header.index(c) for c in _POINTS2D_COLUMNS}
    out: dict[int, dict[str, tuple[float, float]]] = {}
    for (lineno, _), row in zip(lines[1:], rows[1:], strict=True):
        if len(row) < len(header):
            raise FileFormatError(path, f"line {lineno}: {len(row)} fields for {len(header)} columns")
        try:
            frame_text = row[col["frame"]].strip()
            frame = int(frame_text)
            u_text, v_text = row[col["u"]].strip(), row[col["v"]].strip()
            u = float(u_text) if u_text else math.nan
            v = float(v_text) if v_text else math.nan
        except ValueError:
            raise FileFormatError(path, f"line {lineno}: frame must be an integer and u, v numbers, got "
                                        f"{row[col['frame']]!r}, {row[col['u']]!r}, {row[col['v']]!r}") from None
        marker = row[col["marker"]].strip()
        if frame < 0 or not marker:
            raise FileFormatError(path, f"line {lineno}: frame must be >= 0 and the marker named")
        if math.isinf(u) or math.isinf(v):
            raise FileFormatError(path, f"line {lineno}: u, v must be finite")
        if marker in out.get(frame, {}):
            raise FileFormatError(path, f"line {lineno}: frame {frame}, marker {marker} given twice")
        if math.isnan(u) or math.isnan(v):
            out.setdefault(frame, {})
            continue
        out.setdefault(frame, {})[marker] = (u, v)
    return out


def marker_correspondences(markers, points2d: dict, *, fps: float, video_start_s: float,
                           frames=None, source: str = "") -> tuple[np.ndarray, np.ndarray, dict]:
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

    Returns
    -------
    points3d : ndarray, shape (n, 3)
    points2d : ndarray, shape (n, 2)
    info : dict
        ``frames_used`` (list of int), ``frames_outside_markers`` (list of
        int), ``points_missing_3d`` (int), ``n_points``.

    Raises
    ------
    InputError
        When a marker name is unknown (all are listed), a requested frame has
        no 2D points, or the frame rate is not positive.
    """
    where = f"{source}: " if source else ""
    if not (math.isfinite(float(fps)) and float(fps) > 0):
        raise InputError(f"{where}video frame rate must be positive, got {fps!r}")
    index = {name: j for j, name in enumerate(markers.names)}
    unknown = sorted({m for pts in points2d.values() for m in pts if m not in index})
    if unknown:
        raise InputError(f"{where}unknown marker(s) {', '.join(unknown)}; the markers"
                         f"{' of ' + markers.source if markers.source else ''} are {', '.join(markers.names)}")
    keys = sorted(points2d) if frames is None else sorted({int(f) for f in frames})
    absent = [k for k in keys if k not in points2d]
    if absent:
        raise InputError(f"{where}no 2D points for video frame(s) {', '.join(map(str, absent[:10]))}")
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
