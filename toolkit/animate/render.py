"""Rendering: put selected mouth samples back into the face of a background sequence.

Each selected normalised mouth image is warped with the similarity transform stored for the
background frame it goes into (``db.background_mouth``, the pose of :mod:`toolkit.data.pose`:
centre ``cx, cy`` in background pixels, ``scale`` background pixels per normalised-mouth
pixel, ``angle`` in radians counter-clockwise as seen on screen) and blended in through a
feathered elliptical alpha mask (SYSTEM.md section 2, step 5). The mask is 1 over the lips
and falls smoothly to 0 before the edge of the mouth image, so the rectangle of the sample
never shows; its size comes from the database's largest mouths (:func:`database_mask`), so
that it leaves out the nostrils, which would ghost with the samples' residual pose jitter.
Before blending, the mouth's colour is shifted so that its mean under the mask's border ring
matches the background's there, which hides the illumination difference between the
recording a sample came from and the background.

An utterance longer than the background sequence ping-pongs over it (frames ``0 .. m-1``, then
``m-2 .. 1``, then again), so head motion never jumps the way a plain loop would.

Several selections of one sentence (the recording and its syntheses) are shown side by side
by :func:`iter_tiles` and written by :func:`write_tiles`: every tile is rendered onto the same
background frames, so the tiles differ only in their mouths, and each is labelled with its
name and, frame by frame, the phone and source ``sequence:frame`` of the sample it shows.
The reports and the survey's clips are made with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.data.pose import pose_matrix
from toolkit.video import write_video

#: Default width of the soft edge, as a fraction of the ellipse radius.
FEATHER = 0.35


def background_index(t, m: int) -> np.ndarray:
    """Background frame shown at output frame ``t`` for a background of ``m`` frames.

    Ping-pong: ``0, 1, .., m-1, m-2, .., 1, 0, 1, ..``; no frame is shown twice in a row, so
    there is no seam and no freeze.

    Parameters
    ----------
    t : int or ndarray of int
    m : int

    Returns
    -------
    ndarray of int, same shape as ``t``
    """
    t = np.asarray(t, dtype=np.int64)
    if m <= 1:
        return np.zeros_like(t)
    period = 2 * m - 2
    k = np.mod(t, period)
    return np.where(k < m, k, period - k)


def feather_mask(h: int, w: int, feather: float = FEATHER, centre=None,
                 radii=None) -> np.ndarray:
    """A soft elliptical alpha mask over an ``h`` x ``w`` mouth image.

    Alpha is 1 inside ``(1 - feather)`` of the ellipse radius and falls to 0 at the ellipse
    with a smoothstep, whose slope is 0 at both ends, so the blend has no visible edge.

    Parameters
    ----------
    h, w : int
    feather : float in (0, 1]
    centre : (x, y), optional
        Ellipse centre in pixels (default: the image centre).
    radii : (rx, ry), optional
        Ellipse radii in pixels (default: inscribed in the image, ``w / 2, h / 2``).

    Returns
    -------
    ndarray of shape (h, w), float32 in [0, 1]
    """
    if not 0 < feather <= 1:
        raise ValueError(f"feather must be in (0, 1], got {feather}")
    cx, cy = centre if centre is not None else ((w - 1) / 2.0, (h - 1) / 2.0)
    rx, ry = radii if radii is not None else (w / 2.0, h / 2.0)
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    r = np.hypot((u - cx) / rx, (v - cy) / ry)
    x = np.clip((1.0 - r) / feather, 0.0, 1.0)
    return (x * x * (3.0 - 2.0 * x)).astype(np.float32)


def database_mask(db, feather: float = FEATHER, margin: float | None = None) -> np.ndarray:
    """A feathered mask fitted to where this database's mouths move.

    An ellipse inscribed in the whole sample would also blend in its top (the nostrils, on
    most crops), and those move a little from sample to sample with the residual pose jitter,
    which shows as a ghost. So the mask's fully opaque core is fitted to the articulating
    region: the rows and columns where the mean of the most open mouths (top 5 % of mouth
    height) differs from the mean of the most closed ones (bottom 5 %) by more than a tenth
    of the largest difference, widened to the widest mouth (99th percentile of the mouth
    width) and by ``margin`` pixels (default ``size / 32``). The soft edge runs outwards from
    the core and the whole ellipse is kept inside the image, so its rim is never cut.

    Parameters
    ----------
    db : Database
    feather : float in (0, 1]
    margin : float, optional

    Returns
    -------
    ndarray of shape (h, w), float32
        The inscribed mask of :func:`feather_mask` when the database shows no articulation.
    """
    h, w = db.image_shape[:2]
    height = np.asarray(db.geometry[:, 0], dtype=float)
    if len(db) < 8 or feather >= 1 or not np.isfinite(height).all() or np.ptp(height) <= 0:
        return feather_mask(h, w, feather)
    if margin is None:
        margin = max(1.0, w / 32.0)
    lo_t, hi_t = np.percentile(height, [5, 95])
    opened = db.images[height >= hi_t].astype(np.float32).mean(axis=(0, 3))
    closed = db.images[height <= lo_t].astype(np.float32).mean(axis=(0, 3))
    diff = np.abs(opened - closed)
    if diff.max() < 1.0:  # no visible articulation: nothing to fit
        return feather_mask(h, w, feather)
    rows = np.flatnonzero(diff.max(axis=1) > 0.1 * diff.max())
    cols = np.flatnonzero(diff.max(axis=0) > 0.1 * diff.max())
    cy, cx = (rows[0] + rows[-1]) / 2.0, (cols[0] + cols[-1]) / 2.0
    half_h = (rows[-1] - rows[0]) / 2.0
    half_w = max((cols[-1] - cols[0]) / 2.0, float(np.percentile(db.geometry[:, 1], 99)) / 2)
    ry = (half_h + margin) / (1.0 - feather)
    rx = (half_w + margin) / (1.0 - feather)
    # keep the whole ellipse inside the image, or its rim would be a hard edge
    rx = min(rx, cx + 0.5, w - 0.5 - cx)
    ry = min(ry, cy + 0.5, h - 0.5 - cy)
    return feather_mask(h, w, feather, centre=(cx, cy), radii=(rx, ry))


def _default_background(db):
    """A plain face-coloured canvas, for databases without a background sequence."""
    h, w = db.image_shape[:2]
    H, W = 2 * h, 2 * w
    colour = np.median(db.images[:, 0, :, :].reshape(-1, 3), axis=0).astype(np.uint8)
    frames = np.broadcast_to(colour, (1, H, W, 3)).copy()
    pose = np.array([[(W - 1) / 2.0, (H - 1) / 2.0, 1.0, 0.0]], np.float32)
    return frames, pose


def blend_mouth(frame, mouth, pose, mask, match_colour: bool = True) -> np.ndarray:
    """Blend one mouth image into one background frame.

    Parameters
    ----------
    frame : ndarray of shape (H, W, 3), uint8
    mouth : ndarray of shape (h, w, 3), uint8
    pose : array of 4 floats (cx, cy, scale, angle)
    mask : ndarray of shape (h, w), float32
        Alpha of the mouth image (see :func:`feather_mask`).
    match_colour : bool
        Shift the mouth's colour to match the background on the mask's border ring.

    Returns
    -------
    ndarray of shape (H, W, 3), uint8 (a new array)
    """
    import cv2

    out = frame.copy()
    H, W = frame.shape[:2]
    h, w = mouth.shape[:2]
    M = pose_matrix(pose, (h, w))
    corners = np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], float)
    pts = corners @ M.T
    x0 = max(int(np.floor(pts[:, 0].min())) - 1, 0)
    y0 = max(int(np.floor(pts[:, 1].min())) - 1, 0)
    x1 = min(int(np.ceil(pts[:, 0].max())) + 2, W)
    y1 = min(int(np.ceil(pts[:, 1].max())) + 2, H)
    if x1 <= x0 or y1 <= y0:
        return out  # the mouth is outside the frame
    # warp only into the bounding box: a translation of the matrix, not of the image
    Mr = M.copy()
    Mr[:, 2] -= (x0, y0)
    size = (x1 - x0, y1 - y0)
    warped = cv2.warpAffine(mouth, Mr, size, flags=cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
    alpha = cv2.warpAffine(mask, Mr, size, flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)[..., None]
    bg = out[y0:y1, x0:x1].astype(np.float32)
    if match_colour:
        ring = 4.0 * alpha * (1.0 - alpha)  # peaks where the mask is half on
        wsum = float(ring.sum())
        if wsum > 1e-6:
            shift = ((bg - warped) * ring).sum(axis=(0, 1)) / wsum
            warped += shift
    out[y0:y1, x0:x1] = np.clip(bg + alpha * (warped - bg) + 0.5, 0, 255).astype(np.uint8)
    return out


def iter_frames(db, indices, *, start_frame: int = 0, feather: float = FEATHER,
                match_colour: bool = True, mask=None):
    """Yield the rendered frames one at a time (see :func:`render_frames`)."""
    indices = np.asarray(indices, dtype=np.int64)
    if indices.ndim != 1:
        raise ValueError(f"indices must be 1-D, got shape {indices.shape}")
    if indices.size and (indices.min() < 0 or indices.max() >= len(db)):
        raise IndexError(f"sample index out of range 0..{len(db) - 1}")
    if db.background is not None and len(db.background):
        frames, poses = db.background, db.background_mouth
    else:
        frames, poses = _default_background(db)
    if mask is None:
        mask = database_mask(db, feather=feather)
    mask = np.asarray(mask, dtype=np.float32)
    if mask.shape != tuple(db.image_shape[:2]):
        raise ValueError(f"mask must have the mouth image shape {db.image_shape[:2]}, got "
                         f"{mask.shape}")
    bidx = background_index(np.arange(len(indices)) + int(start_frame), len(frames))
    for i, b in zip(indices, bidx):
        yield blend_mouth(frames[b], db.images[i], poses[b], mask, match_colour=match_colour)


def render_frames(db, indices, *, start_frame: int = 0, feather: float = FEATHER,
                  match_colour: bool = True, mask=None) -> np.ndarray:
    """Render the selected mouth samples into the database's background sequence.

    Parameters
    ----------
    db : toolkit.data.database.Database
        Needs ``images``; uses ``background`` (m, H, W, 3) and ``background_mouth`` (m, 4)
        when present, else a plain canvas twice the mouth size.
    indices : array of int, shape (T,)
        Selected sample per output frame.
    start_frame : int
        Background frame (in ping-pong order) the first output frame uses.
    feather : float in (0, 1]
        Width of the mask's soft edge as a fraction of its radius.
    match_colour : bool
        Match the mouth's mean colour to the background on the mask border.
    mask : ndarray of shape (h, w), optional
        Alpha of the mouth image; default :func:`database_mask` with ``feather``.

    Returns
    -------
    ndarray of shape (T, H, W, 3), uint8
    """
    frames = list(iter_frames(db, indices, start_frame=start_frame, feather=feather,
                              match_colour=match_colour, mask=mask))
    if not frames:
        bg = db.background if db.background is not None else _default_background(db)[0]
        return np.zeros((0,) + bg.shape[1:], np.uint8)
    return np.stack(frames)


# ------------------------------------------------------------------------------------------
# Side-by-side tiles: the recording and its syntheses in one video
# ------------------------------------------------------------------------------------------
#: Longer side of a tile in pixels, by default.
TILE_SIZE = 256
#: Tiles per row, by default; more tiles wrap onto further rows.
TILE_COLUMNS = 4
_GAP = 4  # white pixels between tiles
#: Blank pixels below the last row of labelled tiles, where a browser shows its video
#: controls while paused (Chromium's take about 70 CSS pixels), so they never hide captions.
CONTROLS_MARGIN = 84


@dataclass(frozen=True)
class Tile:
    """One panel of a side-by-side video.

    Attributes
    ----------
    title : str
        Drawn above the panel (e.g. ``"recording"``, ``"lle/viterbi"``).
    indices : ndarray of shape (T,), int
        The mouth sample shown at each output frame.
    """

    title: str
    indices: np.ndarray


def sequence_audio(db, os_: int):
    """The sound of recorded sequence ``os_`` as ``(samples, rate)``, or ``(None, None)``
    where the database keeps none (the built-in speaker): the video is then silent.
    """
    got = db.sequence_audio(os_)
    if got is None:
        return None, None
    samples, rate = got
    return np.asarray(samples), int(rate)


def _font_scale(size: int) -> tuple:
    """Title and caption font scales and band heights for tiles of ``size`` pixels."""
    k = max(size, 96) / 256.0
    return 0.6 * k, 0.5 * k, int(round(26 * k)), int(round(22 * k))


def _fit_text(text: str, scale: float, width: int) -> str:
    """``text`` cut (with ``..``) so that it fits ``width`` pixels at ``scale``."""
    import cv2

    def w(s):
        return cv2.getTextSize(s, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0]

    if w(text) <= width:
        return text
    while text and w(text + "..") > width:
        text = text[:-1]
    return text + ".."


def tile_geometry(db, n_tiles: int, size: int | None = TILE_SIZE,
                  columns: int = TILE_COLUMNS, labels: bool = True) -> dict:
    """Where the tiles of :func:`iter_tiles` lie in the output frame.

    Returns
    -------
    dict
        ``width``, ``height`` (of the output frame, even), ``tile_width``, ``tile_height``
        (the face, scaled so its longer side is ``size``; native with ``size=None``),
        ``columns``, ``rows``, ``top`` and ``bottom`` (label band heights) and ``origins``
        (top-left ``(x, y)`` of every tile's face). Labelled tiles leave
        :data:`CONTROLS_MARGIN` blank pixels at the bottom for a player's controls.
    """
    if n_tiles < 1:
        raise ValueError("no tiles to lay out")
    if db.background is not None and len(db.background):
        H, W = db.background.shape[1:3]
    else:
        H, W = 2 * db.image_shape[0], 2 * db.image_shape[1]
    if size is None:
        th, tw = H, W
    else:
        s = float(size) / max(H, W)
        th, tw = int(round(H * s)), int(round(W * s))
    # as few rows as ``columns`` allows, then as few columns as those rows need (5 tiles in
    # rows of at most 4: 3 + 2, not 4 + 1)
    rows = -(-n_tiles // max(1, int(columns)))
    cols = -(-n_tiles // rows)
    if labels:
        _, _, top, bottom = _font_scale(max(th, tw))
        gap = _GAP
    else:
        top = bottom = gap = 0
    cell_w, cell_h = tw + gap, top + th + bottom + gap
    width, height = cols * cell_w + gap, rows * cell_h + gap
    if labels:
        height += CONTROLS_MARGIN
    origins = [(gap + (k % cols) * cell_w, gap + (k // cols) * cell_h + top)
               for k in range(n_tiles)]
    return {"width": width + width % 2, "height": height + height % 2, "tile_width": tw,
            "tile_height": th, "columns": cols, "rows": rows, "top": top, "bottom": bottom,
            "origins": origins}


def iter_tiles(db, tiles, *, size: int | None = TILE_SIZE, columns: int = TILE_COLUMNS,
               labels: bool = True, start_frame: int = 0, feather: float = FEATHER,
               match_colour: bool = True, mask=None):
    """Yield video frames showing several renderings side by side, in step.

    Every tile is its own selection rendered onto the same background frames (as
    :func:`iter_frames`), so tiles differ only in the mouth, and frame ``t`` of every tile
    is shown at the same time. With ``labels``, each tile has its title above it and, under
    it, the phone label and the source ``sequence:frame`` of the sample it shows now.

    Parameters
    ----------
    db : Database
    tiles : list of Tile
        All of the same length T.
    size : int or None
        Longer side of each tile in pixels (None: the background's own size).
    columns : int
        Most tiles per row; more wrap onto further rows, balanced (5 tiles: 3 + 2).
    labels : bool
        Draw titles and per-frame captions (off for blind clips).
    start_frame, feather, match_colour, mask
        As :func:`iter_frames`.

    Yields
    ------
    ndarray of shape (height, width, 3), uint8
        See :func:`tile_geometry` for the layout.
    """
    import cv2

    tiles = list(tiles)
    if not tiles:
        raise ValueError("no tiles to render")
    lengths = {len(t.indices) for t in tiles}
    if len(lengths) != 1:
        raise ValueError(f"tiles must all have the same number of frames, got "
                         f"{sorted(len(t.indices) for t in tiles)}")
    geo = tile_geometry(db, len(tiles), size, columns, labels)
    tw, th = geo["tile_width"], geo["tile_height"]
    if mask is None:
        mask = database_mask(db, feather=feather)
    streams = [iter_frames(db, t.indices, start_frame=start_frame, feather=feather,
                           match_colour=match_colour, mask=mask) for t in tiles]
    if not labels and len(tiles) == 1 and size is None:
        yield from streams[0]  # one native, unlabelled tile: the rendering itself
        return
    title_scale, caption_scale, top, bottom = _font_scale(max(th, tw))
    canvas = np.full((geo["height"], geo["width"], 3), 255, np.uint8)
    if labels:
        for t, (x, y) in zip(tiles, geo["origins"]):
            cv2.putText(canvas, _fit_text(t.title, title_scale, tw), (x + 2, y - top // 4 - 1),
                        cv2.FONT_HERSHEY_SIMPLEX, title_scale, (0, 0, 0), 1, cv2.LINE_AA)
    names = list(db.sequence_names)
    inventory = db.inventory
    for k, faces in enumerate(zip(*streams)):
        frame = canvas.copy()
        for t, face, (x, y) in zip(tiles, faces, geo["origins"]):
            if face.shape[:2] != (th, tw):
                interp = cv2.INTER_AREA if face.shape[0] > th else cv2.INTER_LINEAR
                face = cv2.resize(face, (tw, th), interpolation=interp)
            frame[y:y + th, x:x + tw] = face
            if labels:
                i = int(t.indices[k])
                o = int(db.os[i])
                src = names[o] if o < len(names) else str(o)
                text = f"{inventory[int(db.phone[i])]}  {src}:{int(db.fn[i])}"
                cv2.putText(frame, _fit_text(text, caption_scale, tw),
                            (x + 2, y + th + bottom - bottom // 4 - 1),
                            cv2.FONT_HERSHEY_SIMPLEX, caption_scale, (60, 60, 60), 1,
                            cv2.LINE_AA)
        yield frame


def write_tiles(path, db, tiles, *, audio=None, sample_rate=None,
                size: int | None = TILE_SIZE, columns: int = TILE_COLUMNS,
                labels: bool = True, progress=None) -> dict:
    """Render ``tiles`` side by side (:func:`iter_tiles`) into a video file, with sound.

    The format follows the suffix (``.webm``: VP9 + Opus, ``.mp4``: H.264 + AAC; see
    :func:`toolkit.video.write_video`); the file is written atomically, at ``db.fps``.

    Parameters
    ----------
    path : str or Path
    db : Database
    tiles : list of Tile
    audio : ndarray of shape (n_samples,), optional
        Mono sound starting with the first frame; cut to the video's length here.
    sample_rate : int, optional
        Needed with ``audio``.
    size, columns, labels
        As :func:`iter_tiles`.
    progress : callable, optional
        Called with the number of frames written so far.

    Returns
    -------
    dict
        What :func:`toolkit.video.write_video` returns, plus ``bytes`` (the file's size).
    """
    from pathlib import Path

    tiles = list(tiles)
    if audio is not None and sample_rate:
        n = len(tiles[0].indices) if tiles else 0
        audio = np.asarray(audio)[: int(round(n / db.fps * sample_rate))]
    info = write_video(path, iter_tiles(db, tiles, size=size, columns=columns, labels=labels),
                       db.fps, audio=audio, sample_rate=sample_rate, progress=progress)
    info["bytes"] = Path(path).stat().st_size
    return info
