"""Array helpers faster than numpy's generic ones on the hot paths' shapes."""
from __future__ import annotations

import numpy as np


def unique_sorted(a: np.ndarray) -> np.ndarray:
    """``np.unique(a)`` of an integer array (flattened, sorted): a sort and a neighbour compare, which on the
    hundreds of thousands of keys of a scene's patches is ~20x faster than numpy 2's hash-based ``unique``."""
    a = np.asarray(a).ravel()
    if len(a) < 2:
        return a.copy()
    s = np.sort(a)
    keep = np.empty(len(s), dtype=bool)
    keep[0] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    return s[keep]
