"""Targets from alignments and from TTS phone sequences."""

import numpy as np
import pytest

from toolkit.data.alignment import Alignment
from toolkit.data.phones import DEFAULT_INVENTORY as INV
from toolkit.errors import AlignmentError
from toolkit.selection.targets import (
    Targets,
    targets_from_alignment,
    targets_from_phones,
)


def test_alignment_is_sampled_by_frame_centres():
    al = Alignment([0.0, 0.1, 0.18], [0.1, 0.18, 0.3], ["SIL", "M", "AA"])
    t = targets_from_alignment(al, 25.0, INV)
    # centres 0.02, 0.06, 0.10, 0.14, 0.18, 0.22, 0.26, 0.30(rounded count: 0.3*25 = 7.5 -> 8)
    assert t.labels == ["SIL", "SIL", "M", "M", "AA", "AA", "AA", "AA"]
    assert t.fps == 25.0 and len(t) == 8 and t.duration == pytest.approx(0.32)
    assert len(targets_from_alignment(al, 25.0, INV, n_frames=5)) == 5


def test_phones_with_durations_equal_the_same_alignment():
    t = targets_from_phones(["sil", "HH", "AH0", "L", "OW1"], [0.1, 0.05, 0.08, 0.06, 0.2],
                            25.0, INV)
    al = Alignment(*np.array([[0, .1], [.1, .15], [.15, .23], [.23, .29], [.29, .49]]).T,
                   ["SIL", "HH", "AH", "L", "OW"])
    assert t.labels == targets_from_alignment(al, 25.0, INV).labels
    assert t.labels[0] == "SIL" and t.labels[-1] == "OW"


def test_context_is_padded_with_silence():
    t = targets_from_phones(["M", "AA"], [0.04, 0.04], 25.0, INV)
    ctx = t.context(2)
    sil, m, aa = INV.index("SIL"), INV.index("M"), INV.index("AA")
    assert ctx.tolist() == [[sil, sil, m, aa, sil], [sil, m, aa, sil, sil]]


@pytest.mark.parametrize("phones,durs,match", [
    (["AA", "M"], [0.1], "2 phones but 1 durations"),
    (["AA", "M"], [0.1, 0.0], r"phone 1 \('M'\) has duration 0.0"),
    (["AA", "M"], [0.1, float("nan")], "durations must be positive"),
    (["AA", "XQ"], [0.1, 0.1], "phone 1 'XQ' is not in the phone inventory"),
    ([], [], "no phones"),
    (["AA"], [0.01], "no target frames"),
])
def test_bad_phone_sequences_name_the_problem(phones, durs, match):
    with pytest.raises(AlignmentError, match=match):
        targets_from_phones(phones, durs, 25.0, INV)


def test_remap_to_another_inventory_by_label():
    t = Targets([INV.index("AA"), INV.index("SIL")], 25.0, INV)
    small = ("SIL", "AA")
    r = t.remap(small)
    assert r.phone.tolist() == [1, 0] and r.labels == t.labels
    with pytest.raises(AlignmentError, match="'M' is not in the database's phone inventory"):
        Targets([INV.index("M")], 25.0, INV).remap(small)


def test_alignment_label_outside_inventory_is_an_error():
    al = Alignment([0.0], [0.2], ["M"], source="x.csv")
    with pytest.raises(AlignmentError, match="x.csv: phone 'M'"):
        targets_from_alignment(al, 25.0, ("SIL", "AA"))
