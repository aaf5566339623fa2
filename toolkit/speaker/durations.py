"""The built-in speaker's duration model: phone tokens of a sentence -> a timed alignment.

A multiplicative model in the spirit of Klatt's duration rules: every phone has an inherent
duration; a vowel is lengthened by primary stress and shortened when unstressed; function
words are shortened; the last syllable of a phrase is lengthened (phrase-final lengthening);
every token gets a random log-normal factor; and the whole sentence is scaled by one speaking
rate drawn per sentence, with a slow drift of the rate inside it. Each sentence starts and
ends with silence (``SIL``); phrases are separated by a short pause (``SP``). The last
silence is stretched to end on a video frame boundary, so a sequence is a whole number of
frames long.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Inherent durations in seconds at the neutral speaking rate (read speech).
INHERENT = {
    "AA": 0.120, "AE": 0.120, "AH": 0.075, "AO": 0.120, "AW": 0.160, "AY": 0.150,
    "EH": 0.090, "ER": 0.110, "EY": 0.130, "IH": 0.070, "IY": 0.100, "OW": 0.130,
    "OY": 0.160, "UH": 0.080, "UW": 0.110,
    "P": 0.080, "B": 0.070, "M": 0.075, "F": 0.090, "V": 0.060, "TH": 0.085, "DH": 0.045,
    "T": 0.070, "D": 0.055, "N": 0.060, "L": 0.060, "S": 0.100, "Z": 0.080, "SH": 0.100,
    "ZH": 0.080, "CH": 0.100, "JH": 0.085, "R": 0.060, "K": 0.080, "G": 0.065, "NG": 0.070,
    "HH": 0.060, "Y": 0.055, "W": 0.060,
}
STRESS_FACTOR = {0: 0.65, 1: 1.2, 2: 1.0, -1: 1.0}
FUNCTION_WORDS = frozenset({"the", "a", "this", "that", "my", "your", "our", "their", "by",
                            "with", "from", "and", "but", "so", "then", "when", "some", "no"})
FUNCTION_FACTOR = 0.75
PHRASE_FINAL_FACTOR = 1.4
TOKEN_SIGMA = 0.18          # log-normal spread of one token's duration
RATE_SIGMA = 0.15           # log-normal spread of the speaking rate between sentences
RATE_RANGE = (0.72, 1.4)    # speaking rate relative to neutral (>1 is faster)
RATE_DRIFT = 0.06           # relative drift of the rate inside a sentence
MIN_PHONE = 0.025           # seconds
LEADING_SILENCE = (0.2, 0.5)
TRAILING_SILENCE = (0.25, 0.55)
PAUSE = (0.12, 0.3)


@dataclass
class TimedSentence:
    """A sentence with its phone alignment.

    Attributes
    ----------
    phones : list of str
        One label per interval (``SIL`` first and last, ``SP`` between phrases).
    stress : ndarray of shape (k,), int
        CMUdict stress of each interval (-1 for consonants and pauses).
    starts, ends : ndarray of shape (k,), float
        Interval bounds in seconds; contiguous from 0 to ``n_frames / fps``.
    rate : float
        The sentence's speaking rate (relative to neutral; >1 is faster).
    n_frames : int
        Length in video frames.
    """

    phones: list
    stress: np.ndarray
    starts: np.ndarray
    ends: np.ndarray
    rate: float
    n_frames: int


def time_sentence(phrases, rng, fps: float) -> TimedSentence:
    """Give every phone of a sentence a duration and lay the sentence out in time.

    Parameters
    ----------
    phrases : list of list of PhoneToken
        The phrases of the sentence (see :func:`toolkit.speaker.text.random_text`).
    rng : numpy.random.Generator
    fps : float
        Video frame rate; the sentence is padded with silence to a whole number of frames.

    Returns
    -------
    TimedSentence
    """
    rate = float(np.clip(np.exp(rng.normal(0.0, RATE_SIGMA)), *RATE_RANGE))
    phones, stress, dur = ["SIL"], [-1], [rng.uniform(*LEADING_SILENCE)]
    for k, tokens in enumerate(phrases):
        if k:
            phones.append("SP")
            stress.append(-1)
            dur.append(rng.uniform(*PAUSE) / rate)
        for t in tokens:
            d = INHERENT[t.phone] * STRESS_FACTOR[t.stress]
            if t.word in FUNCTION_WORDS:
                d *= FUNCTION_FACTOR
            if t.phrase_final:
                d *= PHRASE_FINAL_FACTOR
            phones.append(t.phone)
            stress.append(t.stress)
            dur.append(d)
    dur = np.asarray(dur, dtype=float)
    speech = np.arange(1, len(dur))
    # Token variability, then the sentence's rate with a slow drift across the sentence.
    dur[speech] *= np.exp(rng.normal(0.0, TOKEN_SIGMA, size=speech.size))
    pos = np.linspace(0.0, 1.0, speech.size) if speech.size > 1 else np.zeros(speech.size)
    drift = 1.0 + RATE_DRIFT * np.sin(2 * np.pi * (pos * rng.uniform(0.3, 1.0)
                                                   + rng.uniform()))
    dur[speech] = np.maximum(dur[speech] / (rate * drift), MIN_PHONE)
    phones.append("SIL")
    stress.append(-1)
    ends = np.cumsum(np.append(dur, rng.uniform(*TRAILING_SILENCE)))
    n_frames = int(np.ceil(ends[-1] * fps - 1e-9))
    ends[-1] = n_frames / fps
    starts = np.concatenate([[0.0], ends[:-1]])
    return TimedSentence(phones, np.asarray(stress), starts, ends, rate, n_frames)


def pad_to(sentence: TimedSentence, n_frames: int, fps: float) -> TimedSentence:
    """Stretch the trailing silence so the sentence is exactly ``n_frames`` long."""
    if n_frames < sentence.n_frames:
        raise ValueError(f"cannot shorten a sentence of {sentence.n_frames} frames to {n_frames}")
    ends = sentence.ends.copy()
    ends[-1] = n_frames / fps
    return TimedSentence(sentence.phones, sentence.stress, sentence.starts, ends,
                         sentence.rate, n_frames)
