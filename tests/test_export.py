"""Selections exported for other tools: JSON (versioned) and TSV read back to exactly the
path's values, from `toolkit select` and `toolkit animate`; `animate --frames` writes the
rendered frames as numbered PNGs and never writes over a folder it was not told to."""

from __future__ import annotations

import json

import numpy as np
import pytest

from toolkit.cli import main
from toolkit.data.phones import viseme_of
from toolkit.errors import ToolkitError
from toolkit.selection.export import (
    COLUMNS,
    SCHEMA,
    SCHEMA_VERSION,
    ExportError,
    read_selection,
    write_selection,
)


@pytest.fixture(scope="module")
def selection(small_corpus):
    from toolkit.features import fit_feature_space
    from toolkit.selection import synthesise
    from toolkit.selection.targets import targets_from_alignment

    db = small_corpus
    os_ = 2
    space = fit_feature_space(db, "pca", exclude_os=(os_,), progress=False)
    targets = targets_from_alignment(db.alignment(os_), db.fps, db.inventory,
                                     n_frames=len(db.sequence_indices(os_)))
    path = synthesise(db, space.features, targets=targets, exclude_os=(os_,))
    return db, path, targets, space


def _assert_equals_path(frames, db, path, targets):
    assert [r["frame"] for r in frames] == list(range(len(path)))
    assert [r["time"] for r in frames] == [t / db.fps for t in range(len(path))]
    assert [r["phone"] for r in frames] == targets.labels
    assert [r["viseme"] for r in frames] == [viseme_of(p) for p in targets.labels]
    np.testing.assert_array_equal([r["sample"] for r in frames], path.indices)
    assert [r["sequence"] for r in frames] == [db.sequence_names[o] for o in path.os]
    np.testing.assert_array_equal([r["source_frame"] for r in frames], path.fn)
    np.testing.assert_array_equal([r["mouth_height"] for r in frames],
                                  db.geometry[path.indices, 0].astype(float))
    np.testing.assert_array_equal([r["mouth_width"] for r in frames],
                                  db.geometry[path.indices, 1].astype(float))
    for part in ("tc", "g", "f", "cc"):
        np.testing.assert_array_equal([r[part] for r in frames], getattr(path, part))
    total = np.array([r["total"] for r in frames])
    np.testing.assert_array_equal(total, path.alpha_t * path.tc + path.alpha_c * path.cc)
    assert total.sum() == pytest.approx(path.total, rel=1e-9)


@pytest.mark.parametrize("suffix", [".json", ".tsv"])
def test_an_export_reads_back_to_exactly_the_path(tmp_path, selection, suffix):
    db, path, targets, _ = selection
    f = write_selection(tmp_path / f"sel{suffix}", db, path, targets, source={"sequence": "x"})
    back = read_selection(f)
    assert back["columns"] == list(COLUMNS)
    _assert_equals_path(back["frames"], db, path, targets)
    if suffix == ".json":
        assert (back["schema"], back["schema_version"]) == (SCHEMA, SCHEMA_VERSION)
        assert back["fps"] == db.fps and back["n_frames"] == len(path)
        assert back["total"] == path.total and back["selector"] == path.selector
        assert back["database"]["content_hash"] == db.content_hash
        assert back["source"] == {"sequence": "x"}
    else:
        header = f.read_text().splitlines()[0]
        assert header.split("\t") == list(COLUMNS)


def test_toolkit_select_exports_what_it_selected(tmp_path, small_corpus_path, selection):
    db, path, targets, _ = selection
    name = db.sequence_names[2]
    for suffix in (".json", ".tsv"):
        out = tmp_path / f"sel{suffix}"
        assert main(["select", "--db", str(small_corpus_path), "--sequence", name,
                     "--features", "pca", "--export", str(out)]) == 0
        _assert_equals_path(read_selection(out)["frames"], db, path, targets)
    assert json.loads((tmp_path / "sel.json").read_text())["source"] == \
        {"sequence": name, "features": "pca", "held_out": True}


def test_bad_exports_are_one_line_errors(tmp_path, selection, capsys, small_corpus_path):
    db, path, targets, _ = selection
    with pytest.raises(ExportError, match=r"sel\.csv: export a selection as \.json or \.tsv"):
        write_selection(tmp_path / "sel.csv", db, path, targets)
    assert main(["select", "--db", str(small_corpus_path), "--sequence", "0",
                 "--export", str(tmp_path / "x.txt")]) == 2
    assert "x.txt: export a selection as .json or .tsv" in capsys.readouterr().err
    (tmp_path / "other.json").write_text(json.dumps({"schema": "toolkit.results"}))
    with pytest.raises(ExportError, match="not a toolkit selection export"):
        read_selection(tmp_path / "other.json")
    (tmp_path / "old.json").write_text(json.dumps({"schema": SCHEMA, "schema_version": 99}))
    with pytest.raises(ExportError, match="version 99, this toolkit reads 1"):
        read_selection(tmp_path / "old.json")
    (tmp_path / "bad.tsv").write_text("frame\ttime\n0\t0.0\n")
    with pytest.raises(ExportError, match="the header must be the columns"):
        read_selection(tmp_path / "bad.tsv")
    with pytest.raises(ExportError, match="no such selection export"):
        read_selection(tmp_path / "none.tsv")
    with pytest.raises(ExportError, match="the path has"):
        write_selection(tmp_path / "s.json", db, path, targets.__class__(
            targets.phone[:-1], targets.fps, targets.inventory))


@pytest.fixture(scope="module")
def animated(small_corpus, tmp_path_factory):
    from toolkit.animate.pipeline import animate

    out = tmp_path_factory.mktemp("anim")
    s = animate("Bob and Pam bought a mop.", out / "demo.mp4", db=small_corpus,
                features="pca", progress=False, export=out / "sel.tsv",
                frames=out / "frames")
    return s, out


def test_animate_exports_the_selection_and_writes_every_frame_as_png(animated, small_corpus):
    import cv2

    from toolkit.animate.render import iter_frames

    s, out = animated
    frames = read_selection(out / "sel.tsv")["frames"]
    assert [r["sample"] for r in frames] == s["indices"]
    assert [r["phone"] for r in frames] == s["frame_phones"]
    pngs = sorted((out / "frames").iterdir())
    assert [p.name for p in pngs] == [f"frame_{k:06d}.png" for k in range(s["frames"])]
    want = list(iter_frames(small_corpus, s["indices"]))
    for k in (0, len(pngs) // 2, len(pngs) - 1):
        got = cv2.cvtColor(cv2.imread(str(pngs[k])), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(got, want[k])  # PNG is lossless


def test_frames_never_go_into_a_folder_with_files_unless_told(tmp_path, small_corpus):
    from toolkit.animate.pipeline import animate, frames_folder

    folder = tmp_path / "frames"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    with pytest.raises(ToolkitError, match="not empty; name a new or empty folder, or pass "
                                           "--overwrite"):
        animate("Bob.", tmp_path / "a.mp4", db=small_corpus, features="pca", progress=False,
                frames=folder)
    assert not (tmp_path / "a.mp4").exists()  # refused before any work
    (tmp_path / "file").write_text("x")
    with pytest.raises(ToolkitError, match="this is a file, not a folder"):
        frames_folder(tmp_path / "file")
    # --overwrite: this animation's frames, stale frames of a longer one gone, notes kept
    for k in range(500, 503):
        (folder / f"frame_{k:06d}.png").write_bytes(b"old")
    s = animate("Bob.", tmp_path / "a.mp4", db=small_corpus, features="pca", progress=False,
                frames=folder, overwrite_frames=True)
    names = sorted(p.name for p in folder.iterdir())
    assert names == [f"frame_{k:06d}.png" for k in range(s["frames"])] + ["notes.txt"]
    assert s["stale_frames_removed"] == 3
    assert (folder / "notes.txt").read_text() == "mine"
