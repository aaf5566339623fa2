"""The built-in metrics: one plugin per score, in spaces that do not depend on the feature
space under test (pixels, SSIM, mouth geometry, mouth landmarks, true articulation,
smoothness against the recording), plus the source's feature-space distance (not comparable
across feature spaces) and the selection's timings.

Registered in ``toolkit.metrics`` through pyproject.toml and built from the public helpers
of :mod:`toolkit.evaluation.metrics` only, exactly as a third-party metric is.
"""

from __future__ import annotations

import numpy as np

from toolkit.evaluation.metrics import (
    Metric,
    change_ratio,
    jumps,
    landmark_distance,
    lip_closure_offsets,
    pearson,
    pixel_rmse,
    rmse,
    run_lengths,
    ssim,
)


class PixelRMSE(Metric):
    """Root mean square difference of the mouth images (all frames, pixels and channels)."""

    name = "pixel_rmse"
    direction = -1
    label = "pixel RMSE (0-255)"
    needs = ("images",)
    version = "1.0"

    def _score(self, pair):
        return pixel_rmse(pair.rec_images, pair.syn_images)


class SSIM(Metric):
    """Mean over frames of the SSIM of the images' luma (Gaussian window, sigma 1.5).

    Equal to scikit-image's ``structural_similarity`` (``gaussian_weights=True``,
    ``sigma=1.5``, ``use_sample_covariance=False``, ``data_range=255``) of each frame.
    """

    name = "ssim"
    direction = +1
    label = "SSIM"
    needs = ("images",)
    version = "2.0"  # 2.0: the border of the filtered map is left out, as scikit-image does

    def _score(self, pair):
        return float(np.mean(ssim(pair.rec_images, pair.syn_images)))


class _Geometry(Metric):
    """A score of one geometry column (0: mouth height, 1: mouth width)."""

    needs = ("geometry",)
    version = "1.0"
    column = 0

    def _columns(self, pair):
        return pair.rec_geometry[:, self.column], pair.syn_geometry[:, self.column]


class HeightRMSE(_Geometry):
    """RMSE of the mouth height in pixels."""

    name = "height_rmse"
    direction = -1
    label = "mouth height RMSE (px)"
    column = 0

    def _score(self, pair):
        return rmse(*self._columns(pair))


class WidthRMSE(HeightRMSE):
    """RMSE of the mouth width in pixels."""

    name = "width_rmse"
    label = "mouth width RMSE (px)"
    column = 1


class HeightCorr(_Geometry):
    """Pearson correlation of the recorded and synthesised mouth height.

    A constant synthesis scores 0; only a constant recording gives NaN.
    """

    name = "height_corr"
    direction = +1
    label = "mouth height correlation"
    version = "2.0"  # 2.0: a constant synthesis scores 0 instead of NaN
    column = 0

    def _score(self, pair):
        return pearson(*self._columns(pair))


class WidthCorr(HeightCorr):
    """Pearson correlation of the recorded and synthesised mouth width (0 if it is constant)."""

    name = "width_corr"
    label = "mouth width correlation"
    column = 1


class LandmarkDistance(Metric):
    """LMD (Chen et al., ECCV 2018): mean Euclidean distance between the recorded and the
    selected samples' 20 mouth landmarks, in pixels of the normalised crop (frames where
    either is unknown are left out)."""

    name = "lmd"
    direction = -1
    label = "mouth landmark distance LMD (px)"
    needs = ("landmarks",)
    version = "1.0"

    def _score(self, pair):
        return landmark_distance(pair.rec_landmarks, pair.syn_landmarks)


class LipClosureError(Metric):
    """Mean absolute timing error (frames) of the lip closures at the recording's bilabials.

    A closure is a frame whose inner-lip gap (mean distance of the facing inner-lip points
    61-67, 62-66, 63-65) is below 0.05 of the mouth width (48-54); its onset is the first
    closed frame after an open one. Every closure onset of the recording at a P, B or M (or
    up to 0.2 s before one) is matched with the nearest closure onset of the synthesis
    within 0.2 s; the score is the mean absolute offset in frames, a recorded closure with
    no match counting as the window plus one frame (so never closing is no escape). NaN when
    the recording has no bilabial closure (:func:`toolkit.evaluation.metrics.lip_closure_offsets`).
    """

    name = "lip_closure_error"
    direction = -1
    label = "bilabial lip-closure onset error (frames)"
    needs = ("landmarks", "phones")
    version = "1.0"
    #: Seconds either side of a recorded closure onset in which a synthesised one matches.
    window = 0.2

    def _score(self, pair):
        offsets, misses = lip_closure_offsets(pair.rec_landmarks, pair.syn_landmarks,
                                              pair.phones, pair.fps, window=self.window)
        n = len(offsets) + misses
        if n == 0:
            return float("nan")
        penalty = max(1, int(round(self.window * pair.fps))) + 1
        return float((np.abs(offsets).sum() + misses * penalty) / n)


class ArticulationRMSE(Metric):
    """RMSE of the true articulation parameters (corpora that store them: the built-in one)."""

    name = "articulation_rmse"
    direction = -1
    label = "true articulation RMSE"
    needs = ("articulation",)
    version = "1.0"

    def _score(self, pair):
        return rmse(pair.rec_articulation, pair.syn_articulation)


class ChangeMeanRatio(Metric):
    """Mean frame-to-frame pixel change of the synthesis over the recording's (1: as smooth).

    Over the transitions between frames that are consecutive in the recording.
    """

    name = "change_mean_ratio"
    direction = 0  # its optimum is 1, not an end of the scale: reported, never ranked
    label = "mean frame change / recording's"
    needs = ("images",)
    version = "2.0"  # 2.0: only frames consecutive in the recording are compared

    def _score(self, pair):
        return change_ratio(pair.rec_images, pair.syn_images, counted=pair.recorded_steps())


class ChangeP95Ratio(ChangeMeanRatio):
    """95th percentile of the frame-to-frame change over the recording's (visible jumps)."""

    name = "change_p95_ratio"
    label = "95th pct frame change / recording's"

    def _score(self, pair):
        return change_ratio(pair.rec_images, pair.syn_images, 95, counted=pair.recorded_steps())


class JumpsPerSecond(Metric):
    """Transitions that do not continue a recording, per second of transitions.

    Counted over the transitions between frames consecutive in the recording: ``fps``
    times the fraction of them that jump (NaN for a sequence with none).
    """

    name = "jumps_per_s"
    direction = -1
    label = "jumps per second"
    needs = ()
    version = "2.0"  # 2.0: per counted transition, only between consecutive recorded frames

    def _score(self, pair):
        steps = pair.recorded_steps()
        if not steps.any():
            return float("nan")
        return jumps(pair.syn_os, pair.syn_fn, steps) * pair.fps / steps.sum()


class MeanRun(Metric):
    """Mean length of the runs of consecutive recorded frames in the synthesis.

    A run also ends where the recording lacks frames (nothing is scored there).
    """

    name = "mean_run"
    direction = +1
    label = "mean run of recorded frames"
    needs = ()
    version = "2.0"  # 2.0: runs end at the recording's missing frames

    def _score(self, pair):
        return float(run_lengths(pair.syn_os, pair.syn_fn, pair.recorded_steps()).mean())


class FeatureDistance(Metric):
    """Mean Euclidean distance in the feature space under test (the source's own measure)."""

    name = "feature_distance"
    direction = 0  # in each space's own units: never ranked across feature spaces
    label = "feature-space distance (not comparable across spaces)"
    needs = ("features",)
    version = "1.0"

    def _score(self, pair):
        return float(np.linalg.norm(pair.rec_features - pair.syn_features, axis=1).mean())


class SelectSeconds(Metric):
    """Wall-clock seconds the selection took (lattice construction included)."""

    name = "select_seconds"
    direction = -1
    label = "selection time (s)"
    needs = ("timing",)
    version = "1.0"

    def _score(self, pair):
        return float(pair.select_seconds)


class RealTimeFactor(Metric):
    """Seconds of speech selected per second of computing (NaN for a zero time)."""

    name = "rtf"
    direction = +1
    label = "real-time factor (speech s / compute s)"
    needs = ("timing",)
    version = "1.0"

    def _score(self, pair):
        s = pair.select_seconds
        return float(pair.duration / s) if s > 0 else float("nan")
