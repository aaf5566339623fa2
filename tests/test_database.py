"""The HDF5 mouth database: round trip, checks on load, atomic writes, summary."""

from __future__ import annotations

import hashlib
import json

import h5py
import numpy as np
import pytest

from toolkit.data.database import SCHEMA_VERSION, Database, load_database
from toolkit.errors import DatabaseError
from toolkit.testing import random_database


def _sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_save_load_round_trip_keeps_every_array(tmp_path, random_db):
    db = random_db
    db.background = np.zeros((3, 40, 40, 3), np.uint8)
    db.background_mouth = np.tile(np.array([[20, 25, 1.5, 0.0]], np.float32), (3, 1))
    db.articulation = np.random.default_rng(0).random((len(db), 3)).astype(np.float32)
    db.articulation_names = ("jaw", "spread", "round")
    db.segments = {"os": np.array([0]), "start": np.array([0.0]), "end": np.array([1.6]),
                   "phone": np.array([db.inventory.index("AA")])}
    path = db.save(tmp_path / "db.h5")
    back = load_database(path)
    for name in ("images", "os", "fn", "phone", "geometry", "articulation", "background",
                 "background_mouth"):
        np.testing.assert_array_equal(getattr(back, name), getattr(db, name), err_msg=name)
    assert back.fps == db.fps
    assert back.inventory == db.inventory
    assert back.sequence_names == db.sequence_names
    assert back.sequence_texts == db.sequence_texts
    assert back.articulation_names == db.articulation_names
    assert back.provenance == db.provenance
    assert back.content_hash == db.content_hash
    assert back.alignment(0).phones == ["AA"]


def test_alignment_falls_back_to_frame_labels(random_db):
    a = random_db.alignment(1)
    idx = random_db.sequence_indices(1)
    assert a.sample(random_db.fps) == list(random_db.phones[idx])


def test_content_hash_changes_with_the_images(random_db):
    other = random_database()
    assert other.content_hash == random_db.content_hash
    other.images = other.images.copy()
    other.images[0, 0, 0, 0] ^= 1
    other.__dict__.pop("content_hash", None)
    assert other.content_hash != random_db.content_hash


def test_the_file_is_readable_without_the_toolkit(tmp_path, random_db):
    # Other tools read the file with plain h5py: datasets and attributes as documented.
    path = random_db.save(tmp_path / "db.h5")
    with h5py.File(path, "r") as f:
        assert f.attrs["schema"] == "toolkit.mouthdb"
        assert f.attrs["schema_version"] == SCHEMA_VERSION
        assert f["images"].shape == random_db.images.shape
        assert f["images"].dtype == np.uint8
        inv = json.loads(f.attrs["phone_inventory"])
        assert inv[f["phone"][0]] == random_db.phones[0]
        assert json.loads(f["geometry"].attrs["names"]) == ["mouth_height", "mouth_width"]


# --- bad files ----------------------------------------------------------------------
def _edit(path, fn):
    with h5py.File(path, "r+") as f:
        fn(f)


def test_not_hdf5(tmp_path):
    p = tmp_path / "x.h5"
    p.write_text("hello")
    with pytest.raises(DatabaseError, match="not an HDF5 file"):
        load_database(p)


def test_missing_file_says_how_to_make_one(tmp_path):
    with pytest.raises(DatabaseError, match="no such database file.*toolkit corpus make"):
        load_database(tmp_path / "none.h5")


def test_foreign_hdf5(tmp_path):
    p = tmp_path / "x.h5"
    with h5py.File(p, "w") as f:
        f["data"] = [1, 2, 3]
    with pytest.raises(DatabaseError, match="without the 'toolkit.mouthdb' schema"):
        load_database(p)


def test_wrong_schema_version(tmp_path, random_db):
    p = random_db.save(tmp_path / "db.h5")
    _edit(p, lambda f: f.attrs.__setitem__("schema_version", 99))
    with pytest.raises(DatabaseError, match="schema version 99.*reads version 2"):
        load_database(p)


@pytest.mark.parametrize("key", ["images", "os", "fn", "phone", "geometry", "sequences/name"])
def test_missing_dataset(tmp_path, random_db, key):
    p = random_db.save(tmp_path / "db.h5")
    _edit(p, lambda f: f.__delitem__(key))
    with pytest.raises(DatabaseError, match=f"missing dataset '/{key}'"):
        load_database(p)


def test_arrays_of_different_lengths(tmp_path, random_db):
    p = random_db.save(tmp_path / "db.h5")

    def cut(f):
        fn = f["fn"][()]
        del f["fn"]
        f["fn"] = fn[:-5]
    _edit(p, cut)
    with pytest.raises(DatabaseError, match=r"different lengths: images=160, os=160, fn=155"):
        load_database(p)


def test_phone_outside_inventory(tmp_path, random_db):
    p = random_db.save(tmp_path / "db.h5")
    _edit(p, lambda f: f["phone"].__setitem__(3, 77))
    with pytest.raises(DatabaseError, match="phone label index 77 is outside the phone inventory"):
        load_database(p)


def test_fn_not_increasing(tmp_path, random_db):
    p = random_db.save(tmp_path / "db.h5")
    _edit(p, lambda f: f["fn"].__setitem__(10, 3))
    with pytest.raises(DatabaseError, match=r"fn is not increasing inside sequence 0 \(seq000\)"):
        load_database(p)


def test_os_beyond_the_named_sequences(tmp_path, random_db):
    p = random_db.save(tmp_path / "db.h5")
    _edit(p, lambda f: f["os"].__setitem__(0, 9))
    with pytest.raises(DatabaseError, match="os values range"):
        load_database(p)


def test_interrupted_write_leaves_the_old_file(tmp_path, random_db, monkeypatch):
    p = random_db.save(tmp_path / "db.h5")
    before = _sha(p)
    other = random_database(seed=5)

    def boom(*a, **k):
        raise OSError("disk full (simulated)")
    monkeypatch.setattr(h5py.Group, "create_group", boom)
    with pytest.raises(OSError, match="simulated"):
        other.save(p)
    assert _sha(p) == before
    assert [x.name for x in tmp_path.iterdir()] == ["db.h5"]  # no temporary file left


def test_invalid_in_memory_database_is_refused():
    db = random_database()
    with pytest.raises(DatabaseError, match="images must be uint8"):
        Database(images=db.images.astype(float), os=db.os, fn=db.fn, phone=db.phone,
                 geometry=db.geometry, fps=25, sequence_names=db.sequence_names,
                 sequence_texts=db.sequence_texts)
    with pytest.raises(DatabaseError, match="fps must be a positive number"):
        Database(images=db.images, os=db.os, fn=db.fn, phone=db.phone,
                 geometry=db.geometry, fps=0, sequence_names=db.sequence_names,
                 sequence_texts=db.sequence_texts)


def test_summary_counts_phones_and_flags_rare_ones(random_db):
    s = random_db.summary(few=50)
    assert s["samples"] == 160 and s["sequences"] == 4
    assert s["minutes"] == pytest.approx(160 / 25 / 60)
    assert sum(s["phones"].values()) == 160
    assert "ZH" in s["few_samples"]  # never used by random_database
    assert all(s["phones"][p] < 50 for p in s["few_samples"])


def test_sequence_lookup_by_name_and_number(random_db):
    assert random_db.sequence_id("seq002") == 2
    assert random_db.sequence_id(3) == 3
    with pytest.raises(DatabaseError, match="no sequence 'nope'.*4 sequences"):
        random_db.sequence_id("nope")
