"""The digital speaker's voice: a source-filter synthesis of the sentence, from the same timeline as the face.

Voiced sounds are a glottal pulse train (F0 falling from 130 to 95 Hz over
the sentence) through three formant resonators whose frequencies glide
between the phoneme targets; fricatives are band-passed noise; stops are a
closure (silence, or a low voicing bar for /b/ /d/) and a burst; nasals a
low, damped murmur.  The waveform looks and sounds like speech, which is
all the toolkit needs of it: audio to play in sync, and a waveform figure.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, lfilter, sosfilt

from .timeline import phoneme_segments

__all__ = ["synthesize"]

# formants (Hz) and bandwidths of the voiced phonemes; None marks unvoiced
_FORMANTS = {
    "a": (750, 1200, 2500), "i": (300, 2250, 3000), "u": (340, 1350, 2300),
    "e": (480, 1900, 2600), "o": (500, 850, 2500), "w": (330, 900, 2300),
    "N": (260, 1100, 2300), "n": (260, 1500, 2500), "m": (260, 1000, 2300),
    "b": (200, 900, 2300), "d": (200, 1600, 2600),
}
_BANDWIDTHS = (90.0, 110.0, 160.0)
_VOWELS = set("aiueo")
_NASALS = {"N", "n", "m"}


def _segment_gain(ph):
    if ph in _VOWELS:
        return 1.0, 0.0
    if ph == "w":
        return 0.6, 0.0
    if ph in _NASALS:
        return 0.3, 0.0
    if ph in ("b", "d"):
        return 0.08, 0.0
    if ph in ("s", "sh"):
        return 0.0, 0.22
    return 0.0, 0.0  # k, t, sil


def _envelopes(t, segs, rate):
    voice = np.zeros_like(t)
    fric = np.zeros_like(t)
    for ph, a, b in segs:
        gv, gf = _segment_gain(ph)
        inside = (t >= a) & (t < b)
        voice[inside] = gv
        fric[inside] = gf
    # 12 ms smoothing of the envelopes (no clicks)
    k = int(0.012 * rate) | 1
    win = np.hanning(k + 2)[1:-1]
    win /= win.sum()
    return np.convolve(voice, win, mode="same"), np.convolve(fric, win, mode="same")


def _formant_tracks(t, segs):
    mids, vals = [], []
    for ph, a, b in segs:
        if ph in _FORMANTS:
            mids.append((a + b) / 2)
            vals.append(_FORMANTS[ph])
    mids = np.array(mids)
    vals = np.array(vals, dtype=float)
    return np.stack([np.interp(t, mids, vals[:, k]) for k in range(3)], axis=1)


def _resonator(f, bw, rate):
    r = np.exp(-np.pi * bw / rate)
    c = 2 * r * np.cos(2 * np.pi * f / rate)
    gain = 1 - c + r * r
    return np.array([gain]), np.array([1.0, -c, r * r])


def synthesize(rate_hz: int = 10_000, *, duration_s: float | None = None, seed: int = 1998) -> np.ndarray:
    """The sentence as mono samples in [-1, 1] at ``rate_hz``, time 0 = start of the timeline."""
    segs = phoneme_segments()
    end = segs[-1][2] if duration_s is None else duration_s
    n = int(round(end * rate_hz))
    t = np.arange(n) / rate_hz
    rng = np.random.default_rng(seed)
    voice_env, fric_env = _envelopes(t, segs, rate_hz)

    # glottal source: pulses at F0, shaped by a two-pole low-pass (about -12 dB/octave)
    speech_span = (segs[1][1], segs[-2][2])
    prog = np.clip((t - speech_span[0]) / (speech_span[1] - speech_span[0]), 0, 1)
    accents = 8.0 * np.exp(-0.5 * ((t - 0.9) / 0.25) ** 2) + 6.0 * np.exp(-0.5 * ((t - 2.9) / 0.3) ** 2)
    f0 = 130.0 - 35.0 * prog + accents
    f0 *= 1.0 + 0.01 * np.sin(2 * np.pi * 5.5 * t)  # vibrato-like jitter
    phase = np.cumsum(f0 / rate_hz)
    pulses = np.diff(np.floor(phase), prepend=0.0)
    b, a = butter(2, 600.0, fs=rate_hz)
    source = lfilter(b, a, pulses) * voice_env

    # time-varying formant cascade, 5 ms blocks with carried filter state
    tracks = _formant_tracks(t, segs)
    out = source.copy()
    block = int(0.005 * rate_hz)
    for k in range(3):
        zi = np.zeros(2)
        y = np.empty_like(out)
        for i0 in range(0, n, block):
            bb, aa = _resonator(tracks[min(i0 + block // 2, n - 1), k], _BANDWIDTHS[k], rate_hz)
            y[i0:i0 + block], zi = lfilter(bb, aa, out[i0:i0 + block], zi=zi)
        out = y

    # fricatives: /s/ high band, /sh/ lower band
    noise = rng.normal(size=n)
    s_band = sosfilt(butter(4, (3200, 4800), btype="band", fs=rate_hz, output="sos"), noise)
    sh_band = sosfilt(butter(4, (1900, 3600), btype="band", fs=rate_hz, output="sos"), noise)
    is_sh = np.zeros(n, bool)
    for ph, a0, b0 in segs:
        if ph == "sh":
            is_sh |= (t >= a0) & (t < b0)
    fric = np.where(is_sh, sh_band, s_band) * fric_env

    # stop bursts: 12 ms of noise at the release of /k t d b/
    burst = np.zeros(n)
    for ph, _a0, b0 in segs:
        if ph in ("k", "t", "d", "b"):
            i = int(b0 * rate_hz)
            m = min(int(0.012 * rate_hz), n - i)
            if m > 0:
                burst[i - m // 2:i - m // 2 + m] += rng.normal(size=m) * np.hanning(m) * (0.5 if ph in "kt" else 0.25)
    burst = sosfilt(butter(2, 1500, btype="high", fs=rate_hz, output="sos"), burst)

    y = out / (np.abs(out).max() + 1e-12) + 0.6 * fric + 0.5 * burst
    y = y / np.abs(y).max() * 0.8
    y += 0.002 * rng.normal(size=n)  # room noise floor
    return np.clip(y, -1.0, 1.0)
