"""The forced aligner (toolkit.speech.align, `toolkit align`) on speech whose phone boundaries
are known: espeak-ng's own, synthesised by the toolkit's TTS front end.

The boundary error is measured on the phones (not pauses) that the aligned and the spoken
sequences share, matched in order; tests/benchmarks/test_bench_align.py reports it on more
sentences and speaking rates.
"""

from __future__ import annotations

import difflib
import sys

import numpy as np
import pytest

pytest.importorskip("pocketsphinx")
pytest.importorskip("espeakng_loader")

from toolkit.cli import main  # noqa: E402
from toolkit.data.alignment import read_alignment, read_textgrid, textgrid  # noqa: E402
from toolkit.data.phones import ARPABET, DEFAULT_INVENTORY, POCKETSPHINX_PHONES  # noqa: E402
from toolkit.errors import AlignmentError, MissingDependencyError  # noqa: E402
from toolkit.speech import align as A  # noqa: E402
from toolkit.speech.align import AlignError, align, cardinal, pcm16k, transcript_words  # noqa: E402
from toolkit.speech.tts import synthesize, write_wav  # noqa: E402

SENTENCES = ("We are working on facial animation with recorded mouths.",
             "The juice of lemons makes fine punch.",
             "Please call Stella, and ask her to bring these things with her from the store.")


def boundary_errors(spoken, aligned) -> np.ndarray:
    """|aligned start - spoken start| (seconds) of the phones both share, matched in order."""
    ref = [(p, s) for p, s in zip(spoken.phones, spoken.starts) if p not in ("SIL", "SP")]
    hyp = [(p, s) for p, s in zip(aligned.phones, aligned.starts) if p not in ("SIL", "SP")]
    sm = difflib.SequenceMatcher(a=[p for p, _ in ref], b=[p for p, _ in hyp], autojunk=False)
    return np.array([abs(hyp[b.b + k][1] - ref[b.a + k][1])
                     for b in sm.get_matching_blocks() for k in range(b.size)])


@pytest.fixture(scope="module")
def spoken():
    return {s: synthesize(s) for s in SENTENCES}


# --------------------------------------------------------------------------------------
# Text
# --------------------------------------------------------------------------------------
def test_transcript_words_lower_case_and_mark_punctuation():
    got = transcript_words("Hello, World! Don't stop-the music; café “ok”")
    assert got == [("hello", True), ("world", True), ("don't", False), ("stop", False),
                   ("the", False), ("music", True), ("cafe", False), ("ok", False)]


@pytest.mark.parametrize("text, words", [
    ("7", "seven"), ("13", "thirteen"), ("40", "forty"), ("42", "forty two"),
    ("100", "one hundred"), ("1,250", "one thousand two hundred fifty"),
    ("2024", "two thousand twenty four"), ("1990", "nineteen ninety"),
    ("1905", "nineteen oh five"), ("1900", "nineteen hundred"),
    ("3.14", "three point one four"), ("1st", "first"), ("22nd", "twenty second"),
    ("20th", "twentieth"), ("5%", "five percent"), ("salt & pepper", "salt and pepper"),
    ("mp3", "mp three"),
])
def test_numbers_and_symbols_are_read_as_words(text, words):
    assert " ".join(w for w, _ in transcript_words(text)) == words


def test_cardinals_up_to_trillions():
    assert cardinal(0) == "zero"
    assert cardinal(1_000_001) == "one million one"
    assert cardinal(2_000_300_000_017) == "two trillion three hundred million seventeen"
    assert cardinal(10 ** 15) == "one " + " ".join(["zero"] * 15)


def test_pocketsphinx_phone_table_covers_the_model_and_lands_in_the_inventory():
    import os

    import pocketsphinx

    mdef = os.path.join(pocketsphinx.get_model_path(), "en-us", "en-us", "mdef")
    data = open(mdef, "rb").read()
    # the model's phone list is stored in its binary mdef; every name must be in the table
    for ph in list(ARPABET) + ["SIL", "+NSN+", "+SPN+"]:
        assert ph.encode() + b"\0" in data, ph
    assert set(POCKETSPHINX_PHONES) == set(ARPABET) | {"SIL", "+NSN+", "+SPN+"}
    assert set(POCKETSPHINX_PHONES.values()) <= set(DEFAULT_INVENTORY)


def test_pcm16k_resamples_to_16khz_int16():
    t = np.arange(22050) / 22050
    pcm = pcm16k((0.5 * np.sin(2 * np.pi * 440 * t)).astype(np.float32), 22050)
    assert pcm.dtype == np.int16 and len(pcm) == 16000
    spec = np.abs(np.fft.rfft(pcm.astype(float)))
    assert abs(np.argmax(spec) * 16000 / len(pcm) - 440) < 2
    assert abs(np.abs(pcm).max() - 0.5 * 32767) < 200


# --------------------------------------------------------------------------------------
# Aligning speech with known boundaries
# --------------------------------------------------------------------------------------
def test_espeak_speech_aligns_back_within_30_ms_median(spoken):
    errs = []
    for text, sp in spoken.items():
        r = align(sp.audio, sp.sample_rate, text)
        e = boundary_errors(sp.alignment(), r.phones)
        # nearly every spoken phone is found again, in order
        n_ref = sum(p not in ("SIL", "SP") for p in sp.phones)
        assert len(e) >= 0.9 * n_ref
        errs.append(e)
    errs = np.concatenate(errs)
    print(f"boundary error over {len(errs)} phones: median {1000 * np.median(errs):.1f} ms, "
          f"90th percentile {1000 * np.percentile(errs, 90):.1f} ms")
    assert np.median(errs) < 0.030


def test_alignment_tiles_the_audio_and_words_are_the_transcript_in_order(spoken):
    text = SENTENCES[2]
    sp = spoken[text]
    r = align(sp.audio, sp.sample_rate, text)
    al = r.phones
    assert al.starts[0] == 0.0 and abs(al.duration - sp.duration) < 1e-9
    np.testing.assert_allclose(al.starts[1:], al.ends[:-1])
    assert np.all(al.ends > al.starts)
    assert all(p in DEFAULT_INVENTORY for p in al.phones)
    assert [w for _, _, w in r.words] == [w for w, _ in transcript_words(text)]
    starts = [s for s, _, _ in r.words]
    assert starts == sorted(starts)
    # the silence at the comma after "Stella" is SIL (punctuation), the others SP
    k = [w for _, _, w in r.words].index("stella")
    after = [p for s, p in zip(al.starts, al.phones) if r.words[k][1] - 1e-6 <= s
             < r.words[k + 1][0] + 1e-6]
    assert "SIL" in after
    assert al.phones[0] in ("SIL", "P") and al.phones[-1] in ("SIL", "R")


def test_textgrid_has_words_and_phones_tiers_that_ingest_and_praat_read(spoken, tmp_path):
    text = SENTENCES[1]
    sp = spoken[text]
    r = align(sp.audio, sp.sample_rate, text)
    path = tmp_path / "talk.TextGrid"
    path.write_text(r.to_textgrid())
    back = read_alignment(path)  # the 'phones' tier, as ingest reads it
    assert back.phones == r.phones.phones
    np.testing.assert_allclose(back.ends, r.phones.ends, atol=1e-9)
    (tmp_path / "short.TextGrid").write_text(r.to_textgrid(short=True))
    assert read_textgrid(tmp_path / "short.TextGrid").phones == r.phones.phones
    with pytest.raises(AlignmentError, match="unknown phone 'the'"):
        read_textgrid(path, tier="words")
    parselmouth = pytest.importorskip("parselmouth")
    from parselmouth.praat import call

    for p in (path, tmp_path / "short.TextGrid"):
        tg = parselmouth.read(str(p))
        assert call(tg, "Get number of tiers") == 2
        assert call(tg, "Get tier name...", 1) == "words"
        assert call(tg, "Get tier name...", 2) == "phones"
        words = [call(tg, "Get label of interval...", 1, i)
                 for i in range(1, call(tg, "Get number of intervals...", 1) + 1)]
        assert [w for w in words if w] == [w for _, _, w in r.words]
        assert call(tg, "Get number of intervals...", 2) == len(r.phones)
        assert abs(call(tg, "Get end time") - sp.duration) < 1e-9


def test_textgrid_writer_fills_gaps_escapes_quotes_and_refuses_overlaps(tmp_path):
    text = textgrid([("words", [0.2, 0.5], [0.4, 0.9], ['say "hi"', "x"]),
                     ("phones", [0.0], [1.0], ["SIL"])])
    p = tmp_path / "t.TextGrid"
    p.write_text(text)
    assert read_textgrid(p).phones == ["SIL"]
    assert 'text = "say ""hi""" ' in text
    assert text.count('text = "" ') == 3  # before, between and after the two words
    with pytest.raises(AlignmentError, match="tier 'w', interval 2"):
        textgrid([("w", [0.0, 0.3], [0.5, 0.8], ["a", "b"])])


def test_a_word_outside_the_dictionary_gets_espeaks_pronunciation():
    text = "The blorptastic machine hums."
    sp = synthesize(text)
    r = align(sp.audio, sp.sample_rate, text)
    assert "blorptastic" in r.letter_to_sound
    assert r.letter_to_sound["blorptastic"][:3] == ["B", "L", "AO"]
    assert [w for _, _, w in r.words] == ["the", "blorptastic", "machine", "hums"]


def test_without_espeak_an_unknown_word_is_an_error_naming_it(monkeypatch):
    def no_espeak(word):
        raise MissingDependencyError("espeakng-loader", "tts", "the TTS front end")

    monkeypatch.setattr(A, "pronounce", no_espeak)
    sp = synthesize("The blorptastic machine hums.")
    with pytest.raises(AlignError, match="not in the pronouncing dictionary.*'blorptastic'.*"
                       "install toolkit.align."):
        align(sp.audio, sp.sample_rate, "The blorptastic machine hums.")


# --------------------------------------------------------------------------------------
# Audio and transcript that do not go together
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("make", [
    lambda rng: np.zeros(3 * 16000, np.int16),
    lambda rng: (rng.normal(size=3 * 16000) * 30).astype(np.int16),
], ids=["digital silence", "quiet noise"])
def test_audio_without_speech_is_an_error(make):
    with pytest.raises(AlignError, match="no speech in the audio"):
        align(make(np.random.default_rng(0)), 16000, "hello world")


def test_another_sentence_does_not_match(spoken):
    sp = spoken[SENTENCES[0]]
    with pytest.raises(AlignError, match="the transcript does not match the audio"):
        align(sp.audio, sp.sample_rate, SENTENCES[1])


def test_words_missing_from_the_transcript_are_found(spoken):
    sp = spoken[SENTENCES[2]]
    with pytest.raises(AlignError, match=r"s of speech at .* fall in a pause of the alignment "
                       r"\(near 'things'\); check for words missing"):
        align(sp.audio, sp.sample_rate, "Please call Stella, and ask her to bring these things")


def test_the_transcript_said_twice_does_not_match(spoken):
    sp = spoken[SENTENCES[1]]
    with pytest.raises(AlignError, match="does not match"):
        align(sp.audio, sp.sample_rate, SENTENCES[1] + " " + SENTENCES[1])


def test_a_transcript_without_words_is_an_error(spoken):
    sp = spoken[SENTENCES[1]]
    with pytest.raises(AlignError, match="no words to align"):
        align(sp.audio, sp.sample_rate, " ... !")


def test_without_pocketsphinx_the_error_says_which_extra(monkeypatch, spoken):
    monkeypatch.setitem(sys.modules, "pocketsphinx", None)
    sp = spoken[SENTENCES[1]]
    with pytest.raises(MissingDependencyError, match=r"install it with: pip install "
                       r"'toolkit\[align\]'"):
        align(sp.audio, sp.sample_rate, SENTENCES[1])


# --------------------------------------------------------------------------------------
# `toolkit align`
# --------------------------------------------------------------------------------------
def test_cli_aligns_a_wav_and_a_video_sound_track(spoken, tmp_path, capsys):
    from toolkit.video import write_mp4

    text = SENTENCES[1]
    sp = spoken[text]
    write_wav(tmp_path / "s.wav", sp.audio, sp.sample_rate)
    (tmp_path / "s.txt").write_text(text + "\n")
    assert main(["align", "--audio", str(tmp_path / "s.wav"), "--text", text,
                 "--out", str(tmp_path / "a.TextGrid")]) == 0
    assert "wrote" in capsys.readouterr().out
    a = read_alignment(tmp_path / "a.TextGrid")
    assert np.median(boundary_errors(sp.alignment(), a)) < 0.03
    n = int(sp.duration * 25)
    write_mp4(tmp_path / "v.mp4", np.full((n, 32, 32, 3), 90, np.uint8), 25, sp.audio,
              sp.sample_rate)
    assert main(["align", "--video", str(tmp_path / "v.mp4"), "--text-file",
                 str(tmp_path / "s.txt"), "--out", str(tmp_path / "v.csv")]) == 0
    v = read_alignment(tmp_path / "v.csv")
    # the AAC round trip barely moves anything: the video's sound aligns like the WAV
    assert v.phones == a.phones
    moved = np.abs(v.starts - a.starts)
    assert np.median(moved) <= 0.0101 and moved.max() < 0.05


def test_cli_mismatch_is_one_line_and_writes_nothing(spoken, tmp_path, capsys):
    sp = spoken[SENTENCES[0]]
    write_wav(tmp_path / "s.wav", sp.audio, sp.sample_rate)
    out = tmp_path / "a.TextGrid"
    assert main(["align", "--audio", str(tmp_path / "s.wav"), "--text", SENTENCES[1],
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "does not match the audio" in err and "s.wav" in err
    assert not out.exists()
    assert main(["align", "--audio", str(tmp_path / "s.wav"), "--text", "hi",
                 "--out", str(tmp_path / "a.json")]) == 2
    assert ".TextGrid" in capsys.readouterr().err
    assert main(["align", "--audio", str(tmp_path / "none.wav"), "--text", "hi",
                 "--out", str(out)]) == 2
    assert "none.wav: no such audio or video file" in capsys.readouterr().err
