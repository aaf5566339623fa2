"""Data for the report's figures, computed here so that the renderer computes nothing:
height trajectories, frame strips (PNG, base64) and embedding scatters of a compare run.
"""

from __future__ import annotations

import base64

import numpy as np

from toolkit.data.phones import viseme_of


def png_b64(img: np.ndarray) -> str:
    import cv2

    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return base64.b64encode(buf.tobytes()).decode("ascii")


def illustrations(db, spaces, paths, test_os, cfg) -> dict:
    """Trajectories, frame strips and embedding scatters of the results, as plain data.

    The synthesised trajectories cover the sequence's whole frame range; the recorded ones
    carry their frame numbers (``recorded_fn``), since a recording may lack frames. The
    strip shows consecutive frame numbers; a frame the recording lacks is shown grey.
    """
    if not test_os:
        return {}
    os_ = test_os[0]
    rec_idx = db.sequence_indices(os_)
    rec_fn = np.asarray(db.fn[rec_idx], int)
    name = db.sequence_names[os_]
    n_strip = int(cfg["metrics"]["strip_frames"])
    n_frames = int(rec_fn.max()) + 1
    start = max(0, (n_frames - n_strip) // 2)
    frames = np.arange(start, min(n_frames, start + n_strip))
    pos = np.searchsorted(rec_fn, frames)
    have = (pos < len(rec_fn)) & (rec_fn[np.minimum(pos, len(rec_fn) - 1)] == frames)
    blank = np.full(db.images.shape[1:], 160, np.uint8)
    rec_imgs = [db.images[rec_idx[p]] if h else blank for p, h in zip(pos, have)]
    out = {
        "sequence": name,
        "text": db.sequence_texts[os_],
        "fps": db.fps,
        "recorded_height": np.round(db.geometry[rec_idx, 0], 3).tolist(),
        "recorded_fn": rec_fn.tolist(),
        "phones": [db.inventory[p] for p in db.phone[rec_idx]],
        "synthesised_height": {},
        "strip": {"first_frame": int(start),
                  "phones": [db.inventory[db.phone[rec_idx[p]]] if h else "-"
                             for p, h in zip(pos, have)],
                  "recorded": png_b64(np.concatenate(rec_imgs, axis=1)),
                  "synthesised": {}},
        "scatter": {},
    }
    for (key, o), p in paths.items():
        if o != os_:
            continue
        idx = np.asarray(p["indices"], int)
        out["synthesised_height"][key] = np.round(db.geometry[idx, 0], 3).tolist()
        sel = idx[frames[frames < len(idx)]]
        labels = [f"{db.sequence_names[db.os[i]]}:{db.fn[i]}" for i in sel]
        out["strip"]["synthesised"][key] = {
            "png": png_b64(np.concatenate(list(db.images[sel]), axis=1)),
            "sources": labels}
    rng = np.random.default_rng(cfg["run"]["seed"])
    k = min(len(db), int(cfg["metrics"]["scatter_samples"]))
    pick = np.sort(rng.choice(len(db), size=k, replace=False))
    visemes = [viseme_of(db.inventory[p]) for p in db.phone[pick]]
    for fname, space in spaces.items():
        xy = space.features[pick, :2]
        out["scatter"][fname] = {"x": np.round(xy[:, 0], 4).tolist(),
                                 "y": np.round(xy[:, 1], 4).tolist(), "viseme": visemes,
                                 "columns": list(space.column_names[:2])}
    return out
