"""The digital speaker's frontal video: the true textured face rendered from a calibrated camera."""

from __future__ import annotations

import numpy as np

from facevis.evaluation.camera import Camera
from facevis.io.video import VideoWriter
from facevis.progress import progress
from facevis.render.offscreen import ensure_offscreen

from .articulation import Articulation
from .head import CAVITY_COLOR, color0
from .layout import MARKERS
from .model import LAB_ROTATION, LAB_TRANSLATION, apply
from .surface import cavity_sheet, skin_sheet
from .timeline import articulation_at, head_pose_at

__all__ = ["frontal_camera", "render_video"]


def frontal_camera(width: int = 640, height: int = 480, *, distance: float = 1000.0, focal: float = 2300.0) -> Camera:
    """A camera ``distance`` mm in front of the face (reference head pose), looking at it, in the lab frame."""
    c_head = np.array([0.0, -8.0, 100.0 + distance])
    r_cam_head = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # x right, y down, z forward
    R = r_cam_head @ LAB_ROTATION.T
    c_lab = LAB_ROTATION @ c_head + LAB_TRANSLATION
    return Camera(width=width, height=height, fx=focal, fy=focal, cx=width / 2, cy=height / 2, R=R, t=-R @ c_lab)


def render_video(path, camera: Camera, times, *, audio=None, audio_rate=None, resolution: float = 2.0,
                 show_progress=None) -> int:
    """Render the face at marker-clock ``times`` (one frame each) into an MP4 at ``path``.

    ``resolution`` scales the skin grid (2.0: 1.0 x 0.8 mm).  Returns the number of frames.
    """
    ensure_offscreen()
    import pyvista as pv

    times = np.asarray(times, dtype=np.float64)
    fps = 1.0 / np.median(np.diff(times))
    skin = skin_sheet(ds=0.5 * resolution, dh=0.4 * resolution)
    cav = cavity_sheet()
    rgb = np.round(255 * color0(skin.s, skin.h, markers=list(MARKERS.values()))).astype(np.uint8)
    arts = articulation_at(times)
    Rh, th = head_pose_at(times)

    theme = pv.themes.Theme()
    theme.multi_samples = 0  # multisampling costs about 4x on llvmpipe
    plotter = pv.Plotter(off_screen=True, window_size=[camera.width, camera.height], theme=theme)
    try:
        plotter.set_background((0.16, 0.18, 0.22))
        skin_mesh = pv.PolyData.from_regular_faces(skin.positions(Articulation()), skin.triangles)
        skin_mesh.point_data["rgb"] = rgb
        cav_mesh = pv.PolyData.from_regular_faces(cav.positions(Articulation()), cav.triangles)
        plotter.add_mesh(skin_mesh, scalars="rgb", rgb=True, smooth_shading=True, ambient=0.2, diffuse=0.85,
                         specular=0.08, specular_power=20)
        plotter.add_mesh(cav_mesh, color=CAVITY_COLOR, ambient=0.3)
        camera.apply_to_plotter(plotter, clipping_range=(200.0, 3000.0))
        with VideoWriter(path, fps=fps, size=(camera.width, camera.height), audio=audio,
                         audio_rate=audio_rate) as writer:
            for k in progress(range(times.size), desc="video", enable=show_progress):
                art = Articulation(*arts[k])
                R_lab = LAB_ROTATION @ Rh[k]
                t_lab = LAB_ROTATION @ th[k] + LAB_TRANSLATION
                for mesh, sheet in ((skin_mesh, skin), (cav_mesh, cav)):
                    mesh.points = apply(R_lab, t_lab, sheet.positions(art))
                    if mesh is skin_mesh:
                        mesh.compute_normals(inplace=True, split_vertices=False, consistent_normals=False,
                                             auto_orient_normals=False)
                plotter.render()
                frame = np.asarray(plotter.screenshot(return_img=True))[:, :, :3]
                writer.write(np.ascontiguousarray(frame))
    finally:
        plotter.close()
    return int(times.size)
