"""The ``beam`` selector: Viterbi restricted to the ``width`` best states per step.

At every step only the ``width`` candidates with the lowest accumulated cost are extended
(paths that end in the same candidate are merged, keeping the cheaper, as in Viterbi, which
loses nothing). With ``width`` at least the largest candidate count it is exactly Viterbi;
smaller widths trade optimality for time, O(sum_i width * L_i * d).
"""

from __future__ import annotations

import numpy as np

from toolkit.errors import ConfigError
from toolkit.selection import Selector


class BeamSelector(Selector):
    """Beam-pruned dynamic programming.

    Parameters
    ----------
    width : int
        Number of partial paths kept per step (>= 1).
    """

    name = "beam"
    version = "1.0"
    exact = False

    def __init__(self, width=64):
        self.width = width

    def search(self, lattice) -> np.ndarray:
        W = self.width
        if isinstance(W, bool) or not isinstance(W, (int, np.integer)) or W < 1:
            raise ConfigError(f"beam selector: width={W!r} is out of range; expected an "
                              "integer >= 1")
        T = lattice.n_steps
        acc = lattice.target_costs(0).astype(np.float64)
        beam = _best(acc, W)
        back = [None] * T
        for i in range(1, T):
            best, arg = lattice.best_transitions(i, acc[beam], prev=beam)
            acc = best + lattice.target_costs(i)
            back[i] = arg
            beam = _best(acc, W)
        pos = np.empty(T, dtype=np.int64)
        pos[-1] = beam[np.argmin(acc[beam])]
        for i in range(T - 1, 0, -1):
            pos[i - 1] = back[i][pos[i]]
        return pos


def _best(acc, W):
    """Positions of the W smallest values, in increasing position order; ties at the cut go
    to the lower positions (as ``argmin`` breaks them, so width 1 is greedy exactly)."""
    if W >= len(acc):
        return np.arange(len(acc))
    kth = np.partition(acc, W - 1)[W - 1]
    below = np.flatnonzero(acc < kth)
    tied = np.flatnonzero(acc == kth)[:W - len(below)]
    return np.union1d(below, tied)
