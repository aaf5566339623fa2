"""Forced alignment: where each word and phone of a transcript lies in its audio, offline.

pocketsphinx (5.x, with the US English acoustic model and CMU pronouncing dictionary its
wheel bundles) aligns in two passes over the audio resampled to 16 kHz 16-bit mono, the rate
the model was trained at: a word pass through a grammar of exactly the transcript's words (an
optional pause between any two, every dictionary pronunciation of each), then a state pass
inside those word boundaries that gives every phone its start and duration in 10 ms frames
(a boundary is placed midway between the centres of the frames either side of it).
Lattice best-path rescoring is off (with it the word pass may end in silence before the last
words), and a search that loses the path is repeated once with wider beams (:data:`BEAMS`).
Where an optional pause swallows a short word (slow speech: the word is squeezed into three
frames a phone beside a pause full of speech) the checks below fail, and the alignment is
done again without optional pauses; the first one that passes the checks is the result.

The transcript is normalised first (:func:`transcript_words`): case, punctuation, digits read
as words. A word the dictionary lacks gets espeak-ng's letter-to-sound pronunciation
(:func:`toolkit.speech.tts.pronounce`); without espeak-ng it is an error naming the words.

Phones map onto the inventory by :data:`toolkit.data.phones.POCKETSPHINX_PHONES`; silence is
``SIL`` before the first word, after the last and where the text has punctuation, ``SP``
between other words, as in the TTS front end.

A one-line :class:`AlignError` says why audio and transcript do not go together. "Speech"
is what pocketsphinx's voice activity detector calls speech and is no more than
:data:`SPEECH_RANGE_DB` below its loud end (so breath and room noise do not count):

* no speech: less than :data:`MIN_SPEECH` seconds of it;
* no path through the words at any beam;
* speech the transcript lacks: a pause of the alignment holding
  :data:`MAX_SPEECH_IN_SILENCE` seconds of speech, or one phone holding
  :data:`MAX_SPEECH_IN_PHONE`;
* words the audio lacks: a word of at least :data:`MIN_CHECKED_WORD` seconds that is less
  than :data:`MIN_WORD_SPEECH` speech;
* a poor acoustic fit: the state pass's score per 10 ms frame (pocketsphinx's log units,
  relative to the model's best state in each frame, so 0 is a perfect fit) averaged over the
  utterance is below :data:`MIN_MEAN_FIT`, or averaged over any :data:`FIT_WINDOW` seconds is
  below :data:`MIN_LOCAL_FIT`.

The thresholds were set on espeak-ng speech at 120-230 words per minute, clean and with
noise down to 10 dB SNR, where no true transcript is refused; the benchmark
(tests/benchmarks/test_bench_align.py) reports what it refuses of mismatched ones.
"""

from __future__ import annotations

import math
import os
import re
import unicodedata
from dataclasses import dataclass, field
from importlib.metadata import version as package_version

import numpy as np

from toolkit.data.alignment import Alignment, textgrid
from toolkit.data.phones import (
    DEFAULT_INVENTORY,
    POCKETSPHINX_PHONES,
    SHORT_PAUSE,
    SILENCE,
)
from toolkit.errors import MissingDependencyError, ToolkitError
from toolkit.speech.tts import pronounce

#: The acoustic model's sample rate; audio is resampled to it.
RATE = 16000
#: pocketsphinx's frames per second.
FRAME_RATE = 100
#: Frame k is the 25.6 ms analysis window starting at k / FRAME_RATE, so its centre is
#: 12.8 ms later; a boundary between frames k-1 and k lies midway between their centres,
#: this much after k / FRAME_RATE (seconds).
FRAME_OFFSET = 0.0128 - 0.5 / FRAME_RATE
#: Beam settings tried in turn (the second when the first loses the path).
BEAMS = ({"beam": 1e-80, "wbeam": 1e-60, "pbeam": 1e-80},
         {"beam": 1e-300, "wbeam": 1e-300, "pbeam": 1e-300, "maxhmmpf": -1})
#: Prior of a silence between two words (pocketsphinx's default, 0.005, lets silence swallow
#: short words; a real pause still outweighs this by its acoustics).
SILENCE_PROB = 1e-8
#: Less speech than this (seconds) is "no speech".
MIN_SPEECH = 0.2
#: Frames quieter than the loud end of the speech by more than this (dB) are not speech.
SPEECH_RANGE_DB = 25.0
#: A silence of the alignment holding this much speech (seconds) means words are missing.
MAX_SPEECH_IN_SILENCE = 0.25
#: One phone holding this much speech (seconds) means words are missing, too.
MAX_SPEECH_IN_PHONE = 0.5
#: A word at least this long (seconds) that is less than MIN_WORD_SPEECH speech means the
#: transcript has words the audio lacks.
MIN_CHECKED_WORD = 0.15
MIN_WORD_SPEECH = 0.2
#: Lowest acceptable mean acoustic score per frame over the utterance.
MIN_MEAN_FIT = -55.0
#: Lowest acceptable mean acoustic score per frame over any window of FIT_WINDOW seconds.
MIN_LOCAL_FIT = -100.0
FIT_WINDOW = 0.5


class AlignError(ToolkitError):
    """Audio and transcript cannot be aligned: no speech, unknown words, or a mismatch."""


# --------------------------------------------------------------------------------------
# Text
# --------------------------------------------------------------------------------------
_ONES = ("zero one two three four five six seven eight nine ten eleven twelve thirteen "
         "fourteen fifteen sixteen seventeen eighteen nineteen").split()
_TENS = "_ _ twenty thirty forty fifty sixty seventy eighty ninety".split()
_SCALES = ((10 ** 12, "trillion"), (10 ** 9, "billion"), (10 ** 6, "million"),
           (1000, "thousand"))
_ORDINAL = {"one": "first", "two": "second", "three": "third", "five": "fifth",
            "eight": "eighth", "nine": "ninth", "twelve": "twelfth"}
_NUMBER = re.compile(r"(\d{1,3}(?:,\d{3})+|\d+)(\.\d+)?(st|nd|rd|th)?(?![a-z])", re.I)
_TOKEN = re.compile(r"[a-z]+(?:'[a-z]+)*|[.,;:!?]")
_SYMBOLS = {"&": " and ", "%": " percent ", "@": " at ", "\u2019": "'", "\u2018": "'",
            "\u02bc": "'", "`": "'"}


def cardinal(n: int) -> str:
    """English words for the whole number ``n`` >= 0 (digit by digit from 10**15 on)."""
    if n >= 10 ** 15:
        return " ".join(_ONES[int(d)] for d in str(n))
    if n < 20:
        return _ONES[n]
    if n < 100:
        return _TENS[n // 10] + ("" if n % 10 == 0 else " " + _ONES[n % 10])
    if n < 1000:
        return (_ONES[n // 100] + " hundred"
                + ("" if n % 100 == 0 else " " + cardinal(n % 100)))
    for value, name in _SCALES:
        if n >= value:
            return (cardinal(n // value) + " " + name
                    + ("" if n % value == 0 else " " + cardinal(n % value)))
    raise AssertionError(n)  # pragma: no cover - every n >= 1000 has a scale


def _number_words(m: re.Match) -> str:
    digits, frac, suffix = m.group(1).replace(",", ""), m.group(2), m.group(3)
    n = int(digits)
    if len(m.group(1)) == 4 and 1100 <= n <= 1999 and not frac and not suffix:
        # a year: 1990 is read "nineteen ninety", 1905 "nineteen oh five"
        hi, lo = divmod(n, 100)
        words = cardinal(hi) + (" hundred" if lo == 0 else
                                (" oh " + _ONES[lo] if lo < 10 else " " + cardinal(lo)))
    else:
        words = cardinal(n)
    if frac:
        words += " point " + " ".join(_ONES[int(d)] for d in frac[1:])
    elif suffix:
        head, _, last = words.rpartition(" ")
        last = _ORDINAL.get(last, last[:-1] + "ieth" if last.endswith("y") else last + "th")
        words = (head + " " + last).strip()
    return f" {words} "


def transcript_words(text: str) -> list:
    """The words of a transcript as the aligner reads them.

    Lower case; letters with accents lose them; apostrophes inside words stay (*don't*);
    hyphens, slashes and other symbols separate words (``&``, ``%``, ``@`` are read *and*,
    *percent*, *at*); digits become words (cardinals, *3.5* "three point five", *2nd*
    "second", and four-digit numbers 1100-1999 as years: *1990* "nineteen ninety").

    Returns
    -------
    list of (str, bool)
        Every word, and whether punctuation (``. , ; : ! ?``) follows it.
    """
    for k, v in _SYMBOLS.items():
        text = text.replace(k, v)
    text = "".join(c for c in unicodedata.normalize("NFKD", text)
                   if not unicodedata.combining(c))
    text = _NUMBER.sub(_number_words, text).lower()
    out = []
    for tok in _TOKEN.findall(text):
        if tok[0].isalpha():
            out.append([tok, False])
        elif out:
            out[-1][1] = True
    return [(w, p) for w, p in out]


# --------------------------------------------------------------------------------------
# The aligner
# --------------------------------------------------------------------------------------
@dataclass
class ForcedAlignment:
    """Words and phones of a transcript in time.

    Attributes
    ----------
    phones : Alignment
        Inventory labels tiling ``[0, duration]``.
    words : list of (float, float, str)
        Start, end (seconds) and spelling of every transcript word, in order.
    duration : float
        Length of the audio in seconds.
    mean_fit, worst_fit : float
        Acoustic score per frame over the utterance, and over its worst
        :data:`FIT_WINDOW` window (see the module docstring).
    worst_at : tuple of float
        Where that window is (seconds).
    letter_to_sound : dict of {str: list of str}
        Words the dictionary lacked, with espeak-ng's pronunciation.
    info : dict
        The aligner, its version and model, and the beams used.
    """

    phones: Alignment
    words: list
    duration: float
    mean_fit: float
    worst_fit: float
    worst_at: tuple
    letter_to_sound: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    @property
    def text(self) -> str:
        return " ".join(w for _, _, w in self.words)

    def to_textgrid(self, short: bool = False) -> str:
        """A Praat TextGrid with a ``words`` tier (silences unlabelled) and a ``phones`` tier."""
        w = self.words
        return textgrid([("words", [a for a, _, _ in w], [b for _, b, _ in w],
                          [t for _, _, t in w]),
                         ("phones", self.phones.starts, self.phones.ends, self.phones.phones)],
                        duration=self.duration, short=short)


def _pocketsphinx():
    try:
        import pocketsphinx
    except ImportError:
        raise MissingDependencyError("pocketsphinx", "align", "forced alignment") from None
    return pocketsphinx


def pcm16k(samples, sample_rate) -> np.ndarray:
    """Mono audio (float in [-1, 1] or int16) as 16 kHz int16, the acoustic model's input."""
    from scipy.signal import resample_poly

    a = np.asarray(samples)
    if a.ndim != 1:
        raise AlignError(f"audio must be mono, shape (n_samples,), got {a.shape}")
    a = a.astype(np.float32) / 32768.0 if a.dtype.kind in "iu" else a.astype(np.float32)
    rate = int(round(sample_rate))
    if rate <= 0:
        raise AlignError(f"the audio's sample rate must be positive, got {sample_rate}")
    if rate != RATE:
        g = math.gcd(RATE, rate)
        a = resample_poly(a, RATE // g, rate // g)
    return (np.clip(a, -1.0, 1.0) * 32767.0).astype("<i2")


def speech_frames(pcm: np.ndarray) -> np.ndarray:
    """Which 10 ms frames of 16 kHz int16 audio hold speech.

    A frame is speech when pocketsphinx's voice activity detector says so and it is no more
    than :data:`SPEECH_RANGE_DB` below the loud end of the speech (the 95th percentile of
    the detector's frames), so that breath and room noise between words do not count.
    """
    ps = _pocketsphinx()
    vad = ps.Vad(ps.Vad.MEDIUM_STRICT, RATE, 1.0 / FRAME_RATE)
    step = RATE // FRAME_RATE
    n = len(pcm) // step
    frames = pcm[:n * step].reshape(n, step)
    raw = frames.tobytes()
    nb = 2 * step
    vad_on = np.array([vad.is_speech(raw[i * nb:(i + 1) * nb]) for i in range(n)], bool)
    level = 10 * np.log10((frames.astype(np.float64) ** 2).mean(axis=1) + 1.0)
    if not vad_on.any():
        return vad_on
    loud = np.percentile(level[vad_on], 95)
    return vad_on & (level >= loud - SPEECH_RANGE_DB)


def _decoder(ps, beams, pauses: bool):
    model = os.path.join(ps.get_model_path(), "en-us")
    config = ps.Config(hmm=os.path.join(model, "en-us"),
                       dict=os.path.join(model, "cmudict-en-us.dict"), lm=None,
                       bestpath=False, silprob=SILENCE_PROB, fsgusefiller=pauses,
                       loglevel="FATAL", **beams)
    return ps.Decoder(config)


def _pronunciations(decoder, words, where) -> dict:
    """Add the words the dictionary lacks (espeak-ng's guess); return them with their phones."""
    missing = sorted({w for w in words if decoder.lookup_word(w) is None})
    guessed, failed, hint = {}, [], ""
    for w in missing:
        try:
            ph = pronounce(w)
        except MissingDependencyError:
            failed, guessed = missing, {}
            hint = "install toolkit[align] for espeak-ng's letter-to-sound rules, or "
            break
        except ToolkitError:
            ph = []
        if ph:
            guessed[w] = ph
        else:
            failed.append(w)
    if failed:
        few = ", ".join(repr(w) for w in failed[:10]) + (", ..." if len(failed) > 10 else "")
        raise AlignError(f"{where}: {len(failed)} word(s) of the transcript are not in the "
                         f"pronouncing dictionary and have no pronunciation: {few}; {hint}"
                         "write them as they are said")
    for w, ph in guessed.items():
        decoder.add_word(w, " ".join(ph), True)
    return guessed


def _run(ps, pcm, words, beams, pauses, where):
    """The two passes with one beam setting: word entries, or None when the path is lost."""
    d = _decoder(ps, beams, pauses)
    lts = _pronunciations(d, words, where)
    raw = pcm.tobytes()
    try:
        d.set_align_text(" ".join(words))
        d.start_utt()
        d.process_raw(raw, full_utt=True)
        d.end_utt()
        hyp = d.hyp()
        if hyp is None:
            return None, lts
        spoken = [re.sub(r"\(\d+\)$", "", s.word) for s in d.seg()]
        if [w for w in spoken if not _filler(w)] != list(words):
            return None, lts
        d.set_alignment()
        d.start_utt()
        d.process_raw(raw, full_utt=True)
        d.end_utt()
        entries = []
        for w in d.get_alignment():
            phones = [(p.name, p.start, p.duration, p.score) for p in w]
            entries.append((re.sub(r"\(\d+\)$", "", w.name), phones))
        return entries, lts
    except RuntimeError:
        return None, lts


def _filler(word: str) -> bool:
    return word.startswith(("<", "[", "+"))


def align(samples, sample_rate, text: str, *, inventory=DEFAULT_INVENTORY,
          where: str = "the audio") -> ForcedAlignment:
    """Align the words and phones of ``text`` with the speech in ``samples``.

    Parameters
    ----------
    samples : ndarray of shape (n_samples,)
        Mono speech, float in [-1, 1] or int16, at any rate.
    sample_rate : int
    text : str
        What is said (normalised by :func:`transcript_words`).
    inventory : sequence of str
        The labels the phones must belong to.
    where : str
        Names the audio in error messages (a file name).

    Returns
    -------
    ForcedAlignment

    Raises
    ------
    AlignError
        No words in the text, no speech in the audio, words without a pronunciation, or a
        transcript that does not match the audio (see the module docstring).
    MissingDependencyError
        pocketsphinx is not installed (``toolkit[align]``).
    """
    ps = _pocketsphinx()
    tokens = transcript_words(text)
    if not tokens:
        raise AlignError(f"{where}: the transcript has no words to align ({text[:40]!r})")
    words = [w for w, _ in tokens]
    pcm = pcm16k(samples, sample_rate)
    duration = len(np.asarray(samples)) / float(sample_rate)
    speech = speech_frames(pcm)
    voiced = speech.sum() / FRAME_RATE
    if voiced < MIN_SPEECH:
        raise AlignError(f"{where}: no speech in the audio ({voiced:.2f} s voiced of "
                         f"{duration:.2f} s); is it the right file, or muted?")
    # With optional pauses between words first; where a pause swallows a short word (slow
    # speech) the checks fail, and an alignment without pauses is tried.
    chosen, errors, lts = None, [], {}
    for pauses in (True, False):
        for beams in BEAMS:
            entries, lts = _run(ps, pcm, words, beams, pauses, where)
            if entries is not None:
                phones, found, score = _phones(entries, tokens, inventory, where)
                fit = _fit(score)
                try:
                    _check(phones, found, speech, fit, where)
                except AlignError as e:
                    errors.append(e)
                else:
                    chosen = (fit, phones, found, beams, pauses)
                break
        if chosen is not None:
            break
    if chosen is None:
        if errors:
            raise errors[0]
        raise AlignError(f"{where}: the transcript does not match the audio: no alignment "
                         f"of its {len(words)} words ({_few(words)}) to the "
                         f"{duration:.2f} s of speech was found; check that the text is what "
                         "is said in this recording")
    fit, phones, found, beams, pauses = chosen
    mean_fit, worst_fit, worst_at = fit
    starts = [s for s, _, _ in phones]
    ends = [e for _, e, _ in phones]
    ends[-1] = max(duration, starts[-1] + 1e-3)
    al = Alignment(starts, ends, [p for _, _, p in phones], source=f"{where} (aligned)")
    words_out = [(s, min(e, duration), w) for s, e, w in found]
    return ForcedAlignment(
        phones=al, words=words_out, duration=duration, mean_fit=mean_fit,
        worst_fit=worst_fit, worst_at=worst_at, letter_to_sound=lts,
        info={"aligner": "pocketsphinx", "version": package_version("pocketsphinx"),
              "acoustic_model": "en-us (bundled)", "dictionary": "cmudict-en-us (bundled)",
              "beam": beams["beam"], "pauses": pauses})


def _check(phones, found, speech, fit, where):
    """Speech where the alignment has a pause or one phone, words on silence, a poor
    acoustic fit: the transcript does not match the audio."""
    mean_fit, worst_fit, worst_at = fit
    def frames(a, b):
        return speech[int(round(a * FRAME_RATE)):int(round(b * FRAME_RATE))]

    for a, b, lab in phones:
        heard = frames(a, b).sum() / FRAME_RATE
        pause = lab in (SILENCE, SHORT_PAUSE)
        if heard >= (MAX_SPEECH_IN_SILENCE if pause else MAX_SPEECH_IN_PHONE):
            where_ = "a pause" if pause else f"one phone ({lab})"
            raise AlignError(
                f"{where}: the transcript does not match the audio: {heard:.2f} s of "
                f"speech at {a:.2f}-{b:.2f} s fall in {where_} of the alignment (near "
                f"{_near(found, (a - 0.3, b))}); check for words missing from the text")
    for a, b, w in found:
        f = frames(a, b)
        if b - a >= MIN_CHECKED_WORD and len(f) and f.mean() < MIN_WORD_SPEECH:
            raise AlignError(
                f"{where}: the transcript does not match the audio: the word {w!r} falls on "
                f"silence at {a:.2f}-{b:.2f} s; check for words in the text that are not "
                "said")
    if mean_fit < MIN_MEAN_FIT or worst_fit < MIN_LOCAL_FIT:
        what = (f"the acoustic fit averages {mean_fit:.0f} per frame (at least "
                f"{MIN_MEAN_FIT:.0f} expected)" if mean_fit < MIN_MEAN_FIT else
                f"the acoustic fit at {worst_at[0]:.2f}-{worst_at[1]:.2f} s is "
                f"{worst_fit:.0f} per frame (at least {MIN_LOCAL_FIT:.0f} expected), near "
                f"{_near(found, worst_at)}")
        raise AlignError(f"{where}: the transcript does not match the audio: {what}; check "
                         "that the text is what is said, with no words missing or extra")


def _few(words, k: int = 6) -> str:
    return " ".join(words[:k]) + (" ..." if len(words) > k else "")


def _near(found, at) -> str:
    inside = [w for s, e, w in found if e > at[0] and s < at[1]]
    return repr(" ".join(inside)) if inside else "a silence"


def _phones(entries, tokens, inventory, where):
    """Inventory-labelled phone intervals (seconds), the words, and per-frame scores."""
    n_words = len(tokens)
    rows, found, k = [], [], 0  # rows: (start frame, end frame, label)
    last = entries[-1][1][-1]
    n_frames = last[1] + last[2]
    score = np.zeros(n_frames)
    for name, phones in entries:
        s0 = phones[0][1]
        e0 = phones[-1][1] + phones[-1][2]
        for ph, st, du, sc in phones:
            score[st:st + du] = sc / max(du, 1)
        if _filler(name):
            for ph, st, du, _ in phones:
                if ph == "SIL":
                    if k == 0 or k == n_words:
                        lab = SILENCE
                    else:
                        lab = SILENCE if tokens[k - 1][1] else SHORT_PAUSE
                else:
                    lab = POCKETSPHINX_PHONES.get(ph, SHORT_PAUSE)
                rows.append((st, st + du, lab))
            continue
        found.append((s0, e0, name))
        k += 1
        for ph, st, du, _ in phones:
            lab = POCKETSPHINX_PHONES.get(ph)
            if lab is None or lab not in inventory:
                raise AlignError(f"{where}: the aligner's phone {ph!r} (in {name!r}) has no "
                                 "label in the phone inventory; see "
                                 "toolkit.data.phones.POCKETSPHINX_PHONES")
            rows.append((st, st + du, lab))
    merged = []
    for st, en, lab in rows:
        if en <= st:
            continue
        if merged and merged[-1][2] == lab:
            merged[-1] = (merged[-1][0], en, lab)
        else:
            merged.append((st, en, lab))
    merged[0] = (0,) + merged[0][1:]
    phones = [(_seconds(st), _seconds(en), lab) for st, en, lab in merged]
    found = [(_seconds(st), _seconds(en), w) for st, en, w in found]
    return phones, found, score


def _seconds(frame: int) -> float:
    return round(frame / FRAME_RATE + FRAME_OFFSET, 4) if frame > 0 else 0.0


def _fit(score: np.ndarray):
    """Mean score per frame, the worst window mean and where it is (seconds)."""
    mean = float(score.mean())
    w = int(round(FIT_WINDOW * FRAME_RATE))
    if len(score) <= w:
        return mean, mean, (0.0, len(score) / FRAME_RATE)
    c = np.concatenate([[0.0], np.cumsum(score)])
    means = (c[w:] - c[:-w]) / w
    i = int(np.argmin(means))
    return mean, float(means[i]), (i / FRAME_RATE, (i + w) / FRAME_RATE)
