"""Exact neighbours and barycentric weights of LLE, in the box-filtered pixels.

The images enter as uint16 block sums (:func:`toolkit.features.preprocessing.box_sums`;
times ``scale`` they are pixel values in [0, 1]). A PCA proposes candidates: the
``n_candidates`` nearest training rows in its coordinates. Their exact pixel distances are
computed block by block: :func:`query_blocks` groups queries that share candidates (a METIS
partition of the candidate graph), so that each block is one matrix product against the
union of its candidates. The search is exact because an orthonormal projection never
lengthens a distance: a query whose ``k``-th exact distance is below the PCA distance of
its farthest candidate provably has its ``k`` nearest rows among the candidates, and the
few others are searched by brute force (:func:`exact_neighbours`).

The barycentric weights then come from each query's local Gram matrix in the same pixels
(:func:`local_grams`: the neighbours' differences from the query, exact on the integer
block sums, in one batched float32 product per chunk of queries; :func:`weights_from_gram`
with scikit-learn's regularisation ``reg``). The distance products are taken relative to
each block's mean, which keeps the small distances of near neighbours accurate.

A neighbour graph that falls apart (separate sessions or lighting) is found by
:func:`graph_components` and joined, as scikit-learn's Isomap joins its graph, by
:func:`component_bridges` and :func:`bridged_neighbours`.
"""

from __future__ import annotations

import numpy as np

def barycenter_weights(x, neighbours, reg: float) -> np.ndarray:
    """Weights that best reconstruct every row of ``x`` from its neighbours, summing to 1.

    Parameters
    ----------
    x : ndarray of shape (n, d)
        The points to reconstruct.
    neighbours : ndarray of shape (n, k, d)
        Their neighbours.
    reg : float
        Tikhonov regularisation, relative to the trace of each local Gram matrix (as
        scikit-learn's ``reg``); needed whenever ``k > d`` or neighbours coincide.

    Returns
    -------
    ndarray of shape (n, k)
    """
    diff = neighbours - x[:, None, :]
    return weights_from_gram(np.einsum("nkd,njd->nkj", diff, diff), reg)


def weights_from_gram(gram, reg: float) -> np.ndarray:
    """Barycentric weights from local Gram matrices ``gram[i] = D_i D_i^T``.

    ``D_i`` holds the differences of sample ``i``'s neighbours from it; the weights
    minimise ``|w D_i|^2`` subject to ``sum(w) = 1`` (scikit-learn's regularisation).

    Parameters
    ----------
    gram : ndarray of shape (n, k, k)
    reg : float

    Returns
    -------
    ndarray of shape (n, k)
    """
    gram = np.array(gram, dtype=np.float64)
    trace = np.trace(gram, axis1=1, axis2=2)
    ridge = reg * np.where(trace > 0, trace, 1.0)
    k = gram.shape[1]
    gram[:, np.arange(k), np.arange(k)] += ridge[:, None]
    w = np.linalg.solve(gram, np.ones((len(gram), k, 1)))[..., 0]
    return w / w.sum(axis=1, keepdims=True)


def _rows_f32(sums, index, scale, centre):
    """Rows ``index`` of the uint16 block sums, as float32 pixel values minus ``centre``."""
    rows = sums[index].astype(np.float32)
    rows *= np.float32(scale)
    rows -= centre
    return rows


def _squared_distances(q_sums, rows, t_sums, cols, scale):
    """Squared pixel distances (float64) between query ``rows`` and training ``cols``.

    Both sides are taken relative to the queries' mean, which keeps the float32 product
    accurate (distances of near neighbours are small against the pixel values).
    """
    centre = (q_sums[rows].mean(axis=0) * scale).astype(np.float32)
    a = _rows_f32(q_sums, rows, scale, centre)
    u = _rows_f32(t_sums, cols, scale, centre)
    return (np.einsum("ij,ij->i", a, a)[:, None].astype(np.float64)
            + np.einsum("ij,ij->i", u, u)[None, :] - 2.0 * (a @ u.T))


def query_blocks(neighbour_lists, size: int = 128, *, graph: bool = True):
    """Groups of about ``size`` queries that share many candidate neighbours.

    With ``graph`` (the queries are the training samples themselves), a METIS partition of
    their candidate graph; otherwise (or without pymetis) the queries sorted by their
    nearest candidate and cut into runs. A block's distances and inner products are then
    one matrix product against the union of its candidates, instead of one small product
    per query.
    """
    n = len(neighbour_lists)
    parts = max(1, n // size)
    if graph and parts > 1:
        try:
            import pymetis
        except ImportError:
            pymetis = None
        if pymetis is not None:
            from scipy import sparse

            c = neighbour_lists.shape[1]
            g = sparse.csr_matrix((np.ones(neighbour_lists.size, bool), neighbour_lists.ravel(),
                                   np.arange(0, neighbour_lists.size + 1, c)), shape=(n, n))
            g = (g + g.T).tocsr()
            g.setdiag(False)
            g.eliminate_zeros()
            g.sort_indices()
            _, member = pymetis.part_graph(parts, adjacency=pymetis.CSRAdjacency(
                g.indptr.astype(np.int64), g.indices.astype(np.int64)))
            member = np.asarray(member)
            order = np.argsort(member, kind="stable")
            cuts = np.searchsorted(member[order], np.arange(1, parts))
            return [b for b in np.split(order, cuts) if len(b)]
    order = np.argsort(neighbour_lists[:, 0], kind="stable")
    return [order[s:s + size] for s in range(0, n, size)]


def exact_neighbours(q_sums, q_z, t_sums, t_index, k: int, n_candidates: int, scale: float,
                     *, self_index=None, blocks=None, candidates=None):
    """The exact ``k`` nearest training rows of every query, in the box-filtered pixels.

    Candidates come from the PCA coordinates (``t_index``, a fitted scikit-learn
    ``NearestNeighbors`` on the training rows' coordinates ``z``); their exact distances
    are computed block by block. Because ``z`` is an orthonormal projection, PCA distances
    never exceed pixel distances: a query whose ``k``-th exact distance is below the
    PCA distance of its farthest candidate provably has its ``k`` nearest rows among the
    candidates. The others (0.04 % at 20000 images) are searched by brute force.

    Parameters
    ----------
    q_sums, t_sums : ndarray of shape (n_q, p), (n_t, p), uint16
        Block sums of the queries and the training images; times ``scale`` they are
        pixel values.
    q_z : ndarray of shape (n_q, d)
        PCA coordinates of the queries.
    t_index : sklearn.neighbors.NearestNeighbors
    k, n_candidates : int
    self_index : ndarray of shape (n_q,), optional
        The training row of each query, excluded from its neighbours (fit).
    blocks : list of index arrays, optional
        From :func:`query_blocks`; computed when not given.
    candidates : tuple of ndarray, optional
        ``t_index.kneighbors(q_z, n_neighbors=n_candidates)`` when the caller has it.

    Returns
    -------
    neighbours : ndarray of shape (n_q, k), int, nearest first
    certified : float
        Fraction of queries settled without the brute-force search.
    """
    n_t = len(t_sums)
    c = min(n_t, max(int(n_candidates), k + 1))
    dz, cand = (t_index.kneighbors(q_z, n_neighbors=c) if candidates is None
                else candidates)
    c = cand.shape[1]
    if blocks is None:
        blocks = query_blocks(cand, graph=self_index is not None)
    d2 = np.empty(cand.shape, np.float64)
    for b in blocks:
        union = np.unique(cand[b])
        full = _squared_distances(q_sums, b, t_sums, union, scale)
        d2[b] = np.take_along_axis(full, np.searchsorted(union, cand[b]), axis=1)
    if self_index is not None:
        d2[cand == np.asarray(self_index)[:, None]] = np.inf
    order = np.argsort(d2, axis=1, kind="stable")[:, :k]
    neighbours = np.take_along_axis(cand, order, axis=1)
    kth = np.sqrt(np.maximum(np.take_along_axis(d2, order[:, -1:], axis=1)[:, 0], 0.0))
    # a relative margin for the rounding of the float32 distances
    settled = (kth <= dz[:, -1] * (1 - 1e-5)) | (c == n_t)
    for s in range(0, int((~settled).sum()), 256):
        rows = np.flatnonzero(~settled)[s:s + 256]
        neighbours[rows] = _brute_force(q_sums, rows, t_sums, k, scale,
                                        None if self_index is None else self_index[rows])
    return neighbours, float(settled.mean())


def _brute_force(q_sums, rows, t_sums, k, scale, exclude):
    """The ``k`` nearest training rows of the queries ``rows`` against all training rows."""
    best_i = np.zeros((len(rows), 0), np.int64)
    best_d = np.zeros((len(rows), 0), np.float64)
    step = 4096
    for t in range(0, len(t_sums), step):
        idx = np.arange(t, min(t + step, len(t_sums)))
        d = _squared_distances(q_sums, rows, t_sums, idx, scale)
        if exclude is not None:
            d[np.asarray(exclude)[:, None] == idx[None, :]] = np.inf
        all_i = np.concatenate([best_i, np.broadcast_to(idx, d.shape)], axis=1)
        all_d = np.concatenate([best_d, d], axis=1)
        o = np.argsort(all_d, axis=1, kind="stable")[:, :k]
        best_i = np.take_along_axis(all_i, o, axis=1)
        best_d = np.take_along_axis(all_d, o, axis=1)
    return best_i


def local_grams(q_sums, t_sums, neighbours, scale: float, blocks=None, *, chunk: int = 256):
    """Gram matrices of every query's neighbour differences, in the box-filtered pixels.

    ``G_i = D_i D_i^T`` with ``D_i`` the differences of query ``i``'s neighbours from it,
    taken exactly on the integer block sums and multiplied in float32, ``chunk`` queries
    at a time (one batched product each: ``k^2`` inner products per query, where a product
    over the union of a block's neighbours would take the square of that union).

    Parameters
    ----------
    q_sums, t_sums : ndarray of shape (n_q, p), (n_t, p), uint16
    neighbours : ndarray of shape (n_q, k), int
    scale : float
        Times the sums: pixel values.
    blocks : ignored
        Kept for callers that pass :func:`query_blocks`; the products no longer need them.

    Returns
    -------
    ndarray of shape (n_q, k, k), float64
    """
    del blocks
    n_q, k = neighbours.shape
    gram = np.empty((n_q, k, k), np.float64)
    # one gathered block and one float32 block, reused for every chunk
    rows = np.empty((min(chunk, n_q), k, t_sums.shape[1]), t_sums.dtype)
    diff = np.empty(rows.shape, np.float32)
    for s in range(0, n_q, chunk):
        nb = np.asarray(neighbours[s:s + chunk], dtype=np.intp)
        m = len(nb)
        u = np.take(t_sums, nb, axis=0, out=rows[:m])
        # the differences of the integer sums, computed in float32: exact, since the sums
        # and their differences (|d| < 2^17) are integers float32 holds exactly
        d = np.subtract(u, q_sums[s:s + chunk, None, :], dtype=np.float32, out=diff[:m])
        gram[s:s + chunk] = np.matmul(d, d.transpose(0, 2, 1))
    gram *= float(scale) ** 2
    return gram


def graph_components(neighbours):
    """Connected components of the symmetrised neighbour graph (``i ~ j`` when either is
    among the other's neighbours; entries ``< 0`` are absent).

    Returns
    -------
    n_components : int
    labels : ndarray of shape (n,), int
    """
    from scipy import sparse
    from scipy.sparse.csgraph import connected_components

    n = len(neighbours)
    rows = np.repeat(np.arange(n), neighbours.shape[1])
    cols = neighbours.ravel()
    keep = cols >= 0
    g = sparse.csr_matrix((np.ones(int(keep.sum()), bool), (rows[keep], cols[keep])),
                          shape=(n, n))
    count, labels = connected_components(g, directed=False)
    return int(count), labels


def component_bridges(labels, z, sums, scale: float, n_proposals: int = 64):
    """One edge between the closest samples of every pair of graph components.

    As scikit-learn's Isomap joins a disconnected neighbour graph
    (``sklearn.manifold._utils._fix_connected_components``), every pair of components is
    joined by its closest pair of samples. The pair is found among proposals: each sample
    of the smaller part's nearest sample of the other part in the PCA coordinates ``z``;
    the ``n_proposals`` closest of those are measured exactly in the box-filtered pixels
    and the shortest is taken. (Not certified exact: a PCA-nearest pair can miss the
    pixel-nearest one; any bridge connects the graph.)

    Parameters
    ----------
    labels : ndarray of shape (n,), int
        Component of every sample (:func:`graph_components`).
    z : ndarray of shape (n, d)
        PCA coordinates (or the pixels themselves).
    sums : ndarray of shape (n, p), uint16
        Block sums; times ``scale`` they are pixel values.

    Returns
    -------
    ndarray of shape (n_pairs, 2), int
        ``(i, j)`` per pair of components, ``i`` in the lower-numbered one.
    """
    from sklearn.neighbors import NearestNeighbors

    parts = [np.flatnonzero(labels == c) for c in range(int(labels.max()) + 1)]
    index = {}
    out = []
    for p in range(len(parts)):
        for q in range(p + 1, len(parts)):
            small, large = (p, q) if len(parts[p]) <= len(parts[q]) else (q, p)
            if large not in index:
                index[large] = NearestNeighbors(n_neighbors=1).fit(z[parts[large]])
            dz, near = index[large].kneighbors(z[parts[small]], n_neighbors=1)
            best = np.argsort(dz[:, 0], kind="stable")[:n_proposals]
            a, b = parts[small][best], parts[large][near[best, 0]]
            pix_a = sums[a].astype(np.float64) * scale
            pix_b = sums[b].astype(np.float64) * scale
            d = np.einsum("ij,ij->i", pix_a - pix_b, pix_a - pix_b)
            t = int(np.argmin(d))
            pair = (int(a[t]), int(b[t])) if small == p else (int(b[t]), int(a[t]))
            out.append(pair)
    return np.array(out, np.int64).reshape(-1, 2)


def bridged_neighbours(neighbours, bridges):
    """Neighbour lists with every bridge ``(i, j)`` added to both ``i``'s and ``j``'s list.

    Returns
    -------
    ndarray of shape (n, k + m), int
        The lists, padded with -1 where a sample got fewer than the most extra neighbours
        ``m``; the first ``k`` columns are ``neighbours`` unchanged.
    """
    n, k = neighbours.shape
    extra = [[] for _ in range(n)]
    for i, j in np.asarray(bridges).reshape(-1, 2):
        for a, b in ((i, j), (j, i)):
            if b not in extra[a] and b not in neighbours[a]:
                extra[a].append(int(b))
    m = max((len(e) for e in extra), default=0)
    out = np.full((n, k + m), -1, np.int64)
    out[:, :k] = neighbours
    for a, e in enumerate(extra):
        out[a, k:k + len(e)] = e
    return out
