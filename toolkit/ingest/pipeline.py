"""Build or extend a mouth database from a recorded video and its phone alignment.

:func:`ingest` is `toolkit ingest`: it reads the video (:mod:`toolkit.video`; the frame rate
comes from the file) and its sound (the video's sound track, or a separate audio file of the
same length), takes the phone alignment from a file or aligns a transcript with the sound
itself (:mod:`toolkit.speech.align`), checks that the alignment covers the video, gets
facial points per frame from a landmark source (a plugin, :mod:`toolkit.ingest.landmarks`:
dlib's 68-point predictor, the built-in LBP detector and tracker, or an OpenFace 2.0 or
named-points CSV), estimates the head pose and cuts normalised mouth images
(:mod:`toolkit.ingest.pose`), measures the mouth geometry, keeps the 20 mouth landmarks in
the normalised crop where the source gives them, and writes the
:class:`~toolkit.data.database.Database` atomically. Any error leaves an existing database
file exactly as it was.

Long recordings: the video is decoded frame by frame and the mouth crops and background
frames are written to the database file in blocks of :data:`BLOCK` frames
(:class:`~toolkit.data.database.DatabaseWriter`, a temporary file renamed at the end), and
``--append`` copies the existing database block by block, so memory does not grow with the
images: what stays in memory per frame is its facial points, pose and a few numbers (a few
kilobytes a frame), plus the sound (as int16). An ingest killed part way leaves the old
file byte-identical; its temporary file is removed by the next write.

Frames whose points failed (no face, tracker lost, low confidence) are never samples: the
summary counts them and the stored ``fn`` keeps the original frame numbers, so a sequence has
gaps there. They are kept as background frames when their pose can be interpolated across a
short gap (``max_gap`` frames).

The sound is kept in the database at its own sample rate (a database has one rate: a
recording appended at another is resampled to it), cut or padded with silence to the video's
length, so that sample 0 is at frame 0. Keeping the source rate loses nothing a report or an
animation could play; the aligner resamples to the 16 kHz it needs on its own.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import math
from collections import Counter
from pathlib import Path

import numpy as np

from toolkit import __version__
from toolkit.data.alignment import read_alignment
from toolkit.data.database import Database, DatabaseWriter
from toolkit.data.phones import DEFAULT_INVENTORY
from toolkit.data.pose import to_normalised
from toolkit.files import read_text
from toolkit.ingest.landmarks import (
    LandmarkSource,
    face_points,
    mouth_points,
    resolve_source,
)
from toolkit.ingest.points import MIN_CONFIDENCE, FacePoints, IngestError, Landmarks
from toolkit.ingest.pose import (
    DEFAULT_MOUTH_DROP,
    IOD_FRACTION,
    face_template,
    fit_poses,
    lip_geometry,
    measure_mouths,
    mouth_poses,
    skin_model,
    smooth_poses,
    usable_background,
    warp_mouth,
)
from toolkit.progress import progress as bar
from toolkit.speech.align import align as align_speech
from toolkit.video import VideoError, iter_frames, read_audio, read_video_info

__all__ = ["ingest", "IngestError"]

#: A frame whose stable points miss the fitted face shape by more than this (in IOD) fails.
MAX_SHAPE_RESIDUAL = 0.08


# --------------------------------------------------------------------------------------
# The ingest step
# --------------------------------------------------------------------------------------
def ingest(video, alignment, db_path, *, landmarks=None, append: bool = False, size: int = 64,
           tier: str | None = None, progress=None, min_confidence: float = MIN_CONFIDENCE,
           smooth: float = 1.0, iod_fraction: float = IOD_FRACTION, max_gap: int = 5,
           background: bool = True, background_size: int = 256, inventory=None,
           text: str = "", transcript=None, audio=None, keep_audio: bool = True) -> dict:
    """Ingest one recorded sequence into a mouth database.

    Parameters
    ----------
    video : str or Path
        The recording (any container and codec FFmpeg reads); its frame rate is used.
    alignment : str or Path or None
        Phone alignment of the recording (TextGrid, HTK .lab or CSV; see
        :func:`toolkit.data.alignment.read_alignment`). It must last as long as the video, within
        one frame. None: align ``transcript`` with the sound.
    db_path : str or Path
        Database to write. Without ``append`` it must not exist yet; with ``append`` it must.
    landmarks : str, Path or LandmarkSource, optional
        Where the facial points come from (see
        :func:`toolkit.ingest.landmarks.resolve_source`): the name of a landmark source
        (``dlib68``, ``lbp``), ``NAME:FILE`` for a file-reading source, or an OpenFace 2.0 or
        named-points CSV with one row per video frame. Default: ``dlib68`` when
        ``toolkit[landmarks]`` is installed, else ``lbp``.
    append : bool
        Add the recording as a new sequence (next ``os`` number) of the existing database.
        Refused when the image size, fps or phone inventory differ, or the sequence name
        (the video's file stem) is already there.
    size : int
        Side of the normalised mouth images in pixels.
    tier : str, optional
        TextGrid tier holding the phones (default: 'phones' or the only interval tier).
    progress : bool, optional
        Show a progress bar (default: on a terminal only).
    min_confidence : float
        Landmark frames with a lower confidence are failed.
    smooth : float
        Standard deviation in frames of the Gaussian that smooths the head pose (0: off).
    iod_fraction : float
        Inter-ocular distance in the normalised image, as a fraction of ``size``.
    max_gap : int
        Failed frames inside a run of at most this many are still kept as background.
    background : bool
        Store the full frames (downscaled) and mouth poses for rendering.
    background_size : int
        Background frames are downscaled so their longer side is at most this.
    inventory : sequence of str, optional
        Phone inventory (default: the existing database's, else the toolkit default).
    text : str
        What was said (stored as the sequence text; default: the transcript's text).
    transcript : str or Path, optional
        UTF-8 text file of what is said; aligned with the sound (``toolkit[align]``) when no
        ``alignment`` is given.
    audio : str or Path, optional
        The sound as its own file (any format FFmpeg reads), starting with the video's first
        frame and as long as the video (within one frame); default: the video's sound track.
    keep_audio : bool
        Store the sound in the database.

    Returns
    -------
    dict
        Summary: ``db``, ``sequence``, ``os``, ``fps``, ``frames``, ``samples``,
        ``failed_frames`` (count), ``failed`` (list of frame numbers), ``failure_reasons``
        (reason -> count), ``background_frames``, ``landmark_source``, ``geometry_source``,
        ``landmark_default`` (True when no source was named), ``landmark_notice`` (the
        source's terms of use, '' if none), ``mouth_landmarks`` (whether the 20 mouth points
        were stored), ``video_duration``, ``alignment_duration``, ``alignment_source``
        (``'file'`` or ``'aligned'``), ``aligned_words``, ``audio_source`` (None without
        sound), ``audio_rate``, ``audio_seconds``, ``audio_stored``, ``pose_residual_px``
        (median misfit of the points to the face shape), ``database_samples``,
        ``database_sequences``, ``warnings`` (list of str).

    Raises
    ------
    IngestError
        Alignment not covering the video (more than one frame off), neither alignment nor
        transcript, sound of another length, landmarks of another length or without the
        needed columns, an append that does not fit the database, no usable face.
        ``VideoError`` for an unreadable video or sound, ``AlignmentError`` /
        ``DatabaseError`` for a malformed alignment or database file, ``AlignError`` for a
        transcript that does not match the sound (or no speech), ``MissingDependencyError``
        without pocketsphinx. The database file is untouched in every case.
    """

    args = dict(locals())  # the parameters, passed on as they are
    with contextlib.ExitStack() as stack:  # holds an appended-to database open
        return _ingest(stack, **args)


def _ingest(stack, video, alignment, db_path, *, landmarks, append, size, tier, progress,
            min_confidence, smooth, iod_fraction, max_gap, background, background_size,
            inventory, text, transcript, audio, keep_audio) -> dict:
    """:func:`ingest`; ``stack`` holds the database being appended to open."""
    video, db_path = Path(video), Path(db_path)
    alignment = Path(alignment) if alignment is not None else None
    transcript = Path(transcript) if transcript is not None else None
    warnings = []
    if size < 8:
        raise IngestError(f"--size {size}: mouth images must be at least 8 pixels wide")
    if alignment is None and transcript is None:
        raise IngestError(f"{video}: give its phone alignment (--alignment talk.TextGrid) or "
                          "what is said in it (--transcript talk.txt), to be aligned here")
    said = _read_transcript(transcript) if transcript is not None else None
    if said is not None and not text:
        text = " ".join(said.split())

    # --- the existing database: every refusal happens before any heavy work -------------
    old = None
    if db_path.exists() and not append:
        raise IngestError(f"{db_path}: the database exists; pass --append to add this "
                          "recording to it, or name a new file")
    if append:
        if not db_path.exists():
            raise IngestError(f"{db_path}: --append needs an existing database; there is no "
                              "such file (leave out --append to create it)")
        # read lazily: its images and background are copied block by block, never whole
        old = stack.enter_context(Database.opened(db_path, lazy=True))
        if old.image_shape != (size, size, 3):
            raise IngestError(
                f"{db_path}: cannot append {size}x{size} mouth images to a database of "
                f"{old.image_shape[0]}x{old.image_shape[1]} images; pass --size "
                f"{old.image_shape[0]}" + ("" if old.image_shape[0] == old.image_shape[1]
                                           else " (its images are not square)")
            )
        if inventory is not None and tuple(inventory) != old.inventory:
            raise IngestError(
                f"{db_path}: the database's phone inventory ({len(old.inventory)} labels: "
                f"{', '.join(old.inventory[:6])}, ...) differs from the one given "
                f"({len(tuple(inventory))} labels); a database has one inventory"
            )
        inventory = old.inventory
    inventory = tuple(inventory) if inventory is not None else DEFAULT_INVENTORY
    name = video.stem
    if old is not None and name in old.sequence_names:
        raise IngestError(f"{db_path}: it already has a sequence named {name!r} (from the "
                          "video's file name); rename the video to ingest it again")

    source = landmarks if isinstance(landmarks, LandmarkSource) else resolve_source(landmarks)
    source.check_available()

    info = read_video_info(video)
    fps, n = info["fps"], info["frames"]
    if old is not None and abs(old.fps - fps) > 1e-3 * old.fps:
        raise IngestError(f"{video}: {fps:g} fps, but the database {db_path} is at "
                          f"{old.fps:g} fps; convert the video to {old.fps:g} fps first")
    sound, rate, sound_source = _sound(video, audio, n, fps,
                                       needed=alignment is None)
    aligned = None
    if alignment is not None:
        align = read_alignment(alignment, tier=tier, inventory=inventory)
        _check_duration(align, alignment, video, n, fps)
    else:
        aligned = align_speech(sound, rate, said, inventory=inventory,
                               where=str(audio if audio is not None else video))
        align = aligned.phones
        _check_duration(align, f"the alignment of {transcript}", video, n, fps)
    if not keep_audio:
        sound = None
    elif sound is not None:
        sound = _pcm16(sound)  # what the database stores; half the memory of float32

    # --- facial points and head pose --------------------------------------------------
    lm = _facial_points(video, source, n, progress)
    _some_face(lm.reasons, lm.path or video)
    fp = face_points(lm, min_confidence)
    _some_face(fp.reasons, lm.path or video)
    ok, reasons, poses, res, mouth = _head_pose(fp, lm.path or video, size, iod_fraction,
                                                smooth)
    usable = usable_background(ok, max_gap) if background else np.zeros(n, bool)
    fn = np.flatnonzero(ok)

    lips20 = mouth_points(lm, ok)
    if lips20 is not None:
        lips20 = np.stack([_to_crop(p, pose, size) for p, pose in zip(lips20[ok], poses[ok])])
    if fp.lips is not None:
        geometry = lip_geometry(fp.lips[ok], poses[ok], size)
        geometry_source = "lip landmarks (mouth_left/right/top/bottom)" \
            if lm.source == "points-csv" else \
            "lip landmarks (outer contour 48-54 width, 51-57 height)"
    else:
        geometry = None  # measured from the crops once they are written
        geometry_source = "image (lip-colour and darkness segmentation, approximate)"

    labels = align.sample(fps, n)
    phone_all = np.array([inventory.index(p) for p in labels], np.int16)

    # --- provenance ------------------------------------------------------------------
    os_new = 0 if old is None else old.n_sequences
    failed = np.flatnonzero(~ok)
    why = Counter(reasons[i] for i in failed)
    entry = {
        "sequence": name, "os": os_new, "video": _file_info(video),
        "alignment": _file_info(alignment) if alignment is not None else None,
        "transcript": _file_info(transcript) if transcript is not None else None,
        "aligner": None if aligned is None else {
            **aligned.info, "mean_fit": aligned.mean_fit, "worst_fit": aligned.worst_fit,
            "letter_to_sound": aligned.letter_to_sound},
        "audio": None if sound_source is None else {
            "source": sound_source, "rate": rate, "seconds": n / fps,
            "stored": sound is not None},
        "landmarks": _file_info(lm.path) if lm.path is not None else None,
        "landmark_source": source.name, "landmark_source_version": source.version,
        "landmark_params": _jsonable(source.get_params()),
        "landmark_notice": source.notice, "mouth_landmarks": lips20 is not None,
        "geometry_source": geometry_source,
        "frames": int(n), "samples": int(ok.sum()), "failed_frames": int(len(failed)),
        "fps": fps, "video_codec": info["codec"], "frame_size": [info["width"], info["height"]],
        "toolkit_version": __version__,
        "ingested_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "settings": {"size": size, "iod_fraction": iod_fraction, "smooth": smooth,
                     "min_confidence": min_confidence, "max_gap": max_gap,
                     "mouth_in_face_frame": [mouth.real, mouth.imag]},
    }
    seg = {"os": np.full(len(align), os_new), "start": align.starts, "end": align.ends,
           "phone": np.array([inventory.index(p) for p in align.phones])}

    # --- cut the mouths, keep the background: streamed into the database file ----------
    has_landmarks = lips20 is not None or (old is not None and old.landmarks is not None)
    n_art = 0 if old is None or old.articulation is None else old.articulation.shape[1]
    if n_art:
        # Recorded video has no ground-truth articulation: NaN marks "unknown".
        warnings.append("the database has ground-truth articulation; the new sequence's "
                        "rows are NaN (unknown)")
    if has_landmarks and (lips20 is None or old is not None and old.landmarks is None):
        warnings.append("mouth landmarks are stored for only some sequences; the others' "
                        "rows are NaN (unknown)")
    with DatabaseWriter(db_path, (size, size, 3), landmarks=has_landmarks,
                        articulation=n_art) as writer:
        if old is not None:
            _copy_database(old, writer, has_landmarks)
        n_before = len(writer)
        new_bg = _stream_new_sequence(
            writer, video, n, ok, usable, poses, size, info, background_size, progress,
            old=old, meta={"os": os_new, "fn": fn, "phone": phone_all[fn],
                           "geometry": geometry, "landmarks": lips20, "articulation": n_art},
            warnings=warnings)
        if geometry is None:
            writer.set_geometry(n_before, _streamed_image_geometry(writer, n_before))
        db = writer.finish(**_database_rest(old, seg, name, text, entry, warnings, sound, rate,
                                            fps, inventory))

    summary = {
        "db": str(db_path), "sequence": name, "os": os_new, "fps": fps, "frames": int(n),
        "samples": int(ok.sum()), "failed_frames": int(len(failed)),
        "failed": [int(i) for i in failed], "failure_reasons": dict(why),
        "background_frames": int(new_bg),
        "landmark_source": source.name, "landmark_default": landmarks is None,
        "landmark_notice": source.notice, "mouth_landmarks": lips20 is not None,
        "geometry_source": geometry_source, "video_duration": n / fps,
        "alignment_duration": align.duration,
        "alignment_source": "file" if aligned is None else "aligned",
        "aligned_words": None if aligned is None else len(aligned.words),
        "audio_source": sound_source, "audio_rate": rate,
        "audio_seconds": None if sound_source is None else n / fps,
        "audio_stored": sound is not None,
        "pose_residual_px": float(np.nanmedian(res[ok])) if ok.any() else float("nan"),
        "database_samples": len(db), "database_sequences": db.n_sequences,
        "warnings": warnings,
    }
    return summary


def _facial_points(video, source, n, progress) -> Landmarks:
    """Points of every frame from ``source``, one row per video frame."""
    if source.reads_frames:
        counted = _Counted(bar(iter_frames(video), total=n, desc=f"landmarks ({source.name})",
                               show=progress, unit="frame"))
        lm = source.locate(counted)
        _check_decoded(video, counted.count, n)
    else:
        lm = source.locate()
    if len(lm) != n:
        raise IngestError(
            f"{lm.path or source.name}: {len(lm)} frames of landmarks, but the video {video} "
            f"has {n} frames; the landmarks must come from this video, one row per frame"
        )
    return lm


def _some_face(reasons, where):
    """Raise unless some frame has no failure reason (the most common reason is named)."""
    if all(reasons):
        why = Counter(reasons).most_common(1)
        raise IngestError(f"{where}: no frame has usable facial points "
                          f"({why[0][0] if why else 'no frames'}); nothing to ingest")


class _Counted:
    """An iterable of frames that counts what it yielded (to catch a truncated video)."""

    def __init__(self, frames):
        self.frames = frames
        self.count = 0

    def __iter__(self):
        for f in self.frames:
            self.count += 1
            yield f


def _to_crop(points, pose, size):
    """Image-pixel points (k, 2) -> pixels of the normalised mouth image (k, 2), float32."""
    z = to_normalised(points[:, 0] + 1j * points[:, 1], pose, size)
    return np.stack([z.real, z.imag], axis=1).astype(np.float32)


def _jsonable(params: dict) -> dict:
    return {k: (v if isinstance(v, (str, int, float, bool, type(None))) else repr(v))
            for k, v in params.items()}


def _head_pose(fp: FacePoints, where, size, iod_fraction, smooth):
    """Smoothed mouth poses of every frame, and which frames are good.

    Returns
    -------
    ok : bool ndarray of shape (n_frames,)
        Good frames: points found and consistent with the sequence's face shape.
    reasons : list of str
        Why each bad frame failed.
    poses : ndarray of shape (n_frames, 4)
        Smoothed ``(cx, cy, scale, angle)``, interpolated across bad frames.
    residual : ndarray of shape (n_frames,)
        RMS misfit of the points to the face shape (image pixels).
    mouth : complex
        The mouth centre in the face frame.
    """
    ok = fp.ok.copy()
    reasons = list(fp.reasons)
    tpl = face_template(fp.stable, ok, fp.left_idx, fp.right_idx)
    c, t, res = fit_poses(fp.stable, ok, tpl)
    iod = np.abs(c)
    for i in np.flatnonzero(ok):
        if not np.isfinite(c[i]) or res[i] > MAX_SHAPE_RESIDUAL * iod[i]:
            ok[i] = False
            reasons[i] = "points do not fit the face shape"
    if not ok.any():
        raise IngestError(f"{where}: the facial points fit no consistent face shape in any "
                          "frame")
    if ok.sum() < fp.ok.sum():
        # Outliers were dropped: refit the template on the clean frames.
        tpl = face_template(fp.stable, ok, fp.left_idx, fp.right_idx)
        c, t, res = fit_poses(fp.stable, ok, tpl)
    mouth_pts = None
    if fp.lips is not None:
        mouth_pts = fp.lips.mean(axis=1)
    elif fp.mouth is not None:
        mouth_pts = fp.mouth
    if mouth_pts is not None:
        # The median over the sequence: a fixed point of the face, so the crop follows the
        # head and not the jaw.
        face = (mouth_pts[ok] - t[ok]) / c[ok]
        mouth = complex(np.median(face.real), np.median(face.imag))
    else:
        mouth = complex(0.0, DEFAULT_MOUTH_DROP)
    raw = mouth_poses(c, t, mouth, size, iod_fraction)
    return ok, reasons, smooth_poses(raw, ok, sigma=smooth), res, mouth


def _check_duration(align, alignment, video, n, fps):
    dur = n / fps
    if abs(align.duration - dur) > 1.0 / fps + 1e-9:
        raise IngestError(
            f"{alignment}: the alignment lasts {align.duration:.3f} s but the video {video} "
            f"lasts {dur:.3f} s ({n} frames at {fps:g} fps); they differ by "
            f"{abs(align.duration - dur):.3f} s, more than one frame ({1 / fps:.3f} s). Is the "
            "alignment for this video?"
        )


def _read_transcript(path: Path) -> str:
    said = read_text(path, "transcript file", IngestError)
    if not said.strip():
        raise IngestError(f"{path}: the transcript is empty; write what is said in the video")
    return said


def _sound(video, audio, n, fps, needed: bool):
    """The recording's sound cut or padded to the video's length: (samples, rate, source).

    ``(None, None, None)`` when the video has no sound track and none was given, unless
    ``needed`` (to align a transcript), which is then an error.
    """
    if audio is not None:
        samples, rate = read_audio(audio)
        source = _file_info(audio)
        have, want = len(samples) / rate, n / fps
        if abs(have - want) > 1.0 / fps + 1e-9:
            raise IngestError(
                f"{audio}: the sound lasts {have:.3f} s but the video {video} lasts "
                f"{want:.3f} s ({n} frames at {fps:g} fps); they differ by more than one "
                "frame. Is it this video's sound, starting with its first frame?")
    else:
        try:
            samples, rate = read_audio(video)
        except VideoError as e:
            if "no sound track" not in str(e):
                raise
            if needed:
                raise IngestError(f"{video}: the video has no sound track to align the "
                                  "transcript with; give the speech as --audio speech.wav, "
                                  "or a phone alignment as --alignment") from None
            return None, None, None
        source = "video sound track"
    m = int(round(n / fps * rate))
    samples = samples[:m]
    if len(samples) < m:
        samples = np.concatenate([samples, np.zeros(m - len(samples), np.float32)])
    return samples, int(rate), source


def _check_decoded(video, count, n):
    if count != n:
        raise IngestError(f"{video}: decoded {count} frames, but the file announces {n}; the "
                          "video may be truncated or have a variable frame rate (re-encode it "
                          "at a constant frame rate)")


def _file_info(path) -> dict:
    path = Path(path)
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return {"name": path.name, "path": str(path.resolve()), "bytes": path.stat().st_size,
            "sha256": h.hexdigest()}


#: Frames decoded per block: mouth crops and background frames are written in blocks of
#: this many, so memory stays bounded whatever the length of the recording.
BLOCK = 256


def _copy_database(old, writer, has_landmarks: bool) -> None:
    """Copy the samples and background of the database being appended to, block by block."""
    n = len(old)
    for s in range(0, n, BLOCK):
        e = min(n, s + BLOCK)
        lms = None
        if has_landmarks:
            lms = old.landmarks[s:e] if old.landmarks is not None else \
                np.full((e - s, 20, 2), np.nan, np.float32)
        writer.add_samples(
            old.images[s:e], old.os[s:e], old.fn[s:e], old.phone[s:e], old.geometry[s:e],
            landmarks=lms,
            articulation=None if old.articulation is None else old.articulation[s:e])
    if old.background is not None:
        m = len(old.background)
        for s in range(0, m, BLOCK // 8):
            e = min(m, s + BLOCK // 8)
            writer.add_background(old.background[s:e], old.background_mouth[s:e])


def _stream_new_sequence(writer, video, n, ok, usable, poses, size, info, background_size,
                         progress, *, old, meta, warnings) -> int:
    """Decode the video once; cut the mouths and keep the background frames, written in
    blocks. Returns the number of background frames kept."""
    import cv2

    f_bg = min(1.0, background_size / max(info["width"], info["height"]))
    target = None if old is None or old.background is None else \
        tuple(old.background.shape[1:3])
    fn, os_new, geometry, lips20 = meta["fn"], meta["os"], meta["geometry"], meta["landmarks"]
    n_art = meta["articulation"]
    phone = meta["phone"]
    crops, bgs, bg_poses = [], [], []
    state = {"samples": 0, "bg": 0, "keep_bg": True}

    def flush_samples():
        if not crops:
            return
        a = state["samples"]
        b = a + len(crops)
        lms = None
        if writer.has_landmarks:
            lms = lips20[a:b] if lips20 is not None else \
                np.full((b - a, 20, 2), np.nan, np.float32)
        geom = geometry[a:b] if geometry is not None else np.zeros((b - a, 2), np.float32)
        writer.add_samples(np.stack(crops), np.full(b - a, os_new), fn[a:b], phone[a:b], geom,
                           landmarks=lms,
                           articulation=np.full((b - a, n_art), np.nan, np.float32)
                           if n_art else None)
        state["samples"] = b
        crops.clear()

    def flush_background():
        if bgs and state["keep_bg"]:
            writer.add_background(np.stack(bgs), np.array(bg_poses, np.float32))
            state["bg"] += len(bgs)
        bgs.clear()
        bg_poses.clear()

    count = 0
    for i, img in enumerate(bar(iter_frames(video), total=n, desc="cutting mouths",
                                show=progress, unit="frame")):
        count += 1
        if i >= n:
            continue
        if ok[i]:
            crops.append(warp_mouth(img, poses[i], size))
            if len(crops) >= BLOCK:
                flush_samples()
        if usable[i] and state["keep_bg"]:
            pose = poses[i].astype(np.float64).copy()
            if f_bg < 1.0:
                img = cv2.resize(img, None, fx=f_bg, fy=f_bg, interpolation=cv2.INTER_AREA)
                # cv2.resize maps pixel centres by x' = (x + 0.5) f - 0.5.
                pose[:2] = (pose[:2] + 0.5) * f_bg - 0.5
                pose[2] *= f_bg
            if target is not None and img.shape[:2] != target:
                (h0, w0), (h1, w1) = target, img.shape[:2]
                if abs(w0 / h0 - w1 / h1) < 0.01 * (w0 / h0):
                    f = w0 / w1
                    img = cv2.resize(img, (w0, h0), interpolation=cv2.INTER_AREA)
                    pose[:2] = (pose[:2] + 0.5) * f - 0.5
                    pose[2] *= f
                else:
                    warnings.append(f"background frames not stored: this video's frames "
                                    f"({w1}x{h1}) have another shape than the database's "
                                    f"({w0}x{h0})")
                    state["keep_bg"] = False
                    continue
            bgs.append(img)
            bg_poses.append(pose)
            if len(bgs) >= BLOCK // 8:
                flush_background()
    _check_decoded(video, count, n)
    flush_samples()
    flush_background()
    return state["bg"]


def _streamed_image_geometry(writer, start: int) -> np.ndarray:
    """Mouth geometry of the samples ``start:`` measured from their written images in
    blocks (:func:`toolkit.ingest.pose.image_geometry`, its skin model over them all)."""
    n = len(writer) - start
    blocks = [(s, min(n, s + BLOCK)) for s in range(0, n, BLOCK)]
    model = skin_model((writer.images(start + a, start + b) for a, b in blocks), n)
    return np.concatenate([measure_mouths(writer.images(start + a, start + b), model)
                           for a, b in blocks]) if blocks else np.zeros((0, 2))


def _database_rest(old, seg, name, text, entry, warnings, sound, rate, fps, inventory) -> dict:
    """Everything of the new database but its samples and background frames."""
    if old is None:
        return {
            "fps": fps, "inventory": inventory, "sequence_names": [name],
            "sequence_texts": [text],
            "provenance": {"generator": "toolkit ingest", "toolkit_version": __version__,
                           "synthetic": False, "sources": [entry]},
            "segments": seg,
            **({} if sound is None else
               {"audio": sound, "audio_offsets": [0, len(sound)], "audio_rate": rate}),
        }
    if old.segments is not None:
        oseg = old.segments
    else:
        parts = [old.alignment(s) for s in range(old.n_sequences)]
        oseg = {"os": np.concatenate([np.full(len(a), s) for s, a in enumerate(parts)]),
                "start": np.concatenate([a.starts for a in parts]),
                "end": np.concatenate([a.ends for a in parts]),
                "phone": np.concatenate([[old.inventory.index(p) for p in a.phones]
                                         for a in parts])}
    prov = dict(old.provenance)
    prov["sources"] = list(prov.get("sources", [])) + [entry]
    prov.setdefault("synthetic", False)
    if prov["synthetic"]:
        prov["contains_recorded"] = True
    return {
        **_append_audio(old, None if sound is None else (sound, rate), warnings),
        "fps": old.fps, "inventory": old.inventory,
        "sequence_names": list(old.sequence_names) + [name],
        "sequence_texts": list(old.sequence_texts) + [text], "provenance": prov,
        "articulation_names": old.articulation_names,
        "segments": {k: np.concatenate([np.asarray(oseg[k]), np.asarray(seg[k])])
                     for k in seg},
    }


def _pcm16(samples) -> np.ndarray:
    """Float samples in [-1, 1] as int16, as the database stores them (the float array is
    used as scratch space: no float temporaries the size of the recording)."""
    x = np.asarray(samples)
    if x.dtype == np.int16:
        return x
    if x.dtype != np.float32:
        x = x.astype(np.float32)
    np.multiply(x, 32767.0, out=x)
    np.round(x, out=x)
    np.clip(x, -32768, 32767, out=x)
    return x.astype(np.int16)


def _append_audio(old, sound, warnings) -> dict:
    """The audio arguments of the extended database: the old sound plus the new sequence's."""
    if sound is None and old.audio is None:
        return {}
    rate = old.audio_rate if old.audio is not None else sound[1]
    audio = old.audio if old.audio is not None else np.zeros(0, np.int16)
    offsets = (old.audio_offsets if old.audio_offsets is not None
               else np.zeros(old.n_sequences + 1, np.int64))
    new = np.zeros(0, np.int16)
    if sound is not None:
        samples, r = sound
        new = np.asarray(samples)
        if r != rate:
            from scipy.signal import resample_poly

            g = math.gcd(int(rate), int(r))
            x = new.astype(np.float32) / 32767.0 if new.dtype == np.int16 else new
            new = _pcm16(resample_poly(x, int(rate) // g, int(r) // g).astype(np.float32))
            warnings.append(f"the sound was resampled from {r} Hz to the database's "
                            f"{rate:g} Hz")
        elif new.dtype != np.int16:
            new = _pcm16(np.array(new, np.float32))
    return {"audio": np.concatenate([audio, new]),
            "audio_offsets": np.concatenate([offsets, [offsets[-1] + len(new)]]),
            "audio_rate": rate}
