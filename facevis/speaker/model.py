"""The digital speaker as a whole: frames, scan poses, simulated scans, the recording and its ground truth.

Frames (all in mm):

head frame
    The frame of the head model (docs: conventions: y up, the
    face looks along +z).
scan frame (one per basis scan)
    ``p_scan = R_s p_head + t_s``: the speaker sat down for every scan a little
    differently (a degree or two, a millimetre or two).
lab frame (the marker system)
    ``p_lab = R_lab (R_h(t) p_head + t_h(t)) + t_lab``: the head moves
    (``R_h``, ``t_h`` from :func:`~facevis.speaker.timeline.head_pose_at`), and
    the lab axes are those of a motion-capture system in front of the speaker:
    X to the speaker's left, Y away from the face, Z up.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from facevis.io.scan import CylindricalScan

from .articulation import Articulation
from .head import CAVITY_COLOR, color0
from .layout import MARKERS
from .scanner import ScannerModel, incidence_cosine, occlusion_mask, rasterize_max_radius
from .surface import MaterialSheet

__all__ = ["LAB_ROTATION", "LAB_TRANSLATION", "apply", "scan_poses", "simulate_scan"]

LAB_ROTATION = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
LAB_TRANSLATION = np.array([40.0, 1500.0, 1150.0])


def apply(R, t, p):
    """``R p + t`` for points ``(..., 3)``."""
    return np.asarray(p) @ np.asarray(R).T + np.asarray(t)


def scan_poses(names, rng) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """A small random rigid pose (scan frame from head frame) per scan: about 1.5 degrees and 1.5 mm."""
    out = {}
    for name in names:
        rv = rng.normal(scale=np.deg2rad(1.0), size=3)
        t = rng.normal(scale=1.2, size=3)
        out[name] = (Rotation.from_rotvec(rv).as_matrix(), t)
    return out


def _marker_dots():
    return list(MARKERS.values())


def simulate_scan(name: str, art: Articulation, pose, *, skin: MaterialSheet, cavity: MaterialSheet,
                  model: ScannerModel, rng: np.random.Generator, markers=None) -> tuple[CylindricalScan, dict]:
    """Scan the speaker in posture ``art`` sitting at ``pose``.

    Returns the scan (radius with voids and noise, quantized; texture on the
    grid) and a dict of diagnostics (void counts by cause).  ``markers`` is the
    name -> material ``(s, h)`` table of the marker dots painted on the skin
    (default: :data:`~facevis.speaker.layout.MARKERS`).
    """
    R, t = pose
    pts = [apply(R, t, skin.positions(art)), apply(R, t, cavity.positions(art))]
    n_skin = skin.s.size
    points = np.concatenate(pts)
    tris = np.concatenate([skin.triangles, cavity.triangles + n_skin])
    attrs = np.stack([np.concatenate([skin.s, cavity.s]), np.concatenate([skin.h, cavity.h]),
                      np.concatenate([np.zeros(n_skin), np.ones(cavity.s.size)])], axis=1)
    r, a = rasterize_max_radius(points, tris, attrs, nlg=model.nlg, nlt=model.nlt,
                                lgincr=model.lgincr, ltincr=model.ltincr)
    theta = np.arange(model.nlg) * model.lgincr
    height = (np.arange(model.nlt) - model.nlt // 2) * model.ltincr
    hit = np.isfinite(r)
    cut = (np.abs(theta - np.pi) <= model.cut_half_width)[:, None] & \
          ((height >= model.cut_height[0]) & (height <= model.cut_height[1]))[None, :]
    occluded = occlusion_mask(r, height, elevation=model.camera_elevation)
    with np.errstate(invalid="ignore"):
        grazing = incidence_cosine(r, lgincr=model.lgincr, ltincr=model.ltincr) < np.cos(model.max_incidence)
    valid = hit & cut & ~occluded & ~grazing
    noisy = r + rng.normal(scale=model.noise_mm, size=r.shape)
    step = 2**model.rshift
    quant = np.round(np.round(noisy * 1000.0) / step) * step / 1000.0
    radius = np.where(valid, quant, np.nan)

    tex = np.zeros(r.shape + (3,), dtype=np.uint8)
    skin_px = valid & (a[..., 2] < 0.5)
    cav_px = valid & (a[..., 2] >= 0.5)
    dots = _marker_dots() if markers is None else list(markers.values())
    tex[skin_px] = np.round(255 * color0(a[..., 0][skin_px], a[..., 1][skin_px], markers=dots))
    tex[cav_px] = np.round(255 * CAVITY_COLOR).astype(np.uint8)

    lg = np.nonzero(cut.any(axis=1))[0]
    lt = np.nonzero(cut.any(axis=0))[0]
    scan = CylindricalScan(radius=radius, lgincr=model.lgincr, ltincr=model.ltincr,
                           lg_window=(int(lg[0]), int(lg[-1])), lt_window=(int(lt[0]), int(lt[-1])),
                           texture=tex, name=name, rshift=model.rshift,
                           header={"NAME": f"digital speaker {name}"})
    diag = {"hit": int(hit.sum()), "in_cut": int((hit & cut).sum()),
            "occluded": int((hit & cut & occluded).sum()), "grazing": int((hit & cut & grazing & ~occluded).sum()),
            "valid": int(valid.sum())}
    return scan, diag
