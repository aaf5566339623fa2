"""The pose of a mouth in a frame (toolkit.data.pose): one matrix for ingest, the renderer and
the built-in speaker, equal to each of the three that were written before it, and a mouth
cut out and pasted back lands where it came from."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.data.pose import pose_matrix, to_image, to_normalised


# The three matrices the toolkit had before toolkit.data.pose, verbatim, as references.
def _old_ingest_pose_matrix(pose, size: int):
    cx, cy, s, a = (float(v) for v in pose)
    u0 = (size - 1) / 2.0
    ca, sa = s * np.cos(a), s * np.sin(a)
    return np.array([[ca, sa, cx - ca * u0 - sa * u0],
                     [-sa, ca, cy + sa * u0 - ca * u0]])


def _old_render_mouth_transform(pose, mouth_shape):
    cx, cy, s, a = (float(x) for x in pose)
    h, w = mouth_shape[:2]
    c, sn = s * np.cos(a), s * np.sin(a)
    lin = np.array([[c, sn], [-sn, c]])
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    return np.hstack([lin, (np.array([cx, cy]) - lin @ centre)[:, None]])


def _old_speaker_pose_matrix(pose, size: int):
    pose = np.atleast_2d(np.asarray(pose, dtype=float))
    cx, cy, sc, a = pose.T
    c0 = (size - 1) / 2.0
    m = np.empty((len(pose), 2, 3))
    m[:, 0, 0] = sc * np.cos(a)
    m[:, 0, 1] = sc * np.sin(a)
    m[:, 1, 0] = -sc * np.sin(a)
    m[:, 1, 1] = sc * np.cos(a)
    m[:, 0, 2] = cx - m[:, 0, 0] * c0 - m[:, 0, 1] * c0
    m[:, 1, 2] = cy - m[:, 1, 0] * c0 - m[:, 1, 1] * c0
    return m


def _poses(n=50, seed=0):
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(-50, 300, n), rng.uniform(-50, 300, n),
                     rng.uniform(0.2, 5.0, n), rng.uniform(-np.pi, np.pi, n)], axis=1)


@pytest.mark.parametrize("size", [8, 17, 32, 64])
def test_one_matrix_equals_each_of_the_three_old_ones(size):
    poses = _poses(seed=size)
    batch = pose_matrix(poses, size)
    assert batch.shape == (len(poses), 2, 3)
    np.testing.assert_array_equal(batch, _old_speaker_pose_matrix(poses, size))
    for pose, m in zip(poses, batch):
        one = pose_matrix(pose, size)
        assert one.shape == (2, 3)
        np.testing.assert_allclose(one, m, rtol=0, atol=1e-12)
        np.testing.assert_allclose(one, _old_ingest_pose_matrix(pose, size), rtol=0, atol=1e-12)
        np.testing.assert_allclose(pose_matrix(pose, (size, size, 3)),
                                   _old_render_mouth_transform(pose, (size, size)),
                                   rtol=0, atol=1e-12)


def test_non_square_mouths_use_each_axis_centre():
    pose = (40.0, 30.0, 1.5, 0.3)
    np.testing.assert_allclose(pose_matrix(pose, (21, 33)),
                               _old_render_mouth_transform(pose, (21, 33)), atol=1e-12)
    # the image centre ((w-1)/2, (h-1)/2) lands on (cx, cy)
    np.testing.assert_allclose(pose_matrix(pose, (21, 33)) @ [16, 10, 1], [40, 30], atol=1e-12)
    n = np.array([0 + 0j, 32 + 20j, 16 + 10j])
    z = to_image(n, pose, (21, 33))
    m = pose_matrix(pose, (21, 33))
    np.testing.assert_allclose(z.real + 1j * z.imag,
                               (m @ np.stack([n.real, n.imag, np.ones(3)]))[0]
                               + 1j * (m @ np.stack([n.real, n.imag, np.ones(3)]))[1], atol=1e-12)
    np.testing.assert_allclose(to_normalised(z, pose, (21, 33)), n, atol=1e-12)


def test_a_pose_must_have_four_numbers():
    with pytest.raises(ValueError, match=r"\(cx, cy, scale, angle\)"):
        pose_matrix([1.0, 2.0, 3.0], 16)


def test_the_three_call_sites_agree_a_mouth_cut_out_and_pasted_back_returns():
    """ingest cuts with the matrix, the renderer pastes with it, the speaker paints with it."""
    cv2 = pytest.importorskip("cv2")
    from toolkit.animate.render import blend_mouth
    from toolkit.ingest.pose import warp_mouth

    size, F = 32, 128
    rng = np.random.default_rng(4)
    mouth = cv2.GaussianBlur(rng.integers(0, 256, (size, size, 3), dtype=np.uint8), (0, 0), 1.5)
    for pose in [(64.0, 70.0, 1.6, 0.0), (58.3, 66.1, 2.1, 0.35), (70.0, 60.0, 1.3, -0.6)]:
        frame = np.zeros((F, F, 3), np.uint8)
        pasted = blend_mouth(frame, mouth, pose, np.ones((size, size), np.float32),
                             match_colour=False)
        back = warp_mouth(pasted, pose, size).astype(float)
        inner = slice(3, size - 3)  # the rim is resampled against the black frame
        err = np.abs(back[inner, inner] - mouth[inner, inner].astype(float))
        assert err.mean() < 6.0, (pose, err.mean())


    # the speaker draws a jittered mouth through the matrix: warping the unjittered mouth
    # with the same matrix gives the same picture (up to anti-aliasing)
    from toolkit.speaker.articulation import NEUTRAL
    from toolkit.speaker.render import jitter_pose, render_clean

    params = np.array([NEUTRAL]) + [[0.5, 0.3, 0.0, 0.2, 0.0, 0.0]]
    plain, _ = render_clean(params, size)
    jitter = np.array([[2.5, 1.5, 1.15, 0.25]])
    drawn, _ = render_clean(params, size, jitter=jitter)
    pose = jitter_pose(jitter, size)[0]

    def off(pose):
        warped = cv2.warpAffine(plain[0], pose_matrix(pose, size), (size, size),
                                flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return np.abs(warped.astype(float) - drawn[0])[4:-4, 4:-4].mean()

    mirrored = pose * [1, 1, 1, -1]  # the other rotation sense: what the test must tell apart
    not_moved = np.abs(plain[0].astype(float) - drawn[0])[4:-4, 4:-4].mean()
    assert off(pose) < 0.3 * min(not_moved, off(mirrored)), (off(pose), not_moved)
