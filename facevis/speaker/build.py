"""Build the digital-speaker sample session: ``facevis sample build --out DIR``.

Everything is derived from one seed, so the same version of the generator
rebuilds the same session (see ``docs/digital_speaker.rst`` for what is
bit-identical and what is compared within a tolerance).
"""

from __future__ import annotations

import csv
import io
import json
import logging
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from facevis.files import atomic_path
from facevis.progress import progress

from ..conventions import BASIS_SHAPES, cartesian_to_cylindrical
from ..errors import InputError
from .articulation import POSTURES, Articulation, deform
from .generic import GENERIC_SCALE, build_generic_mesh
from .layout import DEFAULT_LAYOUT, MOUTH_CORNERS, contour_points, marker_points
from .model import apply, scan_poses, simulate_scan
from .scanner import ScannerModel
from .surface import cavity_sheet, skin_sheet
from .timeline import RECORDING_S, SENTENCE, articulation_at, head_pose_at, phoneme_segments
from .variants import DEFAULT, Variant, get_variant

__all__ = ["GENERATOR_VERSION", "SEED", "build_session", "session_toml"]

log = logging.getLogger(__name__)

GENERATOR_VERSION = 2
SEED = 1998
MARKER_RATE_HZ = 60.0
AUDIO_RATE_HZ = 10_000
VIDEO_FPS = 30.0
VIDEO_SIZE = (640, 480)
#: Marker-clock time of the first video frame: the camera started 0.1 s before the markers.
VIDEO_START_S = -0.1
VIDEO_DURATION_S = RECORDING_S + 0.2
MARKER_NOISE_MM = 0.1
MARK_ERROR_MM = 0.4  # per axis in (theta*r, height): 0.57 mm RMS in the plane
#: Marker dropouts: (marker, first frame, number of frames).
DROPOUTS = DEFAULT_LAYOUT.dropouts
#: Markers left out of the registration of the basis scans: those that move with the jaw and the lips
#: between postures (the paper left out the chin tip); the cheek markers CU* and CM* remain.
REGISTRATION_EXCLUDE = DEFAULT_LAYOUT.registration_exclude


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _rngs(seed):
    names = ("poses", "scans", "marks", "markers", "audio")
    return dict(zip(names, (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(names)))))


def _posture_points(art, pose, s, h, side, warp=None):
    R, t = pose
    return apply(R, t, deform(s, h, side, art, warp=warp))


def _group_contours(point_contours, theta, height) -> dict:
    """Contour name -> [[theta, height], ...] from flat per-point arrays (see ``layout.contour_points``).

    The inner-lip chains run corner to corner, like the generic contours: their ends are the
    ``lips_outer`` corner points (marked once).
    """
    out: dict[str, list] = {}
    for name, a, b in zip(point_contours, theta, height):
        out.setdefault(name, []).append([float(a), float(b)])
    right, left = (out["lips_outer"][k] for k in MOUTH_CORNERS)
    for name in ("lips_inner_upper", "lips_inner_lower"):
        out[name] = [right, *out[name], left]
    return out


def _human_error(points_scan, rng, sigma):
    """Displace points by a careful human's marking error: ``sigma`` mm on the surface (theta and height)."""
    theta, height, r = cartesian_to_cylindrical(points_scan)
    return theta + rng.normal(scale=sigma, size=theta.shape) / r, height + rng.normal(scale=sigma, size=theta.shape)


def _write_text(path: Path, text: str):
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def _write_json(path: Path, obj):
    _write_text(path, json.dumps(obj, indent=1) + "\n")


def _csv_text(header, rows):
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow([f"{v:.6f}" if isinstance(v, float) else v for v in row])
    return buf.getvalue()


def _marks_json(name, contours_theta_h, markers_theta_h):
    return {
        "format": "facevis-feature-marks", "version": 1, "scan": name,
        "coordinates": ["theta_rad", "height_mm"],
        "note": "marked on the scan texture; contour points in the order of the generic contours",
        "contours": contours_theta_h,
        "markers": {k: [float(v[0]), float(v[1])] for k, v in markers_theta_h.items()},
    }


def build_session(out: str | Path, *, seed: int = SEED, video: bool = True, show_progress=None,
                  variant: str | Variant = "default") -> Path:
    """Generate the digital-speaker session into the folder ``out``.

    The session is written into a temporary folder beside ``out`` and moved
    into place at the end, so a failed build leaves nothing behind; ``out``
    must not exist yet or be empty.

    Parameters
    ----------
    out : path-like
        Target folder.
    seed : int
        The one seed everything is derived from.
    video : bool
        Render the frontal video (the slowest part, about 20 s).
    variant : str or Variant
        Which digital speaker (:data:`facevis.speaker.variants.VARIANTS`; default today's).

    Returns
    -------
    Path
        ``out``.
    """
    from facevis.evaluation.camera import write_camera
    from facevis.io.audio import write_wav
    from facevis.io.echo import write_echo
    from facevis.io.markers import MarkerData, write_markers
    from facevis.io.texture import write_texture

    from .video import frontal_camera, render_video
    from .voice import synthesize

    v = get_variant(variant) if isinstance(variant, str) else variant
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"{out}: output folder exists and is not empty")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        _build_into(tmp, seed=seed, video=video, show_progress=show_progress, variant=v,
                    io_funcs=(write_wav, write_camera, write_echo, MarkerData, write_markers, write_texture,
                              frontal_camera, render_video, synthesize))
        if out.exists():
            out.rmdir()
        tmp.chmod(0o777 & ~_umask())  # mkdtemp makes the folder private
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _build_into(root: Path, *, seed, video, show_progress, io_funcs, variant: Variant = DEFAULT):
    (write_wav, write_camera, write_echo, MarkerData, write_markers, write_texture,
     frontal_camera, render_video, synthesize) = io_funcs
    v = variant
    warp, layout = v.warp, v.layout
    lab_R, lab_t = np.asarray(v.lab_rotation, dtype=np.float64), np.asarray(v.lab_translation, dtype=np.float64)
    video = video and v.video
    rng = _rngs(seed)
    model = ScannerModel()
    skin, cav = skin_sheet(warp=warp), cavity_sheet(warp=warp)
    names = list(BASIS_SHAPES)
    poses = scan_poses(names, rng["poses"])
    if v.shared_frame:  # one scanner frame: every scan has the first scan's pose, exactly
        poses = {n: poses[names[0]] for n in names}

    # --- generic mesh -----------------------------------------------------------------
    generic = build_generic_mesh()
    (root / "generic").mkdir(parents=True)
    poly = generic.to_polydata()
    with atomic_path(root / "generic" / "generic_mesh.vtp") as tmp:
        poly.save(tmp)
    _write_json(root / "generic" / "contours.json", generic.contours_json())

    # --- scans, marks and their truth ---------------------------------------------------
    c_names, _, c_s, c_h, c_side = contour_points()
    face_names = list(layout.face)
    all_names = list(layout.markers)
    m_s, m_h, m_side = marker_points(all_names, markers=layout.markers)
    truth_scans = {}
    (root / "scans").mkdir()
    (root / "marks").mkdir()
    for name in progress(names, desc="scans", enable=show_progress):
        art = POSTURES[name]
        scan, diag = simulate_scan(name, art, poses[name], skin=skin, cavity=cav, model=model, rng=rng["scans"],
                                   markers=layout.markers)
        write_echo(scan, root / "scans" / f"{name}.echo")
        write_texture(scan.texture, root / "scans" / f"{name}.png")
        # marks: true contour and marker points in this scan, plus a careful human's error
        cpts = _posture_points(art, poses[name], c_s, c_h, c_side, warp)
        mpts = _posture_points(art, poses[name], m_s, m_h, m_side, warp)
        face_pts = mpts[[all_names.index(n) for n in face_names]]
        marks = _marks_json(name, _group_contours(c_names, *_human_error(cpts, rng["marks"], MARK_ERROR_MM)),
                            dict(zip(face_names, zip(*_human_error(face_pts, rng["marks"], MARK_ERROR_MM)))))
        _write_json(root / "marks" / f"{name}.json", marks)
        R, t = poses[name]
        theta, height, rr = cartesian_to_cylindrical(mpts)
        truth_scans[name] = {
            "articulation": {k: float(v) for k, v in vars(art).items()},
            "pose": {"R": R.tolist(), "t": t.tolist(), "meaning": "p_scan = R p_head + t"},
            "markers": {n: {"xyz": mpts[i].tolist(), "theta": float(theta[i]), "height": float(height[i]),
                            "r": float(rr[i])} for i, n in enumerate(all_names)},
            "marks": _group_contours(c_names, *cartesian_to_cylindrical(cpts)[:2]),
            "voids": diag,
        }

    # --- recording: markers, audio, video -----------------------------------------------
    n_frames = int(round(RECORDING_S * MARKER_RATE_HZ))
    times = np.arange(n_frames) / MARKER_RATE_HZ
    arts = articulation_at(times)
    Rh, th_ = head_pose_at(times)
    head_pts = np.stack([deform(m_s, m_h, m_side, Articulation(*a), warp=warp) for a in arts])  # (n, 23, 3)
    lab_clean = np.einsum("ij,nkj->nki", lab_R, np.einsum("nij,nkj->nki", Rh, head_pts) + th_[:, None, :]) \
        + lab_t
    lab = lab_clean + rng["markers"].normal(scale=MARKER_NOISE_MM, size=lab_clean.shape)
    for mname, first, length in layout.dropouts:
        lab[first:first + length, all_names.index(mname)] = np.nan
    rec = root / "recording"
    rec.mkdir()
    data = MarkerData(positions=lab, names=tuple(all_names), rate_hz=MARKER_RATE_HZ)
    write_markers(data, rec / "markers.c3d")
    write_markers(data, rec / "markers.trc")
    _write_text(rec / "phonemes.csv", _csv_text(["phoneme", "start_s", "end_s"],
                                                [[p, float(a), float(b)] for p, a, b in phoneme_segments()]))
    samples = synthesize(AUDIO_RATE_HZ, duration_s=RECORDING_S, seed=int(rng["audio"].integers(2**31)))
    write_wav(rec / "audio.wav", samples, AUDIO_RATE_HZ)
    if v.video:  # the no-video variant has neither a video nor a camera
        camera = frontal_camera(*VIDEO_SIZE, lab_rotation=lab_R, lab_translation=lab_t)
        write_camera(camera, rec / "camera.json")
    if video:
        n_video = int(round(VIDEO_DURATION_S * VIDEO_FPS))
        vtimes = VIDEO_START_S + np.arange(n_video) / VIDEO_FPS
        # the camera's own microphone: the same sound, on the video's clock
        vaudio = np.interp(vtimes[0] + np.arange(int(VIDEO_DURATION_S * AUDIO_RATE_HZ)) / AUDIO_RATE_HZ,
                           np.arange(samples.size) / AUDIO_RATE_HZ, samples, left=0.0, right=0.0)
        render_video(rec / "video.mp4", camera, vtimes, audio=vaudio, audio_rate=AUDIO_RATE_HZ,
                     show_progress=show_progress, variant=None if v.is_default else v)

    # --- ground truth -------------------------------------------------------------------
    truth = root / "truth"
    truth.mkdir()
    _write_text(truth / "articulation.csv",
                _csv_text(["time_s", *Articulation.fields()],
                          [[float(t), *map(float, a)] for t, a in zip(times, arts)]))
    R_lab = np.einsum("ij,njk->nik", lab_R, Rh)
    t_lab = th_ @ lab_R.T + lab_t
    rv = Rotation.from_matrix(R_lab).as_rotvec()
    _write_text(truth / "head_pose.csv",
                _csv_text(["time_s", "rx", "ry", "rz", "tx_mm", "ty_mm", "tz_mm"],
                          [[float(t), *map(float, r), *map(float, tt)] for t, r, tt in zip(times, rv, t_lab)]))
    write_markers(MarkerData(positions=lab_clean, names=tuple(all_names), rate_hz=MARKER_RATE_HZ),
                  truth / "markers_lab.trc")
    write_markers(MarkerData(positions=head_pts, names=tuple(all_names), rate_hz=MARKER_RATE_HZ),
                  truth / "markers_head.trc")
    _write_json(truth / "scans.json", truth_scans)
    _write_json(truth / "model.json", {
        "generator": "facevis.speaker", "generator_version": GENERATOR_VERSION, "seed": seed,
        **({} if v.is_default else {"variant": v.params()}),
        "frames": {
            "head": "head model frame: y up, face along +z (docs: conventions)",
            "scan": "p_scan = R p_head + t, per scan (scans.json)",
            "lab": "p_lab = R(t) p_head + t(t) (head_pose.csv, R as rotation vector)",
        },
        "lab_from_reference_head": {"R": lab_R.tolist(), "t": lab_t.tolist()},
        "scanner": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(model).items()},
        "marker_noise_mm": MARKER_NOISE_MM, "mark_error_mm": MARK_ERROR_MM,
        "dropouts": [list(d) for d in layout.dropouts],
        "generic_layout_scale": list(GENERIC_SCALE),
        "rebuild_surface": "facevis.speaker.truth.true_surface(time_s) or "
                           "facevis.speaker.surface.true_surface(Articulation(*row of articulation.csv))"
                           if v.is_default else
                           "facevis.speaker.truth.reference_for(session folder).true_surface(time_s)",
    })
    _write_text(root / "session.toml", session_toml(names, face_names, list(layout.head), video, variant=v))
    _write_text(root / "README.md", _README if v.is_default else _README + _variant_readme(v))


def _toml_list(items):
    return "[" + ", ".join(f'"{i}"' for i in items) + "]"


def _lab_axis(head_axis, lab_rotation=None) -> str:
    """The lab axis (``"+z"``, ``"-y"``, ...) that a head-frame axis is carried onto by the lab rotation.

    ``lab_rotation`` defaults to today's ``LAB_ROTATION``; it must carry the axis onto a lab axis.
    """
    from .model import LAB_ROTATION

    R = LAB_ROTATION if lab_rotation is None else np.asarray(lab_rotation, dtype=np.float64)
    v = R @ np.asarray(head_axis, dtype=np.float64)
    k = int(np.argmax(np.abs(v)))
    if abs(abs(v[k]) - 1.0) > 1e-9:
        raise ValueError(f"the lab rotation carries head axis {list(head_axis)} onto {v.tolist()}, not a lab axis")
    return ("+" if v[k] > 0 else "-") + "xyz"[k]


def session_toml(names, face, head, video, *, variant: Variant = DEFAULT) -> str:
    """The digital speaker's ``session.toml``: basis shapes ``names``, markers ``face`` and ``head``, video or not.

    ``variant`` gives the lips, the registration exclusions, the lab axes (or none) and the session's name.
    """
    v = variant
    lab_axes = ""
    if v.lab_axes_in_manifest:
        up, front = _lab_axis([0, 1, 0], v.lab_rotation), _lab_axis([0, 0, 1], v.lab_rotation)
        lab_axes = (f"up = \"{up}\"  # the lab's up direction\n"
                    f"front = \"{front}\"  # the direction the face looks in the lab\n")
    name = "digital_speaker" if v.is_default else f"digital_speaker_{v.name.replace('-', '_')}"
    variant_note = "" if v.is_default else f", variant {v.name}"
    scans = "\n".join(
        f'[scans.{n}]\nfile = "scans/{n}.echo"\ntexture = "scans/{n}.png"\nmarks = "marks/{n}.json"\n' for n in names)
    video_block = (f'[video]\nfile = "recording/video.mp4"\ncamera = "recording/camera.json"\n'
                   f"start_time_s = {VIDEO_START_S}  # marker-clock time of the first video frame\n") if video else ""
    return f'''# facevis session manifest (docs: session.toml).  Paths are relative to this file.
[session]
name = "{name}"
speaker = "the facevis digital speaker (procedural head, seed {SEED}, generator v{GENERATOR_VERSION}{variant_note})"
sentence = "{SENTENCE}"
shapes = {_toml_list(names)}

[generic]
mesh = "generic/generic_mesh.vtp"
contours = "generic/contours.json"

{scans}
[markers]
file = "recording/markers.c3d"
face = {_toml_list(face)}
head = {_toml_list(head)}
registration_exclude = {_toml_list(v.layout.registration_exclude)}
lips = {_toml_list(v.layout.lips)}  # the upper and lower lip midline markers
{lab_axes}
[audio]
file = "recording/audio.wav"
start_time_s = 0.0  # marker-clock time of the first sample

{video_block}
[annotations]
phonemes = "recording/phonemes.csv"  # the phoneme intervals of the recording (marker clock)

[truth]
dir = "truth"
scan_markers = "truth/scans.json"  # the true marker positions on each scan
surface = "facevis.speaker.truth"  # the module that rebuilds the true surface at any time
recordings = ["recording/markers.c3d", "recording/markers.trc"]  # the marker files this truth describes
'''


_README = """# The digital speaker

A complete, deterministic facevis session generated by `facevis sample build` from a procedural,
articulated head (docs: digital_speaker). It stands in for the speaker of Kuratate et al. (1998) and
knows the truth. Regenerate it with `facevis sample build --out DIR`.

| path | what |
|---|---|
| `session.toml` | the manifest every stage reads |
| `scans/<shape>.echo`, `.png` | 8 Cyberware echo scans (512 x 512) and their colour maps |
| `marks/<shape>.json` | feature marks per scan in (theta, height), with a careful human's error |
| `generic/` | the generic mesh in the (theta, height) plane and its feature contours |
| `recording/markers.c3d`, `.trc` | 18 face + 5 head markers, 60 Hz, lab frame, 0.1 mm noise, dropouts |
| `recording/audio.wav` | 10 kHz mono 16-bit speech synthesized from the same timeline |
| `recording/video.mp4` | frontal 640 x 480 H.264 video at 30 fps; its camera in `camera.json` |
| `recording/phonemes.csv` | the phoneme intervals of the sentence (marker clock) |
| `truth/` | articulation, head pose, noise-free markers, scan poses and true scan markers |

Licence: CC0 1.0 (public domain dedication); generated data, no person depicted.
"""


def _variant_readme(v: Variant) -> str:
    return (f"\n## Variant `{v.name}`\n\n{v.summary}. Built with `facevis sample build --variant {v.name}`; "
            f"`truth/model.json` records the variant and its parameters (docs: digital_speaker, Variants).\n")
