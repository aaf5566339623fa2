"""Landmark sources: the plugin kind, its conformance checks, choosing a source, and ingest
with each (dlib68 where `toolkit[landmarks]` is installed)."""

from __future__ import annotations

import hashlib
import sys

import numpy as np
import pytest

from toolkit import LANDMARKS_GROUP, registry
from toolkit.data.landmarks import MOUTH_POINTS
from toolkit.errors import MissingDependencyError, PluginError
from tests import fake_landmarks as fake
from toolkit.ingest.landmarks import (
    LandmarkSourceError,
    check_landmarks,
    default_source_name,
    face_points,
    mouth_points,
    resolve_source,
    smooth_points,
)
from toolkit.testing import check_landmark_source, parametrize_with_checks
from toolkit.testing.landmarks import FACELESS, N_FRAMES, check_video, check_video_points

pytest.importorskip("skimage")

DLIB = registry.get_landmark_source("dlib68")
LBP = registry.get_landmark_source("lbp")
needs_dlib = pytest.mark.skipif(not DLIB.available(),
                                reason="dlib68 needs pip install 'toolkit[landmarks]'")


def openface_file(path, pts, faceless=FACELESS):
    """An OpenFace-2.0-shaped CSV of points (n, 68, 2); faceless rows have success 0."""
    head = ["frame", "face_id", "timestamp", "confidence", "success"] + \
        [f"x_{i}" for i in range(68)] + [f"y_{i}" for i in range(68)]
    lines = [", ".join(head)]
    for i, p in enumerate(pts):
        bad = i in faceless
        p = np.zeros((68, 2)) if bad else p
        lines.append(", ".join([str(i + 1), "0", f"{i / 25:.3f}", "0.00" if bad else "0.98",
                                "0" if bad else "1"] + [f"{v:.3f}" for v in p[:, 0]]
                               + [f"{v:.3f}" for v in p[:, 1]]))
    path.write_text("\n".join(lines) + "\n")
    return path


def points_file(path, pts, faceless=FACELESS):
    """A named-points CSV (eye centres, nose tip, four lip points) of points (n, 68, 2)."""
    named = {"left_eye": (36, 39), "right_eye": (42, 45), "nose": (30,), "mouth_left": (48,),
             "mouth_right": (54,), "mouth_top": (51,), "mouth_bottom": (57,)}
    lines = ["frame," + ",".join(f"{k}_x,{k}_y" for k in named) + ",success"]
    for i, p in enumerate(pts):
        vals = []
        for cols in named.values():
            xy = p[list(cols)].mean(axis=0)
            vals += ["", ""] if i in faceless else [f"{xy[0]:.3f}", f"{xy[1]:.3f}"]
        lines.append(f"{i}," + ",".join(vals) + f",{0 if i in faceless else 1}")
    path.write_text("\n".join(lines) + "\n")
    return path


# --------------------------------------------------------------------------------------
# Conformance: every built-in source passes the checks a third party runs
# --------------------------------------------------------------------------------------
_detectors = [LBP()] + ([DLIB()] if DLIB.available() else [])


@parametrize_with_checks(_detectors)
def test_builtin_detectors_pass_the_conformance_checks(obj, check):
    check()


@pytest.mark.parametrize("name, writer", [("openface-csv", openface_file),
                                          ("points-csv", points_file)])
def test_builtin_file_readers_pass_the_conformance_checks(tmp_path, name, writer):
    path = writer(tmp_path / "check.csv", check_video_points())
    src = registry.get_landmark_source(name)(path=str(path))
    passed = check_landmark_source(src)
    assert "check_landmark_source_finds_the_face" in passed
    assert "check_landmark_source_reports_frames_without_a_face" in passed


def test_every_landmark_source_is_registered_under_its_name():
    found = registry.discover(LANDMARKS_GROUP)
    assert set(found) >= {"dlib68", "lbp", "openface-csv", "points-csv"}
    assert all(info.ok and info.cls.name == n for n, info in found.items())
    assert found["dlib68"].cls.extra == "landmarks" and "300-W" in found["dlib68"].cls.notice
    assert found["lbp"].cls.notice == ""


def test_a_source_keeping_the_contract_passes_every_check_that_applies():
    passed = check_landmark_source(fake.Good(), "fake")
    assert "check_landmark_source_missing_dependency_is_a_clear_error" not in passed
    assert len(passed) == 8
    # With a requirement that is missing, the base class's check is the clear error.
    assert "check_landmark_source_missing_dependency_is_a_clear_error" in \
        check_landmark_source(fake.NeedsAbsent(), "fake", expected_failed_checks={
            "check_landmark_source_returns_landmarks_of_every_frame": "cannot run",
            "check_landmark_source_reports_frames_without_a_face": "cannot run",
            "check_landmark_source_finds_the_face": "cannot run",
            "check_landmark_source_is_deterministic": "cannot run",
            "check_landmark_source_does_not_modify_the_frames": "cannot run"})


@pytest.mark.parametrize("cls, check", [
    (fake.PointsOnFaceless, "check_landmark_source_reports_frames_without_a_face"),
    (fake.FindsNothing, "check_landmark_source_finds_the_face"),
    (fake.Random, "check_landmark_source_is_deterministic"),
    (fake.ImportsDirectly, "check_landmark_source_missing_dependency_is_a_clear_error"),
])
def test_each_broken_source_fails_its_check(cls, check):
    with pytest.raises(AssertionError) as e:
        check_landmark_source(cls(), "fake")
    assert check in str(e.value)


def test_missing_dependency_error_names_the_package_and_the_extra():
    with pytest.raises(MissingDependencyError) as e:
        fake.NeedsAbsent().locate(check_video(2))
    assert "toolkit-no-such-package" in str(e.value)
    assert "pip install 'toolkit[nothing]'" in str(e.value)


@pytest.mark.parametrize("cls, attr", [("BadReadsFrames", "reads_frames"),
                                       ("BadRequires", "requires"), ("BadVersion", "version"),
                                       ("BadNotice", "notice"), ("NoExtra", "extra")])
def test_registry_rejects_sources_that_break_their_declarations(cls, attr):
    registry.register_entry_point(LANDMARKS_GROUP, "fake", f"tests.fake_landmarks:{cls}")
    try:
        with pytest.warns(RuntimeWarning, match="'fake'"):
            info = registry.discover(LANDMARKS_GROUP)["fake"]
        assert not info.ok and f".{attr} is" in info.error
        assert registry.discover(LANDMARKS_GROUP)["lbp"].ok  # the others still load
        with pytest.raises(PluginError, match="landmark source 'fake' is installed but failed"):
            registry.get_landmark_source("fake")
    finally:
        registry.unregister_entry_point(LANDMARKS_GROUP, "fake")
        registry.clear_cache()


def test_a_missing_extra_is_listed_by_toolkit_plugins(capsys, monkeypatch):
    from toolkit.cli import main

    monkeypatch.setattr(DLIB, "requires", (("toolkit_no_such_module", "dlib-bin"),))
    assert main(["plugins"]) == 0
    row = next(ln for ln in capsys.readouterr().out.splitlines() if ln.split()[:1] == ["dlib68"])
    assert row.endswith("ok (needs dlib-bin: pip install 'toolkit[landmarks]')")


# --------------------------------------------------------------------------------------
# Choosing the source
# --------------------------------------------------------------------------------------
def test_resolve_source_by_name_file_and_name_with_file(tmp_path):
    of = openface_file(tmp_path / "of.csv", check_video_points())
    pc = points_file(tmp_path / "pc.csv", check_video_points())
    assert resolve_source("lbp").name == "lbp"
    assert resolve_source(str(of)).name == "openface-csv"
    assert resolve_source(pc).name == "points-csv"
    src = resolve_source(f"points-csv:{pc}")
    assert src.name == "points-csv" and src.path == str(pc)
    with pytest.raises(PluginError, match="no such landmark source or file; installed "
                                          "sources: dlib68, lbp, openface-csv, points-csv"):
        resolve_source("dlib69")
    with pytest.raises(LandmarkSourceError, match="reads a file another tool wrote"):
        resolve_source("openface-csv")
    with pytest.raises(LandmarkSourceError, match="'lbp' is a detector"):
        resolve_source(f"lbp:{pc}")
    with pytest.raises(LandmarkSourceError, match="no such landmarks file"):
        resolve_source(str(tmp_path / "missing.csv"))


def test_the_default_is_dlib68_when_installed_else_lbp(monkeypatch):
    assert default_source_name() == ("dlib68" if DLIB.available() else "lbp")
    monkeypatch.setitem(sys.modules, "dlib", None)  # as if dlib-bin were not installed
    assert not DLIB.available()
    assert default_source_name() == "lbp"
    assert resolve_source(None).name == "lbp"


# --------------------------------------------------------------------------------------
# What ingest takes from the landmarks
# --------------------------------------------------------------------------------------
def test_face_points_of_a_named_points_file_are_eyes_nose_and_lips(tmp_path):
    pts = check_video_points()
    lm = resolve_source(points_file(tmp_path / "p.csv", pts)).locate()
    fp = face_points(lm)
    # An eye centre given as both corners counts once: left eye, right eye, nose.
    assert fp.stable.shape == (N_FRAMES, 3) and fp.left_idx == (0,) and fp.right_idx == (1,)
    assert list(np.flatnonzero(~fp.ok)) == list(FACELESS)
    want = pts[:, [36, 39]].mean(axis=1)
    ok = fp.ok
    np.testing.assert_allclose(fp.stable[ok, 0], want[ok, 0] + 1j * want[ok, 1], atol=1e-3)
    assert fp.lips.shape == (N_FRAMES, 4)
    # Four lip points are not the 20 mouth points: none are kept.
    assert mouth_points(lm, fp.ok) is None


def test_face_points_of_all_68_use_corners_and_nose_and_keep_the_mouth(tmp_path):
    pts = check_video_points()
    lm = resolve_source(openface_file(tmp_path / "o.csv", pts)).locate()
    fp = face_points(lm, min_confidence=0.5)
    assert fp.stable.shape == (N_FRAMES, 13) and fp.left_idx == (0, 1)
    assert fp.reasons[FACELESS[0]] == "tracker reports no success"
    m = mouth_points(lm, fp.ok)
    np.testing.assert_allclose(m[fp.ok], pts[fp.ok][:, list(MOUTH_POINTS)], atol=1e-3)
    # A higher threshold drops every frame as low-confidence.
    fp = face_points(lm, min_confidence=0.99)
    assert not fp.ok.any() and fp.reasons[0] == "low confidence 0.98 < 0.99"


def test_smoothing_keeps_a_parabola_reduces_jitter_and_never_crosses_a_gap():
    t = np.arange(40, dtype=float)
    path = np.stack([0.05 * t ** 2, 3 * t], axis=1)[:, None, :]  # one point, (40, 1, 2)
    found = np.ones(40, bool)
    np.testing.assert_allclose(smooth_points(path, found), path, atol=1e-9)
    rng = np.random.default_rng(0)
    noisy = path + rng.normal(0, 1, path.shape)
    ratio = (smooth_points(noisy, found) - path).std() / (noisy - path).std()
    assert 0.6 < ratio < 0.8  # about sqrt(17 / 35) = 0.70 for window 5, degree 2
    found[20] = False
    jump = path.copy()
    jump[21:] += 100.0  # a cut: the head is elsewhere after the gap
    out = smooth_points(jump, found)
    np.testing.assert_allclose(out, jump, atol=1e-9)  # both runs are parabolas, unchanged
    assert np.array_equal(smooth_points(jump, found, window=1), jump)
    with pytest.raises(ValueError, match="must be odd"):
        smooth_points(path, found, window=4)


def test_malformed_landmarks_are_refused_naming_what_is_wrong():
    lm = fake.Good()._locate(None)
    lm.reasons[FACELESS[0]] = ""
    with pytest.raises(LandmarkSourceError, match=f"frame {FACELESS[0]} has no points but no "
                                                   "reason"):
        check_landmarks(lm, "fake")
    lm = fake.Good()._locate(None)
    lm.confidence[0] = 1.5
    with pytest.raises(LandmarkSourceError, match="confidence must be 12 finite values"):
        check_landmarks(lm, "fake")
    lm = fake.Good()._locate(None)
    lm.points = lm.points[:, :20]
    with pytest.raises(LandmarkSourceError, match=r"shape \(n_frames, 68, 2\)"):
        check_landmarks(lm, "fake")


# --------------------------------------------------------------------------------------
# dlib68 on a real face and in ingest
# --------------------------------------------------------------------------------------
@needs_dlib
def test_dlib68_follows_the_known_motion_of_a_real_face():
    frames = check_video()
    lm = DLIB().locate(frames)
    truth = check_video_points()
    ok = lm.found
    assert list(np.flatnonzero(~ok)) == list(FACELESS)
    assert set(lm.reasons[i] for i in FACELESS) == {"no face found"}
    iod = np.linalg.norm(truth[ok, 45] - truth[ok, 36], axis=1)
    err = np.linalg.norm(lm.points[ok] - truth[ok], axis=2).mean(axis=1) / iod
    mouth = np.linalg.norm(lm.points[ok][:, 48:68] - truth[ok][:, 48:68], axis=2).mean(1) / iod
    print(f"dlib68 on the moved astronaut: mean point error {err.mean():.4f} IOD, mouth "
          f"{mouth.mean():.4f} (max {mouth.max():.4f}); confidence "
          f"{lm.confidence[ok].min():.2f}..{lm.confidence[ok].max():.2f}")
    # The truth is dlib's own points on the photograph: what is left is the frame's
    # resampling, the detector's box and the smoothing.
    assert mouth.max() < 0.03
    assert lm.confidence[ok].min() > 0.8 and np.all(lm.confidence[list(FACELESS)] == 0)


@needs_dlib
def test_dlib68_smoothing_and_tracking_parameters_are_used():
    frames = check_video()
    raw = DLIB(smooth_window=1).locate(frames)
    smooth = DLIB().locate(frames)
    assert not np.allclose(raw.points[8], smooth.points[8])  # frames 6-11: one run
    every = DLIB(redetect_every=1).locate(frames)
    assert every.info["detections"] > smooth.info["detections"]
    assert DLIB().get_params()["redetect_every"] == 10


@pytest.fixture(scope="module")
def astro_video(tmp_path_factory):
    from toolkit.data.alignment import Alignment
    from toolkit.video import write_mp4

    d = tmp_path_factory.mktemp("lm_astro")
    frames = check_video()
    write_mp4(d / "talk.mp4", frames, 25.0, crf=12)
    edges = np.linspace(0, N_FRAMES / 25.0, 4)
    (d / "talk.TextGrid").write_text(
        Alignment(edges[:-1], edges[1:], ["SIL", "AA", "SIL"]).to_textgrid())
    return d


def _hash(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_ingest_keeps_the_mouth_landmarks_of_a_68_point_file_in_the_crop(astro_video, tmp_path):
    from toolkit.data.database import Database
    from toolkit.data.pose import to_normalised
    from toolkit.ingest.pipeline import ingest

    pts = check_video_points()
    of = openface_file(tmp_path / "of.csv", pts)
    s = ingest(astro_video / "talk.mp4", astro_video / "talk.TextGrid", tmp_path / "db.h5",
               landmarks=of, smooth=0, background_size=4096)
    db = Database.load(tmp_path / "db.h5")
    assert s["landmark_source"] == "openface-csv" and s["mouth_landmarks"]
    assert not s["landmark_default"] and s["landmark_notice"] == ""
    assert db.landmarks.shape == (N_FRAMES - len(FACELESS), 20, 2)
    # The stored points are the file's, through the pose each crop was cut with (the
    # background keeps every frame's pose at full size).
    poses = db.background_mouth[db.fn]
    for k, i in enumerate(db.fn):
        z = to_normalised(pts[i, 48:68, 0] + 1j * pts[i, 48:68, 1], poses[k], 64)
        np.testing.assert_allclose(db.landmarks[k, :, 0], z.real, atol=2e-3)
        np.testing.assert_allclose(db.landmarks[k, :, 1], z.imag, atol=2e-3)
    # A rigid face moved by similarities: its mouth stands still in the normalised crop.
    assert db.landmarks.std(axis=0).max() < 0.05
    # The outer lip points give the geometry.
    np.testing.assert_allclose(db.geometry[:, 1], np.linalg.norm(
        db.landmarks[:, 6] - db.landmarks[:, 0], axis=1), rtol=1e-4)
    assert db.provenance["sources"][0]["mouth_landmarks"] is True


@needs_dlib
def test_ingest_with_dlib68_by_default_says_so_with_its_licence(astro_video, tmp_path, capsys):
    from toolkit.cli import main
    from toolkit.data.database import Database

    rc = main(["ingest", "--video", str(astro_video / "talk.mp4"), "--alignment",
               str(astro_video / "talk.TextGrid"), "--db", str(tmp_path / "db.h5")])
    out = capsys.readouterr().out
    assert rc == 0
    assert "points     dlib68 (the default); mouth landmarks stored" in out
    assert "note       dlib68's shape predictor" in out and "commercial use" in out
    assert f"dropped    {len(FACELESS)} frames (not samples): 4, 5" in out
    assert "no face found" in out
    db = Database.load(tmp_path / "db.h5")
    src = db.provenance["sources"][0]
    assert src["landmark_source"] == "dlib68" and "300-W" in src["landmark_notice"]
    assert src["landmark_params"]["redetect_every"] == 10
    assert db.landmarks.shape == (len(db), 20, 2) and np.isfinite(db.landmarks).all()
    # The face is rigid: its mouth landmarks barely move in the crop (detector noise only).
    print(f"dlib68 mouth landmarks in the crop: spread {db.landmarks.std(axis=0).mean():.3f} px")
    assert db.landmarks.std(axis=0).mean() < 0.5


def test_ingest_with_a_missing_extra_is_one_error_and_leaves_the_database(astro_video,
                                                                           tmp_path,
                                                                           monkeypatch):
    from toolkit.ingest.pipeline import ingest

    pts = check_video_points()
    db = tmp_path / "db.h5"
    ingest(astro_video / "talk.mp4", astro_video / "talk.TextGrid", db,
           landmarks=openface_file(tmp_path / "of.csv", pts))
    before = _hash(db)
    monkeypatch.setitem(sys.modules, "dlib", None)
    other = tmp_path / "talk2.mp4"
    other.write_bytes((astro_video / "talk.mp4").read_bytes())
    with pytest.raises(MissingDependencyError, match=r"landmark source 'dlib68' needs the "
                       r"package 'dlib-bin'.*pip install 'toolkit\[landmarks\]'"):
        ingest(other, astro_video / "talk.TextGrid", db, landmarks="dlib68", append=True)
    assert _hash(db) == before


def test_appending_a_sequence_without_mouth_points_fills_nan(astro_video, tmp_path):
    from toolkit.data.database import Database
    from toolkit.ingest.pipeline import ingest

    pts = check_video_points()
    db = tmp_path / "db.h5"
    ingest(astro_video / "talk.mp4", astro_video / "talk.TextGrid", db,
           landmarks=openface_file(tmp_path / "of.csv", pts))
    other = tmp_path / "talk2.mp4"
    other.write_bytes((astro_video / "talk.mp4").read_bytes())
    s = ingest(other, astro_video / "talk.TextGrid", db,
               landmarks=points_file(tmp_path / "p.csv", pts), append=True)
    assert not s["mouth_landmarks"] and any("mouth landmarks" in w for w in s["warnings"])
    d = Database.load(db)
    first = d.os == 0
    assert np.isfinite(d.landmarks[first]).all() and np.isnan(d.landmarks[~first]).all()
    assert d.summary()["landmarks"] == int(first.sum())
