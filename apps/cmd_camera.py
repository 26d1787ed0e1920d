"""``facevis camera``: estimate the video camera from 2D marker positions picked in video frames."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from facevis import InputError
from facevis.files import check_not_input, check_output_file

from ._common import add_subverbs, number

log = logging.getLogger("facevis")

#: The largest ``--video-start`` (seconds, either sign): a video offset beyond about 11 days is a typo.
MAX_VIDEO_START_S = 1.0e6
#: The largest video frame index ``--frames`` accepts.
MAX_FRAME_INDEX = 10**9

#: ``--video-start``: seconds, within +-MAX_VIDEO_START_S.
_seconds = number("number of seconds", unit="s", minimum=-MAX_VIDEO_START_S, maximum=MAX_VIDEO_START_S,
                  plausible="video offset")
#: ``--frames``: video frame indices, 0 .. MAX_FRAME_INDEX.
_frame = number("video frame index", integer=True, minimum=0, maximum=MAX_FRAME_INDEX)


def register(subparsers) -> None:
    """Add the ``camera`` verb and its sub-verb ``calibrate``."""
    sub = add_subverbs(subparsers,
        "camera", help="estimate the video camera from 3D-2D marker correspondences",
        description="Pinhole cameras of the video (OpenCV convention, camera JSON of docs/video_camera).")
    cal = sub.add_parser(
        "calibrate", help="DLT + nonlinear refinement from 2D marker positions in video frames",
        description="Estimate the camera from a CSV of 2D marker positions in video frames (columns frame, "
                    "marker, u, v) and the 3D markers of the recording at the same times (video frame k is at "
                    "marker time video_start + k / fps): normalized DLT, then least-squares refinement of the "
                    "reprojection error. Needs 6 or more correspondences, not all in one plane. Writes the "
                    "camera JSON atomically and prints the reprojection error in pixels.")
    cal.add_argument("source", type=Path, metavar="SESSION_OR_MARKERS",
                     help="a session folder or its session.toml (markers, video and offset from the manifest), "
                          "or a marker file (C3D, TRC, CSV; then --video is needed)")
    given = cal.add_mutually_exclusive_group(required=True)
    given.add_argument("--points2d", type=Path, metavar="CSV",
                       help="2D marker positions: a CSV with the columns frame, marker, u, v (pixels, (0,0) the "
                            "top-left corner of the image)")
    given.add_argument("--landmarks", type=Path, metavar="CSV",
                       help="instead, the face landmarks of 'facevis video landmarks', paired with the synthesized "
                            "face of --run at each frame's time (no hand-clicked point; SESSION must be a session)")
    cal.add_argument("--run", type=Path, metavar="DIR",
                     help="with --landmarks: the run folder of the session (facevis run: its fit/ and solve/)")
    cal.add_argument("--out", type=Path, required=True, metavar="JSON", help="camera JSON to write")
    cal.add_argument("--frames", type=_frame, nargs="+", metavar="K",
                     help="use only these video frames of the CSV (default: all)")
    cal.add_argument("--markers", type=Path, metavar="FILE",
                     help="use this marker file instead of the session's (same marker names)")
    cal.add_argument("--video", type=Path, metavar="FILE",
                     help="the video the points were picked in (frame rate and size; default: the session's)")
    cal.add_argument("--video-start", type=_seconds, metavar="S", dest="video_start",
                     help="marker-clock time of video frame 0 in seconds (default: the session's "
                          "[video] start_time_s, or 0 for a marker file)")
    cal.add_argument("--square-pixels", action="store_true", help="estimate one focal length (fx = fy)")
    cal.add_argument("--centre-principal-point", action="store_true",
                     help="hold the principal point at the image centre (needed to render with the camera)")
    cal.add_argument("--no-refine", action="store_true", help="keep the DLT camera (no nonlinear refinement)")
    cal.add_argument("--json", action="store_true", help="print the report as one JSON object")
    cal.set_defaults(func=run_calibrate)


def _inputs(args):
    """Markers file, video file, video start time and the files the output must not replace."""
    src = args.source
    protected = [src, args.points2d or args.landmarks]
    if src.is_dir() or src.suffix.lower() == ".toml":
        from facevis.io.session import load_session

        session = load_session(src)
        markers = args.markers or session.markers
        if markers is None:
            raise InputError(f"{session.manifest}: the session has no [markers] file (give --markers)")
        video = args.video or session.video
        if video is None:
            raise InputError(f"{session.manifest}: the session has no [video] file (give --video)")
        start = session.video_start_s if args.video_start is None else args.video_start
        protected += session.inputs()  # the manifest and every file it names (its camera included)
    else:
        markers = args.markers or src
        if args.video is None:
            raise InputError(f"{src}: with a marker file, give --video (the video the 2D points were picked in)")
        video = args.video
        start = 0.0 if args.video_start is None else args.video_start
    protected += [markers, video]
    return Path(markers), Path(video), float(start), protected


def _calibrate_from_landmarks(args, info, start, markers_path, video_path) -> int:
    from facevis.evaluation.camera import read_points2d, write_camera
    from facevis.io.markers import read_markers
    from facevis.io.session import load_session
    from facevis.pipeline.landmark_camera import calibrate_from_landmarks

    if not (args.source.is_dir() or args.source.suffix.lower() == ".toml"):
        raise InputError(f"{args.source}: --landmarks needs a session (its scans, fit and video), not a marker file")
    session = load_session(args.source)
    for needed in ("fit", "solve"):
        if not (args.run / needed).is_dir():
            raise InputError(f"{args.run}: no {needed}/ here: --run must be a run folder of the session (facevis run)")
    try:
        root = json.loads((args.run / "session.json").read_text())["root"]
    except (OSError, ValueError, KeyError, TypeError):
        root = None
    if root is not None and Path(root).resolve() != session.root.resolve():
        raise InputError(f"{args.run}: a run of the session in {root}, not of {session.root}")
    # the run's files are inputs too: the camera may not replace one
    check_not_input(args.out, [p for d in ("fit", "solve") for p in (args.run / d).rglob("*") if p.is_file()])
    camera, report = calibrate_from_landmarks(
        session, args.run, read_points2d(args.landmarks), width=info["width"], height=info["height"], fps=info["fps"],
        video_start_s=start, markers=read_markers(markers_path), video=video_path, n_video_frames=info["n_frames"],
        frames=args.frames, source=str(args.landmarks), refine=not args.no_refine, square_pixels=args.square_pixels,
        centre_principal_point=args.centre_principal_point)
    write_camera(camera, args.out)
    report = {"camera": str(args.out), "landmarks_csv": str(args.landmarks), "run": str(args.run), **report,
              "fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy, "center_mm": camera.center.tolist()}
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    first, final = report["landmarks"], report["final"]
    print(f"{args.out}: camera from {first['n_points']} landmark pairs in {first['n_frames']} video frames "
          f"(RMS {first['rms_px']:.2f} px), then the marker dots")
    for r in report["rounds"]:
        print(f"  dots within {r['reach_px']:g} px: {r['n_pairs']} marker pairs, {r['n_kept']} kept, "
              f"RMS {r['rms_px']:.3f} px")
    print(f"  final reprojection error RMS {final['rms_px']:.3f} px, max {final['max_px']:.3f} px")
    print(f"  fx {camera.fx:.2f}  fy {camera.fy:.2f}  cx {camera.cx:.2f}  cy {camera.cy:.2f} px; "
          f"centre {', '.join(f'{c:.1f}' for c in camera.center)} mm")
    return 0


def run_calibrate(args: argparse.Namespace) -> int:
    from facevis.evaluation.camera import calibrate_dlt, marker_correspondences, read_points2d, write_camera
    from facevis.io.markers import read_markers

    from .cmd_video import checked_video_info

    check_output_file(args.out, "--out")
    if args.landmarks is not None and args.run is None:
        raise InputError("--landmarks needs --run DIR: the run whose synthesized face the landmarks pair with")
    if args.run is not None and args.landmarks is None:
        raise InputError("--run goes with --landmarks (the 2D points of --points2d pair with the markers)")
    markers_path, video_path, start, protected = _inputs(args)
    check_not_input(args.out, protected)
    info = checked_video_info(video_path)
    if args.frames:
        beyond = sorted({k for k in args.frames if k >= info["n_frames"]})
        if beyond:
            raise InputError(f"--frames {' '.join(map(str, beyond[:10]))}: beyond the {info['n_frames']} frames "
                             f"of {video_path} (0..{info['n_frames'] - 1})")
    if args.landmarks is not None:
        return _calibrate_from_landmarks(args, info, start, markers_path, video_path)
    markers = read_markers(markers_path)
    points = read_points2d(args.points2d)
    X, uv, pairs = marker_correspondences(markers, points, fps=info["fps"], video_start_s=start, frames=args.frames,
                                          source=str(args.points2d), n_video_frames=info["n_frames"],
                                          image_size=(info["width"], info["height"]))
    if pairs["n_points"] < 6:
        outside = pairs["frames_outside_markers"]
        why = ""
        if outside:
            t0 = markers.start_time_s
            t1 = t0 + (markers.n_frames - 1) / markers.rate_hz
            if args.video_start is not None:
                given = "--video-start"
            elif args.source.is_dir() or args.source.suffix.lower() == ".toml":
                given = "the session's [video] start_time_s; override it with --video-start"
            else:
                given = "the default; give --video-start"
            why = (f"; {len(outside)} of the frames lie outside the marker recording ({t0:.3f} .. {t1:.3f} s) "
                   f"with video frame 0 at {start:g} s ({given})")
        raise InputError(f"{args.points2d}: {pairs['n_points']} usable correspondences (frames within the marker "
                         f"recording, markers present in 3D); the calibration needs at least 6{why}")
    try:
        camera, report = calibrate_dlt(X, uv, width=info["width"], height=info["height"], refine=not args.no_refine,
                                       square_pixels=args.square_pixels,
                                       centre_principal_point=args.centre_principal_point)
    except InputError as exc:
        raise InputError(f"{args.points2d}: {exc}") from exc
    write_camera(camera, args.out)
    report = {"camera": str(args.out), "points2d": str(args.points2d), "markers": str(markers_path),
              "video": str(video_path), "video_start_s": start, **report,
              "n_frames_used": len(pairs["frames_used"]), "frames_outside_markers": pairs["frames_outside_markers"],
              "points_missing_3d": pairs["points_missing_3d"],
              "fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
              "center_mm": camera.center.tolist()}
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"{args.out}: camera from {report['n_points']} correspondences in {report['n_frames_used']} video frames")
    print(f"  reprojection error  RMS {report['rms_px']:.3f} px, max {report['max_px']:.3f} px "
          f"(DLT alone: RMS {report['dlt_rms_px']:.3f} px, max {report['dlt_max_px']:.3f} px)")
    print(f"  fx {camera.fx:.2f}  fy {camera.fy:.2f}  cx {camera.cx:.2f}  cy {camera.cy:.2f} px; "
          f"centre {', '.join(f'{c:.1f}' for c in camera.center)} mm")
    if pairs["frames_outside_markers"]:
        print(f"  skipped {len(pairs['frames_outside_markers'])} frame(s) outside the marker recording")
    if pairs["points_missing_3d"]:
        print(f"  skipped {pairs['points_missing_3d']} point(s) whose marker is missing in 3D")
    if abs(camera.cx - camera.width / 2) > 1e-6 or abs(camera.cy - camera.height / 2) > 1e-6:
        print("  note: the principal point is not the image centre; the camera projects but does not render "
              "(use --centre-principal-point for a camera to render with)")
    return 0
