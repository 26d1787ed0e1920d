"""The frontal picture of a scan for the face-landmark model, and its landmarks cast back onto the scan.

:func:`landmarks_on_scan` renders the textured scan off screen through a
pinhole camera in front of the face (:func:`front_camera_for`: the scan
frame's +z, up +y, the front half of the head framed), finds the face's 468
landmarks (:class:`facevis.landmarks.model.FaceLandmarker`) and casts each
along its camera ray onto the surface, with the render's depth
(:func:`cast_to_surface`), which gives its (theta, height).  The marks are
drawn from them by :mod:`facevis.fit.automarks`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from facevis.conventions import cartesian_to_cylindrical
from facevis.errors import InputError

__all__ = ["FOCAL_PX", "IMAGE_SIZE", "ScanLandmarks", "cast_to_surface", "front_camera_for", "landmarks_on_scan",
           "render_for_landmarks"]

#: Rendered picture's side in pixels.
IMAGE_SIZE = 512

#: Focal length of the picture's camera in pixels (a 28 degree view: a portrait lens).
FOCAL_PX = 1000.0

def front_camera_for(mesh, *, size: int = IMAGE_SIZE, focal: float = FOCAL_PX, margin: float = 1.1):
    """A pinhole camera (:class:`facevis.evaluation.camera.Camera`, scan frame) in front of the face.

    It looks along -z at the front half of the scan (the points within 60
    degrees of the +z axis), image right = scan +x (the speaker's left), image
    down = scan -y, so that the picture is the face as a person facing it
    sees it, framed with ``margin`` around.
    """
    from facevis.evaluation.camera import Camera

    pts = np.asarray(mesh.points, dtype=np.float64)
    front = pts[pts[:, 2] > 0.5 * np.hypot(pts[:, 0], pts[:, 2])]
    if len(front) < 100:
        raise InputError("the scan has almost no surface in front of its axis (the face looks along +z in the "
                         "scan frame: docs/conventions)")
    lo, hi = front.min(axis=0), front.max(axis=0)
    c = (lo + hi) / 2
    half = margin * max(hi[0] - lo[0], hi[1] - lo[1]) / 2
    distance = focal * half / (size / 2) + hi[2]
    centre = np.array([c[0], c[1], distance])
    R = np.diag([1.0, -1.0, -1.0])
    return Camera(width=size, height=size, fx=focal, fy=focal, cx=size / 2, cy=size / 2, R=R, t=-R @ centre)


def render_for_landmarks(mesh, texture, camera) -> tuple[np.ndarray, np.ndarray]:
    """The textured scan seen through ``camera`` on black (voids read as shadow, as nostrils do).

    Returns the picture (h, w, 3) uint8 and its depth (h, w): every pixel's
    distance from the camera along its axis in mm, NaN where no surface is.
    """
    from facevis.render.scans import add_scan_mesh
    from facevis.render.scene import plotter, screenshot

    p = plotter((camera.width, camera.height), multi_samples=0)
    try:
        p.set_background("black")
        add_scan_mesh(p, mesh, texture)
        distance = float(np.linalg.norm(camera.center - np.asarray(mesh.center)))
        radius = float(np.linalg.norm(np.ptp(np.asarray(mesh.points), axis=0))) / 2
        camera.apply_to_plotter(p, clipping_range=(max(distance - 2 * radius, 1.0), distance + 2 * radius))
        image = screenshot(p)
        depth = -np.asarray(p.get_image_depth(fill_value=np.nan, reset_camera_clipping_range=False),
                            dtype=np.float64)
        return image, depth
    finally:
        p.close()


def cast_to_surface(depth: np.ndarray, camera, uv) -> np.ndarray:
    """The surface points ``(n, 3)`` seen at pixels ``uv`` of a picture with this ``depth`` (NaN off the surface).

    The depth is interpolated bilinearly between pixel centres; a landmark
    next to a pixel without surface takes the nearest surface pixel's depth
    of its four, and one with none is NaN.
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    h, w = depth.shape
    x = np.clip(uv[:, 0] - 0.5, 0, w - 1.000001)
    y = np.clip(uv[:, 1] - 0.5, 0, h - 1.000001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    corners = np.stack([depth[y0, x0], depth[y0, x0 + 1], depth[y0 + 1, x0], depth[y0 + 1, x0 + 1]], axis=1)
    wts = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], axis=1)
    ok = np.isfinite(corners)
    wts = np.where(ok, wts, 0.0)
    z = np.where(wts.sum(axis=1) > 0, np.nansum(corners * wts, axis=1) / np.maximum(wts.sum(axis=1), 1e-12), np.nan)
    z = np.where(ok.all(axis=1) | ~ok.any(axis=1), z, np.nanmin(np.where(ok, corners, np.inf), axis=1))
    z[~ok.any(axis=1)] = np.nan
    cam = np.stack([(uv[:, 0] - camera.cx) / camera.fx * z, (uv[:, 1] - camera.cy) / camera.fy * z, z], axis=1)
    return (cam - np.asarray(camera.t)) @ np.asarray(camera.R)


@dataclass(frozen=True)
class ScanLandmarks:
    """The model's landmarks of one scan: in its frontal picture and on its surface."""

    image: np.ndarray
    camera: object
    uv: np.ndarray            # (468, 2) pixels
    theta_height: np.ndarray  # (468, 2), NaN where the ray missed
    score: float
    depth: np.ndarray = None  # (h, w) mm along the camera axis, NaN off the surface


def landmarks_on_scan(scan, mesh, landmarker, *, size: int = IMAGE_SIZE) -> ScanLandmarks:
    """Render ``scan`` from the front, find the face's landmarks, cast them onto the surface.

    Raises
    ------
    InputError
        The model finds no face in the picture (the scan's name says which).
    """
    if scan.texture is None:
        raise InputError(f"scan {scan.name!r}: automatic marks need the scan's colour map (texture)")
    camera = front_camera_for(mesh, size=size)
    image, depth = render_for_landmarks(mesh, scan.texture, camera)
    found = landmarker(image)
    if found is None:
        raise InputError(f"scan {scan.name!r}: the landmark model finds no face in the frontal render of the scan")
    xyz = cast_to_surface(depth, camera, found.uv)
    th, h, _ = cartesian_to_cylindrical(xyz)
    th_h = np.stack([th, h], axis=1)
    return ScanLandmarks(image=image, camera=camera, uv=found.uv, theta_height=th_h, score=found.score, depth=depth)
