"""Rendering: mouths land where the background pose says, the blend has no hard edge."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.animate.render import (
    background_index,
    blend_mouth,
    feather_mask,
    render_frames,
)
from toolkit.data.database import Database
from toolkit.data.pose import pose_matrix


def _db(images, background, poses):
    n = len(images)
    return Database(images=images, os=np.zeros(n), fn=np.arange(n), phone=np.zeros(n),
                    geometry=np.ones((n, 2)), fps=25.0, sequence_names=["s"],
                    sequence_texts=["t"], background=background, background_mouth=poses)


def _dot_mouth(size=17, du=0, dv=0):
    img = np.zeros((size, size, 3), np.uint8)
    c = (size - 1) // 2
    img[c + dv, c + du] = 255
    return img


def _peak(frame):
    g = frame[..., 0].astype(float)
    y, x = np.unravel_index(np.argmax(g), g.shape)
    return x, y


@pytest.mark.parametrize("pose", [(40.0, 30.0, 1.0, 0.0), (55.0, 48.0, 2.0, 0.0),
                                  (37.5, 41.0, 1.5, 0.4)])
def test_mouth_centre_lands_on_the_background_mouth_centre(pose):
    bg = np.zeros((1, 80, 96, 3), np.uint8)
    db = _db(_dot_mouth()[None], bg, np.array([pose], np.float32))
    out = render_frames(db, [0], match_colour=False)
    x, y = _peak(out[0])
    assert abs(x - pose[0]) <= 1 and abs(y - pose[1]) <= 1


def test_rotation_is_counter_clockwise_and_scale_is_background_pixels_per_mouth_pixel():
    bg = np.zeros((1, 100, 100, 3), np.uint8)
    angle = np.pi / 2  # a quarter turn counter-clockwise: right goes up
    mouth = _dot_mouth(size=21, du=8)  # a dot 8 pixels right of centre
    # the feather mask fades the dot at the rim, so use a hard-edged blend for this check
    M = pose_matrix((50, 50, 2.0, angle), (21, 21))
    np.testing.assert_allclose(M @ [10 + 8, 10, 1], [50, 50 - 16], atol=1e-9)
    frame = blend_mouth(bg[0], mouth, (50, 50, 2.0, angle),
                        np.ones((21, 21), np.float32), match_colour=False)
    x, y = _peak(frame)
    assert abs(x - 50) <= 1 and abs(y - 34) <= 1


def test_blend_has_no_hard_edge_across_the_mask_border():
    # a mouth much brighter than the face: with a hard mask the step would be 120 grey levels
    size = 64
    mouth = np.full((1, size, size, 3), 200, np.uint8)
    bg = np.full((1, 120, 120, 3), 80, np.uint8)
    db = _db(mouth, bg, np.array([[59.5, 59.5, 1.0, 0.0]], np.float32))
    frame = render_frames(db, [0], match_colour=False)[0].astype(float)
    step = 120.0
    gx = np.abs(np.diff(frame[..., 0], axis=1)).max()
    gy = np.abs(np.diff(frame[..., 0], axis=0)).max()
    # smoothstep over 0.35 * 32 px: steepest slope 1.5 / 11.2 of the step per pixel
    assert max(gx, gy) < 0.2 * step
    assert frame[60, 60, 0] == 200  # the inside is the mouth itself
    assert frame[60, 60 - 33, 0] == 80  # outside the ellipse the face is untouched
    hard = blend_mouth(bg[0], mouth[0], (59.5, 59.5, 1, 0), np.ones((size, size), np.float32),
                       match_colour=False).astype(float)
    assert np.abs(np.diff(hard[..., 0], axis=1)).max() >= 0.9 * step  # the check can fail


def test_colour_matching_hides_an_illumination_difference():
    # a textured face and the same texture 40 grey levels brighter in the mouth sample
    rng = np.random.default_rng(0)
    tex = rng.integers(90, 110, size=(120, 120, 3)).astype(np.uint8)
    mouth = np.clip(tex[28:92, 28:92].astype(int) + 40, 0, 255).astype(np.uint8)
    db = _db(mouth[None], tex[None], np.array([[59.5, 59.5, 1.0, 0.0]], np.float32))
    matched = render_frames(db, [0], match_colour=True)[0].astype(float)
    plain = render_frames(db, [0], match_colour=False)[0].astype(float)
    assert np.abs(plain - tex).max() >= 35
    assert np.abs(matched - tex).max() <= 3


def test_feather_mask_is_one_inside_zero_at_the_rim_and_monotone():
    m = feather_mask(32, 48, feather=0.3)
    assert m.shape == (32, 48) and m.dtype == np.float32
    assert m[15:17, 23:25].min() == pytest.approx(1.0)
    assert m[0, 0] == 0 and m[0, :].max() < 0.2 and m[:, 0].max() < 0.2
    row = m[16, 24:]
    assert (np.diff(row) <= 1e-7).all()
    with pytest.raises(ValueError, match="feather"):
        feather_mask(8, 8, feather=0)


def test_background_ping_pongs_without_repeating_a_frame():
    idx = background_index(np.arange(12), 4)
    assert idx.tolist() == [0, 1, 2, 3, 2, 1, 0, 1, 2, 3, 2, 1]
    assert (np.abs(np.diff(idx)) == 1).all()
    assert background_index(np.arange(3), 1).tolist() == [0, 0, 0]
    assert background_index(np.arange(2), 4).tolist() == [0, 1]


def test_render_uses_the_ping_pong_background_and_start_frame():
    m = 3
    bg = np.stack([np.full((40, 40, 3), 10 * (k + 1), np.uint8) for k in range(m)])
    poses = np.tile(np.array([[20, 20, 0.5, 0]], np.float32), (m, 1))
    mouth = np.full((1, 16, 16, 3), 250, np.uint8)
    db = _db(mouth, bg, poses)
    out = render_frames(db, [0] * 6, start_frame=1)
    assert out.shape == (6, 40, 40, 3) and out.dtype == np.uint8
    corner = out[:, 0, 0, 0].tolist()
    assert corner == [20, 30, 20, 10, 20, 30]  # frames 1, 2, 1, 0, 1, 2


def test_render_without_background_uses_a_plain_canvas():
    from toolkit.testing import random_database

    db = random_database(n_sequences=1, frames=5, size=16)
    out = render_frames(db, [0, 1, 2])
    assert out.shape == (3, 32, 32, 3)
    # the centre is the mouth sample's centre
    np.testing.assert_allclose(out[:, 15:17, 15:17].astype(float).mean(axis=(1, 2)),
                               db.images[[0, 1, 2], 7:9, 7:9].astype(float).mean(axis=(1, 2)),
                               atol=25)


def test_render_rejects_indices_out_of_range():
    from toolkit.testing import random_database

    db = random_database(n_sequences=1, frames=5, size=8)
    with pytest.raises(IndexError, match="out of range"):
        render_frames(db, [0, 5])


def test_database_mask_covers_the_moving_mouth_and_leaves_out_still_nostrils():
    from toolkit.animate.render import database_mask

    rng = np.random.default_rng(1)
    n, size = 40, 32
    images = np.full((n, size, size, 3), 180, np.uint8)
    heights = rng.uniform(2, 10, n)
    yy, xx = np.mgrid[0:size, 0:size]
    for k, hgt in enumerate(heights):
        # an elliptical opening 16 px wide, centred on (15.5, 20)
        inside = ((xx - 15.5) / 8) ** 2 + ((yy - 20) / (hgt / 2)) ** 2 <= 1
        images[k][inside] = 60
        images[k, 4:6, 11:13] = 40  # nostrils that never move
        images[k, 4:6, 19:21] = 40
    db = Database(images=images, os=np.zeros(n), fn=np.arange(n), phone=np.zeros(n),
                  geometry=np.stack([heights, np.full(n, 16.0)], 1), fps=25.0,
                  sequence_names=["s"], sequence_texts=["t"])
    m = database_mask(db, feather=0.35)
    assert m.shape == (size, size)
    widest = ((xx - 15.5) / 8) ** 2 + ((yy - 20) / 5) ** 2 <= 1
    assert m[widest].min() > 0.95  # every opening is fully the sample
    assert m[4:6, 11:13].max() == 0 and m[4:6, 19:21].max() == 0  # the nostrils are the face
    assert m[0].max() == 0 and m[-1].max() == 0 and m[:, 0].max() == 0  # rim inside the image


def test_database_mask_falls_back_to_the_inscribed_ellipse_without_articulation():
    from toolkit.animate.render import database_mask

    n = 10
    db = _db(np.full((n, 16, 16, 3), 100, np.uint8), None, None)
    np.testing.assert_array_equal(database_mask(db), feather_mask(16, 16))
