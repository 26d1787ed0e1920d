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


def frontal_camera(width: int = 640, height: int = 480, *, distance: float = 1000.0, focal: float = 2300.0,
                   lab_rotation=None, lab_translation=None) -> Camera:
    """A camera ``distance`` mm in front of the face (reference head pose), looking at it, in the lab frame.

    ``lab_rotation``, ``lab_translation``: the lab frame (``p_lab = R p_head + t``; default today's).
    """
    R_lab = LAB_ROTATION if lab_rotation is None else np.asarray(lab_rotation, dtype=np.float64)
    t_lab = LAB_TRANSLATION if lab_translation is None else np.asarray(lab_translation, dtype=np.float64)
    c_head = np.array([0.0, -8.0, 100.0 + distance])
    r_cam_head = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # x right, y down, z forward
    R = r_cam_head @ R_lab.T
    c_lab = R_lab @ c_head + t_lab
    return Camera(width=width, height=height, fx=focal, fy=focal, cx=width / 2, cy=height / 2, R=R, t=-R @ c_lab)


def render_video(path, camera: Camera, times, *, audio=None, audio_rate=None, resolution: float = 2.0,
                 show_progress=None, variant=None) -> int:
    """Render the face at marker-clock ``times`` (one frame each) into an MP4 at ``path``.

    ``resolution`` scales the skin grid (2.0: 1.0 x 0.8 mm); ``variant``
    (:class:`~facevis.speaker.variants.Variant`, default today's speaker) gives
    the warp, the marker dots and the lab frame.  Returns the number of frames.
    """
    warp = None if variant is None else variant.warp
    markers = MARKERS if variant is None else variant.layout.markers
    R_ref = LAB_ROTATION if variant is None else variant.lab_rotation
    t_ref = LAB_TRANSLATION if variant is None else variant.lab_translation
    ensure_offscreen()
    import pyvista as pv

    times = np.asarray(times, dtype=np.float64)
    fps = 1.0 / np.median(np.diff(times))
    skin = skin_sheet(ds=0.5 * resolution, dh=0.4 * resolution, warp=warp)
    cav = cavity_sheet(warp=warp)
    rgb = np.round(255 * color0(skin.s, skin.h, markers=list(markers.values()))).astype(np.uint8)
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
                R_lab = R_ref @ Rh[k]
                t_lab = R_ref @ th[k] + t_ref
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
