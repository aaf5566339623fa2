"""The landmark-source contract: facial points of every video frame, in the 68-point scheme,
with a confidence, from a detector or from a file another tool wrote.

A landmark source (entry-point group ``toolkit.landmarks``) is a :class:`LandmarkSource`
subclass with a lower-case ``name`` equal to its entry-point name. Its hyperparameters are
keyword arguments of ``__init__``, stored unchanged (``get_params`` reads them back);
``locate(frames)`` returns :class:`Landmarks`, one row per frame. A detector
(``reads_frames = True``) gets the video's RGB frames in order; a file reader
(``reads_frames = False``) is made with ``path=`` and ``locate()`` reads that file. The
optional packages a source needs are declared in ``requires`` and checked (without
importing them) before ``locate`` runs, so a missing one is a one-line
:class:`~toolkit.errors.MissingDependencyError` naming the package and the pip extra; the
source imports them inside its methods, never at module level.

This is the module landmark plugins import: besides the contract it gives them the readers
of OpenFace and named-points CSVs (:mod:`toolkit.ingest.landmark_files`), the built-in LBP
detector and head tracker (:mod:`toolkit.ingest.tracker`) and the temporal smoother.
Ingest turns :class:`Landmarks` into the points its pose fit needs with :func:`face_points`
and keeps the 20 mouth points (:mod:`toolkit.data.landmarks`) with :func:`mouth_points`.
"""

from __future__ import annotations

import importlib.util
import inspect
from pathlib import Path

import numpy as np

from toolkit import LANDMARKS_GROUP
from toolkit.data.landmarks import (
    EYE_CORNERS_LEFT,
    EYE_CORNERS_RIGHT,
    MOUTH_POINTS,
    N_POINTS,
    NOSE,
    OUTER_LIPS,
)
from toolkit.errors import MissingDependencyError, PluginError
from toolkit.ingest.landmark_files import (
    read_openface_csv,
    read_points_csv,
    sniff_landmark_file,
)
from toolkit.ingest.points import MIN_CONFIDENCE, FacePoints, IngestError, Landmarks
from toolkit.ingest.tracker import FaceTracker
from toolkit.registry import discover, get_plugin

__all__ = ["Landmarks", "LandmarkSource", "LandmarkSourceError", "check_landmarks",
           "face_points", "mouth_points", "smooth_points", "resolve_source",
           "default_source_name", "read_openface_csv", "read_points_csv",
           "sniff_landmark_file", "FaceTracker", "MIN_CONFIDENCE", "N_POINTS"]

#: Stable points (rigid with the head) the pose is fitted to: eye corners and the nose.
STABLE_POINTS = EYE_CORNERS_LEFT + EYE_CORNERS_RIGHT + NOSE
#: Tried in this order when no landmark source is named: the first that is installed.
DEFAULT_SOURCES = ("dlib68", "lbp")


class LandmarkSourceError(IngestError):
    """A landmark source cannot run (wrong input, no file) or returned malformed landmarks."""


class LandmarkSource:
    """Base class of landmark sources: facial points of every frame of a video.

    Subclasses set the class attributes below, take their hyperparameters as keyword
    arguments of ``__init__`` (stored unchanged, no work done there) and implement
    ``_locate(frames) -> Landmarks``. Heavy or optional libraries are imported inside
    ``_locate``.
    """

    #: Entry-point name (what users type in ``--landmarks``); subclasses must override.
    name: str = ""
    #: Plugin version, recorded in the database's provenance; bump it when the points change.
    version: str = "0"
    #: True: a detector, ``locate(frames)`` reads the frames. False: a file reader made with
    #: ``path=``; ``locate()`` reads the file and ignores frames.
    reads_frames: bool = True
    #: Optional packages needed, as ``(import name, distribution name)`` pairs.
    requires: tuple = ()
    #: The ``toolkit`` extra that installs ``requires`` (``pip install 'toolkit[extra]'``).
    extra: str = ""
    #: Terms of use of the model or data behind the points, shown in the ingest summary.
    notice: str = ""

    # --- parameters, as scikit-learn estimators have them -----------------------------
    @classmethod
    def _param_names(cls) -> list[str]:
        init = cls.__init__
        if init is object.__init__:
            return []
        params = list(inspect.signature(init).parameters.values())[1:]
        for p in params:
            if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                raise PluginError(f"{cls.__qualname__}.__init__ must take explicit keyword "
                                  f"arguments, not *{p.name}")
        return [p.name for p in params]

    def get_params(self) -> dict:
        """The hyperparameters, as given to ``__init__``."""
        return {k: getattr(self, k) for k in self._param_names()}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"

    # --- optional dependencies ------------------------------------------------------
    @classmethod
    def missing_dependencies(cls) -> list[str]:
        """Distribution names of the ``requires`` that are not installed (nothing imported)."""
        out = []
        for module, dist in cls.requires:
            try:
                found = importlib.util.find_spec(module) is not None
            except (ImportError, ValueError):
                found = False
            if not found:
                out.append(dist)
        return out

    @classmethod
    def available(cls) -> bool:
        """Whether every package in ``requires`` is installed."""
        return not cls.missing_dependencies()

    def check_available(self) -> None:
        """Raise :class:`~toolkit.errors.MissingDependencyError` if a requirement is missing."""
        missing = self.missing_dependencies()
        if missing:
            raise MissingDependencyError(missing[0], self.extra or "all",
                                         f"the landmark source {self.name!r}")

    # --- the job ---------------------------------------------------------------------
    def locate(self, frames=None) -> Landmarks:
        """Facial points of every frame.

        Parameters
        ----------
        frames : iterable of uint8 ndarray of shape (H, W, 3), optional
            The video's frames in order, RGB (detectors); file readers ignore it.

        Returns
        -------
        Landmarks
            One row per frame, checked with :func:`check_landmarks`.

        Raises
        ------
        MissingDependencyError
            A package in ``requires`` is not installed.
        LandmarkSourceError
            No frames given to a detector, or the source returned malformed landmarks.
        """
        self.check_available()
        if self.reads_frames and frames is None:
            raise LandmarkSourceError(f"landmark source {self.name!r} detects points in the "
                                      "video's frames; none were given")
        lm = self._locate(frames)
        check_landmarks(lm, f"landmark source {self.name!r}")
        return lm

    def _locate(self, frames) -> Landmarks:
        raise NotImplementedError(f"{type(self).__name__} must implement _locate(frames)")


def check_landmarks(lm, where: str = "landmarks") -> None:
    """Raise :class:`LandmarkSourceError` if ``lm`` breaks the :class:`Landmarks` contract.

    Points are float ``(n, 68, 2)``; confidence is ``(n,)`` in [0, 1]; ``reasons`` has one
    str per frame, and a frame whose points are all NaN (no face) gives its reason.
    """
    if not isinstance(lm, Landmarks):
        raise LandmarkSourceError(f"{where} returned {type(lm).__name__}, not Landmarks")
    p = lm.points
    if not isinstance(p, np.ndarray) or p.ndim != 3 or p.shape[1:] != (N_POINTS, 2) \
            or p.dtype.kind != "f":
        raise LandmarkSourceError(
            f"{where}: points must be a float array of shape (n_frames, {N_POINTS}, 2), got "
            f"{getattr(p, 'dtype', type(p).__name__)} {getattr(p, 'shape', '')}")
    n = len(p)
    c = lm.confidence
    if not isinstance(c, np.ndarray) or c.shape != (n,) or not np.all(np.isfinite(c)) \
            or (n and (c.min() < 0 or c.max() > 1)):
        raise LandmarkSourceError(f"{where}: confidence must be {n} finite values in [0, 1], "
                                  f"got {getattr(c, 'shape', c)}")
    if len(lm.reasons) != n or not all(isinstance(r, str) for r in lm.reasons):
        raise LandmarkSourceError(f"{where}: reasons must be one str per frame ({n}), got "
                                  f"{len(lm.reasons)}")
    empty = np.flatnonzero(np.all(np.isnan(p), axis=(1, 2)))
    silent = [int(i) for i in empty if not lm.reasons[i]]
    if silent:
        raise LandmarkSourceError(f"{where}: frame {silent[0]} has no points but no reason; "
                                  "a frame without a face must say why")
    if lm.mouth_centre is not None and np.shape(lm.mouth_centre) != (n, 2):
        raise LandmarkSourceError(f"{where}: mouth_centre must have shape ({n}, 2), got "
                                  f"{np.shape(lm.mouth_centre)}")


# --------------------------------------------------------------------------------------
# What ingest takes from the landmarks
# --------------------------------------------------------------------------------------
def _complex(p):
    return p[..., 0] + 1j * p[..., 1]


def face_points(lm: Landmarks, min_confidence: float = MIN_CONFIDENCE) -> FacePoints:
    """The stable points, lip points and good frames that the head-pose fit uses.

    Stable points are the eye corners 36, 39, 42, 45 and the nose 27-35 that the source
    gives (columns that are NaN in every frame are left out, and so is a column equal to an
    earlier one in every frame: a source that knows only an eye's centre gives it as both
    corners). Lip points are 48, 54, 51, 57 when the source gives them; else the source's
    ``mouth_centre``, if any, places the crop.

    A frame is good when the source reports no failure, its confidence is at least
    ``min_confidence``, and its stable points (and lip points, where the source has them)
    are all there.
    """
    pts = _complex(np.asarray(lm.points, float))
    given = [j for j in STABLE_POINTS if np.isfinite(pts[:, j]).any()]
    cols = []
    for j in given:
        if not any(np.array_equal(pts[:, j], pts[:, k], equal_nan=True) for k in cols):
            cols.append(j)
    left = tuple(i for i, j in enumerate(cols) if j in EYE_CORNERS_LEFT)
    right = tuple(i for i, j in enumerate(cols) if j in EYE_CORNERS_RIGHT)
    if not left or not right:
        raise LandmarkSourceError(f"{lm.path or lm.source}: the landmarks give no eye points "
                                  "(36/39 and 42/45); the head pose needs both eyes")
    stable = pts[:, cols]
    lips = None
    if np.isfinite(pts[:, list(OUTER_LIPS)]).all(axis=1).any():
        lips = pts[:, list(OUTER_LIPS)]
    mouth = None
    if lips is None and lm.mouth_centre is not None:
        mouth = _complex(np.asarray(lm.mouth_centre, float))
    n = len(pts)
    ok = np.ones(n, bool)
    reasons = list(lm.reasons)
    for i in range(n):
        why = reasons[i]
        if not why and lm.confidence[i] < min_confidence:
            why = f"low confidence {lm.confidence[i]:.2f} < {min_confidence:g}"
        if not why and not np.all(np.isfinite(stable[i])):
            why = "missing eye/nose points"
        if not why and lips is not None and not np.all(np.isfinite(lips[i])):
            why = "missing lip points"
        if why:
            ok[i] = False
            reasons[i] = why
    return FacePoints(stable=stable, left_idx=left, right_idx=right, ok=ok, reasons=reasons,
                      confidence=np.asarray(lm.confidence, float), source=lm.source,
                      lips=lips, mouth=mouth, path=lm.path, info=dict(lm.info))


def mouth_points(lm: Landmarks, good) -> np.ndarray | None:
    """The 20 mouth points (48-67) of every frame, when the source gives all of them.

    Parameters
    ----------
    lm : Landmarks
    good : bool ndarray of shape (n_frames,)
        The frames that become samples.

    Returns
    -------
    ndarray of shape (n_frames, 20, 2) or None
        None when a good frame lacks one of the points (a source of eyes and four lip
        points, say): a database keeps all 20 mouth points or none.
    """
    m = np.asarray(lm.points, float)[:, list(MOUTH_POINTS)]
    good = np.asarray(good, bool)
    if not good.any() or not np.isfinite(m[good]).all():
        return None
    return m


def smooth_points(points, found, window: int = 5, order: int = 2) -> np.ndarray:
    """Savitzky-Golay smoothing of points over time, within each run of found frames.

    A least-squares polynomial of degree ``order`` is fitted to ``window`` consecutive
    frames around each frame (both coordinates of every point on their own), so slow motion
    passes unchanged up to that degree while frame-to-frame jitter is reduced (to about 0.7
    of its standard deviation for window 5, order 2). Runs shorter than ``window`` and the
    frames that were not found are left as they are; smoothing never crosses a gap.

    Parameters
    ----------
    points : ndarray of shape (n_frames, k, 2)
    found : bool ndarray of shape (n_frames,)
    window : int
        Odd number of frames; 1 or less switches smoothing off.
    order : int
        Degree of the polynomial, less than ``window``.

    Returns
    -------
    ndarray of shape (n_frames, k, 2)
    """
    out = np.array(points, dtype=float, copy=True)
    if window <= 1:
        return out
    if window % 2 == 0 or order >= window:
        raise ValueError(f"smoothing window {window} must be odd and larger than the order "
                         f"{order}")
    from scipy.signal import savgol_filter

    found = np.asarray(found, bool)
    idx = np.flatnonzero(found)
    if idx.size == 0:
        return out
    breaks = np.flatnonzero(np.diff(idx) > 1)
    for a, b in zip(np.r_[0, breaks + 1], np.r_[breaks, idx.size - 1]):
        s, e = idx[a], idx[b] + 1
        if e - s >= window:
            out[s:e] = savgol_filter(out[s:e], window, order, axis=0, mode="interp")
    return out


# --------------------------------------------------------------------------------------
# Choosing the source `toolkit ingest --landmarks` names
# --------------------------------------------------------------------------------------
def _installed() -> dict:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return discover(LANDMARKS_GROUP)


def default_source_name() -> str:
    """The source ingest uses when none is named: the first of :data:`DEFAULT_SOURCES` that
    loads and whose packages are installed (dlib68 with ``toolkit[landmarks]``, else lbp)."""
    found = _installed()
    for name in DEFAULT_SOURCES:
        info = found.get(name)
        if info is not None and info.ok and info.cls.available():
            return name
    usable = sorted(n for n, i in found.items() if i.ok and i.cls.reads_frames
                    and i.cls.available())
    if usable:
        return usable[0]
    raise LandmarkSourceError(
        "no landmark detector is installed (dlib68 needs pip install 'toolkit[landmarks]', "
        "lbp needs scikit-image: pip install 'toolkit[video]'); or pass --landmarks FILE.csv")


def resolve_source(spec=None) -> LandmarkSource:
    """The landmark source ``toolkit ingest --landmarks SPEC`` means.

    Parameters
    ----------
    spec : str or Path, optional
        None: :func:`default_source_name`. The name of an installed landmark source
        (``dlib68``, ``lbp``, ...). ``NAME:FILE``: a file-reading source with that file. A
        path (a :class:`~pathlib.Path`, or a str naming no source): an OpenFace 2.0 or
        named-points CSV, told apart by its header (``openface-csv`` or ``points-csv``).

    Raises
    ------
    PluginError
        An unknown name (the message lists the installed sources).
    LandmarkSourceError
        A file reader named without a file, or a path that does not exist.
    """
    if spec is None:
        spec = default_source_name()
    if isinstance(spec, str) and not Path(spec).exists():
        name, sep, rest = spec.partition(":")
        found = _installed()
        if name in found:
            cls = get_plugin(LANDMARKS_GROUP, name)
            if cls.reads_frames:
                if sep:
                    raise LandmarkSourceError(f"--landmarks {spec}: {name!r} is a detector; it "
                                              "reads the video, not a file")
                return cls()
            if not sep:
                raise LandmarkSourceError(f"--landmarks {name}: this source reads a file another "
                                          f"tool wrote; pass --landmarks {name}:FILE or the file")
            return cls(path=rest)
        if not sep and not spec.lower().endswith(".csv"):
            names = sorted(n for n, i in found.items() if i.ok)
            raise PluginError(f"--landmarks {spec}: no such landmark source or file; installed "
                              f"sources: {', '.join(names) or 'none'}")
    path = Path(spec)
    if not path.exists():
        raise LandmarkSourceError(f"{path}: no such landmarks file")
    return get_plugin(LANDMARKS_GROUP, sniff_landmark_file(path))(path=str(path))
