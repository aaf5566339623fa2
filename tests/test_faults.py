"""Damaged inputs through the command line: a truncated or partly copied database is the same
one-line error, exit status 2, in every command that reads one."""

from __future__ import annotations

import pytest

from toolkit.cli import main
from toolkit.data.database import load_database
from toolkit.errors import DatabaseError

COMMANDS = {
    "corpus info": ["corpus", "info", "{db}"],
    "select": ["select", "--db", "{db}", "--sequence", "0", "--features", "pca"],
    "animate": ["animate", "--db", "{db}", "--text", "mama", "--out", "{tmp}/x.mp4",
                "--features", "pca"],
    "features fit": ["features", "fit", "--db", "{db}", "--features", "pca"],
    "compare": ["compare", "--db", "{db}", "--features", "pca", "--selectors", "greedy",
                "--out", "{tmp}/cmp"],
}


@pytest.fixture
def good_db(tmp_path, random_db):
    return random_db.save(tmp_path / "good.h5")


def _truncated(good, tmp_path, fraction=0.6):
    data = good.read_bytes()
    bad = tmp_path / "cut.h5"
    bad.write_bytes(data[: int(len(data) * fraction)])
    return bad, len(data)


def _holed(good, tmp_path):
    """A copy of the right size whose middle never arrived (zeros, as a sparse copy leaves)."""
    data = bytearray(good.read_bytes())
    n = len(data)
    data[n // 4: 3 * n // 4] = bytes(3 * n // 4 - n // 4)
    bad = tmp_path / "holes.h5"
    bad.write_bytes(bytes(data))
    return bad


def test_a_truncated_database_says_how_much_of_it_is_there(good_db, tmp_path):
    bad, size = _truncated(good_db, tmp_path)
    with pytest.raises(DatabaseError) as e:
        load_database(bad)
    assert str(e.value) == (f"{bad}: the database file is truncated or damaged "
                            f"({int(size * 0.6)} of its {size} bytes are there); copy it "
                            "again or rebuild it")


def test_a_partly_copied_database_is_damaged_not_a_traceback(good_db, tmp_path):
    bad = _holed(good_db, tmp_path)
    with pytest.raises(DatabaseError, match=r"holes\.h5: the database file is truncated or "
                       r"damaged \(.+\); copy it again or rebuild it$"):
        load_database(bad)


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_command_reports_a_truncated_database_in_one_line(good_db, tmp_path, capsys,
                                                                monkeypatch, command):
    monkeypatch.chdir(tmp_path)
    bad, _ = _truncated(good_db, tmp_path)
    argv = [a.format(db=bad, tmp=tmp_path) for a in COMMANDS[command]]
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err
    assert err.startswith(f"toolkit: error: {bad}: the database file is truncated or damaged")
    assert err.count("\n") == 1 and "Traceback" not in err + captured.out
    assert not (tmp_path / "x.mp4").exists() and not (tmp_path / "cmp").exists()
