"""A face-landmark model run by LiteRT: MediaPipe's face detector and face mesh, 468 landmarks per face.

The two models are MediaPipe's own (``face_detection_short_range.tflite``, the
BlazeFace short-range detector, and ``face_landmark.tflite``, the 468-point
face mesh), copied unchanged from the ``mediapipe`` 0.10.14 wheel with their
Apache-2.0 licence (``facevis/landmarks/models/``).  They run in LiteRT
(``ai-edge-litert``, the TensorFlow Lite runtime, about 60 MB installed)
instead of the ``mediapipe`` package, which pulls jax, jaxlib and OpenCV
(about 1.1 GB) and whose newest versions ship no model at all.  What
MediaPipe's graph adds around the two networks is done here as it does it:

* **detection**: the image letterboxed into 128 x 128, the 896 SSD anchors of
  the short-range detector decoded, overlapping boxes blended by score
  (MediaPipe's "weighted" suppression), the best face kept;
* **region of interest**: a square 1.5 times the face box, turned so that the
  eyes lie level (from the detector's eye keypoints; on a video, from the
  previous frame's landmarks 33 and 263, so the detector runs only when the
  face is lost);
* **landmarks**: the region cropped to 192 x 192 (bilinear, RGB in [0, 1]),
  the network's 468 (x, y, z) mapped back into the image, with its face
  score.

The refined model (``face_landmark_with_attention``: irises and finer lips,
478 points) needs MediaPipe's own operators and does not run in LiteRT; the
marks refine the lips and eyes on the texture instead
(:mod:`facevis.fit.automarks`).

Image coordinates are pixels, ``(u, v)`` = (column, row) from the top-left
corner of the top-left pixel (a pixel's centre is at ``+0.5``), the
convention of the points-2D CSV (docs: video_camera).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from facevis.errors import InputError

__all__ = ["MODEL_NAME", "N_LANDMARKS", "Detection", "FaceLandmarker", "FaceLandmarks", "MissingExtraError",
           "crop_square", "from_crop", "landmarker_available", "ssd_anchors"]

log = logging.getLogger(__name__)

MODELS = Path(__file__).parent / "models"

#: Who marks: written as ``marked_by`` of automatic marks and into the landmark CSV's header.
MODEL_NAME = "mediapipe face_landmark 0.10.14 (LiteRT)"

#: Landmarks per face.
N_LANDMARKS = 468

#: The pip requirement of the runtime (the ``marks`` extra of facevis).
RUNTIME_REQUIREMENT = "ai-edge-litert"

#: Scores below this are no face (MediaPipe's thresholds for both networks).
MIN_SCORE = 0.5

#: Boxes overlapping the best by more than this (intersection over union) are blended with it.
SUPPRESSION_IOU = 0.3

#: The region of interest is this many times the face box (or the landmarks' box), made square.
ROI_SCALE = 1.5

DETECTOR_SIZE = 128
LANDMARK_SIZE = 192

#: The landmarks whose line sets the region's turn when tracking (the outer eye corners, right then left).
EYE_CORNERS = (33, 263)


class MissingExtraError(InputError):
    """The landmark model's runtime is not installed (the ``marks`` extra)."""


def landmarker_available() -> bool:
    """Whether the runtime of the landmark model is installed."""
    import importlib.util

    return importlib.util.find_spec("ai_edge_litert") is not None


def _interpreter(path: Path, threads: int):
    try:
        from ai_edge_litert.interpreter import Interpreter
    except ImportError:
        raise MissingExtraError(
            f"the face-landmark model needs its runtime, {RUNTIME_REQUIREMENT}: pip install \"facevis[marks]\" "
            f"(or pip install -c constraints.txt -e \".[marks]\" in a checkout)") from None
    from facevis.io.texture import CapturedStderrFd

    if not path.is_file():
        raise InputError(f"{path}: the landmark model file is missing from the facevis installation")
    with CapturedStderrFd():          # LiteRT says "INFO: Created TensorFlow Lite XNNPACK delegate" on fd 2
        it = Interpreter(model_path=str(path), num_threads=int(threads))
        it.allocate_tensors()
    return it


def ssd_anchors() -> np.ndarray:
    """The short-range detector's 896 anchor centres (normalized), in its output order.

    MediaPipe's SSD anchors of this model: 4 layers at strides 8, 16, 16, 16,
    two fixed-size anchors per layer and cell; layers of one stride share a
    grid, so a stride-8 cell has 2 anchors and a stride-16 cell 6.
    """
    out = []
    for stride, per_cell in ((8, 2), (16, 6)):
        n = DETECTOR_SIZE // stride
        y, x = np.mgrid[0:n, 0:n]
        centres = np.stack([(x + 0.5) / n, (y + 0.5) / n], axis=-1).reshape(-1, 2)
        out.append(np.repeat(centres, per_cell, axis=0))
    return np.concatenate(out)


@dataclass(frozen=True)
class Detection:
    """A face found by the detector, in image pixels.

    Attributes
    ----------
    box : ndarray (4,)
        ``(u_min, v_min, u_max, v_max)``.
    keypoints : ndarray (6, 2)
        Right eye, left eye, nose tip, mouth centre, right and left tragion
        (the speaker's right and left).
    score : float
    """

    box: np.ndarray
    keypoints: np.ndarray
    score: float


@dataclass(frozen=True)
class FaceLandmarks:
    """The 468 landmarks of one face in one image.

    Attributes
    ----------
    points : ndarray (468, 3)
        ``(u, v)`` in image pixels and a relative depth ``z`` in the same
        pixel scale (smaller is nearer the camera), MediaPipe's mesh order.
    score : float
        The landmark network's face score in [0, 1].
    roi : tuple
        ``(centre (2,), side, angle)`` of the square the network saw: pixels
        and radians.
    detected : bool
        Whether the detector placed the region (else the previous landmarks did).
    """

    points: np.ndarray
    score: float
    roi: tuple
    detected: bool

    @property
    def uv(self) -> np.ndarray:
        """The landmarks' image positions, (468, 2)."""
        return self.points[:, :2]


def crop_square(image: np.ndarray, centre, side: float, angle: float, size: int, *, fill: str) -> np.ndarray:
    """A ``size`` x ``size`` float32 crop of ``image``: a square of ``side`` pixels about ``centre``, turned.

    Output pixel (row i, column j) shows the image at
    ``centre + side * R(angle) ((j + 0.5) / size - 0.5, (i + 0.5) / size - 0.5)``
    (bilinear); outside the image it is black (``fill="zero"``) or the
    nearest edge pixel (``"edge"``).
    """
    from scipy import ndimage

    c, s = np.cos(angle), np.sin(angle)
    k = side / size
    # image (row, col) = A @ (i, j) + b, for the pixel centres (i + 0.5, j + 0.5) -> (v - 0.5, u - 0.5)
    A = np.array([[c * k, s * k], [-s * k, c * k]])
    ij0 = np.array([0.5, 0.5]) - size / 2
    uv0 = np.array([centre[1], centre[0]]) + A @ ij0 - 0.5
    mode = "constant" if fill == "zero" else "nearest"
    out = np.empty((size, size, image.shape[2]), dtype=np.float32)
    for ch in range(image.shape[2]):
        ndimage.affine_transform(image[:, :, ch], A, offset=uv0, output_shape=(size, size), output=out[:, :, ch],
                                 order=1, mode=mode, cval=0.0, prefilter=False)
    return out


def from_crop(points: np.ndarray, centre, side: float, angle: float, size: int) -> np.ndarray:
    """Crop pixels (x, y[, z]) of :func:`crop_square` back to image pixels (z scaled as x)."""
    c, s = np.cos(angle), np.sin(angle)
    k = side / size
    x = points[:, 0] - size / 2
    y = points[:, 1] - size / 2
    out = np.array(points, dtype=np.float64, copy=True)
    out[:, 0] = centre[0] + k * (c * x - s * y)
    out[:, 1] = centre[1] + k * (s * x + c * y)
    if out.shape[1] > 2:
        out[:, 2] = points[:, 2] * k
    return out


def _iou(box, boxes):
    lo = np.maximum(box[:2], boxes[:, :2])
    hi = np.minimum(box[2:], boxes[:, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=1)
    area = np.prod(box[2:] - box[:2])
    areas = np.prod(boxes[:, 2:] - boxes[:, :2], axis=1)
    return inter / np.maximum(area + areas - inter, 1e-12)


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-np.clip(x, -100.0, 100.0)))


def _level_angle(right, left) -> float:
    """The turn that puts ``left`` straight to the right of ``right`` (image y points down)."""
    d = np.asarray(left, float) - np.asarray(right, float)
    return float(np.arctan2(d[1], d[0]))


class FaceLandmarker:
    """MediaPipe's face detector and 468-point face mesh, run by LiteRT.

    Parameters
    ----------
    threads : int
        Threads of each network (1: the same numbers on every machine and
        process).

    Raises
    ------
    MissingExtraError
        The runtime is not installed (``pip install "facevis[marks]"``).

    Examples
    --------
    >>> import numpy as np
    >>> from facevis.landmarks.model import FaceLandmarker, landmarker_available
    >>> if landmarker_available():
    ...     print(FaceLandmarker().detect(np.zeros((240, 320, 3), np.uint8)))
    ... else:
    ...     print(None)
    None
    """

    def __init__(self, *, threads: int = 1):
        self._det = _interpreter(MODELS / "face_detection_short_range.tflite", threads)
        self._lmk = _interpreter(MODELS / "face_landmark.tflite", threads)
        self._det_in = self._det.get_input_details()[0]["index"]
        outs = {d["name"]: d["index"] for d in self._det.get_output_details()}
        self._det_boxes, self._det_scores = outs["regressors"], outs["classificators"]
        self._lmk_in = self._lmk.get_input_details()[0]["index"]
        outs = sorted(self._lmk.get_output_details(), key=lambda d: -int(np.prod(d["shape"])))
        self._lmk_points, self._lmk_score = outs[0]["index"], outs[1]["index"]
        self._anchors = ssd_anchors()
        #: Why the last call found no face.
        self.last_reason = ""

    @staticmethod
    def _rgb(image) -> np.ndarray:
        a = np.asarray(image)
        if a.ndim != 3 or a.shape[2] not in (3, 4) or a.shape[0] < 8 or a.shape[1] < 8:
            raise InputError(f"face landmarks: an image must be (height, width, 3) RGB, not shape {a.shape}")
        return a[:, :, :3]

    def detect(self, image) -> Detection | None:
        """The most likely face of an RGB image (uint8 or float in [0, 255]), or None."""
        img = self._rgb(image)
        h, w = img.shape[:2]
        side = float(max(w, h))
        centre = (w / 2, h / 2)
        x = crop_square(img, centre, side, 0.0, DETECTOR_SIZE, fill="zero") * (2.0 / 255.0) - 1.0
        self._det.set_tensor(self._det_in, x[None])
        self._det.invoke()
        raw = self._det.get_tensor(self._det_boxes)[0].astype(np.float64)
        scores = _sigmoid(self._det.get_tensor(self._det_scores)[0, :, 0].astype(np.float64))
        keep = np.nonzero(scores >= MIN_SCORE)[0]
        if keep.size == 0:
            return None
        a = self._anchors[keep]
        r = raw[keep] / DETECTOR_SIZE
        cxy = r[:, 0:2] + a
        wh = r[:, 2:4]
        boxes = np.concatenate([cxy - wh / 2, cxy + wh / 2], axis=1)
        kps = r[:, 4:16].reshape(-1, 6, 2) + a[:, None, :]
        s = scores[keep]
        best = int(np.argmax(s))
        near = _iou(boxes[best], boxes) > SUPPRESSION_IOU
        wgt = s[near] / s[near].sum()
        box = wgt @ boxes[near]
        kp = np.einsum("n,nkd->kd", wgt, kps[near])
        # normalized letterbox -> image pixels
        to_px = lambda q: (q - 0.5) * side + np.array(centre)  # noqa: E731
        box = np.concatenate([to_px(box[:2]), to_px(box[2:])])
        return Detection(box=box, keypoints=to_px(kp), score=float(s[best]))

    def roi_from_detection(self, det: Detection) -> tuple:
        """The landmark network's square: 1.5 times the face box, eyes level."""
        centre = (det.box[:2] + det.box[2:]) / 2
        side = ROI_SCALE * float(max(det.box[2] - det.box[0], det.box[3] - det.box[1]))
        return centre, side, _level_angle(det.keypoints[0], det.keypoints[1])

    @staticmethod
    def roi_from_landmarks(points: np.ndarray) -> tuple:
        """The square for the next frame: 1.5 times the landmarks' box in their own turn (MediaPipe's tracking)."""
        uv = np.asarray(points, float)[:, :2]
        angle = _level_angle(uv[EYE_CORNERS[0]], uv[EYE_CORNERS[1]])
        c, s = np.cos(angle), np.sin(angle)
        rot = uv @ np.array([[c, -s], [s, c]])         # into the face's own axes
        lo, hi = rot.min(axis=0), rot.max(axis=0)
        mid = (lo + hi) / 2
        centre = np.array([c * mid[0] - s * mid[1], s * mid[0] + c * mid[1]])
        return centre, ROI_SCALE * float(max(hi - lo)), angle

    def landmarks_in(self, image, roi: tuple, *, detected: bool = True) -> FaceLandmarks:
        """The 468 landmarks of the face in the square ``roi`` of ``image`` (any score)."""
        img = self._rgb(image)
        centre, side, angle = roi
        x = crop_square(img, centre, side, angle, LANDMARK_SIZE, fill="edge") * (1.0 / 255.0)
        self._lmk.set_tensor(self._lmk_in, x[None])
        self._lmk.invoke()
        pts = self._lmk.get_tensor(self._lmk_points).reshape(N_LANDMARKS, 3).astype(np.float64)
        score = float(_sigmoid(float(self._lmk.get_tensor(self._lmk_score).reshape(-1)[0])))
        return FaceLandmarks(points=from_crop(pts, centre, side, angle, LANDMARK_SIZE), score=score,
                             roi=(np.asarray(centre, float), float(side), float(angle)), detected=detected)

    def __call__(self, image, previous: FaceLandmarks | None = None, *, refine: int = 1) -> FaceLandmarks | None:
        """The landmarks of the face of ``image``, or None when there is none.

        Parameters
        ----------
        image : ndarray (h, w, 3)
            RGB, uint8 (or float in [0, 255]).
        previous : FaceLandmarks, optional
            The previous video frame's: its square places this frame's, and the
            detector runs only when the face score falls below 0.5.
        refine : int
            Times the square is placed again from the landmarks just found,
            which centres and levels the face better than the detector's box.
        """
        if previous is not None:
            out = self.landmarks_in(image, self.roi_from_landmarks(previous.points), detected=False)
            if out.score >= MIN_SCORE:
                return out
        det = self.detect(image)
        if det is None:
            self.last_reason = "no face found (the detector's score stayed below 0.5)"
            return None
        out = self.landmarks_in(image, self.roi_from_detection(det))
        for _ in range(int(refine)):
            if out.score < MIN_SCORE:
                break
            again = self.landmarks_in(image, self.roi_from_landmarks(out.points))
            if again.score < out.score - 0.1:
                break
            out = again
        if out.score < MIN_SCORE:
            self.last_reason = (f"the detector found a face but the landmark network's face score was "
                                f"{out.score:.2f} (< 0.5)")
            return None
        return out
