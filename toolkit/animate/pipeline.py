"""Text to talking-head video: the synthesis pipeline of SYSTEM.md section 2, end to end.

    text -> TTS (audio + phones with durations)            toolkit.animate.tts
         (or recorded speech + its forced alignment)       toolkit.speech.align
         -> targets, one phone per video frame             toolkit.selection.targets
         -> feature space of the WHOLE database            toolkit.features
         -> lattice, costs and selection                   toolkit.selection
         -> rendering into the background sequence         toolkit.animate.render
         -> MP4 with the speech muxed in                   toolkit.video
         -> (optional) a PNG strip of labelled frames, the frames as numbered PNGs, and
            the selection frame by frame (JSON or TSV)   toolkit.selection.export

Nothing is held out: when animating new text every recorded sequence is a candidate source.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from toolkit.animate.tts import TTSResult, synthesize
from toolkit.errors import ToolkitError
from toolkit.selection.params import load_params
from toolkit.speech.align import align as align_speech
from toolkit.video import read_audio

#: Frames shown in the PNG strip (spread evenly over the utterance).
STRIP_FRAMES = 12
#: File name of output frame ``k`` in a ``--frames`` folder.
FRAME_NAME = "frame_{:06d}.png"


def _open_db(db):
    from toolkit.data.database import Database, load_database

    if db is None:
        from toolkit.speaker.builtin import builtin_database

        return builtin_database()
    if isinstance(db, Database):
        return db
    return load_database(db)


def _phonetic_context(labels, k: int, n: int = 1) -> str:
    """``P-n .. P0 .. Pn`` around frame ``k`` of a per-frame label list (silence outside)."""
    out = []
    for t in range(k - n, k + n + 1):
        lab = labels[t] if 0 <= t < len(labels) else "SIL"
        out.append(f"[{lab}]" if t == k else lab)
    return " ".join(out)


def strip_frame_numbers(n_frames: int, n: int = STRIP_FRAMES) -> list:
    """The frames a strip shows: ``n`` (at most) spread evenly, first and last included."""
    if n_frames <= 0:
        return []
    return sorted(set(np.linspace(0, n_frames - 1, min(n, n_frames)).round().astype(int)
                      .tolist()))


def write_strip(path, frames, labels, indices, db, scale: int | None = None,
                columns: int = 6) -> list:
    """A PNG strip of frames, each labelled with its frame number and phonetic context.

    Parameters
    ----------
    path : str or Path
    frames : dict {frame number: ndarray of shape (H, W, 3), uint8}
        The frames to show (see :func:`strip_frame_numbers`), or an array (T, H, W, 3) of
        which :data:`STRIP_FRAMES` spread evenly are shown.
    labels : list of str, length T
        Target phone of every frame.
    indices : ndarray of shape (T,)
        Selected sample of every frame (its sequence and frame number are shown too).
    db : Database
    scale : int, optional
        Pixel magnification (default: tiles at least 160 pixels wide).
    columns : int
        Tiles per row.

    Returns
    -------
    list of int
        The frame numbers shown.
    """
    import cv2

    from toolkit.files import write_bytes_atomic

    if not isinstance(frames, dict):
        frames = {k: frames[k] for k in strip_frame_numbers(len(frames))}
    show = sorted(frames)
    H, W = frames[show[0]].shape[:2]
    if scale is None:
        scale = max(1, int(np.ceil(160 / W)))
    tw, th = W * scale, H * scale
    band, cols = 46, min(len(show), columns)
    rows = -(-len(show) // cols)
    sheet = np.full((rows * (th + band), cols * (tw + 4) + 4, 3), 255, np.uint8)
    for j, k in enumerate(show):
        x, y = 4 + (j % cols) * (tw + 4), (j // cols) * (th + band)
        sheet[y:y + th, x:x + tw] = cv2.resize(frames[k], (tw, th),
                                               interpolation=cv2.INTER_NEAREST)
        i = int(indices[k])
        lines = [f"frame {k}", _phonetic_context(labels, k),
                 f"os {int(db.os[i])} fn {int(db.fn[i])}"]
        for r, text in enumerate(lines):
            cv2.putText(sheet, text, (x + 2, y + th + 13 + 14 * r), cv2.FONT_HERSHEY_SIMPLEX,
                        0.38, (0, 0, 0), 1, cv2.LINE_AA)
    ok, png = cv2.imencode(".png", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    if not ok:  # pragma: no cover - OpenCV always encodes PNG
        raise ToolkitError(f"could not encode the strip for {path}")
    write_bytes_atomic(path, png.tobytes())
    return show


def frames_folder(folder, overwrite: bool = False) -> Path:
    """Check (and create) the folder the frames go to, before any work is done.

    A new or empty folder is used as it is. A folder with files in it is refused unless
    ``overwrite``: then frames of the same names are replaced, frames numbered beyond the new
    animation are removed once it is written (so the folder holds exactly its frames), and
    any other file is left alone.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ToolkitError(f"--frames {folder}: this is a file, not a folder; name a folder")
    if folder.is_dir() and any(folder.iterdir()) and not overwrite:
        raise ToolkitError(f"--frames {folder}: the folder is not empty; name a new or empty "
                           "folder, or pass --overwrite to replace its frames")
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def write_frame_png(folder, k: int, frame) -> Path:
    """Write output frame ``k`` as ``folder/frame_{k:06d}.png``, atomically."""
    import cv2

    from toolkit.files import write_bytes_atomic

    ok, png = cv2.imencode(".png", cv2.cvtColor(np.asarray(frame), cv2.COLOR_RGB2BGR))
    if not ok:  # pragma: no cover - OpenCV always encodes PNG
        raise ToolkitError(f"could not encode frame {k} for {folder}")
    path = Path(folder) / FRAME_NAME.format(k)
    write_bytes_atomic(path, png.tobytes())
    return path


def _remove_stale_frames(folder, n: int) -> int:
    """Remove ``frame_NNNNNN.png`` files numbered ``n`` or more; returns how many."""
    gone = 0
    for f in Path(folder).glob("frame_*.png"):
        stem = f.stem[len("frame_"):]
        if stem.isdigit() and len(stem) == 6 and int(stem) >= n:
            f.unlink()
            gone += 1
    return gone
def recorded_speech(audio, text: str, inventory):
    """Recorded speech of ``text`` and its aligned phones, as the TTS front end gives them.

    Returns
    -------
    speech : TTSResult
        The recording (int16) with the phones and durations of its forced alignment.
    name : str
        The recording's file name (``'recording'`` for samples given as an array).
    """
    if isinstance(audio, tuple):
        (samples, sr), name, where = audio, "recording", "the recording"
    else:
        (samples, sr), name, where = read_audio(audio), Path(audio).name, str(audio)
    al = align_speech(samples, sr, text, inventory=inventory, where=where)
    a = np.asarray(samples)
    if a.dtype.kind == "f":
        a = np.clip(np.round(a * 32767.0), -32768, 32767).astype(np.int16)
    return TTSResult(audio=a, sample_rate=int(sr), phones=al.phones.phones,
                     starts=al.phones.starts, durations=al.phones.ends - al.phones.starts,
                     text=text), name


def animate(text: str, out, *, db=None, features: str = "lle", selector: str = "viterbi",
            params=None, strip=None, progress=None, voice: str = "en-us",
            rate: int | None = None, feature_params: dict | None = None,
            selector_params: dict | None = None, export=None, frames=None,
            overwrite_frames: bool = False, audio=None) -> dict:
    """Turn ``text`` into an MP4 of the talking head saying it.

    With ``audio`` the head says it with that recorded speech instead of the TTS voice: the
    text is aligned with the recording (:func:`toolkit.speech.align.align`, pocketsphinx)
    and the recording is muxed into the video.

    Parameters
    ----------
    text : str
        What to say (long text is synthesised in chunks, with progress).
    out : str or Path
        MP4 file to write (atomically).
    db : Database, str, Path or None
        The mouth database; None uses the cached built-in speaker.
    features : str
        Feature-space plugin name (``toolkit plugins`` lists them).
    selector : str
        Selector plugin name.
    params : CostParams, dict, str or Path, optional
        Cost parameters, e.g. the TOML file ``toolkit train`` wrote; default: published values.
    strip : str or Path, optional
        Also write a PNG strip of labelled frames here.
    export : str or Path, optional
        Also write the selection frame by frame here (``.json`` or ``.tsv``, see
        :mod:`toolkit.selection.export`).
    frames : str or Path, optional
        Also write every rendered frame as ``frame_NNNNNN.png`` into this folder (see
        :func:`frames_folder` for an existing one).
    overwrite_frames : bool
        Let ``frames`` name a folder that already has files in it.
    progress : bool, optional
        Progress bars on or off (default: on a terminal).
    voice, rate : espeak-ng voice and words per minute.
    feature_params, selector_params : dict, optional
        Keyword arguments of the plugins.
    audio : str or Path or (ndarray, int), optional
        Recorded speech of ``text`` (any format FFmpeg reads, or mono samples and their
        rate); ``voice`` and ``rate`` are then unused.

    Returns
    -------
    dict
        ``out``, ``strip``, ``text``, ``frames``, ``fps``, ``duration`` (video seconds),
        ``audio_duration``, ``speech`` (``'tts'`` or the recording's name), ``phones``
        (TTS or aligned labels), ``indices`` (selected sample per frame,
        list), ``frame_phones`` (target label per frame), ``features``, ``selector``,
        ``params``, ``video_codec``, ``seconds`` (time per stage) and
        ``realtime_factor`` (video seconds per second of selection plus rendering),
        ``export`` and ``frames`` (the paths written, or None), ``stale_frames_removed``.
    """
    from toolkit.animate.render import iter_frames
    from toolkit.features import fit_feature_space
    from toolkit.registry import get_selector
    from toolkit.selection import synthesise
    from toolkit.selection.export import check_export_path, write_selection
    from toolkit.selection.targets import targets_from_phones
    from toolkit.video import write_mp4

    seconds = {}
    t0 = time.perf_counter()
    if export is not None:
        check_export_path(export)
    frames_dir = frames_folder(frames, overwrite_frames) if frames is not None else None
    cost = load_params(params)
    sel_cls = get_selector(selector)  # fail early on an unknown name, before any work
    database = _open_db(db)
    seconds["load"] = time.perf_counter() - t0

    t = time.perf_counter()
    if audio is None:
        speech = synthesize(text, voice=voice, rate=rate, progress=progress)
        said, kind = speech.text, "tts"
    else:
        speech, kind = recorded_speech(audio, text, database.inventory)
        said = text
    targets = targets_from_phones(speech.phones, speech.durations, database.fps,
                                  database.inventory, source=f"{kind}: {said[:40]!r}")
    seconds["tts" if audio is None else "alignment"] = time.perf_counter() - t

    t = time.perf_counter()
    space = fit_feature_space(database, features, feature_params, exclude_os=(),
                              progress=progress)
    seconds["features"] = time.perf_counter() - t

    t = time.perf_counter()
    path = synthesise(database, space.features, targets=targets,
                      selector=sel_cls(**(selector_params or {})), params=cost, exclude_os=())
    indices = np.asarray(path.indices, dtype=np.int64)
    seconds["selection"] = time.perf_counter() - t

    bar = None
    if progress is not False:
        from toolkit.progress import progress as make_bar

        bar = make_bar(total=len(indices), desc="video", unit="frame",
                       show=progress)
    t = time.perf_counter()
    # only the strip's frames are kept, so long texts stream through in constant memory
    wanted = set(strip_frame_numbers(len(indices))) if strip is not None else set()
    keep = {}

    def rendered():
        for k, f in enumerate(iter_frames(database, indices)):
            if k in wanted:
                keep[k] = f
            if frames_dir is not None:
                write_frame_png(frames_dir, k, f)
            yield f

    def tick(n):
        if bar is not None:
            bar.update(1)

    try:
        info = write_mp4(out, rendered(), database.fps, speech.audio, speech.sample_rate,
                         progress=tick)
    finally:
        if bar is not None:
            bar.close()
    seconds["render_and_encode"] = time.perf_counter() - t

    shown = None
    if strip is not None:
        shown = write_strip(strip, keep, targets.labels, indices, database)
    stale = _remove_stale_frames(frames_dir, len(indices)) if frames_dir is not None else 0
    if export is not None:
        write_selection(export, database, path, targets,
                        source={"text": speech.text, "features": features})

    work = seconds["selection"] + seconds["render_and_encode"]
    return {
        "out": str(out), "strip": str(strip) if strip is not None else None,
        "strip_frames": shown, "text": said, "frames": int(info["frames"]),
        "fps": database.fps, "duration": info["duration"],
        "audio_duration": speech.duration, "speech": kind, "phones": list(speech.phones),
        "frame_phones": targets.labels, "indices": indices.tolist(),
        "features": features, "selector": selector, "params": cost.to_dict(),
        "video_codec": info["video_codec"], "database": database.path,
        "synthetic": database.synthetic, "seconds": seconds,
        "realtime_factor": info["duration"] / work if work > 0 else float("inf"),
        "export": str(export) if export is not None else None,
        "frames_dir": str(frames_dir) if frames_dir is not None else None,
        "stale_frames_removed": stale,
    }
