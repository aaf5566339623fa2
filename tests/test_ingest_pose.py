"""Unit tests of the ingest geometry: similarity fits, the pose convention, smoothing."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.data.pose import pose_matrix, to_image, to_normalised
from toolkit.ingest.pose import (
    face_template,
    fit_poses,
    fit_similarity,
    lip_geometry,
    mouth_poses,
    smooth_poses,
    usable_background,
    warp_mouth,
)


def test_fit_similarity_recovers_a_known_transform_and_ignores_nan():
    rng = np.random.default_rng(0)
    src = rng.normal(size=8) + 1j * rng.normal(size=8)
    c, t = 1.3 * np.exp(0.4j), 5 - 2j
    dst = c * src + t
    dst[3] = np.nan
    c2, t2 = fit_similarity(src, dst)
    assert abs(c2 - c) < 1e-12 and abs(t2 - t) < 1e-12
    assert np.isnan(fit_similarity(src[:1], dst[:1])[0])


def test_pose_matrix_to_image_and_to_normalised_agree_and_invert():
    pose = np.array([40.0, 30.0, 1.7, 0.3])
    size = 32
    n = np.array([0 + 0j, 31 + 0j, 12.5 + 7j, 15.5 + 15.5j])
    z = to_image(n, pose, size)
    m = pose_matrix(pose, size)
    zm = m @ np.stack([n.real, n.imag, np.ones(len(n))])
    np.testing.assert_allclose(z.real, zm[0], atol=1e-12)
    np.testing.assert_allclose(z.imag, zm[1], atol=1e-12)
    np.testing.assert_allclose(to_normalised(z, pose, size), n, atol=1e-12)
    # The image centre lands on (cx, cy); a positive angle turns the mouth's x axis
    # counter-clockwise on screen (up, since y points down).
    assert abs(z[3] - (40 + 30j)) < 1e-12
    step = to_image(16.5 + 15.5j, pose, size) - z[3]
    assert step.real > 0 and step.imag < 0
    assert abs(abs(step) - 1.7) < 1e-12


def test_pose_matrix_matches_cv2_rotation_matrix_convention():
    cv2 = pytest.importorskip("cv2")
    pose = np.array([50.0, 60.0, 2.0, 0.25])
    size = 16
    c0 = (size - 1) / 2
    ref = cv2.getRotationMatrix2D((c0, c0), np.rad2deg(0.25), 2.0)
    ref[:, 2] += np.array([50.0, 60.0]) - np.array([c0, c0])
    np.testing.assert_allclose(pose_matrix(pose, size), ref, atol=1e-9)


def test_face_template_and_poses_recover_per_frame_transforms():
    rng = np.random.default_rng(1)
    shape = np.array([-0.5, 0.5, 0.02 + 0.6j, -0.2 + 0.62j, 0.2 + 0.61j])
    cs = 40 * np.exp(1j * rng.normal(scale=0.1, size=6)) * (1 + rng.normal(scale=0.05, size=6))
    ts = 100 + 80j + rng.normal(size=6) * 5
    pts = cs[:, None] * shape[None] + ts[:, None]
    good = np.ones(6, bool)
    tpl = face_template(pts, good, (0,), (1,))
    np.testing.assert_allclose(tpl, shape, atol=1e-9)
    c, t, res = fit_poses(pts, good, tpl)
    np.testing.assert_allclose(c, cs, rtol=1e-9)
    np.testing.assert_allclose(t, ts, rtol=1e-9)
    assert res.max() < 1e-9
    poses = mouth_poses(c, t, 0.95j, 64, iod_fraction=0.5)
    np.testing.assert_allclose(poses[:, 2], np.abs(cs) / 32)
    np.testing.assert_allclose(poses[:, 3], -np.angle(cs))


def test_smoothing_keeps_linear_motion_and_removes_noise():
    n = 40
    t = np.arange(n, dtype=float)
    lin = np.stack([10 + 0.7 * t, 20 - 0.3 * t, np.exp(0.01 * t), 0.005 * t], axis=1)
    known = np.ones(n, bool)
    # Linear motion (also at the first and last frame) passes through unchanged.
    np.testing.assert_allclose(smooth_poses(lin, known, sigma=2.0), lin, atol=1e-9)
    rng = np.random.default_rng(0)
    noisy = lin.copy()
    noisy[:, :2] += rng.normal(scale=1.0, size=(n, 2))
    sm = smooth_poses(noisy, known, sigma=2.0)
    assert np.abs(sm[:, :2] - lin[:, :2]).std() < 0.6 * np.abs(noisy[:, :2] - lin[:, :2]).std()


def test_smoothing_interpolates_unknown_frames_and_does_not_wrap_angles():
    poses = np.array([[0, 0, 1, 3.1], [9, 9, 9, 0], [2, 2, 1, -3.1], [3, 3, 1, -3.0]])
    known = np.array([True, False, True, True])
    out = smooth_poses(poses, known, sigma=0)
    np.testing.assert_allclose(out[1, :2], [1, 1])
    # Across the +-pi seam the interpolated angle stays near pi, not near 0.
    assert abs(abs(out[1, 3]) - np.pi) < 0.1


def test_usable_background_bridges_short_gaps_only():
    known = np.array([0, 1, 1, 0, 0, 1, 0, 0, 0, 0, 1, 0], bool)
    got = usable_background(known, max_gap=2)
    assert got.tolist() == [False, True, True, True, True, True, False, False, False, False,
                            True, False]


def test_lip_geometry_is_measured_in_the_normalised_frame():
    pose = np.array([100.0, 50.0, 2.0, 0.5])
    size = 64
    c0 = complex(31.5, 31.5)
    n = c0 + np.array([-15, 15, -6j, 6j])
    lips = to_image(n, pose, size)[None]
    np.testing.assert_allclose(lip_geometry(lips, pose[None], size), [[12.0, 30.0]])


def test_warp_mouth_cuts_the_pose_region():
    pytest.importorskip("cv2")
    frame = np.zeros((120, 160, 3), np.uint8)
    frame[40:80, 60:100] = 200  # a bright square centred at (79.5, 59.5)
    out = warp_mouth(frame, [79.5, 59.5, 1.0, 0.0], 40)
    assert out.shape == (40, 40, 3) and out.dtype == np.uint8
    assert out[2:-2, 2:-2].min() == 200
    half = warp_mouth(frame, [79.5, 59.5, 2.0, 0.0], 40)
    # At scale 2 the square covers the middle half of the crop.
    assert half[20, 20, 0] > 190 and half[2, 2, 0] < 10
