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


def json_values():
    """A hypothesis strategy: any JSON value (nested lists and objects of a few leaves)."""
    from hypothesis import strategies as st

    leaves = (st.none() | st.booleans() | st.integers(-10**20, 10**20) | st.floats() | st.text(max_size=6))
    return st.recursive(leaves, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c,
                                                                                      max_size=4), max_leaves=10)


#: The plausible-looking but wrong numbers of ``mutated_json(numbers=True)``: the subtle damage.
WRONG_NUMBERS = (0, -1, 1, 2, 1e-300, 1e300, 0.5, 3, 10**9, -0.0, float("nan"))


def mutated_json(data, doc, *, depth: int = 5, numbers: bool = False):
    """``doc`` with a few random entries replaced, deleted or added (drawn by Hypothesis from ``data``).

    An entry up to ``depth`` levels down is changed; with ``numbers`` an entry
    may also become one of :data:`WRONG_NUMBERS`.
    """
    import copy

    from hypothesis import strategies as st

    actions = ["replace", "delete", "add"] + (["number"] if numbers else [])
    doc = copy.deepcopy(doc)
    for _ in range(data.draw(st.integers(1, 3), label="changes")):
        parent, key, node = None, None, doc
        for _ in range(data.draw(st.integers(0, depth), label="depth")):
            if isinstance(node, dict) and node:
                k = data.draw(st.sampled_from(sorted(node)), label="key")
            elif isinstance(node, list) and node:
                k = data.draw(st.integers(0, len(node) - 1), label="index")
            else:
                break
            parent, key, node = node, k, node[k]
        action = data.draw(st.sampled_from(actions), label="action")
        if parent is None:
            if action == "replace":
                doc = data.draw(json_values(), label="document")
            continue
        if action == "delete":
            parent.pop(key)
        elif action == "add" and isinstance(parent, dict):
            parent[data.draw(st.text(max_size=8), label="new key")] = data.draw(json_values(), label="value")
        elif action == "number":
            parent[key] = data.draw(st.sampled_from(WRONG_NUMBERS), label="number")
        else:
            parent[key] = data.draw(json_values(), label="value")
    return doc
