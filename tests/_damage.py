"""Damaged inputs for the readers' tests: a named pipe that cannot hang a test, and damaged bytes for hypothesis."""

from __future__ import annotations

import os
import threading
import time


def fifo(path, *, after: float = 10.0):
    """A named pipe at ``path``; should a reader block opening it, a writer comes after ``after`` s (test fails)."""
    os.mkfifo(path)

    def unblock():
        time.sleep(after)
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_NONBLOCK))
        except OSError:
            pass            # no reader blocked on it: good

    threading.Thread(target=unblock, daemon=True).start()
    return path


def damaged_bytes(st, data: bytes, hot):
    """A hypothesis strategy: ``data`` truncated, with bits flipped (often in the bytes ``hot``: a count of leading
    bytes or a range), with bytes inserted there, or noise."""
    n = len(data)
    hot = range(hot) if isinstance(hot, int) else hot

    def flip(edits):
        b = bytearray(data)
        for i, x in edits:
            b[i % n] ^= x
        return bytes(b)

    return st.one_of(
        st.integers(0, n - 1).map(lambda k: data[:k]),
        st.lists(st.tuples(st.sampled_from(hot), st.integers(1, 255)), min_size=1, max_size=6).map(flip),
        st.lists(st.tuples(st.integers(0, n - 1), st.integers(1, 255)), min_size=1, max_size=6).map(flip),
        st.binary(max_size=4096),
        st.tuples(st.sampled_from(hot), st.binary(max_size=64)).map(lambda t: data[:t[0]] + t[1] + data[t[0]:]),
    )
