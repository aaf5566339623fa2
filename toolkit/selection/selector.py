"""Unit selection: the Selector plugin contract, the Path it returns, :func:`run_selector`
(the one way a selector is run) and ``synthesise``, which turns a recorded sequence (held
out) or arbitrary targets into a selected path.

A selector receives a :class:`~toolkit.selection.Lattice` and returns one candidate per
target frame. It never computes costs itself: the lattice does, and
:meth:`Path.from_positions` prices the chosen path with the lattice's one exact definition,
so paths of different selectors (and of the brute-force reference in
:mod:`toolkit.testing.selectors`) compare fairly. Nor does it time itself or set its own
threads: :func:`run_selector` does both, the same for every selector.
"""

from __future__ import annotations

import inspect
import time
from dataclasses import dataclass, field

import numpy as np
from sklearn.base import BaseEstimator

from toolkit.errors import ConfigError, PluginError
from toolkit.registry import get_selector
from toolkit.selection.build import lattice_from_database
from toolkit.selection.params import load_params
from toolkit.selection.targets import sequence_targets, targets_from_alignment


@dataclass
class Path:
    """A selected path and where its cost goes.

    Attributes
    ----------
    indices : ndarray of shape (T,), int
        Selected sample index per target frame.
    tc, g, f, cc : ndarray of shape (T,)
        Raw per-step target cost, continuity cost, charged feature distance (0 on a free
        natural continuation) and ``cc = g + f``
        (``g[0] = f[0] = cc[0] = 0``: the first frame has no predecessor).
    total : float
        The objective ``alpha_t * sum(tc) + alpha_c * sum(cc)``.
    selector : str
        Name of the selector that chose it.
    seconds : float
        Wall-clock time of the selection, measured by :func:`run_selector` (lattice
        construction excluded).
    positions : ndarray of shape (T,), int
        Candidate position per step (``lattice.candidates(i)[positions[i]] == indices[i]``).
    os, fn : ndarray of shape (T,), int
        Sequence and frame number of each selected sample.
    alpha_t, alpha_c : float
        The weights the total was computed with.
    """

    indices: np.ndarray
    tc: np.ndarray
    g: np.ndarray
    f: np.ndarray
    cc: np.ndarray
    total: float
    selector: str = ""
    seconds: float = 0.0
    positions: np.ndarray | None = None
    os: np.ndarray | None = None
    fn: np.ndarray | None = None
    alpha_t: float = 1.0
    alpha_c: float = 1.0
    info: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.indices)

    @classmethod
    def from_positions(cls, lattice, positions, selector: str = "", seconds: float = 0.0,
                       **info) -> "Path":
        """Price a path given as candidate positions with the lattice's cost definition."""
        c = lattice.path_costs(positions)
        idx = c["indices"]
        return cls(indices=idx, tc=c["tc"], g=c["g"], f=c["f"], cc=c["cc"],
                   total=c["total"], selector=selector, seconds=float(seconds),
                   positions=np.asarray(positions, dtype=np.int64),
                   os=np.asarray(lattice.os)[idx], fn=np.asarray(lattice.fn)[idx],
                   alpha_t=lattice.params.alpha_t, alpha_c=lattice.params.alpha_c, info=info)

    @property
    def target_cost(self) -> float:
        """``sum(tc)``, unweighted."""
        return float(self.tc.sum())

    @property
    def concat_cost(self) -> float:
        """``sum(cc)``, unweighted."""
        return float(self.cc.sum())

    def breakdown(self) -> dict:
        """Sums of the cost parts: ``tc``, ``g``, ``f``, ``cc`` (raw) and ``total`` (weighted)."""
        return {"tc": float(self.tc.sum()), "g": float(self.g.sum()), "f": float(self.f.sum()),
                "cc": float(self.cc.sum()), "total": float(self.total)}

    def runs(self) -> list:
        """Runs of consecutive recorded frames: the stretches a viewer sees as real video.

        A run continues while the next selected sample is the next frame of the same
        sequence. Returns a list of dicts ``start, stop`` (target steps, stop exclusive),
        ``os``, ``first_fn``, ``last_fn``.
        """
        if self.os is None or self.fn is None:
            raise ValueError("this path has no os/fn arrays (build it with Path.from_positions)")
        T = len(self)
        cont = np.zeros(T, bool)
        if T > 1:
            cont[1:] = (self.os[1:] == self.os[:-1]) & (self.fn[1:] - self.fn[:-1] == 1)
        starts = np.flatnonzero(~cont)
        stops = np.append(starts[1:], T)
        return [{"start": int(s), "stop": int(e), "os": int(self.os[s]),
                 "first_fn": int(self.fn[s]), "last_fn": int(self.fn[e - 1])}
                for s, e in zip(starts, stops)]


class Selector(BaseEstimator):
    """Base class of unit-selection plugins (entry-point group ``toolkit.selectors``).

    Subclasses set the class attributes ``name`` (lower case, equal to the entry-point
    name), ``version`` (a string) and ``exact`` (True if the selector finds the minimum-cost
    path, which the conformance checks then hold it to), take their hyperparameters as
    explicit keyword arguments of ``__init__`` stored unchanged (scikit-learn's
    ``BaseEstimator`` conventions: ``get_params(deep=...)``, ``set_params`` and
    ``sklearn.base.clone`` read the signature), and implement :meth:`search`. A selector may
    instead override :meth:`select` itself, as long as it returns a :class:`Path`.

    The toolkit never calls ``select`` directly: :func:`run_selector` does, with one BLAS
    thread and its own clock, so no selector can change the conditions it is compared under.
    """

    name: str = ""
    version: str = "0"
    exact: bool = False

    @classmethod
    def _get_param_names(cls) -> list:
        # scikit-learn's reading of the __init__ signature, refusing **kwargs too: a
        # parameter that is not named cannot be recorded, cloned or set
        if cls.__init__ is not object.__init__:
            for p in inspect.signature(cls.__init__).parameters.values():
                if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                    raise TypeError(f"{cls.__qualname__}.__init__ must take explicit keyword "
                                    "arguments, not *args or **kwargs")
        return super()._get_param_names()

    def set_params(self, **params) -> "Selector":
        """Set hyperparameters by name (as ``__init__`` takes them); returns the selector."""
        valid = self._get_param_names()
        for k in params:
            if k.partition("__")[0] not in valid:
                raise ConfigError(f"unknown parameter {k!r} for selector {self.name!r}; "
                                  f"valid: {', '.join(valid) or 'none'}")
        return super().set_params(**params)

    def search(self, lattice) -> np.ndarray:
        """Return one candidate position per step, shape ``(T,)`` int."""
        raise NotImplementedError(f"{type(self).__qualname__} must implement search(lattice) "
                                  "or select(lattice)")

    def select(self, lattice) -> Path:
        """Choose one candidate per target frame of ``lattice``: :meth:`search`, priced by the
        lattice (:meth:`Path.from_positions`). Call it through :func:`run_selector`."""
        return Path.from_positions(lattice, self.search(lattice), selector=self.name)


@dataclass(frozen=True)
class DecidedFrame:
    """One frame a streaming selector has decided, and how.

    Attributes
    ----------
    step : int
        Target frame number (0, 1, ... in the order they are emitted: never twice, never
        out of order).
    position : int
        Candidate position at that step (``lattice.candidates(step)[position] == index``).
    index : int
        Selected sample.
    reason : str
        ``"converged"``: every surviving path shares this frame, so it is final;
        ``"end"``: decided by the best path once the input ended; ``"lag"``: forced by the
        best current path when the frame was ``lag`` frames behind the newest target.
    exact : bool
        ``reason != "lag"``: the frame is final among the surviving paths.
    offline : bool
        The frame is provably the offline (whole-utterance) Viterbi frame: exact, and no
        forced frame before it has restricted the search to the paths through it.
    latency : int
        Target frames known beyond this one when it was emitted (``newest - step``).
    """

    step: int
    position: int
    index: int
    reason: str
    exact: bool
    offline: bool
    latency: int


class StreamingSelector(Selector):
    """Base class of selectors that can also run as a stream (issue 17).

    Besides ``select(lattice)`` (a whole utterance), a streaming selector takes targets as
    they arrive: it is given a lattice that grows (a
    :class:`toolkit.selection.streaming.StreamLattice`: ``n_known`` steps whose candidates
    and target costs are known so far, ``ended`` once the input is complete; the query API
    of :class:`~toolkit.selection.Lattice` for those steps), and emits :class:`DecidedFrame`
    objects in step order, each exactly once.

    Subclasses implement :meth:`reset` (forget any stream), :meth:`advance` (consume the
    steps the lattice has made known since the last call and return the frames decided by
    them) and may keep the default :meth:`select`, which streams a whole lattice through
    :meth:`advance` and prices the path like any selector. ``lag`` (None: unbounded) is the
    hyperparameter every streaming selector takes: no frame is emitted later than ``lag``
    target frames after it became known. The class attribute ``exact`` states whether the
    selector is exact *when ``lag`` is None*; the conformance checks hold it to that.
    """

    lag = None

    def reset(self) -> None:
        """Forget the current stream (called before each new one)."""
        raise NotImplementedError(f"{type(self).__qualname__} must implement reset()")

    def advance(self, lattice) -> list:
        """Consume newly known steps of ``lattice``; return the frames they decide.

        Once ``lattice.ended`` and every step is consumed, the remaining frames are
        returned too (the stream is then complete).
        """
        raise NotImplementedError(f"{type(self).__qualname__} must implement advance()")

    def held_steps(self) -> int:
        """Steps of state held now (back-pointers, accumulated costs): the memory bound."""
        return 0

    def select(self, lattice) -> Path:
        """The whole lattice streamed through :meth:`advance`, priced by the lattice; the
        path's ``info`` has ``reasons`` (per frame) and ``forced`` (how many frames the lag
        forced)."""
        self.reset()
        frames = list(self.advance(lattice))
        self.reset()
        steps = [d.step for d in frames]
        if steps != list(range(lattice.n_steps)):
            raise PluginError(f"streaming selector {self.name!r} emitted steps "
                              f"{steps[:10]}... for a lattice of {lattice.n_steps} steps")
        pos = np.array([d.position for d in frames], dtype=np.int64)
        reasons = [d.reason for d in frames]
        return Path.from_positions(lattice, pos, selector=self.name, reasons=reasons,
                                   forced=sum(r == "lag" for r in reasons))


def run_selector(selector, lattice) -> Path:
    """Run ``selector`` on ``lattice`` under the conditions every comparison shares.

    The one way the toolkit runs a selector (``synthesise``, ``compare``, ``train``,
    ``animate`` and the conformance checks): ``selector.select(lattice)`` with one BLAS thread,
    timed here, so a selector that overrides ``select`` cannot change either. One thread,
    because the search's matrix products have an inner dimension of d + 2 (about 16), where a
    threaded BLAS only adds overhead (measured 5-7x slower on a busy 2-core machine).

    Parameters
    ----------
    selector : Selector
        Or any object with ``name`` and ``select(lattice) -> Path``.
    lattice : Lattice

    Returns
    -------
    Path
        With ``seconds`` the wall-clock time of ``select`` (lattice construction excluded).

    Raises
    ------
    PluginError
        If ``select`` returns something other than a :class:`Path` of one sample per step.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        t0 = time.perf_counter()
        path = selector.select(lattice)
        seconds = time.perf_counter() - t0
    name = getattr(selector, "name", type(selector).__name__)
    if not isinstance(path, Path):
        raise PluginError(f"selector {name!r}: select() returned {type(path).__name__}, not a "
                          "toolkit.selection.Path (build it with Path.from_positions)")
    if len(path) != lattice.n_steps:
        raise PluginError(f"selector {name!r}: select() returned a path of {len(path)} "
                          f"samples for {lattice.n_steps} target frames")
    path.seconds = seconds
    return path


def path_cost(lattice, positions) -> float:
    """The weighted objective of a path given as candidate positions."""
    return lattice.path_costs(positions)["total"]


def make_selector(selector, **params) -> Selector:
    """A selector instance from a name (through the registry), a class or an instance."""
    if isinstance(selector, str):
        return get_selector(selector)(**params)
    if isinstance(selector, type):
        return selector(**params)
    if params:
        raise TypeError("parameters can only be given with a selector name or class")
    return selector


def synthesise(db, features, target_os=None, *, alignment=None, targets=None,
               selector="viterbi", params=None, exclude_os=None, allow_own=False,
               selector_params=None) -> Path:
    """Select a path of database samples for a recorded sequence or for given targets.

    Parameters
    ----------
    db : Database
    features : ndarray of shape (len(db), d)
        Scaled feature vectors (for a held-out test, fitted without ``target_os``).
    target_os : int or str, optional
        A recorded sequence to re-synthesise from its own alignment (``db.alignment``);
        its frames are excluded from the candidates unless ``allow_own``.
    alignment : Alignment, optional
        Targets from this alignment instead (sampled at ``db.fps``).
    targets : Targets, optional
        Targets given directly.
    selector : str, class or Selector
        A registered name (``"viterbi"``, ``"beam"``, ``"greedy"``), a class or an instance.
    params : CostParams or dict, optional
    exclude_os : iterable of int, optional
        More held-out sequences.
    allow_own : bool
        Let ``target_os`` supply its own frames (a sanity check, never an evaluation).
    selector_params : dict, optional
        Keyword arguments for a selector given by name or class.

    Returns
    -------
    Path
        With ``info["lattice_seconds"]`` the lattice construction time and
        ``info["target_os"]`` the sequence (or None).
    """
    given = sum(x is not None for x in (target_os, alignment, targets))
    if given != 1:
        raise ValueError("give exactly one of target_os, alignment or targets")
    params = load_params(params)
    excl = {int(o) for o in (exclude_os or ())}
    os_id = None
    if target_os is not None:
        os_id = db.sequence_id(target_os)
        # the whole frame range, also frames the recording lacks (scored only where it has them)
        targets = sequence_targets(db, os_id)
        if not allow_own:
            excl.add(os_id)
    elif alignment is not None:
        targets = targets_from_alignment(alignment, db.fps, db.inventory)
    sel = make_selector(selector, **(selector_params or {}))
    t0 = time.perf_counter()
    lat = lattice_from_database(db, features, targets, params, exclude_os=sorted(excl))
    t_lat = time.perf_counter() - t0
    path = run_selector(sel, lat)
    path.info.update({"lattice_seconds": t_lat, "target_os": os_id,
                      "exclude_os": sorted(excl), "n_candidates":
                      [lat.n_candidates(i) for i in range(lat.n_steps)]})
    return path
