"""Pinhole cameras: the camera JSON of a session, projection, and a VTK camera from it.

Convention (OpenCV): a world point ``X`` (mm, the marker lab frame) maps to
camera coordinates ``Xc = R X + t`` (x right, y down, z forward), then to
pixels ``u = fx xc/zc + cx``, ``v = fy yc/zc + cy``; pixel (0, 0) is the
top-left corner of the top-left pixel, so its centre is (0.5, 0.5).  No lens
distortion is modelled (``distortion`` must be all zero).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._atomic import atomic_path
from .errors import FileFormatError

__all__ = ["Camera", "read_camera", "write_camera"]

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
