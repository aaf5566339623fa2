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
    """Trajectories, frame strips and embedding scatters of the results, as plain data."""
    if not test_os:
        return {}
    os_ = test_os[0]
    rec_idx = db.sequence_indices(os_)
    name = db.sequence_names[os_]
    n_strip = int(cfg["metrics"]["strip_frames"])
    start = max(0, len(rec_idx) // 2 - n_strip // 2)
    sl = slice(start, start + n_strip)
    out = {
        "sequence": name,
        "text": db.sequence_texts[os_],
        "fps": db.fps,
        "recorded_height": np.round(db.geometry[rec_idx, 0], 3).tolist(),
        "phones": [db.inventory[p] for p in db.phone[rec_idx]],
        "synthesised_height": {},
        "strip": {"first_frame": start, "phones": [db.inventory[p] for p in db.phone[rec_idx[sl]]],
                  "recorded": png_b64(np.concatenate(list(db.images[rec_idx[sl]]), axis=1)),
                  "synthesised": {}},
        "scatter": {},
    }
    for (key, o), p in paths.items():
        if o != os_:
            continue
        idx = p["indices"]
        out["synthesised_height"][key] = np.round(db.geometry[idx, 0], 3).tolist()
        labels = [f"{db.sequence_names[db.os[i]]}:{db.fn[i]}" for i in idx[sl]]
        out["strip"]["synthesised"][key] = {
            "png": png_b64(np.concatenate(list(db.images[idx[sl]]), axis=1)),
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
