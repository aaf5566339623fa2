"""Coarticulated articulatory trajectories: a timed phone sequence -> parameters per frame.

The model is Cohen and Massaro's (1993) dominance-function coarticulation. Each phone is a
*gesture* with a target value and a dominance strength ``alpha`` for every articulatory
parameter; the dominance of a gesture falls off exponentially with the time from its
interval, faster after it (carry-over, ``theta_c``) or before it (anticipation, ``theta_a``).
The parameter value at time ``t`` is the dominance-weighted mean of all targets:

    x_p(t) = sum_g D_gp(t) T_gp / sum_g D_gp(t),   D_gp(t) = alpha_gp exp(-theta_gp tau_g(t))

with ``tau_g(t)`` the distance (s) from ``t`` to the central part of gesture ``g``'s interval
(0 inside it, so long segments hold their target). Strong, narrow gestures make the critical
articulators reach their targets: bilabials (P B M) close the lips, labiodentals (F V) tuck
the lower lip under the upper teeth, dentals (TH DH) show the tongue tip; weak lip
dominances of the lingual consonants let them take the lip shape of their vowels (the
rounding of ``UW`` anticipated across the consonants before it). Diphthongs are two gestures.
Unstressed vowels are reduced towards the schwa ``AH``, and every token's targets vary a
little, as a real speaker's do.

All parameters lie in [0, 1]; their names are :data:`ARTICULATION_NAMES`.
"""

from __future__ import annotations

import numpy as np

#: The articulatory parameters, in column order.
ARTICULATION_NAMES = ("jaw_open", "lip_spread", "protrusion", "lip_closure",
                      "lower_lip_tuck", "tongue_tip")
JAW, SPREAD, PROTRUSION, CLOSURE, TUCK, TONGUE = range(6)
N_PARAMS = len(ARTICULATION_NAMES)

#: Rest posture: the mouth of silence (lips together, jaw nearly closed).
NEUTRAL = np.array([0.05, 0.35, 0.15, 0.55, 0.0, 0.0])

_VOWEL_ALPHA = (4.0, 3.0, 3.0, 3.0, 3.0, 2.0)
_THETA = (20.0, 16.0)                        # anticipation, carry-over (1/s)
_THETA_LIPS = (12.0, 14.0)                   # spread and protrusion spread further
_THETA_CRITICAL = (60.0, 70.0)               # closure, tuck, tongue of their own phones

# (jaw, spread, protrusion) of the monophthongs, then the two parts of each diphthong.
_VOWELS = {
    "AA": (1.0, 0.45, 0.08), "AE": (0.85, 0.7, 0.0), "AH": (0.6, 0.45, 0.1),
    "AO": (0.72, 0.2, 0.55), "EH": (0.5, 0.65, 0.05), "ER": (0.3, 0.3, 0.5),
    "IH": (0.32, 0.72, 0.0), "IY": (0.22, 1.0, 0.0), "UH": (0.32, 0.15, 0.65),
    "UW": (0.18, 0.0, 1.0),
}
_DIPHTHONGS = {
    "AW": ((0.85, 0.45, 0.1), (0.3, 0.15, 0.75)),
    "AY": ((0.85, 0.5, 0.05), (0.3, 0.85, 0.0)),
    "EY": ((0.5, 0.65, 0.05), (0.25, 0.9, 0.0)),
    "OW": ((0.6, 0.2, 0.6), (0.25, 0.05, 0.95)),
    "OY": ((0.65, 0.2, 0.6), (0.3, 0.8, 0.0)),
}
# target (jaw, spread, protrusion, closure, tuck, tongue), alpha per parameter,
# and which parameters are critical (sharp dominance).
_CONSONANTS = {
    ("P", "B", "M"): ((0.1, 0.35, 0.2, 1.0, 0.0, 0.0), (3, 0.3, 0.3, 40, 5, 1), (CLOSURE,)),
    ("F", "V"): ((0.12, 0.4, 0.1, 0.0, 1.0, 0.0), (3, 0.3, 0.3, 5, 40, 1), (TUCK,)),
    ("TH", "DH"): ((0.26, 0.45, 0.05, 0.0, 0.0, 1.0), (2, 0.4, 0.3, 3, 3, 20), (TONGUE,)),
    ("T", "D", "N"): ((0.2, 0.5, 0.1, 0.0, 0.0, 0.6), (0.8, 0.3, 0.2, 2, 2, 3), ()),
    ("L",): ((0.22, 0.5, 0.1, 0.0, 0.0, 0.8), (0.8, 0.3, 0.2, 2, 2, 3), ()),
    ("S", "Z"): ((0.1, 0.55, 0.05, 0.0, 0.0, 0.25), (3, 0.6, 0.3, 2, 2, 2), ()),
    ("SH", "ZH", "CH", "JH"): ((0.14, 0.15, 0.7, 0.0, 0.0, 0.3), (2.5, 1.5, 3, 2, 2, 1.5), ()),
    ("R",): ((0.22, 0.2, 0.55, 0.0, 0.0, 0.3), (0.8, 1, 2, 2, 2, 1), ()),
    ("K", "G", "NG"): ((0.25, 0.45, 0.1, 0.0, 0.0, 0.1), (0.6, 0.3, 0.2, 2, 2, 1), ()),
    ("HH",): ((0.35, 0.45, 0.1, 0.0, 0.0, 0.1), (0.2, 0.2, 0.2, 1, 1, 0.5), ()),
    ("Y",): ((0.2, 0.85, 0.0, 0.0, 0.0, 0.2), (1, 2, 0.5, 2, 2, 1), ()),
    ("W",): ((0.12, 0.0, 1.0, 0.0, 0.0, 0.1), (1.5, 3, 5, 2, 2, 1), ()),
    ("SIL",): (tuple(NEUTRAL), (1.5, 1, 1, 1.5, 1, 1), ()),
    ("SP",): ((0.1, 0.4, 0.15, 0.3, 0.0, 0.0), (0.7, 0.5, 0.5, 0.7, 0.5, 0.5), ()),
}
_REDUCTION = 0.3          # unstressed vowels move this far towards the schwa
TARGET_SIGMA = 0.04       # token-to-token variation of the targets


def _theta(critical=()) -> np.ndarray:
    th = np.tile(np.array(_THETA), (N_PARAMS, 1))
    th[[SPREAD, PROTRUSION]] = _THETA_LIPS
    for p in critical:
        th[p] = _THETA_CRITICAL
    return th  # (N_PARAMS, 2)


def _build_table():
    table = {}
    for phones, (target, alpha, critical) in _CONSONANTS.items():
        for ph in phones:
            table[ph] = [(np.array(target, float), np.array(alpha, float), _theta(critical))]
    vowel = lambda jsp: np.array(list(jsp) + [0.0, 0.0, 0.1])  # noqa: E731
    for ph, jsp in _VOWELS.items():
        table[ph] = [(vowel(jsp), np.array(_VOWEL_ALPHA), _theta())]
    for ph, parts in _DIPHTHONGS.items():
        table[ph] = [(vowel(p), np.array(_VOWEL_ALPHA), _theta()) for p in parts]
    return table


#: phone -> list of (target (6,), alpha (6,), theta (6, 2)) gestures.
GESTURES = _build_table()


def phone_targets(phone: str) -> np.ndarray:
    """Targets of ``phone``'s gestures, shape (n_gestures, 6) (two rows for a diphthong)."""
    return np.stack([g[0] for g in GESTURES[phone]])


def trajectory(phones, stress, starts, ends, times, rng=None) -> np.ndarray:
    """Articulatory parameters at ``times`` for one timed phone sequence.

    Parameters
    ----------
    phones : sequence of str, length k
    stress : array of shape (k,), int
        CMUdict stress (0 unstressed, 1 primary, 2 secondary, -1 not a vowel).
    starts, ends : arrays of shape (k,)
        Interval bounds in seconds.
    times : array of shape (n_frames,)
        Where to evaluate (the built-in speaker uses video frame centres).
    rng : numpy.random.Generator, optional
        Token-to-token variation of the targets; None gives the canonical targets.

    Returns
    -------
    ndarray of shape (n_frames, 6), float64, values in [0, 1]
    """
    schwa = GESTURES["AH"][0][0]
    targets, alphas, thetas, lo, hi = [], [], [], [], []
    for ph, st, a, b in zip(phones, stress, starts, ends):
        parts = GESTURES[ph]
        width = (b - a) / len(parts)
        for j, (target, alpha, theta) in enumerate(parts):
            if st == 0:
                target = (1 - _REDUCTION) * target + _REDUCTION * schwa
                alpha = alpha * 0.7
            s, e = a + j * width, a + (j + 1) * width
            # The central 60% of the interval holds the target at full dominance.
            lo.append(s + 0.2 * (e - s))
            hi.append(e - 0.2 * (e - s))
            targets.append(target)
            alphas.append(alpha)
            thetas.append(theta)
    targets = np.array(targets)
    if rng is not None:
        targets = targets + rng.normal(0.0, TARGET_SIGMA, size=targets.shape)
        targets = np.clip(targets, 0.0, 1.0)
    alphas, thetas = np.array(alphas), np.array(thetas)          # (g, 6), (g, 6, 2)
    lo, hi = np.array(lo), np.array(hi)
    t = np.asarray(times, dtype=float)[:, None]
    before = np.maximum(lo[None, :] - t, 0.0)                     # anticipation distance
    after = np.maximum(t - hi[None, :], 0.0)                      # carry-over distance
    expo = (before[:, :, None] * thetas[None, :, :, 0]
            + after[:, :, None] * thetas[None, :, :, 1])          # (n, g, 6)
    # Subtract the largest log-dominance per frame: the ratio is unchanged, no underflow.
    logd = np.log(alphas)[None] - expo
    logd -= logd.max(axis=1, keepdims=True)
    d = np.exp(logd)
    x = (d * targets[None]).sum(axis=1) / d.sum(axis=1)
    return np.clip(x, 0.0, 1.0)
