"""Side-by-side tiles: every tile is its own selection on the same background frames, in
step, where the layout says, with its labels; one unlabelled native tile is the rendering
itself (the survey's clips)."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.animate.render import (
    CONTROLS_MARGIN,
    Tile,
    iter_frames,
    iter_tiles,
    sequence_audio,
    tile_geometry,
    write_tiles,
)
from toolkit.video import read_mp4


@pytest.fixture
def tiles(small_corpus):
    db = small_corpus
    rec = db.sequence_indices(0)[:12]
    rng = np.random.default_rng(0)
    return [Tile("recording", rec), Tile("a/viterbi", rng.choice(len(db), 12)),
            Tile("b/greedy", rng.choice(len(db), 12))]


def test_each_tile_shows_its_own_rendering_where_the_layout_puts_it(small_corpus, tiles):
    import cv2

    db = small_corpus
    geo = tile_geometry(db, len(tiles), size=256)
    out = list(iter_tiles(db, tiles, size=256))
    assert len(out) == 12
    assert out[0].shape == (geo["height"], geo["width"], 3)
    assert geo["height"] % 2 == 0 and geo["width"] % 2 == 0
    H, W = db.background.shape[1:3]
    assert max(geo["tile_width"], geo["tile_height"]) == 256
    assert geo["tile_width"] / geo["tile_height"] == pytest.approx(W / H, rel=0.01)
    tw, th = geo["tile_width"], geo["tile_height"]
    for tile, (x, y) in zip(tiles, geo["origins"]):
        want = [cv2.resize(f, (tw, th), interpolation=cv2.INTER_LINEAR)
                for f in iter_frames(db, tile.indices)]
        for k in (0, 7):
            np.testing.assert_array_equal(out[k][y:y + th, x:x + tw], want[k])
    # the tiles are aligned: one row, same top edge, equal spacing
    ys = {y for _, y in geo["origins"]}
    xs = [x for x, _ in geo["origins"]]
    assert len(ys) == 1 and len(set(np.diff(xs))) == 1
    # titles above and captions below are drawn (dark pixels in the white bands)
    x, y = geo["origins"][1]
    assert out[0][y - geo["top"]:y, x:x + tw].min() < 100
    assert out[0][y + th:y + th + geo["bottom"], x:x + tw].min() < 130
    # the strip for a player's controls stays blank
    assert (out[0][-CONTROLS_MARGIN:] == 255).all()


def test_captions_change_with_the_sample_shown(small_corpus, tiles):
    db = small_corpus
    geo = tile_geometry(db, len(tiles), size=256)
    out = list(iter_tiles(db, tiles, size=256))
    x, y = geo["origins"][1]
    band = slice(y + geo["tile_height"], y + geo["tile_height"] + geo["bottom"])
    # tile 1 shows random samples: its caption differs between frames 0 and 1
    assert (out[0][band, x:x + geo["tile_width"]] != out[1][band, x:x + geo["tile_width"]]).any()


def test_more_tiles_wrap_onto_balanced_rows(small_corpus):
    db = small_corpus
    g5 = tile_geometry(db, 5, size=64, columns=4)
    assert (g5["rows"], g5["columns"]) == (2, 3)
    g7 = tile_geometry(db, 7, size=64, columns=4)
    assert (g7["rows"], g7["columns"]) == (2, 4)
    assert g7["origins"][4][0] == g7["origins"][0][0]  # the second row starts under the first


def test_one_native_unlabelled_tile_is_the_rendering_itself(small_corpus):
    db = small_corpus
    idx = db.sequence_indices(1)[:6]
    got = list(iter_tiles(db, [Tile("", idx)], size=None, labels=False))
    want = list(iter_frames(db, idx))
    np.testing.assert_array_equal(np.stack(got), np.stack(want))


def test_tiles_of_different_lengths_or_none_are_refused(small_corpus):
    db = small_corpus
    with pytest.raises(ValueError, match="same number of frames"):
        list(iter_tiles(db, [Tile("a", np.arange(3)), Tile("b", np.arange(4))]))
    with pytest.raises(ValueError, match="no tiles"):
        list(iter_tiles(db, []))


class Speaking:
    """A database that keeps a sound per sequence: a click at one second into each."""

    def __init__(self, db, rate=16000):
        self._db, self.rate = db, rate

    def __getattr__(self, name):
        return getattr(self._db, name)

    def __len__(self):
        return len(self._db)

    def sequence_audio(self, os_):
        a = np.zeros(3 * self.rate, np.float32)
        t = np.arange(int(0.2 * self.rate)) / self.rate
        a[self.rate:self.rate + len(t)] = 0.5 * np.sin(2 * np.pi * 600 * t)
        return a, self.rate


def test_the_sound_is_cut_to_the_video_and_in_sync_with_it(small_corpus, tmp_path):
    db = Speaking(small_corpus)
    assert sequence_audio(small_corpus, 0) == (None, None)  # today's databases keep none
    samples, rate = sequence_audio(db, 0)
    idx = small_corpus.sequence_indices(0)[:50]  # 2 s at 25 fps
    info = write_tiles(tmp_path / "s.webm", db, [Tile("recording", idx)], audio=samples,
                       sample_rate=rate, size=64)
    back = read_mp4(tmp_path / "s.webm", with_frames=False)
    assert info["bytes"] == (tmp_path / "s.webm").stat().st_size
    fps = small_corpus.fps
    assert back["n_frames"] == 50
    assert abs(len(back["audio"]) / back["sample_rate"] - 50 / fps) < 1 / fps
    env = np.abs(back["audio"])
    onset = np.flatnonzero(env > 0.1)[0] / back["sample_rate"]
    assert abs(onset - 1.0) < 0.5 / fps  # the click is where the recording has it
