"""The metric contract: what a metric plugin receives, what it declares, and how the harness
runs the selected metrics on one synthesised sequence against its recording.

A metric (entry-point group ``toolkit.metrics``) is a class with a lower-case ``name`` equal
to its entry-point name, a ``direction`` (+1 higher is better, -1 lower is better, 0
informational: reported, never ranked), a ``label`` for reports, the inputs it ``needs``
(names from :data:`NEEDS`), a ``version`` and ``score(pair) -> float`` of a
:class:`SequencePair`. :class:`Metric` is the base class that checks the needed inputs
before calling ``_score``. The built-in metrics (pixels, SSIM, geometry, mouth landmarks,
true articulation, smoothness, the source's feature-space distance, timings) are plugins in
``toolkit_plugins.metrics`` built from the public functions below, registered like any
third party's.

Everything here takes arrays and returns numbers; nothing reads files.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from toolkit import METRIC_NEEDS, METRICS_GROUP
from toolkit.data.landmarks import inner_gap, mouth_width
from toolkit.errors import ConfigError, ToolkitError
from toolkit.registry import discover, get_metric

#: The inputs a metric may need (``Metric.needs``).
NEEDS = METRIC_NEEDS

#: The :class:`SequencePair` fields each need stands for (all of them are None when absent).
NEED_FIELDS = {
    "images": ("rec_images", "syn_images"),
    "geometry": ("rec_geometry", "syn_geometry"),
    "landmarks": ("rec_landmarks", "syn_landmarks"),
    "articulation": ("rec_articulation", "syn_articulation"),
    "audio": ("audio", "audio_rate"),
    "features": ("rec_features", "syn_features"),
    "timing": ("select_seconds",),
    "phones": ("phones",),
}

#: Order of the built-in metrics in results and reports; other metrics follow by name.
DEFAULT_ORDER = ("pixel_rmse", "ssim", "height_rmse", "width_rmse", "height_corr", "width_corr",
                 "lmd", "lip_closure_error", "articulation_rmse", "jumps_per_s", "mean_run",
                 "change_mean_ratio", "change_p95_ratio", "feature_distance", "select_seconds",
                 "rtf")


class MetricInputError(ToolkitError, ValueError):
    """A metric was given a sequence pair that lacks an input it needs."""


@dataclass(frozen=True)
class SequencePair:
    """A synthesised sequence and its recording, frame by frame: what a metric scores.

    Frame ``t`` of the synthesis was selected for the target of recorded frame ``t``. Every
    array has ``T`` rows (the frames scored: those the recording has). Where ingest left
    frames out (no face found), two consecutive rows are not consecutive frames: measures
    of change between frames use only the transitions :meth:`recorded_steps` marks. The
    optional inputs are None where the database (or the caller) lacks them;
    :data:`NEED_FIELDS` says which need is which field.

    Attributes
    ----------
    fps : float
        Frame rate of the recording.
    rec_os, rec_fn, syn_os, syn_fn : ndarray of shape (T,), int
        Sequence and frame number of every recorded and every selected sample.
    rec_images, syn_images : ndarray of shape (T, h, w, 3), uint8, or None
        Normalised mouth images (need ``images``).
    rec_geometry, syn_geometry : ndarray of shape (T, 2), or None
        Mouth height and width in pixels (need ``geometry``).
    rec_landmarks, syn_landmarks : ndarray of shape (T, 20, 2), or None
        Mouth landmarks (points 48-67 of the 68-point scheme, :mod:`toolkit.data.landmarks`)
        in pixels of the normalised crop, NaN where unknown (need ``landmarks``).
    rec_articulation, syn_articulation : ndarray of shape (T, a), or None
        True articulation, where the corpus has it (need ``articulation``).
    audio : ndarray of shape (n_audio,), float, or None
        The recording's audio (need ``audio``); the synthesis plays the same sound.
    audio_rate : float or None
        Samples per second of ``audio``.
    rec_features, syn_features : ndarray of shape (T, d), or None
        Coordinates in the feature space under test (need ``features``): never comparable
        across feature spaces.
    select_seconds : float or None
        Wall-clock seconds the selection took (need ``timing``).
    phones : ndarray of shape (T,), str, or None
        Phone label of every recorded frame, the target the synthesis was selected for
        (need ``phones``).
    """

    fps: float
    rec_os: np.ndarray
    rec_fn: np.ndarray
    syn_os: np.ndarray
    syn_fn: np.ndarray
    rec_images: np.ndarray | None = None
    syn_images: np.ndarray | None = None
    rec_geometry: np.ndarray | None = None
    syn_geometry: np.ndarray | None = None
    rec_landmarks: np.ndarray | None = None
    syn_landmarks: np.ndarray | None = None
    rec_articulation: np.ndarray | None = None
    syn_articulation: np.ndarray | None = None
    audio: np.ndarray | None = None
    audio_rate: float | None = None
    rec_features: np.ndarray | None = None
    syn_features: np.ndarray | None = None
    select_seconds: float | None = None
    phones: np.ndarray | None = None

    @property
    def frames(self) -> int:
        """Number of frames scored, ``T``."""
        return len(self.syn_os)

    @property
    def duration(self) -> float:
        """Seconds of speech, ``T / fps``."""
        return self.frames / self.fps

    def recorded_steps(self) -> np.ndarray:
        """For each transition t-1 -> t, shape (T - 1,): whether frames t-1 and t are
        consecutive in the recording (False across frames the recording lacks)."""
        return natural_steps(self.rec_os, self.rec_fn)

    def provides(self) -> frozenset:
        """The needs this pair meets (every field of the need is present)."""
        return frozenset(n for n, fields in NEED_FIELDS.items()
                         if all(getattr(self, f) is not None for f in fields))

    def require(self, needs, metric: str = "a metric") -> None:
        """Raise :class:`MetricInputError` naming every need in ``needs`` this pair lacks."""
        unknown = [n for n in needs if n not in NEED_FIELDS]
        if unknown:
            raise MetricInputError(f"metric {metric!r} declares unknown need(s) {unknown}; "
                                   f"valid: {', '.join(NEEDS)}")
        have = self.provides()
        missing = [n for n in needs if n not in have]
        if missing:
            fields = [f for n in missing for f in NEED_FIELDS[n] if getattr(self, f) is None]
            raise MetricInputError(
                f"metric {metric!r} needs {', '.join(missing)}, but the sequence pair has no "
                f"{', '.join(fields)} (None)")

    @classmethod
    def from_database(cls, db, rec, syn, *, features=None, select_seconds=None):
        """The pair of recorded samples ``rec`` and selected samples ``syn`` of ``db``.

        Parameters
        ----------
        db : Database
        rec, syn : ndarray of shape (T,), int
            Sample indices: the recording's frames and the samples selected for them.
        features : ndarray of shape (len(db), d), optional
            Every sample's coordinates in the feature space under test.
        select_seconds : float, optional
        """
        rec = np.asarray(rec, int)
        syn = np.asarray(syn, int)
        art = db.articulation
        lms = db.landmarks
        return cls(
            fps=float(db.fps), rec_os=db.os[rec], rec_fn=db.fn[rec], syn_os=db.os[syn],
            syn_fn=db.fn[syn], rec_images=db.images[rec], syn_images=db.images[syn],
            rec_geometry=db.geometry[rec], syn_geometry=db.geometry[syn],
            rec_articulation=None if art is None else art[rec],
            syn_articulation=None if art is None else art[syn],
            rec_features=None if features is None else features[rec],
            syn_features=None if features is None else features[syn],
            select_seconds=None if select_seconds is None else float(select_seconds),
            rec_landmarks=None if lms is None else lms[rec],
            syn_landmarks=None if lms is None else lms[syn],
            phones=db.phones[rec],
        )

    def without(self, *needs) -> "SequencePair":
        """A copy with the fields of ``needs`` set to None."""
        return dataclasses.replace(self, **{f: None for n in needs for f in NEED_FIELDS[n]})


class Metric:
    """Base class of metric plugins: one score of a synthesised sequence against its recording.

    Subclasses set the class attributes ``name`` (the entry-point name, lower case),
    ``direction``, ``label``, ``needs`` and ``version``, and implement ``_score(pair)``,
    which may use every input named in ``needs`` (the base has checked they are there) and
    returns a float. A metric has no parameters: it is created with ``Metric()``.
    Heavy libraries are imported inside ``_score``.
    """

    #: Entry-point name (what users type in ``--metrics``); subclasses must override.
    name: str = ""
    #: +1: higher is better, -1: lower is better, 0: informational (reported, not ranked).
    direction: int = 0
    #: What a report shows, with the unit, e.g. ``"pixel RMSE (0-255)"``.
    label: str = ""
    #: The inputs used, from :data:`NEEDS`; the harness runs the metric only where all exist.
    needs: tuple = ()
    #: Plugin version, recorded in the results; bump it when the scores change.
    version: str = "0"

    def score(self, pair: SequencePair) -> float:
        """The score of ``pair`` (raises :class:`MetricInputError` if a need is missing)."""
        pair.require(self.needs, self.name)
        return float(self._score(pair))

    def _score(self, pair: SequencePair) -> float:
        raise NotImplementedError(f"{type(self).__name__} must implement _score(pair)")

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


# --------------------------------------------------------------------------------------
# choosing the metrics and running them
# --------------------------------------------------------------------------------------
def provided_inputs(db, *, features: bool = True, timing: bool = True) -> frozenset:
    """The needs that scoring a selection from ``db`` can meet.

    Images, geometry and phone labels are in every database, articulation and mouth
    landmarks where the corpus has them, audio where it keeps its recordings' sound; the
    harness adds the feature coordinates and the
    selection time.
    """
    have = {"images", "geometry", "phones"}
    if db.articulation is not None:
        have.add("articulation")
    if db.landmarks is not None:
        have.add("landmarks")
    if db.has_audio:
        have.add("audio")
    if features:
        have.add("features")
    if timing:
        have.add("timing")
    return frozenset(have)


def _order_key(name: str):
    return (DEFAULT_ORDER.index(name) if name in DEFAULT_ORDER else len(DEFAULT_ORDER), name)


def select_metrics(names, provided, *, where: str = "the database") -> list:
    """Instances of the metrics to score with.

    Parameters
    ----------
    names : sequence of str
        Metric names, in the order wanted; empty: every installed metric whose needs are in
        ``provided``, the built-ins in :data:`DEFAULT_ORDER` and the others by name.
    provided : set of str
        The needs the data meets (:func:`provided_inputs`).
    where : str
        What provides them, for the error message.

    Raises
    ------
    PluginError
        A name is not an installed metric (the message lists them).
    ConfigError
        A named metric needs an input that ``provided`` lacks (the message names it).
    """
    provided = frozenset(provided)
    if names:
        out = []
        for name in dict.fromkeys(names):
            cls = get_metric(name)
            missing = [n for n in cls.needs if n not in provided]
            if missing:
                raise ConfigError(
                    f"metric {name!r} needs {', '.join(missing)}, which {where} does not have "
                    f"(it has: {', '.join(sorted(provided)) or 'nothing'}); choose other "
                    "metrics with --metrics or [metrics] names (`toolkit plugins` lists them)")
            out.append(cls())
        return out
    found = discover(METRICS_GROUP)
    usable = [n for n, info in found.items() if info.ok and set(info.cls.needs) <= provided]
    return [found[n].cls() for n in sorted(usable, key=_order_key)]


def score_sequence(pair: SequencePair, metrics) -> tuple[dict, dict]:
    """Every metric of ``metrics`` on ``pair``; one that raises does not stop the others.

    Returns
    -------
    scores : dict of {name: float}
    failed : dict of {name: str}
        The error of every metric that raised (or returned no number).
    """
    scores, failed = {}, {}
    for m in metrics:
        try:
            scores[m.name] = float(m.score(pair))
        except Exception as e:  # noqa: BLE001 - one failing metric must not stop the others
            failed[m.name] = f"{type(e).__name__}: {e}"
    return scores, failed


# --------------------------------------------------------------------------------------
# public helpers of the built-in metrics
# --------------------------------------------------------------------------------------
def grey(images: np.ndarray) -> np.ndarray:
    """ITU-R BT.601 luma of uint8 RGB images, as float64 in 0..255."""
    x = images.astype(np.float64)
    return 0.299 * x[..., 0] + 0.587 * x[..., 1] + 0.114 * x[..., 2]


def pixel_rmse(a: np.ndarray, b: np.ndarray) -> float:
    """Root mean square difference of two image stacks (n, h, w, 3), in 0..255 units."""
    d = a.astype(np.float64) - b.astype(np.float64)
    return float(np.sqrt(np.mean(d * d)))


#: SSIM's Gaussian window (Wang et al. 2004; scikit-image's ``gaussian_weights=True``).
SSIM_SIGMA = 1.5
#: Truncation of the window in standard deviations: an 11-tap filter at sigma 1.5.
SSIM_TRUNCATE = 3.5


def ssim(a: np.ndarray, b: np.ndarray, sigma: float = SSIM_SIGMA) -> np.ndarray:
    """Per-frame SSIM of the luma of two stacks (Wang et al. 2004, Gaussian window).

    The same number as scikit-image's ``structural_similarity(x, y, data_range=255,
    gaussian_weights=True, sigma=sigma, use_sample_covariance=False)`` on each frame's luma
    (:func:`grey`): Gaussian-weighted means, population (co)variances, ``K1 = 0.01``,
    ``K2 = 0.03``, and the mean of the SSIM map without its border of one filter radius
    (where the reflected padding would decide the value). All frames are filtered at once.

    Parameters
    ----------
    a, b : ndarray of shape (n, h, w, 3), uint8
        ``h`` and ``w`` at least the window width, ``2 * int(3.5 * sigma + 0.5) + 1``
        (11 at the default sigma).

    Returns
    -------
    ndarray of shape (n,)

    Raises
    ------
    ValueError
        When the images are smaller than the window.
    """
    from scipy.ndimage import gaussian_filter

    x, y = grey(a), grey(b)
    radius = int(SSIM_TRUNCATE * sigma + 0.5)
    if min(x.shape[1:]) < 2 * radius + 1:
        raise ValueError(f"SSIM needs images of at least {2 * radius + 1} x {2 * radius + 1} "
                         f"pixels (its Gaussian window at sigma {sigma:g}); got "
                         f"{x.shape[1]} x {x.shape[2]}")
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    s = (0, sigma, sigma)

    def blur(z):
        return gaussian_filter(z, s, mode="reflect", truncate=SSIM_TRUNCATE)

    mx, my = blur(x), blur(y)
    vx = blur(x * x) - mx * mx
    vy = blur(y * y) - my * my
    cxy = blur(x * y) - mx * my
    m = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
    inner = m[:, radius:m.shape[1] - radius, radius:m.shape[2] - radius]
    return inner.reshape(len(inner), -1).mean(axis=1, dtype=np.float64)


def natural_steps(os: np.ndarray, fn: np.ndarray) -> np.ndarray:
    """For each transition t-1 -> t, whether it continues a recording (same os, fn + 1).

    Of a recording's own frames: whether frames t-1 and t are consecutive in it (False
    where ingest left frames out between them).
    """
    os = np.asarray(os)
    fn = np.asarray(fn)
    return (os[1:] == os[:-1]) & (fn[1:] - fn[:-1] == 1)


def _steps(n: int, counted) -> np.ndarray:
    if counted is None:
        return np.ones(max(n - 1, 0), bool)
    counted = np.asarray(counted, bool).reshape(-1)
    if len(counted) != max(n - 1, 0):
        raise ValueError(f"counted must have one entry per transition ({max(n - 1, 0)}), "
                         f"got {len(counted)}")
    return counted


def frame_changes(images: np.ndarray, counted=None) -> np.ndarray:
    """RMSE between consecutive frames, for the transitions ``counted``.

    Parameters
    ----------
    images : ndarray of shape (n, h, w, 3)
    counted : ndarray of shape (n - 1,), bool, optional
        Which transitions t-1 -> t to measure (default all); the scoring passes the
        recording's consecutive frames (:meth:`SequencePair.recorded_steps`).

    Returns
    -------
    ndarray of shape (counted.sum(),)
    """
    steps = _steps(len(images), counted)
    t = np.flatnonzero(steps) + 1
    if not len(t):
        return np.zeros(0)
    d = images[t].astype(np.float32) - images[t - 1].astype(np.float32)
    return np.sqrt(np.mean(d.reshape(len(d), -1) ** 2, axis=1)).astype(np.float64)


def change_ratio(rec_images: np.ndarray, syn_images: np.ndarray, percentile=None,
                 counted=None) -> float:
    """A statistic of the synthesis's frame-to-frame changes over the recording's.

    The mean (``percentile=None``) or a percentile of :func:`frame_changes` over the
    transitions ``counted`` (default all); 1 means as smooth as the recording, more means
    jumpier, less means frozen. NaN when no transition is counted.
    """
    rc = frame_changes(rec_images, counted)
    sc = frame_changes(syn_images, counted)
    if not len(rc):
        return float("nan")
    if percentile is None:
        return float(sc.mean() / max(rc.mean(), 1e-9))
    return float(np.percentile(sc, percentile) / max(np.percentile(rc, percentile), 1e-9))


def jumps(os: np.ndarray, fn: np.ndarray, counted=None) -> int:
    """Transitions of a selected sequence that do not continue a recording.

    Only the transitions ``counted`` (default all) are looked at.
    """
    os = np.asarray(os)
    return int((~natural_steps(os, fn) & _steps(len(os), counted)).sum())


def run_lengths(os: np.ndarray, fn: np.ndarray, counted=None) -> np.ndarray:
    """Lengths of the runs of consecutive recorded frames in a selected sequence.

    A run ends at a jump and, when ``counted`` is given, at every transition not counted
    (frames the recording lacks between them: nothing is known about the selection there).
    """
    os = np.asarray(os)
    if len(os) == 0:
        return np.zeros(0, int)
    breaks = np.flatnonzero(~natural_steps(os, fn) | ~_steps(len(os), counted)) + 1
    edges = np.concatenate([[0], breaks, [len(os)]])
    return np.diff(edges)


def pearson(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation of a recorded trajectory ``a`` and a synthesised one ``b``.

    A constant synthesis gives 0 (it follows none of the recording's movement: a score,
    not a missing value); a constant recording, where correlation is undefined, gives NaN.
    """
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    if len(a) < 2 or a.std() == 0:
        return float("nan")
    if b.std() == 0:
        return 0.0
    return float(np.corrcoef(a, b)[0, 1])


def rmse(a, b) -> float:
    """Root mean square difference of two arrays of the same shape."""
    d = np.asarray(a, float) - np.asarray(b, float)
    return float(np.sqrt(np.mean(d * d)))


def landmark_distance(a: np.ndarray, b: np.ndarray) -> float:
    """LMD: mean Euclidean distance between corresponding landmarks (Chen et al., ECCV 2018).

    Parameters
    ----------
    a, b : ndarray of shape (T, k, 2)
        Landmarks of the same points in the same frame of reference; frames where either
        has a NaN are left out.

    Returns
    -------
    float
        Mean over frames and points, in the landmarks' units; NaN when no frame has both.
    """
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    known = np.isfinite(a).all(axis=(1, 2)) & np.isfinite(b).all(axis=(1, 2))
    if not known.any():
        return float("nan")
    return float(np.linalg.norm(a[known] - b[known], axis=2).mean())


#: The lips count as closed when the inner-lip gap is below this fraction of the mouth width.
CLOSED_GAP = 0.05
#: Bilabial phones: their articulation closes the lips.
BILABIALS = ("P", "B", "M")


def lip_closed(mouth: np.ndarray, threshold: float = CLOSED_GAP) -> np.ndarray:
    """Frames whose lips are closed, from the mouth landmarks (bool, shape (T,)).

    Closed: the mean distance of the facing inner-lip points (61-67, 62-66, 63-65) is below
    ``threshold`` times the distance of the outer corners (48-54). Unknown (NaN) frames are
    not closed.
    """
    gap, width = inner_gap(mouth), mouth_width(mouth)
    with np.errstate(invalid="ignore"):
        return np.asarray(gap < threshold * width, bool)


def closure_onsets(closed: np.ndarray) -> np.ndarray:
    """Frames where a closure begins: closed, and open in the frame before (int, sorted)."""
    c = np.asarray(closed, bool)
    return np.flatnonzero(c[1:] & ~c[:-1]) + 1


def lip_closure_offsets(rec_landmarks, syn_landmarks, phones, fps: float, *,
                        window: float = 0.2, threshold: float = CLOSED_GAP):
    """Timing errors of the synthesis's lip closures at the recording's bilabials.

    A *bilabial closure* of the recording is an onset of closure (:func:`lip_closed`,
    :func:`closure_onsets`) at a frame labelled P, B or M or up to ``window`` seconds before
    the first frame of such a phone (the lips close before the acoustic segment of a stop
    starts). Each is matched with the nearest closure onset of the synthesis within
    ``window`` seconds either side; the offset is synthesised minus recorded, in frames. A
    recorded closure with no synthesised onset within the window is a miss.

    Parameters
    ----------
    rec_landmarks, syn_landmarks : ndarray of shape (T, 20, 2)
    phones : sequence of str, length T
        The phone label of every recorded frame.
    fps : float
    window : float
        Seconds.
    threshold : float
        See :func:`lip_closed`.

    Returns
    -------
    offsets : ndarray of int
        One per matched closure.
    misses : int
        Recorded bilabial closures without a match.
    """
    w = max(1, int(round(window * fps)))
    ph = np.asarray(phones).astype(str)
    bil = np.isin(ph, BILABIALS)
    # A frame is "at a bilabial" when a bilabial frame follows within the window.
    near = np.zeros(len(ph), bool)
    for i in np.flatnonzero(bil):
        near[max(0, i - w):i + 1] = True
    rec = [int(t) for t in closure_onsets(lip_closed(rec_landmarks, threshold)) if near[t]]
    syn = closure_onsets(lip_closed(syn_landmarks, threshold))
    offsets, misses = [], 0
    for r in rec:
        d = syn - r
        d = d[np.abs(d) <= w]
        if d.size:
            offsets.append(int(d[np.argmin(np.abs(d))]))  # ties: the earlier onset
        else:
            misses += 1
    return np.asarray(offsets, int), misses
