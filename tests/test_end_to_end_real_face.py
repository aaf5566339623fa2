"""A video of a real face and its transcript, and nothing else: `toolkit align`, `toolkit ingest`
and `toolkit compare` (issue 14's "done when").

The videos are made here: scikit-image's astronaut photograph moved by known rotations,
scalings and translations (25 fps, 160x160, a different motion per video), with speech from
the toolkit's own espeak-ng front end as the sound track (AAC, muxed by
:func:`toolkit.video.write_mp4`). What went in is known exactly, so the test checks against
it: the head pose ingest recovers with its default landmark source (the built-in LBP
detector and tracker, which needs no extra), where the mouth lies (the astronaut's mouth
corners, annotated by hand on the photograph in ``tests/test_ingest.py``'s ``ASTRO``), the
phone boundaries against espeak-ng's, and the stored sound against the speech.

Bad inputs (no face, silence, a transcript of another sentence, pocketsphinx missing) are
one-line errors that leave the existing database byte-identical.
"""

from __future__ import annotations

import hashlib
import json
import sys

import numpy as np
import pytest

pytest.importorskip("av")
pytest.importorskip("pocketsphinx")
pytest.importorskip("espeakng_loader")
cv2 = pytest.importorskip("cv2")

from tests.test_align import boundary_errors  # noqa: E402
from tests.test_ingest import ASTRO, ASTRO_CENTRE, FPS, H, W  # noqa: E402
from toolkit.cli import main  # noqa: E402
from toolkit.data.alignment import read_alignment  # noqa: E402
from toolkit.data.database import Database  # noqa: E402
from toolkit.data.pose import pose_matrix  # noqa: E402
from toolkit.speech.tts import synthesize  # noqa: E402
from toolkit.video import write_mp4  # noqa: E402

SENTENCES = ("The birch canoe slid on the smooth planks.",
             "Glue the sheet to the dark blue background.",
             "These days a chicken leg is a rare dish.",
             "Four hours of steady work faced us.")
#: Inter-ocular distance of the photograph (pixels), from the hand-picked eye centres.
IOD = float(np.hypot(245.6 - 203.0, 103.0 - 102.0))


def astronaut_motion(n, phase=0.0):
    """Known head motion per frame: rotation (rad), scale, and the 2x3 frame matrices."""
    t = np.arange(n) / FPS + phase
    angle = np.deg2rad(6.0) * np.sin(2 * np.pi * t / 1.6)
    scale = 0.8 * (1.0 + 0.08 * np.sin(2 * np.pi * t / 1.3 + 1.0))
    tx, ty = 5.0 * np.sin(2 * np.pi * t / 1.1), 4.0 * np.cos(2 * np.pi * t / 1.5)
    mats = []
    for a, s, x, y in zip(angle, scale, tx, ty):
        m = cv2.getRotationMatrix2D(ASTRO_CENTRE, float(np.rad2deg(a)), float(s))
        m[0, 2] += W / 2 - ASTRO_CENTRE[0] + x
        m[1, 2] += H / 2 - ASTRO_CENTRE[1] + y
        mats.append(m)
    return angle, scale, mats


def talking_astronaut(path, speech, phase=0.0, audio=True):
    """Write the astronaut saying ``speech`` (a TTSResult) as an MP4; return the motion."""
    from skimage import data

    img = data.astronaut()
    n = int(np.floor(speech.duration * FPS))
    angle, scale, mats = astronaut_motion(n, phase)
    frames = [cv2.warpAffine(img, m, (W, H), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REFLECT) for m in mats]
    if audio:
        write_mp4(path, frames, FPS, speech.audio, speech.sample_rate, crf=12)
    else:
        write_mp4(path, frames, FPS, crf=12)
    return angle, scale, mats


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """Four talking-astronaut videos with transcripts, ingested with the CLI alone."""
    d = tmp_path_factory.mktemp("e2e")
    db = d / "speaker.h5"
    out = {"dir": d, "db": db, "speech": [], "motion": [], "log": []}
    for k, text in enumerate(SENTENCES):
        sp = synthesize(text)
        out["speech"].append(sp)
        out["motion"].append(talking_astronaut(d / f"talk{k}.mp4", sp, phase=0.37 * k))
        (d / f"talk{k}.txt").write_text(text + "\n")
    for k in range(len(SENTENCES)):
        video, txt = str(d / f"talk{k}.mp4"), str(d / f"talk{k}.txt")
        if k < 2:
            # the three commands of the README: align, then ingest with the alignment
            assert main(["align", "--video", video, "--text-file", txt,
                         "--out", str(d / f"talk{k}.TextGrid")]) == 0
            args = ["ingest", "--video", video, "--alignment", str(d / f"talk{k}.TextGrid")]
            if k == 1:  # the transcript beside an alignment is only the sequence's text
                args += ["--transcript", txt]
        else:
            # ingest aligns the transcript itself
            args = ["ingest", "--video", video, "--transcript", txt]
        assert main(args + ["--db", str(db), "--json"] + (["--append"] if k else [])) == 0
    return out


@pytest.fixture(scope="module")
def db(made):
    return Database.load(made["db"])


@pytest.fixture(scope="module")
def compared(made, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    assert main(["compare", "--db", str(made["db"]), "--features", "pca", "--selectors",
                 "viterbi", "--out", str(out)]) == 0
    return out


def _background(db, made, k):
    """The background frames and mouth poses of sequence k (stored in sequence order)."""
    start = sum(len(made["motion"][j][2]) for j in range(k))
    n = len(made["motion"][k][2])
    return db.background_mouth[start:start + n]


def test_every_frame_is_a_sample_with_the_videos_sound(made, db):
    assert db.sequence_names == [f"talk{k}" for k in range(len(SENTENCES))]
    assert db.sequence_texts == [""] + list(SENTENCES[1:])
    for k, sp in enumerate(made["speech"]):
        n = len(made["motion"][k][2])
        assert len(db.sequence_indices(k)) == n
        sound, rate = db.sequence_audio(k)
        assert rate == 48000 and len(sound) == round(n / FPS * rate)
        # the stored sound is the speech, starting with frame 0 (cross-correlation lag 0)
        from scipy.signal import correlate, resample_poly

        ref = resample_poly(sp.audio.astype(np.float32) / 32768, 320, 147)[:len(sound)]
        c = correlate(sound[:len(ref)], ref, mode="full", method="fft")
        assert abs(int(np.argmax(c)) - (len(ref) - 1)) <= 2
        assert np.corrcoef(sound[:len(ref)], ref)[0, 1] > 0.95
    src = db.provenance["sources"]
    assert src[0]["alignment"]["name"] == "talk0.TextGrid" and src[0]["transcript"] is None
    assert src[1]["transcript"]["name"] == "talk1.txt" and src[1]["aligner"] is None
    assert src[2]["alignment"] is None and src[2]["transcript"]["name"] == "talk2.txt"
    assert src[2]["aligner"]["aligner"] == "pocketsphinx"
    assert all(s["audio"]["source"] == "video sound track" for s in src)


def test_pose_follows_the_known_motion(made, db):
    for k in range(len(SENTENCES)):
        angle, scale, _ = made["motion"][k]
        bm = _background(db, made, k)
        # rotation exactly, up to a constant offset from where the detector put the eyes
        da = bm[:, 3] - angle
        assert np.ptp(da) < np.deg2rad(1.0), k
        assert abs(da.mean()) < np.deg2rad(6.0)
        ratio = bm[:, 2] / scale
        assert np.ptp(ratio) / ratio.mean() < 0.02, k


def test_the_mouth_corners_stay_put_in_the_normalised_crops(made, db):
    # The astronaut's mouth corners, annotated by hand on the photograph (ASTRO), moved by
    # each frame's known transform and mapped into the crop by the ingested pose.
    for k in range(len(SENTENCES)):
        _, _, mats = made["motion"][k]
        bm = _background(db, made, k)
        left = np.array([m @ [*ASTRO["mouth_left"], 1.0] for m in mats])
        right = np.array([m @ [*ASTRO["mouth_right"], 1.0] for m in mats])
        centre = (left + right) / 2
        err = np.hypot(*(bm[:, :2] - centre).T)
        jitter = np.hypot(*(bm[:, :2] - centre - (bm[:, :2] - centre).mean(0)).T)
        print(f"talk{k}: crop centre - mouth centre {err.mean():.1f} px (IOD "
              f"{IOD * scale_mean(made, k):.1f} px), jitter max {jitter.max():.2f} px")
        # the crop centre follows the mouth rigidly and lies near it
        assert jitter.max() < 1.5
        assert err.max() < 0.3 * IOD * scale_mean(made, k)
        crop = []
        for i in range(len(mats)):
            inv = np.linalg.inv(np.vstack([pose_matrix(bm[i], db.image_shape[0]), [0, 0, 1]]))
            crop.append([(inv @ [*left[i], 1.0])[:2], (inv @ [*right[i], 1.0])[:2]])
        crop = np.array(crop)  # (frames, corner, xy) in crop pixels
        assert crop.std(axis=0).max() < 0.5
        size = db.image_shape[0]
        assert (crop > 0).all() and (crop < size).all()
        assert crop[:, 0, 0].mean() < size / 2 < crop[:, 1, 0].mean()


def scale_mean(made, k):
    return float(np.mean(made["motion"][k][1]))


def test_phone_boundaries_match_the_speech(made, db):
    errs = []
    for k, sp in enumerate(made["speech"]):
        if k < 2:
            al = read_alignment(made["dir"] / f"talk{k}.TextGrid")
        else:
            al = db.alignment(k)
        e = boundary_errors(sp.alignment(), al)
        assert len(e) >= 0.9 * sum(p not in ("SIL", "SP") for p in sp.phones)
        errs.append(e)
        labels = [db.inventory[p] for p in db.phone[db.sequence_indices(k)]]
        truth = sp.alignment().sample(FPS, len(labels))
        assert np.mean([a == b for a, b in zip(labels, truth)]) > 0.7
    errs = np.concatenate(errs)
    print(f"alignment of the four videos: median {1000 * np.median(errs):.1f} ms, "
          f"90th percentile {1000 * np.percentile(errs, 90):.1f} ms")
    assert np.median(errs) < 0.030


# four short sentences do not hold every phone: the harness says so and uses the nearest
@pytest.mark.filterwarnings("ignore:phone .* has no samples in the candidate database")
def test_compare_runs_on_the_ingested_recordings(compared, db):
    res = json.loads((compared / "results.json").read_text())
    combo = res["combinations"]["pca/viterbi"]
    assert res["split"]["test"] and set(res["split"]["test"]) <= set(db.sequence_names)
    assert combo["status"] == "ok"
    for name in res["split"]["test"]:
        scores = combo["sequences"][name]
        assert scores["status"] == "ok"
        assert scores["frames"] == len(db.sequence_indices(db.sequence_id(name)))
        assert np.isfinite(scores["pixel_rmse"]) and 0 < scores["pixel_rmse"] < 80
    assert (compared / "report.html").exists()


def test_survey_clips_of_recorded_sequences_play_their_sound(compared, made, tmp_path):
    from toolkit.video import read_mp4

    folder = tmp_path / "survey"
    assert main(["survey", "make", "--results", str(compared / "results.json"),
                 "--db", str(made["db"]), "--out", str(folder), "--design", "turing",
                 "--raters", "2", "--sentences", "1", "--seconds", "1", "--checks", "1"]) == 0
    m = json.loads((folder / "survey.json").read_text())
    assert m["audio"] is True
    clip = next(c for c in m["clips"].values() if not c["broken"])
    got = read_mp4(folder / clip["file"], with_frames=False)
    assert got["audio"] is not None and abs(len(got["audio"]) / got["sample_rate"] - 1.0) < 0.05


# --------------------------------------------------------------------------------------
# Bad inputs: one line, and the database stays byte-identical
# --------------------------------------------------------------------------------------
@pytest.fixture
def existing(made, tmp_path):
    path = tmp_path / "speaker.h5"
    path.write_bytes(made["db"].read_bytes())
    return path, digest(path)


def _refused(capsys, existing, args, message):
    path, before = existing
    assert main(args + ["--db", str(path), "--append"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("toolkit: error: "), err
    assert message in err, err
    assert digest(path) == before


def test_no_face_anywhere(existing, tmp_path, capsys):
    sp = synthesize(SENTENCES[0])
    n = int(sp.duration * FPS)
    write_mp4(tmp_path / "wall.mp4", np.full((n, H, W, 3), 120, np.uint8), FPS, sp.audio,
              sp.sample_rate)
    (tmp_path / "wall.txt").write_text(SENTENCES[0])
    _refused(capsys, existing, ["ingest", "--video", str(tmp_path / "wall.mp4"),
                                "--transcript", str(tmp_path / "wall.txt")],
             "no frame has usable facial points")


@pytest.mark.parametrize("spoken, written, sound, message", [
    (1, 1, "silent", "no speech in the audio"),
    (1, 3, "speech", "the transcript does not match the audio"),
    (1, 1, "none", "has no sound track"),
], ids=["silence", "another sentence", "no sound track"])
def test_a_transcript_the_sound_does_not_bear_out(existing, tmp_path, capsys, spoken, written,
                                                  sound, message):
    sp = synthesize(SENTENCES[spoken])
    if sound == "silent":
        sp.audio = np.zeros_like(sp.audio)
    talking_astronaut(tmp_path / "talk.mp4", sp, audio=sound != "none")
    (tmp_path / "talk.txt").write_text(SENTENCES[written])
    _refused(capsys, existing, ["ingest", "--video", str(tmp_path / "talk.mp4"),
                                "--transcript", str(tmp_path / "talk.txt")], message)


def test_pocketsphinx_missing(existing, made, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "pocketsphinx", None)
    d = made["dir"]
    (d / "again.mp4").write_bytes((d / "talk1.mp4").read_bytes())
    _refused(capsys, existing, ["ingest", "--video", str(d / "again.mp4"),
                                "--transcript", str(d / "talk1.txt")],
             "pip install 'toolkit[align]'")
    assert main(["align", "--video", str(d / "talk1.mp4"), "--text", "x", "--out",
                 str(d / "x.TextGrid")]) == 2
    assert "toolkit[align]" in capsys.readouterr().err
