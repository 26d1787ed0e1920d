"""Analytic scans and fitted meshes for the fit-quality and fit-figure tests (cylinders on a known grid)."""

from __future__ import annotations

import numpy as np
import pyvista as pv

from facevis import CylindricalScan
from facevis.conventions import cylindrical_to_cartesian

NLG, NLT = 512, 256
LGINCR, LTINCR = 2 * np.pi / NLG, 0.8
LG_WIN, LT_WIN = (200, 312), (70, 190)          # the scan's valid window (theta ~ 2.45..3.83 rad, height -46..49 mm)


def cylinder_scan(radius: float = 100.0, *, lg=LG_WIN, lt=LT_WIN) -> CylindricalScan:
    r = np.full((NLG, NLT), np.nan)
    r[lg[0]:lg[1] + 1, lt[0]:lt[1] + 1] = radius
    return CylindricalScan(r, lgincr=LGINCR, ltincr=LTINCR, lg_window=lg, lt_window=lt, name="cylinder")


def grid_fitted_mesh(theta_range, height_range, n_theta: int, n_height: int, radius, *,
                     drop=None, marker_names=("ULC", "LLC")) -> pv.PolyData:
    """A fitted mesh by hand: a grid in (theta, height), triangles counter-clockwise there, on r = radius(theta, h)."""
    th = np.linspace(*theta_range, n_theta)
    hh = np.linspace(*height_range, n_height)
    T, H = np.meshgrid(th, hh, indexing="ij")
    theta, height = T.ravel(), H.ravel()
    r = np.broadcast_to(radius(theta, height) if callable(radius) else radius, theta.shape).astype(float)
    idx = np.arange(theta.size).reshape(n_theta, n_height)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()          # (i, j), (i+1, j)
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()             # (i+1, j+1), (i, j+1)
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    if drop is not None:
        centre_t, centre_h = theta[tris].mean(axis=1), height[tris].mean(axis=1)
        tris = tris[~drop(centre_t, centre_h)]
    mesh = pv.PolyData.from_regular_faces(cylindrical_to_cartesian(theta, height, r), tris)
    mesh.point_data["theta"] = theta
    mesh.point_data["height"] = height
    mesh.point_data["radius"] = r
    mesh.point_data["in_void"] = np.zeros(theta.size, np.uint8)
    mesh.point_data["feature_id"] = np.full(theta.size, -1, np.int32)
    mesh.point_data["marker"] = np.full(theta.size, -1, np.int32)
    mesh.field_data["marker_names"] = np.array(marker_names)
    return mesh


# the mesh lies inside the scan window, with a 0.01 rad step in theta
THETA_RANGE = (2.6, 3.7)
HEIGHT_RANGE = (-40.0, 40.0)
N_THETA, N_HEIGHT = 111, 41
D_THETA = (THETA_RANGE[1] - THETA_RANGE[0]) / (N_THETA - 1)


def region_points(scan, region):
    lg, lt = np.nonzero(region)
    return cylindrical_to_cartesian(scan.theta[lg], scan.height[lt], scan.radius[lg, lt])
