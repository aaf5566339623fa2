"""Unit-selection costs (SYSTEM.md section 3): the parameters, the phone distance matrix M,
the target cost TC and the two parts of the concatenation cost, g (sequence continuity) and
f (feature distance).

Everything here is a plain function of arrays, so the lattice, the selectors' conformance
checks and the brute-force reference all use the one definition in this module.

Definitions, for a candidate ``u2`` at target frame ``i`` following ``u1`` at frame ``i-1``:

* ``TC = sum_t v_t M(T_{i+t}, P_t) / sum_t v_t``, ``v_t = exp(-beta1 |t|)``, ``t = -n..n``,
  where ``T_{i+t}`` is the target label ``t`` frames away (silence outside the utterance)
  and ``P_t`` the label of the sample ``t`` frames away in the candidate's own recording
  (silence outside it and at frames it lacks);
* ``g(u1, u2)``, with ``m = fn(u2) - fn(u1)`` when both come from the same sequence:
  ``0`` for ``m = 1`` (natural continuation; also ``m = -1`` when ``backward_natural``),
  ``w_1`` for ``m = 0`` (image repeat) and for ``m = -1`` otherwise, ``w_|m|`` for
  ``2 <= |m| < p``, and ``w_p`` for ``|m| >= p`` or different sequences;
  ``w_m = 1 - exp(-beta2 m)`` (``w_form="bounded"``, the default) or ``exp(beta2 m)``
  (``"exponential"``);
* ``f(u1, u2) = ||q(u1) - q(u2)||_2``, charged on every pair except natural continuations
  (the pairs with ``g = 0``) with ``continuation="free"``, the default: joining a frame to
  the next recorded one costs nothing, ``CC = 0``, as consecutive units join for free in
  speech unit selection (Hunt and Black 1996). ``continuation="literal"`` charges ``f`` on
  every pair, the source's formula as written;
* ``CC = g + f``; the objective of a path is ``alpha_t * sum TC + alpha_c * sum CC``.

Why free is the default (SYSTEM.md section 3): features are scaled so that a natural frame
step is about 1, so under the literal formula playing the next recorded frame (``g = 0``,
``f ~ 1``) costs more than repeating the current one (``g = w_1 = 0.63``, ``f = 0``), and
raising ``alpha_c`` freezes the mouth instead of favouring recorded runs.

:func:`concat_cost` is the definition applied pair by pair; :func:`offset_costs` tabulates it
for the same-sequence frame offsets the lattice's fast paths look up. Both ``w_m`` forms
increase with ``m``, so ``0 <= g <= w_p``, and the charged ``f`` lies between 0 and
``||q(u1) - q(u2)||``: the lattice relies on both (it prices every pair at ``w_p + f`` and
then lowers the few same-sequence neighbours to their exact cost).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass

import numpy as np

from toolkit.errors import ConfigError

W_FORMS = ("bounded", "exponential")
#: ``continuation``: natural continuations cost nothing (``"free"``), or are charged ``f``
#: like every other pair (``"literal"``, the source's formula as written).
CONTINUATIONS = ("free", "literal")

#: Valid range of every parameter, as shown in error messages.
RANGES = {
    "alpha_t": "a finite number >= 0",
    "alpha_c": "a finite number >= 0",
    "beta1": "a finite number >= 0",
    "beta2": "a finite number > 0",
    "p": "an integer >= 2",
    "n": "an integer >= 0",
    "w_form": "one of 'bounded', 'exponential'",
    "backward_natural": "true or false",
    "continuation": "one of 'free', 'literal'",
    "max_candidates": "an integer >= 1, or 0 / None for all same-phone samples",
}


def _bad(key, value) -> ConfigError:
    return ConfigError(f"cost parameter {key}={value!r} is out of range: expected "
                       f"{RANGES[key]}")


@dataclass(frozen=True)
class CostParams:
    """All parameters of the unit-selection costs, with the published defaults.

    Parameters
    ----------
    alpha_t, alpha_c : float
        Weights of the target and the concatenation cost (trained per speaker; the best
        path depends only on ``alpha_c / alpha_t``).
    beta1 : float
        Decay of the context weights ``v_t = exp(-beta1 |t|)``.
    beta2 : float
        Growth of the frame-skip penalty ``w_m``.
    p : int
        Frame distance from which a step counts as a jump (``w_p``).
    n : int
        Phonetic context half-width in frames (``t = -n..n``).
    w_form : {"bounded", "exponential"}
        ``w_m = 1 - exp(-beta2 m)`` or ``w_m = exp(beta2 m)`` (SYSTEM.md: the source's
        formula is unreadable; bounded is the default).
    backward_natural : bool
        Whether a backward step ``fn(u2) = fn(u1) - 1`` is a natural continuation like a
        forward one (default False: it costs ``w_1``).
    continuation : {"free", "literal"}
        ``"free"`` (default): a natural continuation costs nothing, ``CC = g + f = 0``.
        ``"literal"``: ``f`` is charged on every pair, natural continuations included (the
        source's formula as written; with features scaled to natural frame steps it makes
        repeating a frame cheaper than playing the recording).
    max_candidates : int or None
        Keep only the K candidates per target with the lowest target cost, ties to the
        lower sample index (None: all same-phone samples;
        :mod:`toolkit.selection.candidates`). ``0`` is accepted as None, since TOML has no
        null.

    Raises
    ------
    ConfigError
        On construction, for a value out of range (naming the key, the value and the range).
    """

    alpha_t: float = 1.0
    alpha_c: float = 1.0
    beta1: float = 1.0
    beta2: float = 1.0
    p: int = 5
    n: int = 10
    w_form: str = "bounded"
    backward_natural: bool = False
    continuation: str = "free"
    max_candidates: int | None = None

    def __post_init__(self):
        # frozen: normalise through object.__setattr__
        for key in ("alpha_t", "alpha_c", "beta1", "beta2"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise _bad(key, v)
            v = float(v)
            if not math.isfinite(v) or v < 0 or (key == "beta2" and v == 0):
                raise _bad(key, v)
            object.__setattr__(self, key, v)
        for key, low in (("p", 2), ("n", 0)):
            v = getattr(self, key)
            if isinstance(v, bool) or not _is_int(v) or int(v) < low:
                raise _bad(key, v)
            object.__setattr__(self, key, int(v))
        if self.w_form not in W_FORMS:
            raise _bad("w_form", self.w_form)
        if not isinstance(self.backward_natural, (bool, np.bool_)):
            raise _bad("backward_natural", self.backward_natural)
        object.__setattr__(self, "backward_natural", bool(self.backward_natural))
        if not isinstance(self.continuation, str) or self.continuation not in CONTINUATIONS:
            raise _bad("continuation", self.continuation)
        k = self.max_candidates
        if k is not None:
            if isinstance(k, bool) or not _is_int(k) or int(k) < 0:
                raise _bad("max_candidates", k)
            object.__setattr__(self, "max_candidates", int(k) or None)
        if self.w_form == "exponential" and self.beta2 * self.p > 700:
            # exp(beta2 * p) would overflow float64
            raise ConfigError(f"cost parameters beta2={self.beta2!r}, p={self.p!r} make "
                              "w_p = exp(beta2 * p) overflow; keep beta2 * p <= 700")

    @classmethod
    def keys(cls) -> tuple:
        """The parameter names, in declaration order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_dict(cls, d: dict | None) -> "CostParams":
        """Parameters from a mapping (e.g. the ``[costs]`` table of a TOML config).

        Missing keys take the defaults; an unknown key raises :class:`ConfigError` listing the
        valid keys.
        """
        d = dict(d or {})
        _check_keys(d)
        return cls(**d)

    def replace(self, **kw) -> "CostParams":
        """A copy with some parameters changed (validated like the constructor)."""
        _check_keys(kw)
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict:
        """The parameters as a plain dict (``max_candidates`` None stays None)."""
        return dataclasses.asdict(self)

    # --- derived quantities ---------------------------------------------------------------
    def w(self, m) -> np.ndarray:
        """The skip penalty ``w_m`` for frame distances ``m >= 1`` (array-like)."""
        m = np.asarray(m, dtype=float)
        if self.w_form == "bounded":
            return 1.0 - np.exp(-self.beta2 * m)
        return np.exp(self.beta2 * m)

    @property
    def w_jump(self) -> float:
        """``w_p``: the cost of leaving a recording (the largest value ``g`` takes)."""
        return float(self.w(self.p))

    def context_weights(self) -> np.ndarray:
        """Normalised context weights ``v_t / sum v``, shape ``(2n+1,)``, for t = -n..n."""
        return context_weights(self.n, self.beta1)


def _is_int(v) -> bool:
    if isinstance(v, (int, np.integer)):
        return True
    return isinstance(v, float) and v.is_integer()


def _check_keys(d: dict) -> None:
    valid = CostParams.keys()
    for k in d:
        if k not in valid:
            raise ConfigError(f"unknown cost parameter {k!r} (value {d[k]!r}); valid keys: "
                              + ", ".join(valid))


# ------------------------------------------------------------------------------------------
# Target cost
# ------------------------------------------------------------------------------------------
def context_weights(n: int, beta1: float) -> np.ndarray:
    """``v_t / sum_t v_t`` for ``t = -n..n``, ``v_t = exp(-beta1 |t|)``; shape ``(2n+1,)``."""
    t = np.arange(-n, n + 1)
    v = np.exp(-beta1 * np.abs(t))
    return v / v.sum()


def silence_index(inventory) -> int:
    """Index of the silence label (``SIL``) in ``inventory``; 0 when it has none."""
    inventory = tuple(inventory) if inventory is not None else ()
    return inventory.index("SIL") if "SIL" in inventory else 0


def sample_context(os, fn, phone, n: int, silence: int) -> np.ndarray:
    """Phonetic context of every sample in its own recording, by frame number.

    Parameters
    ----------
    os, fn, phone : ndarray of shape (n_samples,), int
    n : int
        Context half-width.
    silence : int
        Label used for context positions the recording does not have.

    Returns
    -------
    ndarray of shape (n_samples, 2n+1), int
        ``ctx[s, n + t]`` is the label of the sample of sequence ``os[s]`` whose frame
        number is ``fn[s] + t``, and ``silence`` where there is none: beyond the
        recording's ends and at frames it lacks (ingest leaves out frames without a face),
        so a dropped frame never shifts the context of its neighbours.
    """
    os = np.asarray(os, dtype=np.int64)
    fn = np.asarray(fn, dtype=np.int64)
    phone = np.asarray(phone)
    N = len(os)
    ctx = np.full((N, 2 * n + 1), silence, dtype=np.int32)
    if not N:
        return ctx
    # one integer key per (sequence, frame), wide enough that fn + t never reaches the next
    # sequence's keys; looked up by binary search in the sorted keys
    lo = int(fn.min()) - n
    stride = int(fn.max()) + n - lo + 1
    key = (os - int(os.min())) * stride + (fn - lo)
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    sorted_ph = phone[order]
    for t in range(-n, n + 1):
        want = key + t
        pos = np.minimum(np.searchsorted(sorted_key, want), N - 1)
        ok = sorted_key[pos] == want
        ctx[ok, n + t] = sorted_ph[pos[ok]]
    return ctx


def target_context(labels, n: int, silence: int) -> np.ndarray:
    """The target context ``T_{i+t}``: shape ``(T, 2n+1)``, silence outside the utterance."""
    labels = np.asarray(labels, dtype=np.int32)
    padded = np.concatenate([np.full(n, silence, np.int32), labels,
                             np.full(n, silence, np.int32)])
    idx = np.arange(len(labels))[:, None] + np.arange(2 * n + 1)[None, :]
    return padded[idx]


def target_costs(M, target_ctx, cand_ctx, v) -> np.ndarray:
    """Target costs of a set of candidates for a group of targets.

    Parameters
    ----------
    M : ndarray of shape (n_phones, n_phones)
    target_ctx : ndarray of shape (G, 2n+1), int
        Context rows of G targets (see :func:`target_context`).
    cand_ctx : ndarray of shape (L, 2n+1), int
        Context rows of L candidates (see :func:`sample_context`).
    v : ndarray of shape (2n+1,)
        Normalised context weights (:func:`context_weights`).

    Returns
    -------
    ndarray of shape (G, L)
        ``TC[g, l] = sum_t v_t M[target_ctx[g, t], cand_ctx[l, t]]`` (alpha_t not applied).
    """
    import scipy.sparse as sp

    target_ctx = np.asarray(target_ctx, dtype=np.int64)
    cand_ctx = np.asarray(cand_ctx, dtype=np.int64)
    M = np.asarray(M, dtype=np.float64)
    K = M.shape[0]
    w = len(v)
    G, L = target_ctx.shape[0], cand_ctx.shape[0]
    if G == 0 or L == 0:
        return np.zeros((G, L))
    # TC = W @ H.T with W[g, t*K + p] = v_t M[target_ctx[g, t], p] and H the one-hot
    # encoding of the candidates' contexts (w ones per row): one sparse product in C
    # instead of w gathers of (G, L) arrays
    offs = np.arange(w) * K
    H = sp.csr_matrix((np.ones(L * w), (cand_ctx + offs).ravel(), np.arange(0, L * w + 1, w)),
                      shape=(L, w * K))
    W = (np.asarray(v, dtype=np.float64)[None, :, None] * M[target_ctx]).reshape(G, w * K)
    return np.ascontiguousarray((H @ W.T).T)


# ------------------------------------------------------------------------------------------
# Concatenation cost
# ------------------------------------------------------------------------------------------
def g_cost(os1, fn1, os2, fn2, params: CostParams) -> np.ndarray:
    """The continuity cost ``g(u1, u2)`` elementwise (arrays broadcast); float64.

    ``u1`` is the sample at the earlier target frame, ``u2`` the one after it.
    """
    m, same = _delta(os1, fn1, os2, fn2)
    return _g_of_delta(m, same, params)


def natural_continuation(os1, fn1, os2, fn2, params: CostParams) -> np.ndarray:
    """Whether ``u2`` continues ``u1``'s recording (the pairs with ``g = 0``), elementwise.

    Same sequence and ``fn(u2) = fn(u1) + 1``; also ``fn(u1) - 1`` with ``backward_natural``.
    """
    m, same = _delta(os1, fn1, os2, fn2)
    return same & _natural_of_delta(m, params)


def concat_cost(os1, fn1, q1, os2, fn2, q2, params: CostParams):
    """The concatenation cost of pairs ``(u1, u2)``, elementwise: the one definition.

    Parameters
    ----------
    os1, fn1, os2, fn2 : array-like of int
        Sequence and frame number of ``u1`` (earlier frame) and ``u2``; broadcast together.
    q1, q2 : array-like of shape (..., d)
        Their feature vectors (broadcast along the leading axes).
    params : CostParams

    Returns
    -------
    g, f : ndarray of float64
        The continuity cost and the charged feature distance: ``||q1 - q2||``, or 0 for a
        natural continuation with ``continuation="free"``. ``CC = g + f``.
    """
    g = g_cost(os1, fn1, os2, fn2, params)
    f = f_cost(q1, q2)
    if params.continuation == "free":
        f = np.where(natural_continuation(os1, fn1, os2, fn2, params), 0.0, f)
    return g, np.asarray(f, dtype=np.float64)


def _delta(os1, fn1, os2, fn2):
    os1, fn1, os2, fn2 = (np.asarray(a) for a in (os1, fn1, os2, fn2))
    return fn2.astype(np.int64) - fn1.astype(np.int64), os1 == os2


def _natural_of_delta(m, params: CostParams) -> np.ndarray:
    m = np.asarray(m)
    return (m == 1) | ((m == -1) & params.backward_natural)


def _g_of_delta(m, same, params: CostParams) -> np.ndarray:
    am = np.abs(m)
    g = np.where(am >= params.p, params.w_jump, params.w(np.maximum(am, 1)))
    g = np.where(m == -1, float(params.w(1)), g)
    g = np.where(m == 0, float(params.w(1)), g)
    g = np.where(_natural_of_delta(m, params), 0.0, g)
    return np.where(same, g, params.w_jump)


def offset_costs(params: CostParams):
    """The definition tabulated for same-sequence frame offsets ``-(p-1) .. p-1``.

    These are the only pairs that can cost less than a jump (``g < w_p``, or = for the
    largest skips): the lattice finds them through a neighbour table and takes their cost
    from here.

    Returns
    -------
    deltas : ndarray of shape (2p-1,), int
        ``fn(u2) - fn(u1)`` from ``-(p-1)`` to ``p-1``.
    g : ndarray of shape (2p-1,)
        ``g`` for a same-sequence pair at that offset.
    f_charged : ndarray of shape (2p-1,)
        1.0 where ``f`` is charged at that offset, 0.0 where it is not (natural
        continuations with ``continuation="free"``).
    """
    deltas = np.arange(-(params.p - 1), params.p)
    free = _natural_of_delta(deltas, params) & (params.continuation == "free")
    return deltas, _g_of_delta(deltas, True, params), np.where(free, 0.0, 1.0)


def f_cost(q1, q2) -> np.ndarray:
    """``f = ||q1 - q2||_2`` along the last axis (arrays broadcast), from the differences."""
    d = np.asarray(q1, dtype=float) - np.asarray(q2, dtype=float)
    return np.sqrt(np.einsum("...i,...i->...", d, d))


def pairwise_f(qa, qb, dtype=np.float64) -> np.ndarray:
    """All-pairs feature distances by the matrix product ``|a|^2 + |b|^2 - 2 a.b``.

    Parameters
    ----------
    qa : ndarray of shape (La, d)
    qb : ndarray of shape (Lb, d)

    Returns
    -------
    ndarray of shape (La, Lb)
        Clipped at 0 before the square root (round-off can make tiny distances negative).
    """
    qa = np.asarray(qa, dtype=dtype)
    qb = np.asarray(qb, dtype=dtype)
    d2 = qa @ qb.T
    d2 *= -2
    d2 += np.einsum("ij,ij->i", qa, qa)[:, None]
    d2 += np.einsum("ij,ij->i", qb, qb)[None, :]
    np.maximum(d2, 0, out=d2)
    return np.sqrt(d2, out=d2)


# ------------------------------------------------------------------------------------------
# Phone distance matrix
# ------------------------------------------------------------------------------------------
def phone_distance_matrix(features, phone, n_phones: int, inventory=None) -> np.ndarray:
    """``M(a, b)``: Euclidean distance between the mean feature vectors of phones a and b.

    Compute it on the candidate (training) samples only, never on held-out sequences.

    Parameters
    ----------
    features : ndarray of shape (n_samples, d)
        Scaled feature vectors.
    phone : ndarray of shape (n_samples,), int
        Phone label indices in ``0 .. n_phones-1``.
    n_phones : int
    inventory : sequence of str, optional
        Phone names, used to impute phones without samples (below).

    Returns
    -------
    ndarray of shape (n_phones, n_phones), float64
        Symmetric, zero on the diagonal.

    Notes
    -----
    A phone without samples takes as its mean the average of the means of the sampled
    phones of its viseme class (:data:`toolkit.data.phones.VISEMES`), so that it still has a
    meaningful nearest phone; when its class has no sampled phone (or no ``inventory`` is
    given), its row and column hold the largest distance of the matrix (0 on the diagonal).
    """
    features = np.asarray(features, dtype=float)
    phone = np.asarray(phone)
    if features.ndim != 2 or len(features) != len(phone):
        raise ValueError(f"features must be (n_samples, d) matching phone ({len(phone)}), "
                         f"got {features.shape}")
    import scipy.sparse as sp

    d = features.shape[1]
    counts = np.bincount(phone, minlength=n_phones)[:n_phones].astype(float)
    # the per-phone sums as one sparse product with the one-hot phone matrix: in sample
    # order, as a bincount per column would add them, in one pass over the features
    keep = phone < n_phones
    onehot = sp.csr_matrix((np.ones(int(keep.sum())), (phone[keep], np.flatnonzero(keep))),
                           shape=(n_phones, len(phone)))
    sums = np.asarray(onehot @ features) if d else np.zeros((n_phones, 0))
    have = counts > 0
    means = np.zeros((n_phones, d))
    means[have] = sums[have] / counts[have, None]
    known = have.copy()
    if inventory is not None and not have.all():
        from toolkit.data.phones import viseme_of

        vis = [viseme_of(p) for p in inventory][:n_phones]
        for a in np.flatnonzero(~have):
            mates = [b for b in np.flatnonzero(have) if vis[b] == vis[a] and vis[a] != "other"]
            if mates:
                means[a] = means[mates].mean(axis=0)
                known[a] = True
    diff = means[:, None, :] - means[None, :, :]
    M = np.sqrt((diff * diff).sum(-1))
    if not known.all():
        fill = M[np.ix_(known, known)].max() if known.any() else 1.0
        M[~known, :] = fill
        M[:, ~known] = fill
    np.fill_diagonal(M, 0.0)
    return M


def nearest_phone(M, phone: int, available, inventory=None) -> int:
    """The available phone nearest to ``phone`` by ``M`` (ties: same viseme class, then index).

    Parameters
    ----------
    M : ndarray of shape (n_phones, n_phones)
    phone : int
    available : ndarray of bool, shape (n_phones,)
        Phones that have candidates.
    """
    avail = np.flatnonzero(available)
    if avail.size == 0:
        raise ValueError("no phone has samples")
    if inventory is not None:
        from toolkit.data.phones import viseme_of

        v = viseme_of(inventory[phone])
        other = np.array([viseme_of(inventory[b]) != v for b in avail])
    else:
        other = np.zeros(len(avail), bool)
    order = np.lexsort((avail, other, M[phone, avail]))
    return int(avail[order[0]])


def warn_fallback(missing: str, used: str, why: str = "") -> None:
    """Warn that targets of phone ``missing`` use the candidates of ``used``."""
    warnings.warn(f"phone {missing!r} has no samples in the candidate database{why}; its "
                  f"targets use the candidates of {used!r}, the nearest phone by the distance "
                  "matrix M", UserWarning, stacklevel=3)
