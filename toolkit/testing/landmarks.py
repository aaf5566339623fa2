"""Conformance checks for landmark-source plugins, modelled on scikit-learn's
``check_estimator``.

Every guarantee a landmark source (:class:`toolkit.ingest.landmarks.LandmarkSource` or any
class keeping its contract) must keep is one ``check_landmark_source_*`` function here,
which works on a copy of the source and opens with a comment stating what it guarantees.
:func:`landmark_source_checks` yields them bound to one source (``functools.partial``; call
with no arguments), :func:`check_landmark_source` runs them all and reports every failure,
and :func:`toolkit.testing.parametrize_with_checks` makes one pytest test of each.

The checks run the source on :func:`check_video`: scikit-image's astronaut photograph moved
by known similarity transforms (a real face), with frames of plain grey noise (no face) at
:data:`FACELESS`. A detector reads those frames. A file reader is checked on a file its
author wrote for that video from :func:`check_video_points` (the 68 points of every frame,
NaN on the faceless ones, which the file marks as failed), and made with ``path=`` that file.
"""

from __future__ import annotations

import copy
import sys
import unittest
import warnings

import numpy as np

from toolkit import LANDMARKS_GROUP
from toolkit.data.landmarks import EYE_CORNERS_LEFT, EYE_CORNERS_RIGHT, N_POINTS
from toolkit.errors import PluginError
from toolkit.ingest.landmarks import Landmarks
from toolkit.registry import discover, validate_landmark_source
from toolkit.testing._common import bind_checks, heavy_imports_of, instance, run_checks

#: Frames of the check video and their size (width, height).
N_FRAMES = 12
FRAME_SIZE = (320, 240)
#: Frames of the check video without a face (grey noise).
FACELESS = (4, 5)
#: The 68 points of scikit-image's astronaut photograph (512 x 512), as dlib68 places them
#: (whole pixels): the face the check video moves.
ASTRONAUT_68 = np.array([
    [179, 104], [179, 116], [180, 128], [181, 139], [185, 151], [191, 160], [200, 169],
    [209, 176], [221, 178], [232, 177], [243, 171], [253, 164], [260, 154], [265, 144],
    [268, 132], [270, 121], [272, 109], [186, 94], [192, 88], [200, 87], [208, 89],
    [216, 92], [236, 94], [244, 91], [252, 91], [260, 92], [265, 98], [226, 102],
    [225, 111], [225, 119], [225, 127], [214, 131], [219, 133], [224, 134], [229, 133],
    [234, 132], [195, 101], [200, 98], [207, 98], [212, 104], [206, 104], [200, 104],
    [237, 105], [243, 100], [250, 100], [255, 104], [250, 106], [244, 106], [200, 139],
    [209, 139], [218, 139], [223, 141], [230, 140], [237, 140], [245, 141], [237, 151],
    [229, 155], [222, 155], [216, 154], [208, 149], [203, 140], [218, 143], [223, 144],
    [229, 143], [243, 142], [229, 150], [223, 150], [217, 149]], float)
#: Where the face is found: eye centres within this many inter-ocular distances of truth.
EYE_TOLERANCE = 0.25


def _matrices(n):
    """Known head motion of the check video: 2x3 maps photograph -> frame."""
    import cv2

    t = np.arange(n) / 25.0
    w, h = FRAME_SIZE
    out = []
    for ti in t:
        m = cv2.getRotationMatrix2D((224.0, 122.0), 5.0 * np.sin(2 * np.pi * ti / 1.2),
                                    1.2 * (1 + 0.05 * np.sin(2 * np.pi * ti / 0.9)))
        m[0, 2] += w / 2 - 224 + 10 * np.sin(2 * np.pi * ti / 1.1)
        m[1, 2] += h / 2 - 122 + 6 * np.cos(2 * np.pi * ti / 1.3)
        out.append(m)
    return out


def check_video(n: int = N_FRAMES):
    """The frames the checks run a detector on (see the module docstring).

    Returns
    -------
    list of uint8 ndarray of shape (240, 320, 3)
        RGB frames; :data:`FACELESS` ones are grey noise.

    Raises
    ------
    unittest.SkipTest
        When scikit-image (which ships the photograph) is not installed.
    """
    try:
        from skimage import data
    except ImportError:  # pragma: no cover - scikit-image is in the test extra
        raise unittest.SkipTest("the landmark checks need scikit-image (its astronaut "
                                "photograph): pip install scikit-image") from None
    import cv2

    img = data.astronaut()
    rng = np.random.default_rng(0)
    frames = []
    for i, m in enumerate(_matrices(n)):
        if i in FACELESS:
            noise = rng.normal(128, 6, (FRAME_SIZE[1], FRAME_SIZE[0], 3))
            frames.append(np.clip(noise, 0, 255).astype(np.uint8))
        else:
            frames.append(cv2.warpAffine(img, m, FRAME_SIZE, flags=cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_REFLECT))
    return frames


def check_video_points(n: int = N_FRAMES) -> np.ndarray:
    """The 68 points of every check-video frame, shape (n, 68, 2); NaN on :data:`FACELESS`."""
    pts = np.full((n, N_POINTS, 2), np.nan)
    for i, m in enumerate(_matrices(n)):
        if i not in FACELESS:
            pts[i] = np.c_[ASTRONAUT_68, np.ones(N_POINTS)] @ m.T
    return pts



def _locate(source, frames=None):
    src = copy.deepcopy(source)
    if not src.reads_frames:
        return src.locate()
    return src.locate(check_video() if frames is None else frames)


_cached: dict = {}


def _result(source) -> Landmarks:
    """The source's landmarks of the check video (computed once per source and params)."""
    key = (type(source), repr(sorted(source.get_params().items())))
    if key not in _cached:
        _cached[key] = _locate(source)
    return _cached[key]


def _eye_centres(points):
    left = points[:, list(EYE_CORNERS_LEFT)].mean(axis=1)
    right = points[:, list(EYE_CORNERS_RIGHT)].mean(axis=1)
    return left, right


# --------------------------------------------------------------------------------------
# the checks


def check_landmark_source_entry_point_name(source, entry_point_name=None):
    # Guarantee: the source's `name` equals the name of the entry point it is registered
    # under (what users type in --landmarks and what the database's provenance records).
    cls = type(source)
    if entry_point_name is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            found = [n for n, info in discover(LANDMARKS_GROUP).items() if info.cls is cls]
        if not found:
            raise unittest.SkipTest(f"{cls.__qualname__} is not registered in "
                                    f"{LANDMARKS_GROUP} and no entry_point_name was given")
        entry_point_name = found[0]
    assert source.name == entry_point_name, (
        f"{cls.__qualname__}.name is {source.name!r} but its entry point is named "
        f"{entry_point_name!r}; they must be equal")


def check_landmark_source_declares_its_contract(source):
    # Guarantee: name (a lower-case str), version, reads_frames, requires, extra and notice
    # are declared as the registry expects, and the hyperparameters are keyword arguments
    # stored unchanged (a source rebuilt from get_params() has the same parameters).
    cls = type(source).__qualname__
    name = getattr(source, "name", None)
    assert isinstance(name, str) and name, f"{cls}.name must be a non-empty str, got {name!r}"
    assert name == name.lower(), f"{cls}.name {name!r} must be lower case"
    try:
        validate_landmark_source(source)
    except PluginError as e:
        raise AssertionError(str(e)) from None
    params = source.get_params()
    again = type(source)(**params).get_params()
    assert again == params, f"rebuilt from get_params() {params}, its params are {again}"


def check_landmark_source_module_imports_no_heavy_library(source):
    # Guarantee: importing the source's module imports no heavy or optional library (dlib,
    # cv2, scikit-image, torch, ...: toolkit.testing._common.HEAVY_MODULES), so `toolkit
    # plugins` and `toolkit --help` stay fast and work without the source's extra.
    module = type(source).__module__
    heavy = heavy_imports_of(module)
    assert not heavy, f"importing {module} imports {heavy}; import them inside _locate"


def check_landmark_source_returns_landmarks_of_every_frame(source):
    # Guarantee: locate() gives Landmarks with one row per frame of the video: points float
    # (n_frames, 68, 2), confidence in [0, 1], one reason (str) per frame, and its source
    # named after the plugin.
    lm = _result(source)
    assert isinstance(lm, Landmarks), f"locate() returned {type(lm).__name__}, not Landmarks"
    assert lm.points.shape == (N_FRAMES, N_POINTS, 2), (
        f"points have shape {lm.points.shape}, expected ({N_FRAMES}, {N_POINTS}, 2): one row "
        "per frame of the check video")
    assert lm.points.dtype.kind == "f", f"points are {lm.points.dtype}, not float"
    c = lm.confidence
    assert c.shape == (N_FRAMES,) and np.all((c >= 0) & (c <= 1)), \
        f"confidence must be {N_FRAMES} values in [0, 1], got {c}"
    assert len(lm.reasons) == N_FRAMES and all(isinstance(r, str) for r in lm.reasons)
    assert lm.source == source.name, f"Landmarks.source is {lm.source!r}, not {source.name!r}"


def check_landmark_source_reports_frames_without_a_face(source):
    # Guarantee: a frame without a face (grey noise) is reported, with a reason, and has no
    # points (NaN), so ingest leaves it out instead of cutting a mouth from nowhere.
    lm = _result(source)
    for i in FACELESS:
        assert lm.reasons[i], f"frame {i} has no face, but no failure is reported for it"
        assert np.isnan(lm.points[i]).all(), f"frame {i} has no face, but it has points"


def check_landmark_source_finds_the_face(source):
    # Guarantee: on the frames with a face, the face is found (all but at most one frame),
    # with both eyes, the image-left one on the left, each within EYE_TOLERANCE inter-ocular
    # distances of where the moved photograph has it.
    lm = _result(source)
    truth = check_video_points()
    face = [i for i in range(N_FRAMES) if i not in FACELESS]
    found = [i for i in face if not lm.reasons[i]]
    assert len(found) >= len(face) - 1, (
        f"the face is found in {len(found)} of {len(face)} frames with a face; reasons: "
        + "; ".join(sorted({lm.reasons[i] for i in face if lm.reasons[i]})))
    left, right = _eye_centres(lm.points[found])
    t_left, t_right = _eye_centres(truth[found])
    assert np.isfinite(left).all() and np.isfinite(right).all(), \
        "a found frame lacks the eye points (36, 39 and 42, 45)"
    assert np.all(left[:, 0] < right[:, 0]), "the image-left eye is not on the left"
    iod = np.linalg.norm(t_right - t_left, axis=1)
    err = np.maximum(np.linalg.norm(left - t_left, axis=1),
                     np.linalg.norm(right - t_right, axis=1)) / iod
    assert err.max() <= EYE_TOLERANCE, (
        f"an eye is {err.max():.2f} inter-ocular distances from the truth (frame "
        f"{found[int(np.argmax(err))]}); at most {EYE_TOLERANCE} is allowed")


def check_landmark_source_is_deterministic(source):
    # Guarantee: the same video gives the same points, confidences and reasons on a copy
    # of the source (no hidden state between runs, no unseeded randomness).
    a, b = _locate(source), _locate(source)
    assert np.array_equal(a.points, b.points, equal_nan=True), "points differ between runs"
    assert np.array_equal(a.confidence, b.confidence), "confidences differ between runs"
    assert a.reasons == b.reasons, "failure reasons differ between runs"


def check_landmark_source_does_not_modify_the_frames(source):
    # Guarantee: locate() leaves the frames it reads untouched (ingest decodes them once
    # and may reuse them).
    if not source.reads_frames:
        raise unittest.SkipTest(f"{source.name} reads a file, not the frames")
    frames = check_video()
    before = [f.copy() for f in frames]
    _locate(source, frames)
    changed = [i for i, (a, b) in enumerate(zip(frames, before)) if not np.array_equal(a, b)]
    assert not changed, f"locate() modified frame(s) {changed}"


def check_landmark_source_missing_dependency_is_a_clear_error(source):
    # Guarantee: without one of its optional packages (`requires`), locate() fails at once
    # with an error naming the package and the pip install that brings it, never an
    # ImportError from deep inside.
    if not source.requires:
        raise unittest.SkipTest(f"{source.name} needs no optional package")
    for module, dist in source.requires:
        saved = {k: v for k, v in sys.modules.items()
                 if k == module or k.startswith(module + ".")}
        try:
            for k in saved:
                del sys.modules[k]
            sys.modules[module] = None  # import fails, find_spec finds nothing
            try:
                _locate(source, check_video(2))
            except Exception as e:  # noqa: BLE001 - any error type, as long as it says what
                msg = str(e)
                assert dist in msg and "pip install" in msg, (
                    f"without {dist} the error does not name it and how to install it: "
                    f"{type(e).__name__}: {msg}")
            else:
                raise AssertionError(f"without {dist} (in requires) locate() did not fail")
        finally:
            sys.modules.pop(module, None)
            sys.modules.update(saved)


#: Every check, in the order they run (cheap declarations first).
CHECKS = (
    check_landmark_source_entry_point_name,
    check_landmark_source_declares_its_contract,
    check_landmark_source_module_imports_no_heavy_library,
    check_landmark_source_returns_landmarks_of_every_frame,
    check_landmark_source_reports_frames_without_a_face,
    check_landmark_source_finds_the_face,
    check_landmark_source_is_deterministic,
    check_landmark_source_does_not_modify_the_frames,
    check_landmark_source_missing_dependency_is_a_clear_error,
)


def landmark_source_checks(source, entry_point_name=None):
    """Yield every check bound to ``source``, as ``functools.partial`` objects.

    Parameters
    ----------
    source : LandmarkSource instance or class
        A class is instantiated without arguments (a file reader must be given as an
        instance made with ``path=`` a file for :func:`check_video`).
    entry_point_name : str, optional
        The name the source is registered under (default: looked up in the registry).

    Yields
    ------
    functools.partial
        Call with no arguments; ``check.func.__name__`` is the check's name.
    """
    yield from bind_checks(CHECKS, instance(source), check_landmark_source_entry_point_name,
                           entry_point_name)


def check_landmark_source(source_or_class, entry_point_name=None, *,
                          expected_failed_checks=None) -> list[str]:
    """Run every conformance check on a landmark source.

    Parameters
    ----------
    source_or_class : LandmarkSource instance or class
    entry_point_name : str, optional
    expected_failed_checks : dict of {check name: reason}, optional
        Checks that are known to fail; they are run, and their failure is not an error.

    Returns
    -------
    list of str
        Names of the checks that passed (skipped checks are not among them).

    Raises
    ------
    AssertionError
        Listing every unexpected failure, with its message.
    """
    results = run_checks(landmark_source_checks(source_or_class, entry_point_name),
                         type(instance(source_or_class)).__name__, expected_failed_checks)
    return [r.name for r in results if r.status == "passed"]
