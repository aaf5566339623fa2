"""Alignment readers: three formats, one in-memory alignment, and clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.data.alignment import (
    Alignment,
    read_alignment,
    read_csv,
    read_htk,
    read_textgrid,
)
from toolkit.data.phones import DEFAULT_INVENTORY, normalise_label
from toolkit.errors import AlignmentError

# What MFA writes for "bob may", long form (its phone tier is the second tier).
MFA_LONG = '''File type = "ooTextFile"
Object class = "TextGrid"

xmin = 0
xmax = 1.2
tiers? <exists>
size = 2
item []:
    item [1]:
        class = "IntervalTier"
        name = "words"
        xmin = 0
        xmax = 1.2
        intervals: size = 3
        intervals [1]:
            xmin = 0
            xmax = 0.2
            text = ""
        intervals [2]:
            xmin = 0.2
            xmax = 1.0
            text = "bob may"
        intervals [3]:
            xmin = 1.0
            xmax = 1.2
            text = ""
    item [2]:
        class = "IntervalTier"
        name = "phones"
        xmin = 0
        xmax = 1.2
        intervals: size = 7
        intervals [1]:
            xmin = 0
            xmax = 0.2
            text = ""
        intervals [2]:
            xmin = 0.2
            xmax = 0.3
            text = "B"
        intervals [3]:
            xmin = 0.3
            xmax = 0.5
            text = "AA1"
        intervals [4]:
            xmin = 0.5
            xmax = 0.6
            text = "b"
        intervals [5]:
            xmin = 0.6
            xmax = 0.7
            text = "M"
        intervals [6]:
            xmin = 0.7
            xmax = 1.0
            text = "EY1"
        intervals [7]:
            xmin = 1.0
            xmax = 1.2
            text = "sil"
'''

EXPECTED_PHONES = ["SIL", "B", "AA", "B", "M", "EY", "SIL"]
EXPECTED_ENDS = [0.2, 0.3, 0.5, 0.6, 0.7, 1.0, 1.2]


def _short_form():
    rows = ['File type = "ooTextFile"', 'Object class = "TextGrid"', "", "0", "1.2",
            "<exists>", "1", '"IntervalTier"', '"phones"', "0", "1.2", "7"]
    starts = [0.0] + EXPECTED_ENDS[:-1]
    labels = ["", "B", "AA1", "b", "M", "EY1", "sil"]
    for s, e, p in zip(starts, EXPECTED_ENDS, labels):
        rows += [str(s), str(e), f'"{p}"']
    return "\n".join(rows) + "\n"


def _htk():
    starts = [0.0] + EXPECTED_ENDS[:-1]
    labels = ["sil", "b", "aa1", "B", "m", "ey", "sil"]
    return "".join(f"{round(s * 1e7)} {round(e * 1e7)} {p}\n"
                   for s, e, p in zip(starts, EXPECTED_ENDS, labels))


def _csv():
    starts = [0.0] + EXPECTED_ENDS[:-1]
    labels = ["sil", "B", "AA1", "B", "M", "EY2", "sp"]
    return "start,end,phone\n" + "".join(f"{s},{e},{p}\n"
                                         for s, e, p in zip(starts, EXPECTED_ENDS, labels))


def test_textgrid_long_short_htk_and_csv_give_the_same_alignment(tmp_path):
    (tmp_path / "a.TextGrid").write_text(MFA_LONG)
    (tmp_path / "b.TextGrid").write_text(_short_form())
    (tmp_path / "c.lab").write_text(_htk())
    (tmp_path / "d.csv").write_text(_csv())
    results = [read_alignment(tmp_path / n) for n in ("a.TextGrid", "b.TextGrid", "c.lab", "d.csv")]
    for a in results[:3]:
        assert a.phones == EXPECTED_PHONES
        np.testing.assert_allclose(a.ends, EXPECTED_ENDS, atol=1e-9)
        np.testing.assert_allclose(a.starts, [0.0] + EXPECTED_ENDS[:-1], atol=1e-9)
    # the CSV ends with 'sp', a short pause, otherwise identical
    assert results[3].phones == EXPECTED_PHONES[:-1] + ["SP"]
    np.testing.assert_allclose(results[3].ends, EXPECTED_ENDS)


def test_utf16_textgrid_as_praat_writes_it(tmp_path):
    p = tmp_path / "u.TextGrid"
    p.write_bytes(MFA_LONG.encode("utf-16"))
    assert read_textgrid(p).phones == EXPECTED_PHONES


def test_writers_round_trip_through_every_reader(tmp_path):
    a = Alignment(np.array([0.0, 0.13, 0.4]), np.array([0.13, 0.4, 0.52]), ["SIL", "M", "AA"])
    for name, text in [("x.TextGrid", a.to_textgrid()), ("y.TextGrid", a.to_textgrid(short=True)),
                       ("z.lab", a.to_htk()), ("w.csv", a.to_csv())]:
        (tmp_path / name).write_text(text)
        b = read_alignment(tmp_path / name)
        assert b.phones == a.phones
        np.testing.assert_allclose(b.ends, a.ends, atol=1e-6)


def test_sampling_uses_the_frame_centre_rule():
    a = Alignment(np.array([0.0, 0.05, 0.1]), np.array([0.05, 0.1, 0.2]), ["SIL", "M", "AA"])
    # 25 fps: centres at 0.02, 0.06, 0.10, 0.14, 0.18 -> SIL, M, AA (0.10 is the start of AA)
    assert a.sample(25) == ["SIL", "M", "AA", "AA", "AA"]
    assert a.n_frames(25) == 5
    # 100 fps: the 0.05 s M interval covers exactly 5 frames
    assert a.sample(100).count("M") == 5


def test_from_frames_inverts_sampling():
    labels = ["SIL", "SIL", "M", "AA", "AA", "AA", "SIL"]
    a = Alignment.from_frames(labels, 25)
    assert a.phones == ["SIL", "M", "AA", "SIL"]
    assert a.sample(25) == labels


@pytest.mark.parametrize("label, expected", [
    ("AH0", "AH"), ("ah1", "AH"), ("iy2", "IY"), ("sil", "SIL"), ("", "SIL"), ("<sil>", "SIL"),
    ("sp", "SP"), ("spn", "SP"), ("SIL", "SIL"), (" m ", "M"),
])
def test_labels_are_normalised(label, expected):
    assert normalise_label(label) == expected


def test_unknown_label_is_a_key_error():
    with pytest.raises(KeyError):
        normalise_label("XX")


# --- malformed input ------------------------------------------------------------------
def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("body, message", [
    ("0,0.2,sil\n0.15,0.3,m\n", "overlaps the previous one"),
    ("0,0.2,sil\n0.25,0.3,m\n", "gap from 0.2 to 0.25"),
    ("0,0.2,sil\n0.2,0.1,m\n", "reversed interval"),
    ("-0.1,0.2,sil\n", "negative time"),
    ("0,0.2,sil\n0.2,0.3,xq\n", "unknown phone 'xq'"),
    ("0.1,0.2,sil\n", "first interval starts at 0.1"),
    ("0,0.2\n", "expected 3 columns"),
    ("start,end,phone\n0,abc,sil\n", "must be numbers"),
])
def test_malformed_csv_names_file_line_and_problem(tmp_path, body, message):
    p = _write(tmp_path, "bad.csv", body)
    with pytest.raises(AlignmentError) as e:
        read_csv(p)
    assert message in str(e.value)
    assert "bad.csv" in str(e.value)


def test_csv_error_gives_the_line_number(tmp_path):
    p = _write(tmp_path, "bad.csv", "start,end,phone\n0,0.2,sil\n0.2,0.3,m\n0.3,0.4,qq\n")
    with pytest.raises(AlignmentError, match=r"line 4: unknown phone 'qq'"):
        read_csv(p)


def test_htk_errors(tmp_path):
    with pytest.raises(AlignmentError, match=r"bad.lab, line 2: .*overlaps"):
        read_htk(_write(tmp_path, "bad.lab", "0 2000000 sil\n1000000 3000000 m\n"))
    with pytest.raises(AlignmentError, match=r"line 1: start and end must be integers"):
        read_htk(_write(tmp_path, "bad2.lab", "0.0 0.2 sil\n"))
    with pytest.raises(AlignmentError, match="expected 'start end label'"):
        read_htk(_write(tmp_path, "bad3.lab", "0 2000000\n"))


def test_textgrid_without_phone_tier_lists_the_tiers(tmp_path):
    text = MFA_LONG.replace('name = "phones"', 'name = "segments"')
    p = _write(tmp_path, "t.TextGrid", text)
    with pytest.raises(AlignmentError) as e:
        read_textgrid(p)
    assert "no interval tier named 'phones'" in str(e.value)
    assert "'words'" in str(e.value) and "'segments'" in str(e.value)
    # naming the tier explicitly works
    assert read_textgrid(p, tier="segments").phones == EXPECTED_PHONES


def test_textgrid_interval_errors_name_the_interval(tmp_path):
    text = MFA_LONG.replace('text = "AA1"', 'text = "QQ"')
    with pytest.raises(AlignmentError, match=r"tier 'phones'\), interval 3: unknown phone 'QQ'"):
        read_textgrid(_write(tmp_path, "t.TextGrid", text))
    gap = MFA_LONG.replace("xmin = 0.3\n            xmax = 0.5", "xmin = 0.35\n            xmax = 0.5")
    with pytest.raises(AlignmentError, match=r"interval 3: gap from 0.3 to 0.35"):
        read_textgrid(_write(tmp_path, "g.TextGrid", gap))


def test_not_a_textgrid(tmp_path):
    with pytest.raises(AlignmentError, match="not a Praat TextGrid"):
        read_textgrid(_write(tmp_path, "x.TextGrid", 'File type = "ooTextFile"\nObject class = "Pitch 1"\n'))
    with pytest.raises(AlignmentError, match="file ends early"):
        read_textgrid(_write(tmp_path, "y.TextGrid", MFA_LONG[:400]))


def test_unknown_extension_and_missing_file(tmp_path):
    with pytest.raises(AlignmentError, match="cannot tell the alignment format"):
        read_alignment(_write(tmp_path, "x.txt", ""))
    with pytest.raises(AlignmentError, match="cannot read the alignment file"):
        read_alignment(tmp_path / "missing.csv")


def test_zero_length_interval_is_dropped_with_a_warning(tmp_path):
    p = _write(tmp_path, "z.csv", "0,0.2,sil\n0.2,0.2,m\n0.2,0.3,aa\n")
    with pytest.warns(UserWarning, match="zero-length interval 'm'"):
        a = read_csv(p)
    assert a.phones == ["SIL", "AA"]


def test_default_inventory_is_arpabet_plus_silence_and_pause():
    assert len(DEFAULT_INVENTORY) == 41
    assert DEFAULT_INVENTORY[-2:] == ("SIL", "SP")
    assert len(set(DEFAULT_INVENTORY)) == 41
