"""Contact sheets of mouth databases, and the `toolkit corpus make|show` commands."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from toolkit.cli import main
from toolkit.data.database import load_database
from toolkit.errors import ConfigError, DatabaseError
from toolkit.report.sheet import (
    DEFAULT_PHONES,
    LABEL_HEIGHT,
    MIN_TILE,
    ROW_LABEL_WIDTH,
    contact_sheet,
)
from toolkit.speaker import make_corpus


@pytest.fixture(scope="session")
def small_corpus():
    """Twelve seconds of the built-in speaker at 16x16."""
    return make_corpus(None, minutes=0.2, size=16, seed=0)


def read_png(path):
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, f"{path} is not a readable PNG"
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def test_sheet_has_one_row_per_phone_and_per_phone_columns(small_corpus, tmp_path):
    out = contact_sheet(small_corpus, tmp_path / "s.png", phones=["SIL", "M", "AA"],
                        per_phone=4)
    img = read_png(out)
    tile = 16 * int(np.ceil(MIN_TILE / 16))
    assert img.shape == (22 + 3 * (tile + LABEL_HEIGHT), ROW_LABEL_WIDTH + 4 * tile, 3)


def test_sheet_tiles_are_the_database_samples(small_corpus, tmp_path):
    db = small_corpus
    img = read_png(contact_sheet(db, tmp_path / "s.png", phones=["M"], per_phone=50))
    f = int(np.ceil(MIN_TILE / 16))
    members = np.flatnonzero(db.phone == db.phone_index("M"))
    first = img[22:22 + 16 * f:f, ROW_LABEL_WIDTH:ROW_LABEL_WIDTH + 16 * f:f]
    # Every sample is shown when per_phone exceeds the count, in index order.
    np.testing.assert_array_equal(first, db.images[members[0]])


def test_default_phones_are_a_spread_of_visemes(small_corpus, tmp_path):
    from toolkit.data.phones import viseme_of

    assert {viseme_of(p) for p in DEFAULT_PHONES} >= {
        "silence", "bilabial", "labiodental", "dental", "alveolar", "postalveolar", "open",
        "spread", "rounded"}
    img = read_png(contact_sheet(small_corpus, tmp_path / "d.png"))
    tile = 16 * int(np.ceil(MIN_TILE / 16))
    assert img.shape[0] == 22 + len(DEFAULT_PHONES) * (tile + LABEL_HEIGHT)


def test_sheet_is_deterministic_and_seeded(small_corpus, tmp_path):
    a = contact_sheet(small_corpus, tmp_path / "a.png", phones=["SIL"], per_phone=3, seed=1)
    b = contact_sheet(small_corpus, tmp_path / "b.png", phones=["SIL"], per_phone=3, seed=1)
    c = contact_sheet(small_corpus, tmp_path / "c.png", phones=["SIL"], per_phone=3, seed=2)
    assert a.read_bytes() == b.read_bytes() != c.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.png", "c.png"]


def test_phone_without_samples_gets_an_empty_row(small_corpus, tmp_path):
    db = small_corpus
    absent = next(p for p in db.inventory if not (db.phone == db.phone_index(p)).any())
    img = read_png(contact_sheet(db, tmp_path / "e.png", phones=[absent], per_phone=2))
    row = img[22:]
    # No tile: only the "(no samples)" note, nothing right of it.
    assert (row[:, ROW_LABEL_WIDTH + 120:] == 255).all()
    assert (row[:, ROW_LABEL_WIDTH:ROW_LABEL_WIDTH + 120] != 255).any()


def test_unknown_phone_is_an_error_listing_the_inventory(small_corpus, tmp_path):
    with pytest.raises(DatabaseError, match=r"phone 'XX' is not in this database's inventory"):
        contact_sheet(small_corpus, tmp_path / "x.png", phones=["AA", "XX"])
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("per_phone", [0, -2])
def test_per_phone_below_one_is_rejected(small_corpus, tmp_path, per_phone):
    with pytest.raises(ConfigError, match=f"per_phone={per_phone}: a contact sheet needs"):
        contact_sheet(small_corpus, tmp_path / "x.png", per_phone=per_phone)


def test_corpus_make_and_show_commands(tmp_path, capsys):
    db_path, png = tmp_path / "c.h5", tmp_path / "c.png"
    assert main(["corpus", "make", "--out", str(db_path), "--minutes", "0.1", "--size", "16",
                 "--seed", "5"]) == 0
    out = capsys.readouterr().out
    assert "150 samples" in out and "16x16 mouths" in out
    db = load_database(db_path)
    assert len(db) == 150 and db.provenance["seed"] == 5 and db.synthetic
    assert main(["corpus", "show", str(db_path), "--out", str(png), "--phones", "sil,m",
                 "--per-phone", "3"]) == 0
    assert read_png(png).shape[0] == 22 + 2 * (16 * int(np.ceil(MIN_TILE / 16)) + LABEL_HEIGHT)


def test_corpus_make_bad_size_is_a_clean_error(tmp_path, capsys):
    assert main(["corpus", "make", "--out", str(tmp_path / "c.h5"), "--size", "4"]) == 2
    assert "size=4: the mouth image size must be" in capsys.readouterr().err
    assert not (tmp_path / "c.h5").exists()
