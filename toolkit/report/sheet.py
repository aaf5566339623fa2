"""Contact sheets: a PNG grid of mouth samples, one row per phone, so a person can look.

Each tile is a sample image (enlarged by an integer factor, nearest neighbour, so pixels stay
visible) labelled ``sequence:fn``; each row starts with its phone label and sample count.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolkit.errors import ConfigError
from toolkit.files import write_bytes_atomic

#: A spread of viseme classes: silence, bilabial, labiodental, dental, alveolar,
#: postalveolar, velar, open, spread and rounded vowels, and a rounded glide.
DEFAULT_PHONES = ("SIL", "P", "B", "M", "F", "V", "TH", "S", "SH", "K", "AA", "AE", "IY",
                  "EH", "UW", "OW", "W")
MIN_TILE = 96          # tiles are enlarged to at least this many pixels
LABEL_HEIGHT = 16
ROW_LABEL_WIDTH = 72


def _text(img, text, org, scale=0.4, colour=(20, 20, 20)):
    import cv2

    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def contact_sheet(db, out, phones=None, per_phone: int = 6, seed: int = 0) -> Path:
    """Write a PNG contact sheet of ``db``'s samples.

    Parameters
    ----------
    db : toolkit.data.database.Database
    out : str or path
        PNG file to write (atomically).
    phones : sequence of str, optional
        Rows to show, in order; default :data:`DEFAULT_PHONES` (those in the inventory).
    per_phone : int
        Samples per row, drawn at random (without replacement) from the phone's samples.
    seed : int
        Seed of that draw.

    Returns
    -------
    pathlib.Path
        ``out``.

    Raises
    ------
    ConfigError
        ``per_phone`` below 1.
    DatabaseError
        A phone that is not in the database's inventory (the message lists the inventory).
    """
    import cv2

    if int(per_phone) < 1:
        raise ConfigError(f"per_phone={per_phone!r}: a contact sheet needs at least one "
                          "sample per phone (e.g. --per-phone 6)")
    per_phone = int(per_phone)
    if phones is None:
        phones = [p for p in DEFAULT_PHONES if p in db.inventory]
    phones = list(phones)
    if not phones:
        raise ConfigError("no phones to show: give at least one phone (e.g. --phones AA,M)")
    indices = [db.phone_index(p) for p in phones]
    rng = np.random.default_rng(seed)
    h, w = db.image_shape[:2]
    f = max(1, int(np.ceil(MIN_TILE / max(h, w))))
    th, tw = h * f, w * f
    cell_h = th + LABEL_HEIGHT
    title_h = 22
    sheet = np.full((title_h + cell_h * len(phones), ROW_LABEL_WIDTH + tw * per_phone, 3),
                    255, np.uint8)
    kind = "synthetic (built-in speaker)" if db.synthetic else "recorded"
    name = Path(db.path).name if db.path else "database"
    _text(sheet, f"{name}: {len(db)} samples, {kind}", (4, 15), 0.45)
    for r, (label, k) in enumerate(zip(phones, indices)):
        y0 = title_h + r * cell_h
        members = np.flatnonzero(db.phone == k)
        _text(sheet, label, (6, y0 + th // 2), 0.6)
        _text(sheet, f"n={members.size}", (6, y0 + th // 2 + 18), 0.35, (90, 90, 90))
        if members.size == 0:
            _text(sheet, "(no samples)", (ROW_LABEL_WIDTH + 6, y0 + th // 2), 0.45,
                  (150, 0, 0))
            continue
        pick = np.sort(rng.choice(members, size=min(per_phone, members.size), replace=False))
        for c, i in enumerate(pick):
            x0 = ROW_LABEL_WIDTH + c * tw
            tile = np.repeat(np.repeat(db.images[i], f, axis=0), f, axis=1)
            sheet[y0:y0 + th, x0:x0 + tw] = tile
            seq = db.sequence_names[db.os[i]] if db.os[i] < db.n_sequences else str(db.os[i])
            _text(sheet, f"{seq}:{int(db.fn[i])}", (x0 + 2, y0 + th + 12), 0.33)
    ok, png = cv2.imencode(".png", cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    if not ok:  # pragma: no cover - OpenCV always encodes a uint8 RGB image
        raise RuntimeError("OpenCV failed to encode the contact sheet")
    out = Path(out)
    write_bytes_atomic(out, png.tobytes())
    return out
