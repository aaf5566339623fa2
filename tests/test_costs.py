"""Cost parameters, M, the target cost and g/f against SYSTEM.md section 3."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from toolkit.errors import ConfigError
from toolkit.selection import costs
from toolkit.selection.costs import CostParams


# --- parameters --------------------------------------------------------------------------
def test_defaults_are_the_published_parameters():
    p = CostParams()
    assert (p.alpha_t, p.alpha_c, p.beta1, p.beta2, p.p, p.n) == (1.0, 1.0, 1.0, 1.0, 5, 10)
    assert p.w_form == "bounded" and p.backward_natural is False and p.max_candidates is None
    assert p.continuation == "free"


def test_unknown_key_names_it_and_lists_the_valid_keys():
    with pytest.raises(ConfigError) as e:
        CostParams.from_dict({"alpha_t": 2.0, "alpah_c": 1.0})
    msg = str(e.value)
    assert "'alpah_c'" in msg and "alpha_c" in msg and "max_candidates" in msg
    with pytest.raises(ConfigError, match="'gamma'"):
        CostParams().replace(gamma=1)


@pytest.mark.parametrize("key,value,expect", [
    ("alpha_t", -1.0, ">= 0"), ("alpha_c", float("nan"), ">= 0"), ("beta1", "1", "number"),
    ("beta2", 0.0, "> 0"), ("p", 1, ">= 2"), ("p", 2.5, "integer"), ("n", -1, ">= 0"),
    ("w_form", "linear", "bounded"), ("backward_natural", "yes", "true or false"),
    ("max_candidates", -3, ">= 1"), ("max_candidates", 2.5, "integer"), ("alpha_t", True, "number"),
    ("continuation", "Free", "'free', 'literal'"), ("continuation", True, "'free', 'literal'"),
])
def test_out_of_range_value_names_key_value_and_range(key, value, expect):
    with pytest.raises(ConfigError) as e:
        CostParams.from_dict({key: value})
    msg = str(e.value)
    assert key in msg and repr(value) in msg and expect in msg


def test_exponential_overflow_is_refused():
    with pytest.raises(ConfigError, match="overflow"):
        CostParams(w_form="exponential", beta2=200.0, p=5)


def test_dict_round_trip_and_zero_cap_means_all():
    p = CostParams(alpha_c=2.5, p=3, w_form="exponential", backward_natural=True,
                   continuation="literal", max_candidates=40)
    assert CostParams.from_dict(p.to_dict()) == p
    assert CostParams.from_dict({"max_candidates": 0}).max_candidates is None
    q = p.replace(p=4, n=2)
    assert (q.p, q.n, q.alpha_c) == (4, 2, 2.5)
    assert isinstance(CostParams(p=3.0).p, int)


def test_w_forms_match_system_md():
    b = CostParams().w(np.arange(1, 6))
    np.testing.assert_allclose(b, 1 - np.exp(-np.arange(1, 6)))
    assert b[0] == pytest.approx(0.632, abs=1e-3) and b[-1] == pytest.approx(0.993, abs=1e-3)
    e = CostParams(w_form="exponential").w(np.arange(1, 6))
    assert e[0] == pytest.approx(2.718, abs=1e-3) and e[-1] == pytest.approx(148.41, abs=1e-2)


# --- g -----------------------------------------------------------------------------------
def test_g_cases():
    p = CostParams(p=5)
    w = p.w
    os1 = np.zeros(8, int)
    fn1 = np.full(8, 10)
    os2 = np.array([0, 0, 0, 0, 0, 0, 0, 1])
    fn2 = np.array([11, 9, 10, 13, 7, 15, 5, 11])
    g = costs.g_cost(os1, fn1, os2, fn2, p)
    want = [0.0, w(1), w(1), w(3), w(3), w(5), w(5), w(5)]
    np.testing.assert_allclose(g, want)
    gb = costs.g_cost(os1, fn1, os2, fn2, p.replace(backward_natural=True))
    assert gb[1] == 0.0 and gb[2] == pytest.approx(w(1))


@pytest.mark.parametrize("continuation", ["free", "literal"])
@pytest.mark.parametrize("back", [False, True])
def test_offset_table_agrees_with_the_definition(continuation, back):
    p = CostParams(p=4, w_form="exponential", beta2=0.5, backward_natural=back,
                   continuation=continuation)
    d, g, charged = costs.offset_costs(p)
    assert d.tolist() == [-3, -2, -1, 0, 1, 2, 3]
    np.testing.assert_allclose(g, costs.g_cost(0, 100, 0, 100 + d, p))
    # f is charged (weight 1) exactly where concat_cost charges it
    q1 = np.zeros((len(d), 2))
    q2 = np.tile([3.0, 4.0], (len(d), 1))
    g2, f = costs.concat_cost(0, 100, q1, 0, 100 + d, q2, p)
    np.testing.assert_allclose(g2, g)
    np.testing.assert_allclose(f, 5.0 * charged)


def test_a_natural_continuation_is_free_by_default_and_charged_f_when_literal():
    q1, q2 = np.array([0.0, 0.0]), np.array([0.6, 0.8])  # one natural frame step apart
    free, literal = CostParams(), CostParams(continuation="literal")
    # the next recorded frame: CC = 0 by default; the source's formula charges f = 1
    assert costs.concat_cost(0, 7, q1, 0, 8, q2, free) == (0.0, 0.0)
    assert costs.concat_cost(0, 7, q1, 0, 8, q2, literal) == (0.0, pytest.approx(1.0))
    # ... which makes the literal formula prefer repeating the frame (g = w_1, f = 0)
    g_rep, f_rep = costs.concat_cost(0, 7, q1, 0, 7, q1, literal)
    assert g_rep + f_rep == pytest.approx(free.w(1)) and g_rep + f_rep < 1.0
    # f stays charged on everything that is not a natural continuation, in both settings
    for p in (free, literal):
        for os2, fn2 in ((0, 9), (0, 6), (1, 8), (0, 7)):
            g, f = costs.concat_cost(0, 7, q1, os2, fn2, q2, p)
            assert g > 0 and f == pytest.approx(1.0)
    # a backward step is natural (free) only with backward_natural
    back = CostParams(backward_natural=True)
    assert costs.concat_cost(0, 7, q1, 0, 6, q2, back) == (0.0, 0.0)
    assert costs.natural_continuation([0, 0, 0, 1], 7, [0, 0, 0, 0], [8, 6, 7, 8], free).tolist() \
        == [True, False, False, False]
    assert costs.natural_continuation(0, 7, 0, 6, back)


def test_concat_cost_broadcasts_like_its_parts():
    rng = np.random.default_rng(2)
    os1, fn1 = rng.integers(0, 2, size=(5, 1)), rng.integers(0, 6, size=(5, 1))
    os2, fn2 = rng.integers(0, 2, size=(1, 4)), rng.integers(0, 6, size=(1, 4))
    X1, X2 = rng.normal(size=(5, 1, 3)), rng.normal(size=(1, 4, 3))
    p = CostParams(p=3, continuation="free")
    g, f = costs.concat_cost(os1, fn1, X1, os2, fn2, X2, p)
    assert g.shape == f.shape == (5, 4)
    nat = costs.natural_continuation(os1, fn1, os2, fn2, p)
    np.testing.assert_allclose(g, costs.g_cost(os1, fn1, os2, fn2, p))
    np.testing.assert_allclose(f, np.where(nat, 0.0, costs.f_cost(X1, X2)))
    assert (g[nat] == 0).all() and (g[~nat] > 0).all()


@settings(max_examples=60, deadline=None)
@given(st.integers(-12, 12), st.booleans(), st.integers(2, 7),
       st.sampled_from(["bounded", "exponential"]), st.booleans(), st.floats(0.1, 3.0),
       st.sampled_from(["free", "literal"]))
def test_no_pair_costs_more_than_a_jump_priced_w_p_plus_f(m, same, p, form, back, beta2, cont):
    # the lattice prices every pair at w_p + f first and lowers neighbours to their exact
    # cost, and its pruning bound uses the same fact: needs 0 <= g <= w_p and
    # 0 <= charged f <= f
    prm = CostParams(p=p, w_form=form, backward_natural=back, beta2=beta2, continuation=cont)
    q1, q2 = np.array([1.0, 2.0]), np.array([-0.5, 0.25])
    g, f = (float(x) for x in costs.concat_cost(0, 50, q1, 0 if same else 1, 50 + m, q2, prm))
    assert 0.0 <= g <= prm.w_jump + 1e-12
    assert 0.0 <= f <= float(costs.f_cost(q1, q2))
    if not same or abs(m) >= p:
        assert g == pytest.approx(prm.w_jump)


def test_f_and_pairwise_f_agree():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(7, 5)), rng.normal(size=(4, 5))
    ref = costs.f_cost(a[:, None], b[None])
    np.testing.assert_allclose(costs.pairwise_f(a, b), ref, atol=1e-12)
    assert costs.pairwise_f(a, a).diagonal().max() < 1e-6
    assert costs.f_cost([0, 0], [3, 4]) == 5.0


# --- target cost -------------------------------------------------------------------------
def test_context_weights():
    v = costs.context_weights(3, 0.7)
    assert v.shape == (7,) and v.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(v, v[::-1])
    assert v[3] / v[4] == pytest.approx(math.exp(0.7))
    np.testing.assert_allclose(costs.context_weights(2, 0.0), np.full(5, 0.2))


def test_sample_context_uses_own_recording_and_silence_outside():
    os_ = np.array([1, 0, 0, 0, 1])
    fn = np.array([0, 2, 0, 1, 1])  # unsorted on purpose
    ph = np.array([7, 3, 1, 2, 8])
    ctx = costs.sample_context(os_, fn, ph, 2, silence=9)
    # sample 3 is frame 1 of sequence 0: neighbours frames 0 (ph 1) and 2 (ph 3)
    assert ctx[3].tolist() == [9, 1, 2, 3, 9]
    assert ctx[0].tolist() == [9, 9, 7, 8, 9]
    assert ctx[4].tolist() == [9, 7, 8, 9, 9]


def test_target_context_pads_with_silence():
    ctx = costs.target_context([4, 5, 6], 2, silence=0)
    assert ctx.tolist() == [[0, 0, 4, 5, 6], [0, 4, 5, 6, 0], [4, 5, 6, 0, 0]]


def test_target_costs_match_the_formula_term_by_term():
    rng = np.random.default_rng(1)
    K, n = 5, 2
    M = rng.random((K, K))
    M = M + M.T
    np.fill_diagonal(M, 0)
    tctx = rng.integers(K, size=(3, 2 * n + 1))
    cctx = rng.integers(K, size=(4, 2 * n + 1))
    v = costs.context_weights(n, 1.0)
    TC = costs.target_costs(M, tctx, cctx, v)
    for g in range(3):
        for c in range(4):
            want = sum(v[t] * M[tctx[g, t], cctx[c, t]] for t in range(2 * n + 1))
            assert TC[g, c] == pytest.approx(want)
    # a candidate whose context equals the target's costs nothing
    assert costs.target_costs(M, tctx[:1], tctx[:1], v)[0, 0] == 0.0


# --- M -----------------------------------------------------------------------------------
def test_phone_distance_matrix_is_distance_of_means():
    X = np.array([[0.0, 0], [2, 0], [0, 3], [0, 5], [10, 10]])
    ph = np.array([0, 0, 1, 1, 2])
    M = costs.phone_distance_matrix(X, ph, 3)
    assert M[0, 1] == pytest.approx(math.hypot(1, 4))
    assert M[0, 2] == pytest.approx(math.hypot(9, 10))
    np.testing.assert_allclose(M, M.T)
    assert (np.diag(M) == 0).all()


def test_phone_without_samples_borrows_its_viseme_class_or_gets_the_max():
    inv = ("P", "B", "AA", "SIL")  # P, B bilabial; AA open; SIL silence
    X = np.array([[0.0, 0], [1, 0], [5, 5], [9, 0]])
    ph = np.array([0, 0, 2, 3])  # no B samples
    M = costs.phone_distance_matrix(X, ph, 4, inventory=inv)
    assert M[1, 0] == pytest.approx(0.0)  # B takes P's mean (same viseme class)
    assert M[1, 2] == pytest.approx(M[0, 2])
    M2 = costs.phone_distance_matrix(X[:2], ph[:2], 4, inventory=inv)  # AA, SIL: no class mate
    assert M2[2, 0] == M2[2, 1] == M2[3, 0] == M2.max() and M2[2, 2] == 0.0
    assert costs.nearest_phone(M, 1, np.array([True, False, True, True]), inv) == 0


def test_phone_distance_matrix_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="n_samples"):
        costs.phone_distance_matrix(np.zeros((3, 2)), np.zeros(4, int), 2)
