"""Face landmarks of every frame of a video, written as a points-2D CSV (docs: video_landmarks).

The face is found by the detector in the first frame and then tracked: each
frame's region comes from the previous frame's landmarks (MediaPipe's own
tracking), and the detector runs again only where the face score falls
below 0.5.  A frame without a face gets no landmarks and a reason.

The CSV is the points-2D format that ``facevis camera calibrate`` reads
(:func:`facevis.evaluation.camera.read_points2d`): ``frame,marker,u,v`` with
the landmarks as markers named ``lm000`` to ``lm467`` (MediaPipe's mesh
indices) and one more column, ``confidence`` (the frame's face score), which
readers of the format ignore; comment lines give the model and, for every
frame without landmarks, the reason.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from facevis.errors import FileFormatError
from facevis.landmarks.model import MODEL_NAME, N_LANDMARKS, FaceLandmarker

__all__ = ["VideoLandmarks", "landmark_name", "video_landmarks", "write_landmarks_csv"]


def landmark_name(index: int) -> str:
    """The marker name of landmark ``index`` in the CSV (``lm000`` ... ``lm467``)."""
    return f"lm{int(index):03d}"


@dataclass
class VideoLandmarks:
    """Landmarks of a video's frames.

    Attributes
    ----------
    uv : ndarray (n_frames, 468, 2)
        Pixels (NaN in frames without a face).
    score : ndarray (n_frames,)
        The face score (0 where none was found).
    detected : ndarray (n_frames,) bool
        Whether the detector placed the frame's region (else the previous frame did).
    reasons : dict of int to str
        Why a frame has no landmarks.
    width, height : int
    fps : float
    """

    uv: np.ndarray
    score: np.ndarray
    detected: np.ndarray
    reasons: dict = field(default_factory=dict)
    width: int = 0
    height: int = 0
    fps: float = 0.0

    @property
    def n_frames(self) -> int:
        """Frames of the video."""
        return len(self.score)

    @property
    def found(self) -> np.ndarray:
        """Frames with landmarks."""
        return np.isfinite(self.uv[:, 0, 0])


def video_landmarks(path: str | os.PathLike, *, landmarker: FaceLandmarker | None = None,
                    show_progress: bool | None = None) -> VideoLandmarks:
    """The landmarks of every frame of the video at ``path``.

    Raises
    ------
    FileFormatError
        The video cannot be read.
    MissingExtraError
        The model's runtime is not installed.
    """
    from facevis.io.video import VideoSource
    from facevis.progress import progress

    fl = landmarker if landmarker is not None else FaceLandmarker()
    with VideoSource(path) as src:
        n, w, h, fps = src.n_frames, src.width, src.height, src.fps
        uv = np.full((n, N_LANDMARKS, 2), np.nan)
        score = np.zeros(n)
        detected = np.zeros(n, dtype=bool)
        reasons = {}
        previous = None
        seen = 0
        frames = progress(src.frames(), total=n, desc="video landmarks", enable=show_progress, unit="frame")
        try:
            for k, rgb in frames:
                seen = k + 1
                found = fl(rgb, previous)
                if found is None:
                    reasons[k] = fl.last_reason
                    previous = None
                    continue
                uv[k], score[k], detected[k] = found.uv, found.score, found.detected
                previous = found
        except FileFormatError as exc:          # a damaged stretch: the frames from there on say so
            for k in range(seen, n):
                reasons[k] = f"not decoded: {exc}"
    return VideoLandmarks(uv=uv, score=score, detected=detected, reasons=reasons, width=w, height=h, fps=fps)


def write_landmarks_csv(result: VideoLandmarks, path: str | os.PathLike, *, source: str = "") -> Path:
    """Write ``result`` as a points-2D CSV (see the module docstring), atomically."""
    from facevis.files import atomic_path

    path = Path(path)
    names = np.array([landmark_name(i) for i in range(N_LANDMARKS)])
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="") as fh:
        fh.write(f"# face landmarks: {MODEL_NAME}; {N_LANDMARKS} per frame, named lm000..lm467 (MediaPipe's "
                 f"face-mesh indices)\n")
        if source:
            fh.write(f"# video: {source} ({result.width} x {result.height} px, {result.fps:g} fps, "
                     f"{result.n_frames} frames)\n")
        fh.write("# u, v: pixels from the top-left corner of the image; confidence: the frame's face score\n")
        for k, why in sorted(result.reasons.items()):
            fh.write(f"# frame {k}: {why}\n")
        fh.write("frame,marker,u,v,confidence\n")
        for k in np.nonzero(result.found)[0]:
            block = np.column_stack([np.full(N_LANDMARKS, k), names, np.round(result.uv[k, :, 0], 3),
                                     np.round(result.uv[k, :, 1], 3), np.full(N_LANDMARKS, round(result.score[k], 4))])
            fh.write("\n".join(",".join(row) for row in block) + "\n")
    return path
