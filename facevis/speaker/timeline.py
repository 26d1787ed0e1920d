"""What the digital speaker says and how it moves: the phoneme timeline, articulation and head motion.

The sentence of the paper, "obaasan wa kawa e sentaku ni dekakemashita", is
a sequence of phonemes with durations.  Each phoneme sets targets for some
articulatory controls (vowels all four; consonants only what they need, the
rest is inherited from the neighbouring vowels: coarticulation).  The
trajectories are the piecewise-constant targets smoothed by a Gaussian of
``SMOOTHING_S`` seconds, which is analytic (a sum of error functions) and so
can be evaluated at any time.  Bilabials /b/ /m/ target a pressed closure so
that the lips really meet.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.special import erf

from .articulation import POSTURES, Articulation

__all__ = ["PHONEMES", "RECORDING_S", "SENTENCE", "articulation_at", "head_pose_at", "phoneme_segments",
           "total_duration"]

SENTENCE = "obaasan wa kawa e sentaku ni dekakemashita"
SMOOTHING_S = 0.028

_V = {k: POSTURES[k] for k in "aiueo"}
_REST = Articulation(jaw=1.5, aperture=0.0)

# (phoneme, duration s, targets: dict of the controls it sets)
PHONEMES: list[tuple[str, float, dict]] = [
    ("sil", 0.32, vars(_REST)),
    ("o", 0.11, vars(_V["o"])),
    ("b", 0.09, {"aperture": -3.5, "jaw": 4.0}),
    ("a", 0.24, vars(_V["a"])),
    ("s", 0.10, {"jaw": 3.0, "aperture": 2.5, "spread": 0.4, "rounding": 0.0}),
    ("a", 0.09, vars(_V["a"])),
    ("N", 0.08, {"jaw": 5.0, "aperture": 4.0}),
    ("w", 0.06, {"jaw": 4.0, "aperture": 3.0, "rounding": 0.7, "spread": 0.0}),
    ("a", 0.11, vars(_V["a"])),
    ("k", 0.07, {"jaw": 6.0}),
    ("a", 0.09, vars(_V["a"])),
    ("w", 0.06, {"jaw": 4.0, "aperture": 3.0, "rounding": 0.7, "spread": 0.0}),
    ("a", 0.08, vars(_V["a"])),
    ("e", 0.15, vars(_V["e"])),
    ("s", 0.10, {"jaw": 3.0, "aperture": 2.5, "spread": 0.4, "rounding": 0.0}),
    ("e", 0.08, vars(_V["e"])),
    ("N", 0.07, {"jaw": 5.0, "aperture": 4.0}),
    ("t", 0.07, {"jaw": 4.0}),
    ("a", 0.09, vars(_V["a"])),
    ("k", 0.06, {"jaw": 6.0}),
    ("u", 0.07, vars(_V["u"])),
    ("n", 0.05, {"jaw": 4.0}),
    ("i", 0.11, vars(_V["i"])),
    ("sil", 0.12, vars(_REST)),
    ("d", 0.05, {"jaw": 4.0}),
    ("e", 0.08, vars(_V["e"])),
    ("k", 0.06, {"jaw": 6.0}),
    ("a", 0.08, vars(_V["a"])),
    ("k", 0.06, {"jaw": 6.0}),
    ("e", 0.08, vars(_V["e"])),
    ("m", 0.09, {"aperture": -3.5, "jaw": 4.0}),
    ("a", 0.09, vars(_V["a"])),
    ("sh", 0.11, {"jaw": 3.0, "aperture": 3.0, "rounding": 0.35, "spread": 0.0}),
    ("i", 0.06, vars(_V["i"])),
    ("t", 0.06, {"jaw": 4.0}),
    ("a", 0.16, vars(_V["a"])),
    ("sil", 0.0, vars(_REST)),  # lengthened below so that the recording lasts RECORDING_S
]

#: Speech rate factor applied to the durations above, and the length of the whole recording (s).
TEMPO = 1.12
RECORDING_S = 5.0
PHONEMES = [(p, d * TEMPO, tg) for p, d, tg in PHONEMES]
PHONEMES[-1] = (PHONEMES[-1][0], RECORDING_S - sum(d for _, d, _ in PHONEMES[:-1]), PHONEMES[-1][2])

def phoneme_segments():
    """``[(phoneme, start_s, end_s), ...]`` of the sentence."""
    t = 0.0
    out = []
    for ph, dur, _ in PHONEMES:
        out.append((ph, t, t + dur))
        t += dur
    return out


def total_duration() -> float:
    """Length of the timeline in seconds (speech and the silences around it)."""
    return float(sum(d for _, d, _ in PHONEMES))


def _targets():
    """Per-segment targets of every control, the unset ones interpolated from their neighbours."""
    segs = phoneme_segments()
    mids = np.array([(a + b) / 2 for _, a, b in segs])
    fields = Articulation.fields()
    out = np.empty((len(segs), len(fields)))
    for j, f in enumerate(fields):
        have = np.array([f in PHONEMES[i][2] for i in range(len(segs))])
        vals = np.array([PHONEMES[i][2].get(f, np.nan) for i in range(len(segs))], dtype=float)
        out[:, j] = np.where(have, vals, np.interp(mids, mids[have], vals[have]))
    return np.array([a for _, a, _ in segs]), np.array([b for _, _, b in segs]), out


def articulation_at(t) -> np.ndarray:
    """Articulatory controls ``(n, 4)`` (jaw, aperture, rounding, spread) at times ``t`` (s)."""
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    starts, ends, targ = _targets()
    sig = SMOOTHING_S * np.sqrt(2.0)
    # smoothed box functions of every segment; before the start and after the end: the rest posture
    box = 0.5 * (erf((t[:, None] - starts[None, :]) / sig) - erf((t[:, None] - ends[None, :]) / sig))
    box[:, 0] += 0.5 * (1.0 - erf((t - starts[0]) / sig))
    box[:, -1] += 0.5 * (1.0 + erf((t - ends[-1]) / sig))
    return box @ targ


def head_pose_at(t) -> tuple[np.ndarray, np.ndarray]:
    """Rigid head motion: rotations ``(n, 3, 3)`` and translations ``(n, 3)`` (mm).

    ``p_moved = R (p - PIVOT) + PIVOT + t`` in the head frame: a few degrees of
    nodding, turning and tilting about a pivot in the neck, and a few
    millimetres of sway.
    """
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    d = np.deg2rad
    rotvec = np.stack([
        d(2.5) * np.sin(2 * np.pi * 0.31 * t + 0.4) + d(1.0) * np.sin(2 * np.pi * 0.93 * t + 1.3),  # nod (x)
        d(2.0) * np.sin(2 * np.pi * 0.19 * t + 1.0),  # turn (y)
        d(1.2) * np.sin(2 * np.pi * 0.43 * t + 2.0),  # tilt (z)
    ], axis=1)
    trans = np.stack([
        3.0 * np.sin(2 * np.pi * 0.23 * t + 0.7),
        1.5 * np.sin(2 * np.pi * 0.37 * t + 2.1),
        2.5 * np.sin(2 * np.pi * 0.17 * t + 0.2),
    ], axis=1)
    R = Rotation.from_rotvec(rotvec).as_matrix()
    tt = trans + PIVOT - np.einsum("nij,j->ni", R, PIVOT)
    return R, tt


#: Pivot of the head motion (head frame, mm): in the neck.
PIVOT = np.array([0.0, -95.0, -20.0])
