"""The mouth database: one HDF5 file per speaker, read and written with h5py.

File layout (schema ``toolkit.mouthdb``, version 2). ``n`` samples, ``m`` background
frames, ``s`` sequences, ``k`` segments of the phone alignments, ``N`` audio samples:

==============================  =====================  ========================================
path                            dtype, shape           meaning
==============================  =====================  ========================================
``/images``                     uint8 (n, h, w, 3)     normalised mouth images, RGB
``/os``                         int32 (n,)             original sequence number (index into
                                                       ``/sequences``)
``/fn``                         int32 (n,)             frame number inside that sequence,
                                                       strictly increasing per sequence
``/phone``                      int16 (n,)             phone label, index into the
                                                       ``phone_inventory`` attribute
``/geometry``                   float32 (n, 2)         mouth height, mouth width in pixels of
                                                       the normalised image (outer lip contour)
``/articulation``  (optional)   float32 (n, a)         ground-truth articulation; attribute
                                                       ``names`` lists the a parameters
``/landmarks``  (optional)      float32 (n, 20, 2)     mouth landmarks: points 48-67 of the
                                                       68-point scheme (row k is point 48 + k,
                                                       :mod:`toolkit.data.landmarks`), x and y
                                                       in pixels of the normalised mouth image
                                                       (pixel centres at integers); NaN rows:
                                                       unknown for that sample. Attribute
                                                       ``points`` lists the point numbers
``/sequences/name``             str (s,)               sequence names
``/sequences/text``             str (s,)               what was said
``/alignment/os|start|end``     int32/float64 (k,)     phone intervals of every sequence,
``/alignment/phone``            int16 (k,)             seconds from the sequence start
``/background/frames`` (opt.)   uint8 (m, H, W, 3)     full-face background sequence
``/background/mouth``  (opt.)   float32 (m, 4)         mouth pose in each background frame:
                                                       centre x, centre y (pixels), scale
                                                       (background pixels per normalised
                                                       pixel), rotation (radians, counter-
                                                       clockwise)
``/audio/samples``  (optional)  int16 (N,)             the recordings' sound, mono, all
                                                       sequences one after the other; sample
                                                       0 of a sequence is at its frame 0;
                                                       attribute ``rate`` (samples per second)
``/audio/offsets``  (optional)  int64 (s + 1,)         sequence ``os`` is samples
                                                       ``offsets[os]:offsets[os + 1]`` (an
                                                       empty range: no sound kept)
==============================  =====================  ========================================

Root attributes: ``schema`` (``"toolkit.mouthdb"``), ``schema_version`` (2), ``fps``,
``phone_inventory`` (JSON list), ``provenance`` (JSON object: how, when, which seed and
version made the file; ``synthetic`` is true for the built-in speaker) and ``content_hash``
(SHA-256 of the sample arrays, informative: the loader recomputes it).

Versions: 2 added the optional ``/landmarks``; this toolkit reads version 1 files too
(they have no landmarks), and refuses a file of a newer version than it knows with an error
that names the version and says to upgrade the toolkit.

Writes go to a temporary file beside the target (``.<name>.<host>-<pid>.<random>.h5.tmp``),
flushed to disk and renamed into place, so the target holds the old file or the complete new
one, never a part. :class:`DatabaseWriter` writes one piece by piece (ingest of a long
recording: memory stays bounded); a temporary file a killed writer left is removed by the
next write of the same target (:func:`remove_stale_temporaries`). :meth:`Database.opened`
reads a file lazily (images and background frames as h5py datasets).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import re
import socket
from collections import Counter
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from toolkit.data.alignment import Alignment
from toolkit.data.landmarks import MOUTH_POINTS, N_MOUTH
from toolkit.data.phones import DEFAULT_INVENTORY
from toolkit.errors import DatabaseError
from toolkit.files import atomic_path

SCHEMA = "toolkit.mouthdb"
SCHEMA_VERSION = 2
#: Schema versions this toolkit reads.
READS_VERSIONS = (1, 2)
#: Images per block when a database is hashed, copied or written piecewise.
HASH_BLOCK = 1024
REQUIRED = ("images", "os", "fn", "phone", "geometry", "sequences/name", "sequences/text")
GEOMETRY_NAMES = ("mouth_height", "mouth_width")


@dataclass(eq=False)
class Database:
    """All samples of one speaker, in memory.

    Attributes
    ----------
    images : ndarray of shape (n_samples, h, w, 3), uint8
    os, fn : ndarray of shape (n_samples,), int
        Sequence number and frame number of every sample.
    phone : ndarray of shape (n_samples,), int
        Phone label as an index into ``inventory``.
    geometry : ndarray of shape (n_samples, 2), float
        Mouth height and width in pixels of the normalised image.
    fps : float
    inventory : tuple of str
    sequence_names, sequence_texts : list of str
    provenance : dict
    articulation : ndarray of shape (n_samples, a) or None
    articulation_names : tuple of str
    background : ndarray of shape (m, H, W, 3) or None
    background_mouth : ndarray of shape (m, 4) or None
    segments : dict with arrays ``os, start, end, phone`` or None
    landmarks : ndarray of shape (n_samples, 20, 2), float32, or None
        Mouth landmarks (points 48-67) in pixels of the normalised image; NaN where unknown.
    audio : ndarray of shape (N,), int16, or None
        The sound of every sequence, one after the other (see :meth:`sequence_audio`).
    audio_offsets : ndarray of shape (n_sequences + 1,) or None
    audio_rate : float or None
        Samples per second of ``audio``.
    """

    images: np.ndarray
    os: np.ndarray
    fn: np.ndarray
    phone: np.ndarray
    geometry: np.ndarray
    fps: float
    inventory: tuple = DEFAULT_INVENTORY
    sequence_names: list = field(default_factory=list)
    sequence_texts: list = field(default_factory=list)
    provenance: dict = field(default_factory=dict)
    articulation: np.ndarray | None = None
    articulation_names: tuple = ()
    background: np.ndarray | None = None
    background_mouth: np.ndarray | None = None
    segments: dict | None = None
    landmarks: np.ndarray | None = None
    audio: np.ndarray | None = None
    audio_offsets: np.ndarray | None = None
    audio_rate: float | None = None
    path: str | None = None

    def __post_init__(self):
        self.os = np.asarray(self.os, dtype=np.int32)
        self.fn = np.asarray(self.fn, dtype=np.int32)
        self.phone = np.asarray(self.phone, dtype=np.int16)
        self.geometry = np.asarray(self.geometry, dtype=np.float32)
        self.inventory = tuple(self.inventory)
        self.fps = float(self.fps)
        if self.landmarks is not None:
            self.landmarks = np.asarray(self.landmarks, dtype=np.float32)
        if self.audio is not None:
            a = np.asarray(self.audio)
            if a.dtype.kind == "f":
                a = np.clip(np.round(a * 32767.0), -32768, 32767)
            self.audio = a.astype(np.int16, copy=False)
            self.audio_offsets = np.asarray(self.audio_offsets, dtype=np.int64)
            self.audio_rate = float(self.audio_rate) if self.audio_rate else None
        self.validate()

    #: The attributes that hold one row per sample (optional ones may be None).
    PER_SAMPLE = ("images", "os", "fn", "phone", "geometry", "articulation", "landmarks")

    def take(self, index) -> "Database":
        """A database of the samples ``index`` (indices or a boolean mask), in memory.

        Every per-sample array (:attr:`PER_SAMPLE`) is subset alike; sequences,
        alignments, background and provenance are kept. The result has no ``path``.
        """
        index = np.asarray(index)
        sub = {k: None if getattr(self, k) is None else getattr(self, k)[index]
               for k in self.PER_SAMPLE}
        return dataclasses.replace(self, **sub, path=None)

    # --- basic facts ----------------------------------------------------------------
    def __len__(self):
        return len(self.os)

    @property
    def n_sequences(self) -> int:
        return len(self.sequence_names)

    @property
    def image_shape(self) -> tuple:
        return tuple(self.images.shape[1:])

    @property
    def phones(self) -> np.ndarray:
        """Phone label (str) of every sample."""
        return np.asarray(self.inventory, dtype=object)[self.phone]

    @property
    def synthetic(self) -> bool:
        return bool(self.provenance.get("synthetic", False))

    def phone_index(self, label: str) -> int:
        try:
            return self.inventory.index(label)
        except ValueError:
            raise DatabaseError(
                f"phone {label!r} is not in this database's inventory {list(self.inventory)}"
            ) from None

    def sequence_indices(self, os: int) -> np.ndarray:
        """Sample indices of sequence ``os``, in frame order."""
        idx = np.flatnonzero(self.os == os)
        return idx[np.argsort(self.fn[idx], kind="stable")]

    def sequence_id(self, name_or_index) -> int:
        """The ``os`` number of a sequence given by name or number."""
        if isinstance(name_or_index, (int, np.integer)):
            if 0 <= name_or_index < self.n_sequences:
                return int(name_or_index)
        else:
            if name_or_index in self.sequence_names:
                return self.sequence_names.index(name_or_index)
            if str(name_or_index).isdigit() and int(name_or_index) < self.n_sequences:
                return int(name_or_index)
        few = ", ".join(self.sequence_names[:5])
        raise DatabaseError(
            f"no sequence {name_or_index!r} in {self.path or 'the database'}; it has "
            f"{self.n_sequences} sequences ({few}, ...); `toolkit corpus info` lists them"
        )

    def sequence_audio(self, os: int):
        """The sound of sequence ``os`` as ``(samples, rate)``, or None where none is kept.

        ``samples`` is float32 mono in [-1, 1]; sample 0 is at the sequence's frame 0.
        """
        if self.audio is None or not 0 <= os < self.n_sequences:
            return None
        a, b = int(self.audio_offsets[os]), int(self.audio_offsets[os + 1])
        if b <= a:
            return None
        return self.audio[a:b].astype(np.float32) / 32768.0, self.audio_rate

    @property
    def has_audio(self) -> bool:
        """Whether any sequence keeps its sound."""
        return self.audio is not None and len(self.audio) > 0

    def alignment(self, os: int) -> Alignment:
        """The phone alignment of sequence ``os`` (from the stored segments, else the frames)."""
        name = self.sequence_names[os] if os < self.n_sequences else str(os)
        if self.segments is not None:
            sel = self.segments["os"] == os
            if sel.any():
                ph = [self.inventory[i] for i in self.segments["phone"][sel]]
                return Alignment(self.segments["start"][sel], self.segments["end"][sel], ph,
                                 source=f"{name} (database)")
        idx = self.sequence_indices(os)
        labels = [self.inventory[i] for i in self.phone[idx]]
        return Alignment.from_frames(labels, self.fps, source=f"{name} (frames)")

    @cached_property
    def content_hash(self) -> str:
        """SHA-256 over everything that changes what a feature space or selection sees."""
        h = hashlib.sha256()
        h.update(json.dumps([SCHEMA_VERSION, self.fps, list(self.inventory)]).encode())
        for a in (self.os, self.fn, self.phone, self.geometry):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(str(self.images.shape).encode())
        # in blocks: the same digest as the whole array at once, and an HDF5 dataset
        # (a database being written, :class:`DatabaseWriter`) is never read whole
        for s in range(0, len(self.images), HASH_BLOCK):
            h.update(np.ascontiguousarray(self.images[s:s + HASH_BLOCK]).data)
        return h.hexdigest()

    # --- checks ---------------------------------------------------------------------
    def validate(self) -> None:
        """Raise :class:`DatabaseError` naming the first inconsistency found."""
        where = self.path or "database"
        n = len(self.os)
        if self.images.ndim != 4 or self.images.shape[-1] != 3 or self.images.dtype != np.uint8:
            raise DatabaseError(
                f"{where}: images must be uint8 of shape (n, height, width, 3), got "
                f"{self.images.dtype} {self.images.shape}"
            )
        lengths = {"images": len(self.images), "os": n, "fn": len(self.fn),
                   "phone": len(self.phone), "geometry": len(self.geometry)}
        if self.articulation is not None:
            lengths["articulation"] = len(self.articulation)
        if self.landmarks is not None:
            lengths["landmarks"] = len(self.landmarks)
        if len(set(lengths.values())) != 1:
            raise DatabaseError(
                f"{where}: per-sample arrays have different lengths: "
                + ", ".join(f"{k}={v}" for k, v in lengths.items())
            )
        if self.geometry.shape != (n, 2):
            raise DatabaseError(f"{where}: geometry must have shape (n, 2), got {self.geometry.shape}")
        if self.landmarks is not None and self.landmarks.shape[1:] != (N_MOUTH, 2):
            raise DatabaseError(f"{where}: landmarks must have shape (n, {N_MOUTH}, 2) (mouth "
                                f"points 48-67), got {self.landmarks.shape}")
        if not (self.fps > 0 and np.isfinite(self.fps)):
            raise DatabaseError(f"{where}: fps must be a positive number, got {self.fps}")
        if n and (self.phone.min() < 0 or self.phone.max() >= len(self.inventory)):
            bad = int(self.phone[(self.phone < 0) | (self.phone >= len(self.inventory))][0])
            raise DatabaseError(
                f"{where}: phone label index {bad} is outside the phone inventory "
                f"({len(self.inventory)} labels)"
            )
        if len(self.sequence_texts) != len(self.sequence_names):
            raise DatabaseError(
                f"{where}: {len(self.sequence_names)} sequence names but "
                f"{len(self.sequence_texts)} sequence texts"
            )
        if n and (self.os.min() < 0 or self.os.max() >= max(self.n_sequences, 1)):
            raise DatabaseError(
                f"{where}: os values range {self.os.min()}..{self.os.max()} but the file "
                f"names {self.n_sequences} sequences"
            )
        if n:
            order = np.lexsort((np.arange(n), self.os))
            same = self.os[order][1:] == self.os[order][:-1]
            step = np.diff(self.fn[order])
            bad = np.flatnonzero(same & (step <= 0))
            if bad.size:
                i = order[bad[0] + 1]
                raise DatabaseError(
                    f"{where}: fn is not increasing inside sequence {int(self.os[i])} "
                    f"({self.sequence_names[self.os[i]]}): sample {int(i)} has fn "
                    f"{int(self.fn[i])} after fn {int(self.fn[order[bad[0]]])}"
                )
        if (self.background is None) != (self.background_mouth is None):
            raise DatabaseError(f"{where}: background frames and background mouth poses "
                                "must be stored together")
        if self.background is not None and len(self.background) != len(self.background_mouth):
            raise DatabaseError(
                f"{where}: {len(self.background)} background frames but "
                f"{len(self.background_mouth)} background mouth poses"
            )
        if self.audio is not None:
            off = self.audio_offsets
            if self.audio.ndim != 1:
                raise DatabaseError(f"{where}: audio must be mono, shape (N,), got "
                                    f"{self.audio.shape}")
            if off is None or off.shape != (self.n_sequences + 1,) or off[0] != 0 \
                    or np.any(np.diff(off) < 0) or off[-1] != len(self.audio):
                raise DatabaseError(
                    f"{where}: audio offsets must be {self.n_sequences + 1} non-decreasing "
                    f"sample indices from 0 to {len(self.audio)}, one more than the "
                    f"sequences, got {None if off is None else off.tolist()[:8]}")
            if not (self.audio_rate and self.audio_rate > 0 and np.isfinite(self.audio_rate)):
                raise DatabaseError(f"{where}: audio needs a positive sample rate, got "
                                    f"{self.audio_rate}")

    # --- summary --------------------------------------------------------------------
    def summary(self, few: int = 50) -> dict:
        """Facts `toolkit corpus info` prints: sizes, duration, phone counts, rare phones."""
        counts = Counter(self.inventory[i] for i in self.phone)
        return {
            "path": self.path,
            "samples": len(self),
            "sequences": self.n_sequences,
            "minutes": len(self) / self.fps / 60.0,
            "fps": self.fps,
            "image_size": list(self.image_shape),
            "phones": {p: counts.get(p, 0) for p in self.inventory},
            "few_samples": sorted(p for p in self.inventory if counts.get(p, 0) < few),
            "few_threshold": few,
            "background_frames": 0 if self.background is None else len(self.background),
            "articulation": list(self.articulation_names) if self.articulation is not None else [],
            "landmarks": 0 if self.landmarks is None else
            int(np.isfinite(self.landmarks).all(axis=(1, 2)).sum()),
            "audio_seconds": len(self.audio) / self.audio_rate if self.has_audio else 0.0,
            "synthetic": self.synthetic,
            "provenance": self.provenance,
        }

    # --- I/O ------------------------------------------------------------------------
    def save(self, path) -> Path:
        """Write the database to ``path`` atomically (temporary file, then rename)."""
        import h5py

        self.validate()
        path = Path(path)
        with _temporary_file(path) as tmp:
            with h5py.File(tmp, "w") as f:
                chunk = (max(1, min(256, len(self))),) + self.image_shape
                f.create_dataset("images", data=self.images, chunks=chunk,
                                 compression="gzip", compression_opts=1)
                if self.background is not None:
                    f.create_group("background").create_dataset(
                        "frames", data=self.background, chunks=(1,) + self.background.shape[1:],
                        compression="gzip", compression_opts=1)
                self._write_rest(f)
        self.path = str(path)
        return path

    def _write_rest(self, f) -> None:
        """Everything but ``/images`` and ``/background/frames`` (already in ``f``)."""
        import h5py

        str_dt = h5py.string_dtype("utf-8")
        f.attrs["schema"] = SCHEMA
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["fps"] = self.fps
        f.attrs["phone_inventory"] = json.dumps(list(self.inventory))
        f.attrs["provenance"] = json.dumps(self.provenance, sort_keys=True)
        f.attrs["content_hash"] = self.content_hash
        f.create_dataset("os", data=self.os)
        f.create_dataset("fn", data=self.fn)
        f.create_dataset("phone", data=self.phone)
        g = f.create_dataset("geometry", data=self.geometry)
        g.attrs["names"] = json.dumps(list(GEOMETRY_NAMES))
        if self.articulation is not None:
            a = f.create_dataset("articulation", data=np.asarray(self.articulation, np.float32))
            a.attrs["names"] = json.dumps(list(self.articulation_names))
        if self.landmarks is not None:
            lm = f.create_dataset("landmarks", data=self.landmarks)
            lm.attrs["points"] = json.dumps(list(MOUTH_POINTS))
            lm.attrs["units"] = "pixels of the normalised mouth image (x, y)"
        s = f.create_group("sequences")
        s.create_dataset("name", data=np.array(self.sequence_names, dtype=object), dtype=str_dt)
        s.create_dataset("text", data=np.array(self.sequence_texts, dtype=object), dtype=str_dt)
        if self.segments is not None:
            al = f.create_group("alignment")
            al.create_dataset("os", data=np.asarray(self.segments["os"], np.int32))
            al.create_dataset("start", data=np.asarray(self.segments["start"], float))
            al.create_dataset("end", data=np.asarray(self.segments["end"], float))
            al.create_dataset("phone", data=np.asarray(self.segments["phone"], np.int16))
        if self.background is not None:
            m = f["background"].create_dataset(
                "mouth", data=np.asarray(self.background_mouth, np.float32))
            m.attrs["names"] = json.dumps(["cx", "cy", "scale", "angle"])
        if self.audio is not None:
            au = f.create_group("audio")
            au.attrs["rate"] = self.audio_rate
            au.create_dataset("samples", data=self.audio,
                              chunks=(max(1, min(1 << 16, len(self.audio))),))
            au.create_dataset("offsets", data=self.audio_offsets)

    @classmethod
    def load(cls, path) -> "Database":
        """Read and check a database file; errors name the file and what is wrong."""
        with cls.opened(path, lazy=False) as db:
            return db

    @classmethod
    @contextlib.contextmanager
    def opened(cls, path, lazy: bool = True):
        """The database at ``path`` with the file held open: with ``lazy``, ``images`` and
        ``background`` are its h5py datasets, read only where sliced, so a large database
        is never in memory whole (ingest ``--append`` copies it so). Same checks and errors
        as :meth:`load`; the datasets are unusable after the ``with`` block."""
        import h5py

        path = Path(path)
        if not path.exists():
            raise DatabaseError(f"{path}: no such database file; make one with "
                                "`toolkit corpus make --out PATH` or `toolkit ingest`")
        if not h5py.is_hdf5(path):
            raise DatabaseError(f"{path}: not an HDF5 file, so not a toolkit mouth database")
        try:
            f = h5py.File(path, "r")
        except PermissionError as e:
            raise DatabaseError(f"{path}: cannot read the database file: {e.strerror}") from None
        except OSError as e:
            raise DatabaseError(_damaged(path, e)) from None
        with f:
            try:
                db = cls._read(f, path, lazy=lazy)
            except OSError as e:
                # h5py reports a file cut short, or the holes of a partial copy, as OSError
                raise DatabaseError(_damaged(path, e)) from None
            except (ValueError, TypeError) as e:
                raise DatabaseError(f"{path}: malformed database: {e}") from None
            yield db

    @classmethod
    def _read(cls, f, path, lazy: bool = False) -> "Database":
        """The database in the open HDF5 file ``f``, checked (see :meth:`load`).

        ``lazy``: ``images`` and ``background`` are the file's h5py datasets, read only
        where sliced (the file must stay open while the database is used)."""
        schema = f.attrs.get("schema")
        if schema != SCHEMA:
            raise DatabaseError(
                f"{path}: HDF5 file without the '{SCHEMA}' schema attribute "
                f"(found {schema!r}); it was not written by this toolkit"
            )
        version = int(f.attrs.get("schema_version", -1))
        if version > SCHEMA_VERSION:
            raise DatabaseError(
                f"{path}: schema version {version} is newer than this toolkit reads (versions "
                f"{', '.join(map(str, READS_VERSIONS))}); upgrade the toolkit to read it"
            )
        if version not in READS_VERSIONS:
            raise DatabaseError(
                f"{path}: schema version {version}, but this toolkit reads versions "
                f"{', '.join(map(str, READS_VERSIONS))}; rebuild the database with this version"
            )
        for key in REQUIRED:
            if key not in f:
                raise DatabaseError(f"{path}: missing dataset '/{key}'")
        for key in ("fps", "phone_inventory"):
            if key not in f.attrs:
                raise DatabaseError(f"{path}: missing root attribute '{key}'")
        segments = None
        if "alignment" in f:
            segments = {k: f["alignment"][k][()] for k in ("os", "start", "end", "phone")}
        bg = bgm = None
        if "background" in f:
            bg = f["background/frames"] if lazy else f["background/frames"][()]
            bgm = f["background/mouth"][()]
        audio = offsets = rate = None
        if "audio" in f:
            audio = f["audio/samples"][()]
            offsets = f["audio/offsets"][()]
            rate = float(f["audio"].attrs.get("rate", 0.0))
        art, art_names = None, ()
        if "articulation" in f:
            art = f["articulation"][()]
            art_names = tuple(json.loads(f["articulation"].attrs.get("names", "[]")))
        landmarks = f["landmarks"][()] if version >= 2 and "landmarks" in f else None
        names = [x.decode() if isinstance(x, bytes) else str(x) for x in f["sequences/name"][()]]
        texts = [x.decode() if isinstance(x, bytes) else str(x) for x in f["sequences/text"][()]]
        return cls(
            images=f["images"] if lazy else f["images"][()], os=f["os"][()], fn=f["fn"][()],
            phone=f["phone"][()], geometry=f["geometry"][()],
            fps=float(f.attrs["fps"]),
            inventory=tuple(json.loads(f.attrs["phone_inventory"])),
            sequence_names=names, sequence_texts=texts,
            provenance=json.loads(f.attrs.get("provenance", "{}")),
            articulation=art, articulation_names=art_names,
            background=bg, background_mouth=bgm, segments=segments, landmarks=landmarks,
            audio=audio, audio_offsets=offsets, audio_rate=rate, path=str(path),
        )


def _damaged(path, e: OSError) -> str:
    return (f"{path}: the database file is truncated or damaged ({_h5_reason(e)}); copy it "
            "again or rebuild it")


def _h5_reason(e: OSError) -> str:
    """h5py's reason for an OSError on one line; a cut-short file says how much is there."""
    text = " ".join(str(e).split())
    cut = re.search(r"truncated file: eof = (\d+).*stored_eof = (\d+)", text)
    if cut:
        return f"{int(cut[1])} of its {int(cut[2])} bytes are there"
    return text.split(", name = ")[0] or type(e).__name__


def load_database(path) -> Database:
    """Read and check the mouth database at ``path``."""
    return Database.load(path)


# --------------------------------------------------------------------------------------
# Writing: a temporary file beside the target, renamed at the end; stale ones cleaned up

#: A database being written is ``.<name>.<host>-<pid>.<random>.h5.tmp`` beside it.
_TMP = re.compile(r"^\.(?P<name>.+)\.(?P<host>[^.]*)-(?P<pid>\d+)\.[A-Za-z0-9_]+\.h5\.tmp$")


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9_]", "_", socket.gethostname())[:40] or "host"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # someone else's process
    return True


def stale_temporaries(path) -> list:
    """Temporary files of earlier writes of ``path`` whose writer is gone: written on this
    host by a process that no longer runs (killed, or the machine lost power). A write
    still running, or one from another host, is left alone."""
    path = Path(path)
    out = []
    try:
        entries = list(path.parent.iterdir())
    except OSError:
        return out
    for p in entries:
        m = _TMP.match(p.name)
        if m and m["name"] == path.name and m["host"] == _host() and \
                not _alive(int(m["pid"])):
            out.append(p)
    return sorted(out)


def remove_stale_temporaries(path) -> list:
    """Delete :func:`stale_temporaries` of ``path``; returns what was deleted."""
    gone = []
    for p in stale_temporaries(path):
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
            gone.append(p)
    return gone


@contextlib.contextmanager
def _temporary_file(path: Path):
    """Yield a temporary path beside ``path`` (named for :func:`stale_temporaries`); on
    success it gets ``path``'s mode (:func:`toolkit.files.open_mode`), is flushed to disk
    and renamed onto ``path``, and the folder is flushed. On an exception it is removed
    and ``path`` is left exactly as it was; a killed process leaves it for the next
    write's cleanup."""
    remove_stale_temporaries(path)
    with atomic_path(path, suffix=".h5.tmp",
                     prefix=f".{path.name}.{_host()}-{os.getpid()}.") as tmp:
        yield tmp


class DatabaseWriter:
    """Write a mouth database piece by piece, so that memory stays bounded.

    Images and background frames go straight into resizable, chunked HDF5 datasets of a
    temporary file beside ``path`` (see :func:`_temporary_file`); the small per-sample
    arrays (``os``, ``fn``, ``phone``, ``geometry``, ``landmarks``, ``articulation``: under
    200 bytes a sample) are kept until :meth:`finish`, which checks everything as
    :meth:`Database.validate` does, writes the rest, flushes the file and renames it onto
    ``path``. Until then ``path`` is untouched; :meth:`abort` (or leaving the ``with`` block
    by an exception) removes the temporary file, and one left by a killed process is
    removed by the next write of ``path``.

    Parameters
    ----------
    path : str or Path
    image_shape : tuple of int
        ``(h, w, 3)`` of the mouth images.
    landmarks : bool
        Whether the database stores mouth landmarks (every :meth:`add_samples` then
        passes them, NaN where unknown).
    articulation : int
        Number of articulation parameters stored per sample (0: none).
    chunk : int
        Images per HDF5 chunk.
    """

    def __init__(self, path, image_shape, *, landmarks: bool = False, articulation: int = 0,
                 chunk: int = 256):
        import h5py

        self.path = Path(path)
        self.image_shape = tuple(int(v) for v in image_shape)
        if len(self.image_shape) != 3 or self.image_shape[2] != 3:
            raise DatabaseError(f"{self.path}: images must be (h, w, 3), got {image_shape}")
        self._landmarks, self._art = bool(landmarks), int(articulation)
        self._ctx = _temporary_file(self.path)
        self.tmp = self._ctx.__enter__()
        self._done = False
        try:
            self._f = h5py.File(self.tmp, "w")
            self._images = self._f.create_dataset(
                "images", shape=(0,) + self.image_shape, maxshape=(None,) + self.image_shape,
                dtype=np.uint8, chunks=(max(1, int(chunk)),) + self.image_shape,
                compression="gzip", compression_opts=1)
        except BaseException:
            self.abort()
            raise
        self._bg = None
        self._small = {k: [] for k in ("os", "fn", "phone", "geometry", "landmarks",
                                       "articulation", "background_mouth")}

    # --- adding ---------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self._images.shape[0])

    @property
    def has_landmarks(self) -> bool:
        """Whether every :meth:`add_samples` passes mouth landmarks."""
        return self._landmarks

    @property
    def n_background(self) -> int:
        return 0 if self._bg is None else int(self._bg.shape[0])

    @property
    def background_shape(self):
        """``(H, W, 3)`` of the background frames written so far, or None."""
        return None if self._bg is None else tuple(self._bg.shape[1:])

    def add_samples(self, images, os, fn, phone, geometry, landmarks=None,
                    articulation=None) -> None:
        """Append samples: ``images`` (k, h, w, 3) uint8 and their per-sample values."""
        images = np.asarray(images)
        k = len(images)
        if images.dtype != np.uint8 or images.shape[1:] != self.image_shape:
            raise DatabaseError(f"{self.path}: images must be uint8 {('k',) + self.image_shape}"
                                f", got {images.dtype} {images.shape}")
        parts = {"os": (os, np.int32, ()), "fn": (fn, np.int32, ()),
                 "phone": (phone, np.int16, ()), "geometry": (geometry, np.float32, (2,))}
        if self._landmarks:
            parts["landmarks"] = (landmarks, np.float32, (N_MOUTH, 2))
        if self._art:
            parts["articulation"] = (articulation, np.float32, (self._art,))
        for key, (v, dtype, tail) in parts.items():
            if v is None:
                raise DatabaseError(f"{self.path}: add_samples needs {key}")
            v = np.asarray(v, dtype)
            if v.shape != (k,) + tail:
                raise DatabaseError(f"{self.path}: {key} of {k} samples must have shape "
                                    f"{(k,) + tail}, got {v.shape}")
            self._small[key].append(v)
        n = len(self)
        self._images.resize(n + k, axis=0)
        self._images[n:] = images

    def add_background(self, frames, mouth) -> None:
        """Append background frames (m, H, W, 3) uint8 and their mouth poses (m, 4)."""
        frames = np.asarray(frames)
        mouth = np.asarray(mouth, np.float32)
        if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3 or \
                mouth.shape != (len(frames), 4):
            raise DatabaseError(f"{self.path}: background frames must be uint8 (m, H, W, 3) "
                                f"with (m, 4) poses, got {frames.dtype} {frames.shape} and "
                                f"{mouth.shape}")
        if self._bg is None:
            shape = frames.shape[1:]
            self._bg = self._f.create_group("background").create_dataset(
                "frames", shape=(0,) + shape, maxshape=(None,) + shape, dtype=np.uint8,
                chunks=(1,) + shape, compression="gzip", compression_opts=1)
        elif frames.shape[1:] != self._bg.shape[1:]:
            raise DatabaseError(f"{self.path}: background frames of shape {frames.shape[1:]} "
                                f"after frames of shape {self._bg.shape[1:]}")
        m = self.n_background
        self._bg.resize(m + len(frames), axis=0)
        self._bg[m:] = frames
        self._small["background_mouth"].append(mouth)

    def images(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Images ``start:stop`` written so far, read back from the file."""
        return self._images[start:stop]

    def set_geometry(self, start: int, geometry) -> None:
        """Overwrite the geometry of samples ``start:start + len(geometry)`` (measured from
        the images after they were written)."""
        g = self._joined("geometry", (0, 2))
        geometry = np.asarray(geometry, np.float32)
        if geometry.ndim != 2 or geometry.shape[1] != 2 or start < 0 or \
                start + len(geometry) > len(g):
            raise DatabaseError(f"{self.path}: geometry {geometry.shape} at {start} does not "
                                f"fit {len(g)} samples")
        g[start:start + len(geometry)] = geometry
        self._small["geometry"] = [g]

    def _joined(self, key, tail, dtype=np.float32):
        parts = self._small[key]
        return np.concatenate(parts) if parts else np.zeros((0,) + tuple(tail), dtype)

    # --- finishing ------------------------------------------------------------------
    def finish(self, *, fps, inventory=DEFAULT_INVENTORY, sequence_names=(), sequence_texts=(),
               provenance=None, segments=None, articulation_names=(), audio=None,
               audio_offsets=None, audio_rate=None) -> "Database":
        """Check and write the rest, then rename the file onto ``path``.

        Returns
        -------
        Database
            Its small arrays; ``images`` and ``background`` are the h5py datasets of the
            file, now closed: load the database to use them.

        Raises
        ------
        DatabaseError
            As :meth:`Database.validate` (nothing is renamed then; the temporary file is
            removed).
        """
        if self._done:
            raise DatabaseError(f"{self.path}: this writer has finished already")
        try:
            db = Database(
                images=self._images, os=self._joined("os", (), np.int32),
                fn=self._joined("fn", (), np.int32), phone=self._joined("phone", (), np.int16),
                geometry=self._joined("geometry", (2,)), fps=fps, inventory=inventory,
                sequence_names=list(sequence_names), sequence_texts=list(sequence_texts),
                provenance=dict(provenance or {}),
                articulation=self._joined("articulation", (self._art,)) if self._art else None,
                articulation_names=tuple(articulation_names),
                background=self._bg,
                background_mouth=None if self._bg is None else
                self._joined("background_mouth", (4,)),
                segments=segments,
                landmarks=self._joined("landmarks", (N_MOUTH, 2)) if self._landmarks else None,
                audio=audio, audio_offsets=audio_offsets, audio_rate=audio_rate,
                path=str(self.path),
            )
            db._write_rest(self._f)
            self._f.close()
            self._ctx.__exit__(None, None, None)
        except BaseException as e:
            self.abort(e)
            raise
        self._done = True
        return db

    def abort(self, error: BaseException | None = None) -> None:
        """Remove the temporary file; ``path`` stays as it was."""
        if self._done:
            return
        self._done = True
        with contextlib.suppress(Exception):
            self._f.close()
        exc = error if error is not None else DatabaseError("aborted")
        with contextlib.suppress(BaseException):
            self._ctx.__exit__(type(exc), exc, None)

    def __enter__(self) -> "DatabaseWriter":
        return self

    def __exit__(self, kind, value, tb) -> None:
        if kind is not None or not self._done:
            self.abort(value)
