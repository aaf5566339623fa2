"""The ``viterbi`` selector: the exact minimum-cost path (SYSTEM.md section 3).

``E_ij = min_k (E_{i-1,k} + alpha_c CC(U_{i-1,k}, U_ij)) + alpha_t TC_ij``, with the
min-plus step done by :meth:`toolkit.selection.Lattice.best_transitions` (blocked, pruned
exactly) and the backpointers kept as one integer array per step. Every cost the lattice
returns is already weighted, so the sums are the objective itself.
"""

from __future__ import annotations

import numpy as np

from toolkit.selection import Selector


class ViterbiSelector(Selector):
    """Exact dynamic programming over the whole lattice.

    Costs O(sum_i L_{i-1} L_i d) time and O(sum_i L_i) memory for the backpointers.
    Ties are broken towards the lower candidate position.
    """

    name = "viterbi"
    version = "1.0"
    exact = True

    def __init__(self):
        pass

    def search(self, lattice) -> np.ndarray:
        T = lattice.n_steps
        acc = lattice.target_costs(0).astype(np.float64)
        back = [None] * T
        for i in range(1, T):
            best, arg = lattice.best_transitions(i, acc)
            acc = best + lattice.target_costs(i)
            back[i] = arg
        pos = np.empty(T, dtype=np.int64)
        pos[-1] = int(np.argmin(acc))
        for i in range(T - 1, 0, -1):
            pos[i - 1] = back[i][pos[i]]
        return pos
