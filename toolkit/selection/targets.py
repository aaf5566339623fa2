"""Targets: one phone label per video frame of the utterance to synthesise, with its context.

Targets come from a phone alignment (a recorded test sequence) or from a phone sequence with
durations (a TTS front end). Both are sampled at the video frame rate by the frame-centre rule
of :meth:`toolkit.data.alignment.Alignment.sample`: frame ``i`` shows the phone spoken at time
``(i + 0.5) / fps``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolkit.data.alignment import Alignment
from toolkit.data.phones import DEFAULT_INVENTORY, normalise_label
from toolkit.errors import AlignmentError


@dataclass
class Targets:
    """Per-frame target phones of one utterance.

    Attributes
    ----------
    phone : ndarray of shape (T,), int
        Target label of every frame, an index into ``inventory``.
    fps : float
        Video frame rate the targets were sampled at.
    inventory : tuple of str
    source : str
        Where they came from (used in messages and reports).
    """

    phone: np.ndarray
    fps: float
    inventory: tuple = DEFAULT_INVENTORY
    source: str = "<memory>"

    def __post_init__(self):
        self.phone = np.asarray(self.phone, dtype=np.int32).reshape(-1)
        self.inventory = tuple(self.inventory)
        self.fps = float(self.fps)
        if len(self.phone) == 0:
            raise AlignmentError(f"{self.source}: no target frames (the utterance is shorter "
                                 f"than half a frame at {self.fps:g} fps)")
        if self.phone.min() < 0 or self.phone.max() >= len(self.inventory):
            raise AlignmentError(f"{self.source}: target phone index outside the inventory "
                                 f"({len(self.inventory)} labels)")

    def __len__(self) -> int:
        return len(self.phone)

    @property
    def duration(self) -> float:
        """Seconds of speech the targets cover."""
        return len(self) / self.fps

    @property
    def labels(self) -> list:
        """The target phone of every frame, as a string."""
        return [self.inventory[i] for i in self.phone]

    @property
    def silence(self) -> int:
        """Index of the label used for context outside the utterance."""
        from toolkit.selection.costs import silence_index

        return silence_index(self.inventory)

    def context(self, n: int) -> np.ndarray:
        """Phonetic context indices ``T_{i+t}``, shape ``(T, 2n+1)``; silence outside."""
        from toolkit.selection.costs import target_context

        return target_context(self.phone, n, self.silence)

    def remap(self, inventory) -> "Targets":
        """The same targets with indices into another inventory (matched by label)."""
        inventory = tuple(inventory)
        if inventory == self.inventory:
            return self
        idx = []
        for lab in self.labels:
            if lab not in inventory:
                raise AlignmentError(f"{self.source}: target phone {lab!r} is not in the "
                                     f"database's phone inventory {list(inventory)}")
            idx.append(inventory.index(lab))
        return Targets(np.array(idx), self.fps, inventory, self.source)


def targets_from_alignment(alignment: Alignment, fps: float, inventory=DEFAULT_INVENTORY,
                           n_frames: int | None = None) -> Targets:
    """Sample a phone alignment at ``fps`` into targets.

    Parameters
    ----------
    alignment : Alignment
    fps : float
        Video frame rate (the database's).
    inventory : tuple of str
        The labels the indices refer to (the database's inventory).
    n_frames : int, optional
        Number of frames (default: the alignment's duration times fps, rounded).
    """
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    inventory = tuple(inventory)
    labels = alignment.sample(fps, n_frames)
    idx = []
    for lab in labels:
        if lab not in inventory:
            raise AlignmentError(f"{alignment.source}: phone {lab!r} is not in the phone "
                                 f"inventory {list(inventory)}")
        idx.append(inventory.index(lab))
    return Targets(np.array(idx, dtype=np.int32), fps, inventory, alignment.source)


def targets_from_phones(phones, durations_s, fps: float, inventory=DEFAULT_INVENTORY,
                        source: str = "<phones>") -> Targets:
    """Targets from a phone sequence and its durations (what a TTS front end gives).

    Parameters
    ----------
    phones : sequence of str
        Phone labels as a TTS or dictionary writes them (stress digits, aliases of silence
        are normalised by :func:`toolkit.data.phones.normalise_label`).
    durations_s : sequence of float, same length
        Duration of each phone in seconds (> 0).
    fps : float
    inventory : tuple of str

    Returns
    -------
    Targets
        ``round(sum(durations) * fps)`` frames, sampled by the frame-centre rule.
    """
    phones = list(phones)
    d = np.asarray(durations_s, dtype=float).reshape(-1)
    if len(phones) != len(d):
        raise AlignmentError(f"{source}: {len(phones)} phones but {len(d)} durations")
    if not len(phones):
        raise AlignmentError(f"{source}: no phones")
    bad = np.flatnonzero(~np.isfinite(d) | (d <= 0))
    if bad.size:
        k = int(bad[0])
        raise AlignmentError(f"{source}: phone {k} ({phones[k]!r}) has duration {float(d[k])!r} s; "
                             "durations must be positive seconds")
    inventory = tuple(inventory)
    labels = []
    for k, p in enumerate(phones):
        try:
            labels.append(normalise_label(p, inventory))
        except KeyError:
            raise AlignmentError(f"{source}: phone {k} {p!r} is not in the phone inventory "
                                 f"{list(inventory)}") from None
    ends = np.cumsum(d)
    starts = np.concatenate([[0.0], ends[:-1]])
    return targets_from_alignment(Alignment(starts, ends, labels, source), fps, inventory)


def sequence_targets(db, os_) -> Targets:
    """The targets of recorded sequence ``os_`` over its whole frame range, ``fn = 0 .. max``.

    Target ``i`` is the phone of frame ``fn = i`` by the frame-centre rule of the
    sequence's stored alignment, also at frames the recording lacks. A database without
    stored alignments gives each frame its own label, and a missing frame the label of
    the nearest recorded frame before it (after it, at the start).
    """
    idx = db.sequence_indices(os_)
    fn = np.asarray(db.fn[idx], int)
    n_frames = int(fn.max()) + 1
    seg = db.segments
    if seg is not None and np.any(np.asarray(seg["os"]) == os_):
        return targets_from_alignment(db.alignment(os_), db.fps, db.inventory,
                                      n_frames=n_frames)
    have = np.zeros(n_frames, bool)
    have[fn] = True
    # nearest recorded frame at or before each frame (the first recorded one before it)
    last = np.maximum.accumulate(np.where(have, np.arange(n_frames), -1))
    last[last < 0] = fn.min()
    label = np.empty(n_frames, int)
    label[fn] = db.phone[idx]
    name = db.sequence_names[os_] if os_ < db.n_sequences else str(os_)
    return Targets(label[last], db.fps, db.inventory, source=f"{name} (frames)")
