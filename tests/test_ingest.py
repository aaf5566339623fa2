"""`toolkit ingest` on videos with a known head pose: a real face, and re-rendered databases.

No talking-face recording exists on this machine, so the videos are made here:

* the astronaut photograph (``skimage.data.astronaut``) moved by known small rotations,
  translations and scalings, written as H.264 MP4 and read back, with a named-points CSV and
  an OpenFace CSV whose points are hand-picked face points moved by the same transforms;
* full-face videos rendered from a database's background frames (a database ingested here,
  and the built-in speaker when it is installed): mouth samples are pasted back with the
  inverse of the normalisation, so the ingested crops and geometry must match them.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

pytest.importorskip("av")
cv2 = pytest.importorskip("cv2")

from toolkit.data.alignment import Alignment  # noqa: E402
from toolkit.data.database import Database  # noqa: E402
from toolkit.data.pose import pose_matrix, to_image  # noqa: E402
from toolkit.ingest.pipeline import IngestError, ingest  # noqa: E402
from toolkit.ingest.pose import IOD_FRACTION, warp_mouth  # noqa: E402
from toolkit.video import VideoError, write_mp4  # noqa: E402

FPS = 25.0
N = 40


def write_video(path, frames, fps, crf: int = 12):
    """A test recording: the toolkit's one H.264 writer, near-lossless by default."""
    write_mp4(path, frames, fps, crf=crf)
    return path
W = H = 160
#: Hand-picked points of the astronaut photograph (pixels of the 512x512 image).
ASTRO = {"left_eye": (203.0, 102.0), "right_eye": (245.6, 103.0), "nose": (223.0, 127.0),
         "mouth_left": (203.8, 140.6), "mouth_right": (242.0, 141.0),
         "mouth_top": (223.0, 139.0), "mouth_bottom": (223.0, 152.5)}
ASTRO_CENTRE = (224.0, 122.0)


# --------------------------------------------------------------------------------------
# Making test videos
# --------------------------------------------------------------------------------------
def astronaut_motion(n=N, fps=FPS):
    """Known head motion: rotation (rad, CCW on screen), scale, translation (px) per frame."""
    t = np.arange(n) / fps
    angle = np.deg2rad(6.0) * np.sin(2 * np.pi * t / 1.6)
    scale = 0.8 * (1.0 + 0.08 * np.sin(2 * np.pi * t / 1.3 + 1.0))
    tx = 5.0 * np.sin(2 * np.pi * t / 1.1)
    ty = 4.0 * np.cos(2 * np.pi * t / 1.5)
    return angle, scale, tx, ty


def astronaut_matrices(n=N):
    mats = []
    for a, s, tx, ty in zip(*astronaut_motion(n)):
        m = cv2.getRotationMatrix2D(ASTRO_CENTRE, float(np.rad2deg(a)), float(s))
        m[0, 2] += W / 2 - ASTRO_CENTRE[0] + tx
        m[1, 2] += H / 2 - ASTRO_CENTRE[1] + ty
        mats.append(m)
    return mats


def moved_points(mats, names=ASTRO):
    """Image positions of the hand-picked points in every frame: dict name -> (n, 2)."""
    return {k: np.array([m @ [x, y, 1.0] for m in mats]) for k, (x, y) in names.items()}


def named_csv(path, pts, confidence=None, blank=()):
    cols = list(pts)
    lines = ["frame," + ",".join(f"{c}_x,{c}_y" for c in cols)
             + (",confidence" if confidence is not None else "")]
    n = len(next(iter(pts.values())))
    for i in range(n):
        vals = []
        for c in cols:
            vals += ["", ""] if i in blank else [f"{pts[c][i, 0]:.4f}", f"{pts[c][i, 1]:.4f}"]
        if confidence is not None:
            vals.append(f"{confidence[i]:.3f}")
        lines.append(f"{i}," + ",".join(vals))
    path.write_text("\n".join(lines) + "\n")
    return path


#: A rough 68-point face in the face frame (eye centres at -0.5 and +0.5, IOD units, y
#: down), only for writing OpenFace-shaped files; lips are filled in per frame.
def _face68():
    p = np.zeros(68, complex)
    p[0:17] = [complex(0.95 * np.cos(a), 0.2 + 1.1 * np.sin(a))
               for a in np.linspace(np.pi * 1.02, -0.02 * np.pi, 17)[::-1] * -1 + np.pi]
    p[17:22] = [complex(x, -0.3) for x in np.linspace(-0.85, -0.15, 5)]
    p[22:27] = [complex(x, -0.3) for x in np.linspace(0.15, 0.85, 5)]
    p[27:31] = [complex(0, y) for y in np.linspace(-0.05, 0.45, 4)]
    p[31:36] = [complex(x, 0.58 - 0.03 * (2 - abs(k - 2))) for k, x in
                enumerate(np.linspace(-0.2, 0.2, 5))]
    for base, cx in ((36, -0.5), (42, 0.5)):
        ang = np.linspace(np.pi, -np.pi, 7)[:6]
        p[base:base + 6] = [complex(cx + 0.18 * np.cos(a), 0.07 * np.sin(-a)) for a in ang]
    return p


FACE68 = _face68()


def openface_csv(path, eyes_nose_face, lips_img, confidence, success, leading_space=True):
    """An OpenFace-2.0-shaped CSV.

    ``eyes_nose_face`` is ``(c, t)``: per-frame complex transforms face frame -> image;
    ``lips_img`` (n, 4) complex outer lip points 48, 54, 51, 57 in image pixels.
    """
    c, t = eyes_nose_face
    n = len(c)
    sep = ", " if leading_space else ","
    head = ["frame", "face_id", "timestamp", "confidence", "success"] + \
        [f"x_{i}" for i in range(68)] + [f"y_{i}" for i in range(68)]
    lines = [sep.join(head)]
    for i in range(n):
        z = c[i] * FACE68 + t[i]
        l, r, top, bot = lips_img[i]
        mid = (l + r) / 2
        # Outer contour 48..59 on the ellipse through the four known points, inner 60..67.
        ax, ay = (r - l) / 2, (bot - top) / 2
        ang = np.linspace(np.pi, -np.pi, 13)[:12]
        z[48:60] = [mid + ax * np.cos(a) + ay * (-np.sin(a)) for a in ang]
        z[48], z[54], z[51], z[57] = l, r, top, bot
        z[60:68] = [mid + 0.7 * ax * np.cos(a) + 0.4 * ay * (-np.sin(a))
                    for a in np.linspace(np.pi, -np.pi, 9)[:8]]
        vals = [f"{i + 1}", "0", f"{i / FPS:.3f}", f"{confidence[i]:.2f}", f"{int(success[i])}"]
        vals += [f"{v:.3f}" for v in z.real] + [f"{v:.3f}" for v in z.imag]
        lines.append(sep.join(vals))
    path.write_text("\n".join(lines) + "\n")
    return path


def textgrid(path, duration, phones=("SIL", "HH", "AH", "L", "OW", "SIL")):
    edges = np.linspace(0.0, duration, len(phones) + 1)
    al = Alignment(edges[:-1], edges[1:], list(phones))
    path.write_text(al.to_textgrid())
    return al


def file_hash(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def astro(tmp_path_factory):
    """The astronaut video (MP4), its TextGrid, a named-points CSV; the known point tracks."""
    from skimage import data

    d = tmp_path_factory.mktemp("astro")
    img = data.astronaut()
    mats = astronaut_matrices()
    frames = [cv2.warpAffine(img, m, (W, H), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REFLECT) for m in mats]
    video = write_video(d / "talk01.mp4", frames, FPS)
    align = textgrid(d / "talk01.TextGrid", N / FPS)
    pts = moved_points(mats)
    csv = named_csv(d / "talk01.csv", pts)
    return {"dir": d, "video": video, "alignment": d / "talk01.TextGrid", "csv": csv,
            "points": pts, "frames": frames, "align": align, "mats": mats}


def crop_rmse(images, inner=1.0):
    """RMSE (grey levels) of every crop against the first one, over the central part."""
    im = images.astype(float)
    s = im.shape[1]
    k = int(round(s * (1 - inner) / 2))
    im = im[:, k:s - k, k:s - k]
    return np.sqrt(((im - im[0]) ** 2).mean(axis=(1, 2, 3)))


# --------------------------------------------------------------------------------------
# A real face with known motion
# --------------------------------------------------------------------------------------
def test_named_points_give_crops_that_agree_under_known_rotation_translation_scale(astro, tmp_path):
    db_path = tmp_path / "speaker.h5"
    s = ingest(astro["video"], astro["alignment"], db_path, landmarks=astro["csv"])
    db = Database.load(db_path)
    assert s["samples"] == N and s["failed_frames"] == 0 and s["fps"] == FPS
    assert db.image_shape == (64, 64, 3)
    rmse = crop_rmse(db.images)
    print(f"named points: crop RMSE vs first, mean {rmse.mean():.2f} max {rmse.max():.2f}")
    assert rmse.max() < 4.0
    # A crop made without normalisation (fixed box) moves with the head and differs a lot.
    fixed = np.stack([f[80:144, 48:112] for f in astro["frames"]])
    assert crop_rmse(fixed).max() > 4 * rmse.max()


def test_mouth_pose_is_the_inverse_of_the_normalisation(astro, tmp_path):
    db_path = tmp_path / "speaker.h5"
    ingest(astro["video"], astro["alignment"], db_path, landmarks=astro["csv"], smooth=0)
    db = Database.load(db_path)
    pts = astro["points"]
    lips = np.stack([pts[k] for k in ("mouth_left", "mouth_right", "mouth_top",
                                      "mouth_bottom")]).mean(axis=0)
    bm = db.background_mouth
    # The normalised image centre lands on the (rigidly tracked) mouth centre ...
    assert np.abs(bm[:, 0] - lips[:, 0]).max() < 0.6
    assert np.abs(bm[:, 1] - lips[:, 1]).max() < 0.6
    # ... the eye line is horizontal in the crop: the pose angle follows the known rotation
    # (plus the photograph's own tilt) and the scale follows the known zoom.
    angle, scale, _, _ = astronaut_motion()
    tilt = -np.arctan2(103.0 - 102.0, 245.6 - 203.0)
    np.testing.assert_allclose(bm[:, 3], angle + tilt, atol=2e-3)
    iod = np.hypot(245.6 - 203.0, 1.0)
    np.testing.assert_allclose(bm[:, 2], scale * iod / (IOD_FRACTION * 64), rtol=2e-3)
    # The eyes, mapped into the normalised image, sit on one horizontal line at the fixed
    # inter-ocular distance.
    for i in (0, N // 2, N - 1):
        m = np.linalg.inv(np.vstack([pose_matrix(bm[i], 64), [0, 0, 1]]))
        le = m @ [*pts["left_eye"][i], 1]
        re = m @ [*pts["right_eye"][i], 1]
        assert abs(le[1] - re[1]) < 0.05
        assert abs((re[0] - le[0]) - IOD_FRACTION * 64) < 0.05


def test_lip_landmarks_give_geometry_in_normalised_pixels(astro, tmp_path):
    ingest(astro["video"], astro["alignment"], tmp_path / "db.h5", landmarks=astro["csv"])
    db = Database.load(tmp_path / "db.h5")
    d = IOD_FRACTION * 64 / np.hypot(245.6 - 203.0, 1.0)
    want_h = np.hypot(0.0, 152.5 - 139.0) * d
    want_w = np.hypot(242.0 - 203.8, 141.0 - 140.6) * d
    np.testing.assert_allclose(db.geometry[:, 0], want_h, atol=0.15)
    np.testing.assert_allclose(db.geometry[:, 1], want_w, atol=0.15)


def test_image_geometry_without_lip_points_is_close_to_the_landmark_geometry(astro, tmp_path):
    pts = {k: v for k, v in astro["points"].items() if not k.startswith("mouth")}
    csv = named_csv(tmp_path / "eyes.csv", pts)
    s = ingest(astro["video"], astro["alignment"], tmp_path / "db.h5", landmarks=csv)
    db = Database.load(tmp_path / "db.h5")
    assert s["geometry_source"].startswith("image")
    h, w = db.geometry.mean(axis=0)
    print(f"image geometry: height {h:.1f} +- {db.geometry[:, 0].std():.1f}, "
          f"width {w:.1f} +- {db.geometry[:, 1].std():.1f} (landmarks: 15.2, 40.3)")
    assert 10 < h < 22 and 32 < w < 48


def test_builtin_detector_tracks_the_astronaut_without_landmarks(astro, tmp_path):
    s = ingest(astro["video"], astro["alignment"], tmp_path / "db.h5", landmarks="lbp")
    db = Database.load(tmp_path / "db.h5")
    assert s["landmark_source"] == "lbp" and not s["mouth_landmarks"]
    assert db.landmarks is None
    assert s["samples"] == N
    rmse = crop_rmse(db.images)
    print(f"built-in detector: crop RMSE vs first, mean {rmse.mean():.2f} max {rmse.max():.2f}")
    assert rmse.max() < 6.0
    # The tracked pose follows the known motion (rotation exactly, up to a constant offset
    # from where the detector put the eyes).
    angle, scale, _, _ = astronaut_motion()
    da = db.background_mouth[:, 3] - angle
    assert np.ptp(da) < np.deg2rad(1.0)
    ratio = db.background_mouth[:, 2] / scale
    assert np.ptp(ratio) / ratio.mean() < 0.02


def test_smoothing_removes_landmark_jitter(astro, tmp_path):
    rng = np.random.default_rng(0)
    noisy = {k: v + rng.normal(scale=0.8, size=v.shape) for k, v in astro["points"].items()}
    csv = named_csv(tmp_path / "noisy.csv", noisy)
    truth = moved_points(astro["mats"], {"c": (223.0, 141.0)})["c"]
    err = {}
    for sigma in (0.0, 1.5):
        p = tmp_path / f"s{sigma}.h5"
        ingest(astro["video"], astro["alignment"], p, landmarks=csv, smooth=sigma)
        bm = Database.load(p).background_mouth
        # Jitter of the mouth centre around the truth (minus the constant offset).
        d = bm[:, :2] - truth
        err[sigma] = float(np.sqrt(((d - d.mean(0)) ** 2).sum(1).mean()))
    print(f"mouth-centre jitter: raw {err[0.0]:.3f} px, smoothed {err[1.5]:.3f} px")
    assert err[1.5] < 0.7 * err[0.0]


def test_failed_frames_are_reported_left_out_and_kept_as_background(astro, tmp_path):
    conf = np.full(N, 0.95)
    conf[[5, 6]] = 0.3
    csv = named_csv(tmp_path / "lm.csv", astro["points"], confidence=conf, blank={20})
    s = ingest(astro["video"], astro["alignment"], tmp_path / "db.h5", landmarks=csv)
    db = Database.load(tmp_path / "db.h5")
    assert s["failed"] == [5, 6, 20] and s["failed_frames"] == 3
    assert s["failure_reasons"] == {"low confidence 0.30 < 0.75": 2,
                                    "missing eye/nose points": 1}
    assert len(db) == N - 3
    assert 5 not in db.fn and 20 not in db.fn and list(db.fn[:6]) == [0, 1, 2, 3, 4, 7]
    # Short gaps keep their (interpolated) pose as background.
    assert s["background_frames"] == N
    # Labels are those of the original frame numbers.
    labels = astro["align"].sample(FPS, N)
    assert [db.inventory[p] for p in db.phone] == [labels[i] for i in db.fn]


def test_openface_csv_with_leading_space_headers(astro, tmp_path):
    pts = astro["points"]
    eye_l, eye_r = (pts[k][:, 0] + 1j * pts[k][:, 1] for k in ("left_eye", "right_eye"))
    c = eye_r - eye_l
    t = (eye_l + eye_r) / 2
    lips = np.stack([pts[k][:, 0] + 1j * pts[k][:, 1] for k in
                     ("mouth_left", "mouth_right", "mouth_top", "mouth_bottom")], axis=1)
    conf = np.full(N, 0.98)
    succ = np.ones(N)
    succ[10] = 0
    conf[30] = 0.5
    csv = openface_csv(tmp_path / "talk01_of.csv", (c, t), lips, conf, succ)
    assert csv.read_text().splitlines()[0].startswith("frame, face_id, timestamp")
    s = ingest(astro["video"], astro["alignment"], tmp_path / "of.h5", landmarks=csv)
    ingest(astro["video"], astro["alignment"], tmp_path / "np.h5", landmarks=astro["csv"])
    of, npts = Database.load(tmp_path / "of.h5"), Database.load(tmp_path / "np.h5")
    assert s["landmark_source"] == "openface-csv" and s["failed"] == [10, 30]
    assert s["failure_reasons"]["tracker reports no success"] == 1
    keep = np.isin(npts.fn, of.fn)
    # The same head pose from 68 points as from the named ones: the same crops.
    diff = np.abs(of.images.astype(float) - npts.images[keep].astype(float)).mean()
    assert diff < 1.5
    np.testing.assert_allclose(of.geometry, npts.geometry[keep], atol=0.6)


def test_append_adds_a_sequence_with_the_next_os_number(astro, tmp_path):
    db_path = tmp_path / "speaker.h5"
    ingest(astro["video"], astro["alignment"], db_path, landmarks=astro["csv"])
    other = tmp_path / "talk02.mp4"
    other.write_bytes(astro["video"].read_bytes())
    s = ingest(other, astro["alignment"], db_path, landmarks=astro["csv"], append=True,
               text="hello")
    db = Database.load(db_path)
    assert s["os"] == 1 and db.sequence_names == ["talk01", "talk02"]
    assert db.sequence_texts == ["", "hello"]
    assert len(db) == 2 * N and list(np.unique(db.os)) == [0, 1]
    assert len(db.background) == 2 * N and db.background_mouth.shape == (2 * N, 4)
    al = db.alignment(1)
    assert al.phones == astro["align"].phones
    np.testing.assert_allclose(al.ends, astro["align"].ends)
    prov = db.provenance
    assert prov["synthetic"] is False and len(prov["sources"]) == 2
    src = prov["sources"][1]
    assert src["video"]["name"] == "talk02.mp4"
    assert src["video"]["sha256"] == hashlib.sha256(other.read_bytes()).hexdigest()
    assert src["video"]["bytes"] == other.stat().st_size
    assert src["landmark_source"] == "points-csv" and src["toolkit_version"]


def test_cli_ingest_prints_the_summary(astro, tmp_path, capsys):
    from toolkit.cli import main

    conf = np.full(N, 0.95)
    conf[3] = 0.1
    csv = named_csv(tmp_path / "lm.csv", astro["points"], confidence=conf)
    rc = main(["ingest", "--video", str(astro["video"]), "--alignment",
               str(astro["alignment"]), "--db", str(tmp_path / "db.h5"), "--landmarks",
               str(csv), "--size", "48"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "39 of 40 frames as mouth samples at 25 fps" in out
    assert "dropped    1 frames (not samples): 3" in out
    assert "low confidence 0.10 < 0.75" in out
    assert Database.load(tmp_path / "db.h5").image_shape == (48, 48, 3)
    rc = main(["ingest", "--video", str(astro["video"]), "--alignment",
               str(astro["alignment"]), "--db", str(tmp_path / "db2.h5"), "--landmarks",
               str(astro["csv"]), "--json", "--iod-fraction", "0.5"])
    assert json.loads(capsys.readouterr().out)["samples"] == N
    # Half the default eye distance per image: the geometry shrinks in proportion.
    small = Database.load(tmp_path / "db2.h5").geometry
    ingest(astro["video"], astro["alignment"], tmp_path / "db3.h5", landmarks=astro["csv"])
    np.testing.assert_allclose(small, Database.load(tmp_path / "db3.h5").geometry * 0.5 / 0.7,
                               rtol=1e-4)


# --------------------------------------------------------------------------------------
# Bad inputs: a clear error, and the existing database byte for byte untouched
# --------------------------------------------------------------------------------------
@pytest.fixture
def existing(astro, tmp_path):
    db_path = tmp_path / "speaker.h5"
    ingest(astro["video"], astro["alignment"], db_path, landmarks=astro["csv"])
    return db_path, file_hash(db_path)


def _untouched(existing):
    path, h = existing
    assert file_hash(path) == h
    assert sorted(p.name for p in path.parent.iterdir() if p.name.startswith(".")) == []


def test_unreadable_video_is_refused(astro, existing, tmp_path):
    bad = tmp_path / "talk09.mp4"
    bad.write_bytes(b"this is not a video" * 50)
    with pytest.raises(VideoError, match=r"talk09\.mp4: cannot read the video"):
        ingest(bad, astro["alignment"], existing[0], landmarks=astro["csv"], append=True)
    _untouched(existing)
    with pytest.raises(VideoError, match="no such video file"):
        ingest(tmp_path / "missing.mp4", astro["alignment"], existing[0], append=True)
    _untouched(existing)


def test_alignment_of_another_file_is_refused_with_both_durations(astro, existing, tmp_path):
    textgrid(tmp_path / "talk02.TextGrid", 2.5)
    other = tmp_path / "talk02.mp4"
    other.write_bytes(astro["video"].read_bytes())
    with pytest.raises(IngestError) as e:
        ingest(other, tmp_path / "talk02.TextGrid", existing[0], landmarks=astro["csv"],
               append=True)
    msg = str(e.value)
    assert "lasts 2.500 s" in msg and "lasts 1.600 s (40 frames at 25 fps)" in msg
    assert "more than one frame" in msg
    _untouched(existing)


def test_alignment_within_one_frame_is_accepted(astro, tmp_path):
    textgrid(tmp_path / "a.TextGrid", N / FPS + 0.9 / FPS)
    s = ingest(astro["video"], tmp_path / "a.TextGrid", tmp_path / "db.h5",
               landmarks=astro["csv"])
    assert s["samples"] == N


def test_landmarks_with_the_wrong_frame_count_are_refused(astro, existing, tmp_path):
    short = {k: v[:-3] for k, v in astro["points"].items()}
    csv = named_csv(tmp_path / "short.csv", short)
    other = tmp_path / "talk02.mp4"
    other.write_bytes(astro["video"].read_bytes())
    with pytest.raises(IngestError, match=r"37 frames of landmarks, but the video .* has 40"):
        ingest(other, astro["alignment"], existing[0], landmarks=csv, append=True)
    _untouched(existing)


def test_landmarks_with_missing_columns_are_refused(astro, existing, tmp_path):
    other = tmp_path / "talk02.mp4"
    other.write_bytes(astro["video"].read_bytes())
    pts = {k: v for k, v in astro["points"].items() if k != "right_eye"}
    csv = named_csv(tmp_path / "noeye.csv", pts)
    with pytest.raises(IngestError, match="missing the column.*right_eye_x, right_eye_y"):
        ingest(other, astro["alignment"], existing[0], landmarks=csv, append=True)
    _untouched(existing)
    # An OpenFace file cut short of its y columns names them.
    lines = ["frame, face_id, timestamp, confidence, success, "
             + ", ".join(f"x_{i}" for i in range(68))]
    lines += [", ".join(["1", "0", "0", "0.9", "1"] + ["1.0"] * 68)] * N
    (tmp_path / "of.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(IngestError, match=r"OpenFace CSV is missing the column\(s\) y_0"):
        ingest(other, astro["alignment"], existing[0], landmarks=tmp_path / "of.csv",
               append=True)
    _untouched(existing)
    (tmp_path / "junk.csv").write_text("a,b,c\n1,2,3\n")
    with pytest.raises(IngestError, match="not a landmarks file"):
        ingest(other, astro["alignment"], existing[0], landmarks=tmp_path / "junk.csv",
               append=True)
    _untouched(existing)


def test_append_with_a_different_image_size_or_fps_is_refused(astro, existing, tmp_path):
    other = tmp_path / "talk02.mp4"
    other.write_bytes(astro["video"].read_bytes())
    with pytest.raises(IngestError, match=r"cannot append 48x48 mouth images to a database "
                                          r"of 64x64 images; pass --size 64"):
        ingest(other, astro["alignment"], existing[0], landmarks=astro["csv"], append=True,
               size=48)
    _untouched(existing)
    fast = write_video(tmp_path / "talk03.mp4", astro["frames"], 50.0)
    textgrid(tmp_path / "t3.TextGrid", N / 50.0)
    with pytest.raises(IngestError, match="50 fps, but the database .* is at 25 fps"):
        ingest(fast, tmp_path / "t3.TextGrid", existing[0], landmarks=astro["csv"],
               append=True)
    _untouched(existing)
    with pytest.raises(IngestError, match="already has a sequence named 'talk01'"):
        ingest(astro["video"], astro["alignment"], existing[0], landmarks=astro["csv"],
               append=True)
    _untouched(existing)
    with pytest.raises(IngestError, match="phone inventory"):
        ingest(other, astro["alignment"], existing[0], landmarks=astro["csv"], append=True,
               inventory=("SIL", "AA"))
    _untouched(existing)


def test_existing_database_without_append_is_refused(astro, existing):
    with pytest.raises(IngestError, match="the database exists; pass --append"):
        ingest(astro["video"], astro["alignment"], existing[0], landmarks=astro["csv"])
    _untouched(existing)


def test_no_face_anywhere_is_an_error(tmp_path):
    frames = [np.full((96, 96, 3), 120, np.uint8) for _ in range(10)]
    video = write_video(tmp_path / "blank.mp4", frames, FPS)
    textgrid(tmp_path / "blank.TextGrid", 10 / FPS, phones=("SIL",))
    with pytest.raises(IngestError, match="no frame has usable facial points .no face found"):
        ingest(video, tmp_path / "blank.TextGrid", tmp_path / "db.h5")
    assert not (tmp_path / "db.h5").exists()


# --------------------------------------------------------------------------------------
# Full-face videos rendered from a database's background frames with known pose
# --------------------------------------------------------------------------------------
def render_face_video(db, order, feather=4.0):
    """Paste mouth samples ``db.images[order]`` into the background frames (in turn).

    Returns the frames, the poses used (n, 4) and the per-frame lip points (n, 4) complex,
    from the samples' geometry, as they lie in the frames.
    """
    size = db.image_shape[0]
    yy, xx = np.mgrid[0:size, 0:size]
    c0 = (size - 1) / 2
    r = np.hypot((xx - c0) / (0.46 * size), (yy - c0) / (0.4 * size))
    alpha = np.clip((1.0 - r) * size / feather, 0, 1)[..., None].astype(np.float32)
    # Upscale the background so the mouth keeps its resolution (at least 1.5 frame pixels
    # per mouth pixel): what is compared is the pose and the pasting, not a resampling loss.
    f = max(1.0, 1.5 / float(db.background_mouth[:, 2].min()))
    frames, poses, lips = [], [], []
    for j, k in enumerate(order):
        b = j % len(db.background)
        bg = cv2.resize(db.background[b], None, fx=f, fy=f,
                        interpolation=cv2.INTER_CUBIC).astype(np.float32)
        pose = db.background_mouth[b].astype(float).copy()
        pose[:2] = (pose[:2] + 0.5) * f - 0.5
        pose[2] *= f
        m = pose_matrix(pose, size)
        hh, ww = bg.shape[:2]
        mouth = cv2.warpAffine(db.images[k].astype(np.float32), m, (ww, hh),
                               flags=cv2.INTER_LINEAR)
        a = cv2.warpAffine(alpha, m, (ww, hh), flags=cv2.INTER_LINEAR)[..., None]
        frames.append(np.clip(bg * (1 - a) + mouth * a + 0.5, 0, 255).astype(np.uint8))
        hgt, wid = db.geometry[k]
        n_pts = complex(c0, c0) + np.array([-wid / 2, wid / 2, -1j * hgt / 2, 1j * hgt / 2])
        lips.append(to_image(n_pts, pose, size))
        poses.append(pose)
    return frames, np.array(poses), np.array(lips)


def face_frame_transforms(poses, size):
    """Transforms face frame -> image that put the ingest's mouth frame at ``poses``.

    With eyes at -0.5, +0.5 and the mouth centre at 0.95j (the lips' mean point, as written)
    in the face frame, a mouth pose ``(cx, cy, s, a)`` is ``c = s D exp(-i a)`` and
    ``t = centre - c * 0.95j``.
    """
    d = IOD_FRACTION * size
    c = poses[:, 2] * d * np.exp(-1j * poses[:, 3])
    t = poses[:, 0] + 1j * poses[:, 1] - c * 0.95j
    return c, t


def rerender_and_ingest(db, tmp_path, name):
    rng = np.random.default_rng(1)
    n = min(len(db), 30)
    order = np.sort(rng.choice(len(db), n, replace=False))
    frames, poses, lips = render_face_video(db, order)
    video = write_video(tmp_path / f"{name}.mp4", frames, db.fps, crf=8)
    textgrid(tmp_path / f"{name}.TextGrid", n / db.fps)
    c, t = face_frame_transforms(poses, db.image_shape[0])
    csv = openface_csv(tmp_path / f"{name}.csv", (c, t), lips, np.full(n, 0.97), np.ones(n))
    out = tmp_path / f"{name}.h5"
    s = ingest(video, tmp_path / f"{name}.TextGrid", out, landmarks=csv,
               size=db.image_shape[0], smooth=0, background_size=4096)
    # The best any ingest can do: the mouths cut from the uncompressed frames at the true
    # poses (pasting into the frame and cutting out again resamples twice).
    ideal = np.stack([warp_mouth(f, p, db.image_shape[0]) for f, p in zip(frames, poses)])
    return s, Database.load(out), order, poses, ideal


def _compare_rerendered(db, new, order, poses, ideal, label):
    size = db.image_shape[0]
    k = size // 5

    def rmse(a, b):
        d = a.astype(float)[:, k:-k, k:-k] - b.astype(float)[:, k:-k, k:-k]
        return np.sqrt((d ** 2).mean(axis=(1, 2, 3)))

    vs_orig, vs_ideal, ideal_orig = (rmse(new.images, db.images[order]),
                                     rmse(new.images, ideal), rmse(ideal, db.images[order]))
    spread = np.sqrt(((db.images[order].astype(float) - db.images[order].mean(0)) ** 2).mean())
    geo = np.abs(new.geometry - db.geometry[order])
    print(f"{label}: crop RMSE vs pasted samples mean {vs_orig.mean():.2f} max "
          f"{vs_orig.max():.2f} (resampling alone: {ideal_orig.mean():.2f}; vs that ideal "
          f"{vs_ideal.mean():.2f}; spread of the samples {spread:.1f}); geometry error max "
          f"{geo.max():.3f} px; pose error max "
          f"{np.abs(new.background_mouth[:, :2] - poses[:, :2]).max():.4f} px")
    np.testing.assert_allclose(new.background_mouth, poses, atol=2e-3, rtol=1e-3)
    assert geo.max() < 0.05
    # What is lost beyond the unavoidable resampling is the MP4 coding.
    assert vs_ideal.max() < 3.0
    assert vs_orig.mean() < ideal_orig.mean() + 1.0
    return vs_orig, spread


def test_rerendered_ingested_database_gives_back_its_samples(astro, tmp_path):
    ingest(astro["video"], astro["alignment"], tmp_path / "src.h5", landmarks=astro["csv"])
    db = Database.load(tmp_path / "src.h5")
    s, new, order, poses, ideal = rerender_and_ingest(db, tmp_path, "rerender")
    assert s["samples"] == len(order) and s["landmark_source"] == "openface-csv"
    _compare_rerendered(db, new, order, poses, ideal, "astronaut re-render")


@pytest.fixture(scope="module")
def speaker_db(tmp_path_factory):
    speaker = pytest.importorskip("toolkit.speaker")
    if not hasattr(speaker, "make_corpus"):
        pytest.skip("toolkit.speaker.make_corpus is not there yet")
    db = speaker.make_corpus(tmp_path_factory.mktemp("bi") / "bi.h5", minutes=0.1, fps=25.0,
                             size=64, seed=0)
    if db.background is None:
        pytest.skip("the built-in speaker stores no background frames")
    return db


def test_builtin_speaker_video_ingests_back_to_its_samples(speaker_db, tmp_path):
    db = speaker_db
    s, new, order, poses, ideal = rerender_and_ingest(db, tmp_path, "builtin")
    assert s["samples"] == len(order)
    vs_orig, _ = _compare_rerendered(db, new, order, poses, ideal,
                                     "built-in speaker re-render")
    # The crops are far closer to their own samples than samples are to one another.
    orig = db.images[order].reshape(len(order), -1).astype(float)
    pair = np.sqrt(((orig[:, None] - orig[None]) ** 2).mean(-1))
    typical = np.median(pair[~np.eye(len(order), dtype=bool)])
    print(f"median RMSE between different samples {typical:.1f}")
    assert vs_orig.mean() < 0.5 * typical


def test_builtin_detector_on_the_builtin_speaker_video(speaker_db, tmp_path):
    db = speaker_db
    order = np.arange(min(len(db), 40))
    frames, poses, _ = render_face_video(db, order)
    video = write_video(tmp_path / "bi_det.mp4", frames, db.fps, crf=8)
    textgrid(tmp_path / "bi_det.TextGrid", len(order) / db.fps)
    s = ingest(video, tmp_path / "bi_det.TextGrid", tmp_path / "det.h5", background_size=4096,
               landmarks="lbp")
    new = Database.load(tmp_path / "det.h5")
    assert s["landmark_source"] == "lbp" and s["samples"] == len(order)
    bm = new.background_mouth
    da = bm[:, 3] - poses[:, 3]
    ratio = bm[:, 2] / poses[:, 2]
    off = bm[:, :2] - poses[:, :2]
    corr = [np.corrcoef(new.geometry[:, j], db.geometry[order, j])[0, 1] for j in (0, 1)]
    print(f"built-in detector on the built-in speaker: angle error spread {np.ptp(da):.4f} rad, "
          f"scale ratio spread {np.ptp(ratio) / ratio.mean():.4f}, mouth-centre offset "
          f"{off.mean(0).round(2)} px (jitter {off.std(0).round(2)}), image geometry "
          f"correlation height {corr[0]:.3f} width {corr[1]:.3f}")
    # The tracked head pose follows the known one up to a constant offset.
    assert np.ptp(da) < 0.02 and np.ptp(ratio) / ratio.mean() < 0.03
    assert off.std(0).max() < 0.5
    assert min(corr) > 0.9


def test_builtin_tracker_reports_frames_without_a_face_and_recovers(astro, tmp_path):
    frames = [f.copy() for f in astro["frames"]]
    for i in (15, 16, 17):
        frames[i][:] = 128  # the face is gone (a cut, an occlusion)
    video = write_video(tmp_path / "gap.mp4", frames, FPS)
    s = ingest(video, astro["alignment"], tmp_path / "db.h5", landmarks="lbp")
    db = Database.load(tmp_path / "db.h5")
    assert s["failed"] == [15, 16, 17]
    assert s["failure_reasons"] == {"head tracking lost": 3}
    assert list(db.fn) == [i for i in range(N) if i not in (15, 16, 17)]
    # The frames after the gap are tracked again: their crops agree with the first crop.
    assert crop_rmse(db.images).max() < 6.0


def test_tier_option_picks_the_phone_tier(astro, tmp_path):
    tg = astro["align"].to_textgrid(tier="segments")
    (tmp_path / "t.TextGrid").write_text(tg)
    s = ingest(astro["video"], tmp_path / "t.TextGrid", tmp_path / "db.h5",
               landmarks=astro["csv"], tier="segments")
    assert s["samples"] == N
    assert Database.load(tmp_path / "db.h5").segments["phone"].shape == (len(astro["align"]),)


def test_append_to_a_database_without_segments_or_background(astro, tmp_path):
    from toolkit.testing import random_database

    base = random_database(n_sequences=2, frames=20, size=32)
    base.save(tmp_path / "rand.h5")
    s = ingest(astro["video"], astro["alignment"], tmp_path / "rand.h5",
               landmarks=astro["csv"], append=True, size=32)
    db = Database.load(tmp_path / "rand.h5")
    assert s["os"] == 2 and db.n_sequences == 3 and len(db) == 40 + N
    # The old sequences' alignments are rebuilt from their frame labels.
    assert db.alignment(0).phones == base.alignment(0).phones
    assert set(np.unique(db.segments["os"])) == {0, 1, 2}
    assert len(db.background) == N
    assert db.provenance["synthetic"] is True and db.provenance["contains_recorded"] is True
