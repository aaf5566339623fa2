"""Construction of the lattice: the candidates of every target frame and their target costs.

Candidates of a target are the samples with its phone label, outside the held-out
sequences; a phone with no such sample borrows the candidates of its nearest phone by the
phone distance matrix ``M`` (with a warning naming both). Target costs are computed once per
distinct candidate set, for all the steps that use it in one call
(:func:`toolkit.selection.costs.target_costs`), so consecutive targets with the same phone
share one candidate array. With ``max_candidates = K`` each target keeps its K candidates of
lowest target cost instead (ties to the lower sample index; :mod:`toolkit.selection.candidates`,
shared with the stream).
"""

from __future__ import annotations

import numpy as np

from toolkit.errors import DatabaseError
from toolkit.selection import costs as _costs
from toolkit.selection.costs import CostParams
from toolkit.selection.lattice import Lattice
from toolkit.selection.candidates import PhoneCandidates, database_tables


def lattice_from_database(db, features, targets, params=None, exclude_os=(), **kw) -> Lattice:
    """The lattice of ``targets`` over the samples of ``db`` (a :class:`Database`).

    Parameters
    ----------
    db : Database
    features : ndarray of shape (len(db), d), or a FeatureSpace
        Scaled feature vectors of every sample of ``db`` (a fitted
        :class:`~toolkit.features.FeatureSpace` stands for its ``features``).
    targets : Targets
        Sampled at ``db.fps``; remapped to ``db.inventory`` by label.
    params : CostParams or dict, optional
    exclude_os : iterable of int
        Sequences whose samples are never candidates.
    **kw
        Passed to :func:`build_lattice` (``M``, ``dtype``).
    """
    if abs(float(targets.fps) - float(db.fps)) > 1e-9:
        raise DatabaseError(f"targets were sampled at {targets.fps:g} fps but "
                            f"{db.path or 'the database'} is at {db.fps:g} fps; sample "
                            "them at the database's frame rate")
    features = getattr(features, "features", features)
    if len(features) != len(db):
        raise DatabaseError(f"{len(features)} feature vectors for the {len(db)} samples of "
                            f"{db.path or 'the database'}; fit the feature space on it")
    return build_lattice(features, db.os, db.fn, db.phone, targets.remap(db.inventory),
                         params, exclude_os=exclude_os, inventory=db.inventory, **kw)


def build_lattice(features, os, fn, phone, targets, params=None, *, exclude_os=(),
                  inventory=None, M=None, dtype=np.float32) -> Lattice:
    """Candidates and target costs for every target frame.

    Parameters
    ----------
    features : ndarray of shape (n_samples, d)
        Scaled feature vectors of every sample.
    os, fn, phone : ndarray of shape (n_samples,), int
        Sequence number, frame number and phone label index of every sample.
    targets : Targets
        Indices into ``inventory``.
    params : CostParams or dict, optional
        Default: the published parameters.
    exclude_os : iterable of int
        Held-out sequences: never candidates, and not used for M.
    inventory : tuple of str, optional
        Phone names (default ``targets.inventory``); used for silence and messages.
    M : ndarray of shape (n_phones, n_phones), optional
        Phone distance matrix; default :func:`toolkit.selection.costs.phone_distance_matrix`
        over the candidate samples.
    dtype : numpy dtype
        Precision of the all-pairs concatenation costs (float32: half the memory traffic).

    Returns
    -------
    Lattice

    Notes
    -----
    Candidates of a target are the non-held-out samples with its phone label. A phone with
    no such sample uses the candidates of the nearest phone by ``M`` (with a warning naming
    both). With ``params.max_candidates = K`` each target keeps the K candidates with the
    lowest target cost. Candidate arrays are sorted by sample index.
    """
    if params is None:
        params = CostParams()
    elif isinstance(params, dict):
        params = CostParams.from_dict(params)
    features = np.asarray(features)
    os = np.asarray(os, dtype=np.int64)
    fn = np.asarray(fn, dtype=np.int64)
    phone = np.asarray(phone, dtype=np.int64)
    N = len(os)
    if features.ndim != 2 or len(features) != N or len(fn) != N or len(phone) != N:
        raise ValueError(f"features must be (n_samples, d) and os, fn, phone (n_samples,); got "
                         f"features {features.shape}, os {os.shape}, fn {fn.shape}, "
                         f"phone {phone.shape}")
    if not np.isfinite(features).all():
        raise ValueError("features contain NaN or infinite values")
    inventory = tuple(inventory) if inventory is not None else tuple(targets.inventory)
    if tuple(targets.inventory) != inventory:
        targets = targets.remap(inventory)
    n_phones = len(inventory)
    if N and (phone.min() < 0 or phone.max() >= n_phones):
        raise ValueError(f"phone indices must lie in 0..{n_phones - 1}")
    exclude = np.asarray(sorted({int(o) for o in (exclude_os or ())}), dtype=np.int64)
    avail = ~np.isin(os, exclude) if exclude.size else np.ones(N, bool)
    if not avail.any():
        raise DatabaseError(f"no candidate samples: the database has {N} samples and all of "
                            f"them belong to held-out sequences {exclude.tolist()}")
    if M is None:
        M = _costs.phone_distance_matrix(features[avail], phone[avail], n_phones, inventory)
    else:
        M = np.asarray(M, dtype=float)
        if M.shape != (n_phones, n_phones):
            raise ValueError(f"M must have shape ({n_phones}, {n_phones}), got {M.shape}")

    sctx, order, start = database_tables(os, fn, phone, params.n,
                                         _costs.silence_index(inventory), n_phones)
    pool = PhoneCandidates(sctx, order, start, avail)
    by_phone = [pool.by_phone(b) for b in range(n_phones)]
    held = f" (held out: sequences {exclude.tolist()})" if exclude.size else ""
    source_phone = _source_phones(targets.phone, by_phone, M, inventory, held)
    set_of_step, sets, tcs = _candidate_sets(source_phone, pool, M, targets.context(params.n),
                                             params.context_weights(), params.max_candidates)
    return Lattice(features=features, os=os, fn=fn, phone=phone, targets=targets,
                   params=params, inventory=inventory, M=M, source_phone=source_phone,
                   set_of_step=set_of_step, sets=sets, tcs=tcs, dtype=dtype)


def _source_phones(target_phone, by_phone, M, inventory, held: str) -> np.ndarray:
    """The phone whose samples are the candidates of each step: the target's own, or the
    nearest phone by ``M`` that has samples (warning once per missing phone)."""
    has = np.array([len(c) > 0 for c in by_phone])
    src = np.arange(len(by_phone))
    for a in np.unique(target_phone):
        if not has[a]:
            src[a] = _costs.nearest_phone(M, int(a), has, inventory)
            _costs.warn_fallback(inventory[a], inventory[src[a]], held)
    return src[target_phone]


def _candidate_sets(source_phone, pool, M, tctx, v, K):
    """Candidate arrays and target costs of every step (:meth:`PhoneCandidates.choose`).

    Returns ``set_of_step`` (T,), the list of candidate arrays (one per source phone, or one
    per step with ``K``) and the list of per-step raw target-cost vectors.
    """
    T = len(source_phone)
    sets: list = []
    set_of_step = np.empty(T, dtype=np.int64)
    tcs: list = [None] * T
    for b in np.unique(source_phone):
        steps = np.flatnonzero(source_phone == b)
        full, chosen, TC = pool.choose(int(b), M, tctx[steps], v, K)
        if full:
            set_of_step[steps] = len(sets)
            sets.append(chosen[0])
        for r, i in enumerate(steps):
            if not full:
                set_of_step[i] = len(sets)
                sets.append(chosen[r])
            tcs[i] = TC[r]
    return set_of_step, sets, tcs
