"""Small in-memory databases for unit tests (no rendering: fast and dependency-free)."""

from __future__ import annotations

import numpy as np

from toolkit.data.database import Database
from toolkit.data.phones import DEFAULT_INVENTORY


def random_database(n_sequences: int = 4, frames: int = 40, size: int = 16, fps: float = 25.0,
                    seed: int = 0, phones=("SIL", "AA", "M", "IY", "UW", "S")) -> Database:
    """A tiny database with smooth random images and runs of phone labels.

    Images drift smoothly along each sequence (so consecutive frames are close, as in a
    recording) and the labels come in runs of 2-6 frames drawn from ``phones``.
    """
    rng = np.random.default_rng(seed)
    inv = DEFAULT_INVENTORY
    images, os_, fn, ph, geo = [], [], [], [], []
    names, texts = [], []
    basis = rng.normal(size=(3, size, size, 3))
    for s in range(n_sequences):
        t = np.cumsum(rng.normal(scale=0.3, size=(frames, 3)), axis=0)
        img = 128 + 20 * np.tensordot(np.tanh(t), basis, axes=(1, 0))
        img += rng.normal(scale=2.0, size=img.shape)
        images.append(np.clip(img, 0, 255).astype(np.uint8))
        labels = []
        while len(labels) < frames:
            labels += [phones[rng.integers(len(phones))]] * int(rng.integers(2, 7))
        ph.append([inv.index(p) for p in labels[:frames]])
        os_.append(np.full(frames, s))
        fn.append(np.arange(frames))
        geo.append(np.stack([8 + 4 * np.tanh(t[:, 0]), 20 + 3 * np.tanh(t[:, 1])], axis=1))
        names.append(f"seq{s:03d}")
        texts.append(f"random sequence {s}")
    return Database(
        images=np.concatenate(images), os=np.concatenate(os_), fn=np.concatenate(fn),
        phone=np.concatenate(ph), geometry=np.concatenate(geo), fps=fps, inventory=inv,
        sequence_names=names, sequence_texts=texts,
        provenance={"generator": "toolkit.testing.random_database", "seed": seed,
                    "synthetic": True},
    )
