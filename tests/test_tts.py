"""The espeak-ng front end: audio and phones whose durations tile the audio exactly."""

from __future__ import annotations

import csv
import wave

import numpy as np
import pytest

from toolkit.speech.tts import ESPEAK_TO_ARPABET, _chunks, _map_events, synthesize
from toolkit.data.phones import DEFAULT_INVENTORY
from toolkit.errors import ToolkitError


def test_durations_add_up_exactly_to_the_audio_length():
    r = synthesize("We are working on facial animation")
    assert r.sample_rate == 22050
    assert r.audio.dtype == np.int16 and r.audio.ndim == 1
    assert r.durations.sum() == pytest.approx(len(r.audio) / r.sample_rate, abs=1e-9)
    assert r.starts[0] == 0.0
    np.testing.assert_allclose(r.starts[1:], (r.starts + r.durations)[:-1], atol=1e-12)
    assert (r.durations > 0).all()
    assert np.abs(r.audio.astype(float)).max() > 1000  # real speech, not silence


def test_bob_contains_b_and_aa_in_order():
    r = synthesize("bob")
    speech = [p for p in r.phones if p not in ("SIL", "SP")]
    assert speech == ["B", "AA", "B"]


def test_phones_belong_to_the_inventory_and_follow_the_dictionary():
    r = synthesize("We are working on facial animation")
    assert set(r.phones) <= set(DEFAULT_INVENTORY)
    speech = [p for p in r.phones if p not in ("SIL", "SP")]
    # CMUdict: W IY . AA R . W ER K IH NG . AA N . F EY SH AH L . AE N AH M EY SH AH N
    # (espeak says AO in "on" and IH in "animation": American variants)
    assert speech == ["W", "IY", "AA", "R", "W", "ER", "K", "IH", "NG", "AO", "N",
                      "F", "EY", "SH", "AH", "L", "AE", "N", "IH", "M", "EY", "SH", "AH", "N"]


def test_alignment_round_trips_through_csv(tmp_path):
    from toolkit.data.alignment import read_csv

    r = synthesize("Mama bought a map")
    al = r.alignment()
    p = tmp_path / "a.csv"
    p.write_text(al.to_csv())
    back = read_csv(p)
    assert back.phones == r.phones
    assert back.duration == pytest.approx(r.duration, abs=1e-5)


def test_slower_rate_gives_longer_audio():
    fast = synthesize("the quick brown fox", rate=300)
    slow = synthesize("the quick brown fox", rate=120)
    assert slow.duration > 1.5 * fast.duration
    assert [p for p in slow.phones if p != "SIL"] == [p for p in fast.phones if p != "SIL"]


@pytest.mark.parametrize("text", ["", "   ", "\n\t"])
def test_empty_text_is_a_clear_error(text):
    with pytest.raises(ToolkitError, match="nothing to say"):
        synthesize(text)


@pytest.mark.parametrize("text", [".", " , . ; "])
def test_text_without_words_is_a_clear_error(text):
    with pytest.raises(ToolkitError, match="no pronounceable words"):
        synthesize(text)


def test_a_voice_outside_the_table_names_the_phoneme_and_the_voice():
    with pytest.raises(ToolkitError, match=r"phoneme '.+' \(voice 'es', in 'hola amigo'\)"):
        synthesize("hola amigo", voice="es")


def test_unknown_voice_and_bad_rate_are_errors():
    with pytest.raises(ToolkitError, match="no voice 'xx-nonexistent'"):
        synthesize("hello", voice="xx-nonexistent")
    with pytest.raises(ToolkitError, match="outside 80..450"):
        synthesize("hello", rate=10)


def test_unmapped_phoneme_names_it_and_the_text_around_it():
    events = [(0, 1, "b"), (100, 1, "'Q^"), (200, 1, "b")]
    with pytest.raises(ToolkitError, match=r"'Q\^'.*hello world"):
        _map_events(events, 300, "hello world", DEFAULT_INVENTORY)


def test_mapping_splits_two_label_phonemes_and_joins_glides():
    # w i: ; A@ : the glide joins IY, A@ becomes AA R with its duration halved
    events = [(10, 1, "w"), (100, 1, "i:"), (200, 1, ";"), (250, 4, "'A@"), (450, 4, "_")]
    labels, bounds = _map_events(events, 450, "we are", DEFAULT_INVENTORY)
    assert labels == ["SIL", "W", "IY", "AA", "R"]
    assert bounds == [(0, 10), (10, 100), (100, 250), (250, 350), (350, 450)]


def test_every_mapped_label_is_in_the_default_inventory():
    for name, labels in ESPEAK_TO_ARPABET.items():
        assert set(labels) <= set(DEFAULT_INVENTORY), name


def test_long_text_is_spoken_in_chunks_that_join_seamlessly():
    sentence = "We are working on facial animation. "
    text = sentence * 16  # about 600 characters: more than one chunk
    pieces = _chunks(" ".join(text.split()))
    assert len(pieces) >= 2 and all(len(p) <= 400 for p in pieces)
    assert " ".join(pieces) == " ".join(text.split())
    r = synthesize(text)
    assert r.durations.sum() == pytest.approx(len(r.audio) / r.sample_rate, abs=1e-9)
    one = synthesize(sentence)
    assert r.duration > 14 * one.duration * 0.9
    assert r.phones.count("F") == 16


def test_chunks_split_a_sentence_without_punctuation_at_spaces():
    text = " ".join(["word"] * 300)
    pieces = _chunks(text, limit=100)
    assert all(len(p) <= 100 for p in pieces)
    assert " ".join(pieces).split() == text.split()


def test_tts_command_writes_csv_and_wav(tmp_path):
    from toolkit.cli import main

    out, wav = tmp_path / "phones.csv", tmp_path / "speech.wav"
    assert main(["tts", "--text", "bob", "--out", str(out), "--wav", str(wav)]) == 0
    rows = list(csv.reader(out.open()))
    assert rows[0] == ["start", "end", "phone"]
    assert [r[2] for r in rows[1:] if r[2] != "SIL"] == ["B", "AA", "B"]
    with wave.open(str(wav)) as w:
        assert w.getnchannels() == 1 and w.getsampwidth() == 2
        n, sr = w.getnframes(), w.getframerate()
    assert float(rows[-1][1]) == pytest.approx(n / sr, abs=1e-5)


def test_tts_command_reports_empty_text(capsys):
    from toolkit.cli import main

    assert main(["tts", "--text", " "]) == 2
    assert "nothing to say" in capsys.readouterr().err
