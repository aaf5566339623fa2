"""The ``viterbi_stream`` selector: Viterbi that emits frames while targets still arrive.

The forward pass is the offline Viterbi's (:mod:`toolkit_plugins.viterbi`): the same
min-plus step (:meth:`toolkit.selection.Lattice.best_transitions`), the same ties (towards
the lower candidate position). Only back-pointers of the undecided window are kept.

Emission. After each step the chains of back-pointers are traced from every surviving state
of the newest step; where they all meet (one position at some step ``s``), steps up to ``s``
are final: every continuation of the search shares that prefix, so it is the offline path's
(``reason="converged"``). A frame still undecided ``lag`` steps after it became known is
forced (``reason="lag"``): the best current path's frame is committed and from then on only
paths through the committed frames survive (the states whose chain misses it are dropped).
When the input ends, the best final state's chain decides the rest (``reason="end"``).
With ``lag=None`` nothing is forced and the path equals offline Viterbi's, bit for bit.

With ``restrict=False`` a forced frame restricts nothing: the search stays the offline one,
so every frame decided by convergence (or at the end) is offline Viterbi's, and only forced
frames are guesses; the price is a concatenation after a wrongly guessed frame that no
search path contains (a jump back onto the optimal path).
"""

from __future__ import annotations

import numpy as np

from toolkit.errors import ConfigError
from toolkit.selection import DecidedFrame, StreamingSelector


class StreamingViterbiSelector(StreamingSelector):
    """Viterbi with bounded-lag emission.

    Parameters
    ----------
    lag : int or None
        Most target frames a frame may wait after it is known before it is forced
        (``0``: every frame is forced at once, by the best current path); None: never
        forced (exact, the offline Viterbi path).
    restrict : bool
        After a forced frame, only paths through it survive (True: the emitted path is the
        best one given what was forced), or the search goes on unchanged (False: frames
        decided exactly are always offline Viterbi's).

    Memory: back-pointers of at most ``lag + 1`` steps (with ``lag=None``, of the steps
    since the chains last met). Time per step: the offline Viterbi step plus a traceback
    over the window.
    """

    name = "viterbi_stream"
    version = "1.0"
    exact = True  # with lag=None

    def __init__(self, lag=None, restrict=True):
        self.lag = lag
        self.restrict = restrict

    # --- state ----------------------------------------------------------------------------
    def reset(self) -> None:
        lag = self.lag
        if lag is not None and (isinstance(lag, bool) or not isinstance(lag, (int, np.integer))
                                or lag < 0):
            raise ConfigError(f"selector viterbi_stream: lag={lag!r} must be an integer >= 0 "
                              "(target frames), or None for unbounded")
        self._t = -1          # newest step consumed
        self._u = 0           # first undecided step
        self._alive = None    # positions at step t that survive (None: all)
        self._acc = None      # accumulated cost of each surviving state
        self._back = {}       # step s -> best predecessor (position at s-1) of each state
        self._forced = False  # a frame has been forced (later frames are not provably offline)
        self._done = False

    def held_steps(self) -> int:
        return len(getattr(self, "_back", ())) + (getattr(self, "_acc", None) is not None)

    # --- the stream ---------------------------------------------------------------------
    def advance(self, lattice) -> list:
        if not hasattr(self, "_t"):
            self.reset()
        n_known = int(getattr(lattice, "n_known", lattice.n_steps))
        ended = bool(getattr(lattice, "ended", True))
        out: list = []
        if self._done:
            if n_known > self._t + 1:
                raise ConfigError("selector viterbi_stream: the stream already ended; call "
                                  "reset() before a new one")
            return out
        while self._t + 1 < n_known:
            i = self._t + 1
            if i == 0:
                self._acc = np.asarray(lattice.target_costs(0), dtype=np.float64)
            else:
                best, arg = lattice.best_transitions(i, self._acc, prev=self._alive)
                self._acc = best + lattice.target_costs(i)
                self._back[i] = arg
            self._alive = None
            self._t = i
            out += self._decide(lattice)
        if ended and self._t == n_known - 1 and n_known > 0:
            out += self._finish(lattice)
        return out

    def _states(self, lattice) -> np.ndarray:
        if self._alive is not None:
            return self._alive
        return np.arange(lattice.n_candidates(self._t), dtype=np.int64)

    def _emit(self, lattice, chain, reason) -> list:
        """Emit steps ``u .. u + len(chain) - 1`` with positions ``chain``."""
        out = []
        exact = reason != "lag"
        for k, p in enumerate(chain):
            s = self._u + k
            out.append(DecidedFrame(step=s, position=int(p),
                                    index=int(lattice.candidates(s)[int(p)]), reason=reason,
                                    exact=exact, offline=exact and not self._forced,
                                    latency=self._t - s))
        if reason == "lag" and self.restrict:
            self._forced = True  # the search is now restricted: later frames may differ
        self._u += len(chain)
        for s in [s for s in self._back if s <= self._u]:
            del self._back[s]
        return out

    def _chain(self, p: int, stop: int) -> list:
        """Positions at steps ``u .. stop`` on the chain through position ``p`` at ``stop``."""
        chain = [int(p)]
        for s in range(stop, self._u, -1):
            chain.append(int(self._back[s][chain[-1]]))
        return chain[::-1]

    def _decide(self, lattice) -> list:
        out = []
        while True:
            # trace every surviving state back; the latest step where they all meet is final
            S = self._states(lattice)
            meet = self._t if len(S) == 1 else None
            if meet is None:
                for s in range(self._t, self._u, -1):
                    S = np.unique(self._back[s][S])
                    if len(S) == 1:
                        meet = s - 1
                        break
            if meet is not None and meet >= self._u:
                out += self._emit(lattice, self._chain(int(S[0]), meet), "converged")
            if self.lag is None or self._t - self._u < self.lag or self._u > self._t:
                return out
            # forced: the best current path's frame at u, and only paths through it survive
            states = self._states(lattice)
            k = int(np.argmin(self._acc))
            chain = self._chain(int(states[k]), self._t)
            pu = chain[0]
            at_u = states.copy()
            for s in range(self._t, self._u, -1):
                at_u = self._back[s][at_u]
            if self.restrict:
                keep = at_u == pu
                self._alive = states[keep]
                self._acc = self._acc[keep]
            out += self._emit(lattice, [pu], "lag")

    def _finish(self, lattice) -> list:
        self._done = True
        if self._u > self._t:
            return []
        states = self._states(lattice)
        k = int(np.argmin(self._acc))
        return self._emit(lattice, self._chain(int(states[k]), self._t), "end")
