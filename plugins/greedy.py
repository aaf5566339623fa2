"""The ``greedy`` selector: at every step the best next candidate given the previous choice.

Step 0 takes the lowest target cost; step i minimises ``alpha_c CC(previous, j) +
alpha_t TC_ij``. O(sum_i L_i d): the fastest selector and the weakest; a baseline.
"""

from __future__ import annotations

import numpy as np

from toolkit.selection import Selector


class GreedySelector(Selector):
    """Left-to-right greedy choice (no look-ahead, no backtracking)."""

    name = "greedy"
    version = "1.0"
    exact = False

    def __init__(self):
        pass

    def search(self, lattice) -> np.ndarray:
        T = lattice.n_steps
        pos = np.empty(T, dtype=np.int64)
        pos[0] = int(np.argmin(lattice.target_costs(0)))
        for i in range(1, T):
            cc = lattice.concat_costs(i, prev=pos[i - 1:i])[0]
            pos[i] = int(np.argmin(cc + lattice.target_costs(i)))
        return pos
