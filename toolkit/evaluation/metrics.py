"""Scores of a synthesised sequence against its recording, in spaces that do not depend on
the feature space under test (pixels, geometry, true articulation, smoothness), plus the
source's feature-space distance, which is *not* comparable across feature spaces.

Every function takes arrays and returns numbers; nothing here reads files.
"""

from __future__ import annotations

import numpy as np

#: Metric name -> (direction, label). direction +1: higher is better, -1: lower is better,
#: 0: no better side (reported, not ranked).
METRICS = {
    "pixel_rmse": (-1, "pixel RMSE (0-255)"),
    "ssim": (+1, "SSIM"),
    "height_rmse": (-1, "mouth height RMSE (px)"),
    "width_rmse": (-1, "mouth width RMSE (px)"),
    "height_corr": (+1, "mouth height correlation"),
    "width_corr": (+1, "mouth width correlation"),
    "articulation_rmse": (-1, "true articulation RMSE"),
    "change_mean_ratio": (0, "mean frame change / recording's"),
    "change_p95_ratio": (0, "95th pct frame change / recording's"),
    "jumps_per_s": (-1, "jumps per second"),
    "mean_run": (+1, "mean run of recorded frames"),
    # in each space's own units: never ranked across feature spaces
    "feature_distance": (0, "feature-space distance (not comparable across spaces)"),
    "select_seconds": (-1, "selection time (s)"),
    "rtf": (+1, "real-time factor (speech s / compute s)"),
}


def _grey(images: np.ndarray) -> np.ndarray:
    """ITU-R BT.601 luma of uint8 RGB images, as float64 in 0..255."""
    x = images.astype(np.float64)
    return 0.299 * x[..., 0] + 0.587 * x[..., 1] + 0.114 * x[..., 2]


def pixel_rmse(a: np.ndarray, b: np.ndarray) -> float:
    """Root mean square difference of two image stacks (n, h, w, 3), in 0..255 units."""
    d = a.astype(np.float64) - b.astype(np.float64)
    return float(np.sqrt(np.mean(d * d)))


def ssim(a: np.ndarray, b: np.ndarray, sigma: float = 1.5) -> np.ndarray:
    """Per-frame SSIM of the luma of two stacks (Wang et al. 2004, Gaussian window).

    Parameters
    ----------
    a, b : ndarray of shape (n, h, w, 3), uint8

    Returns
    -------
    ndarray of shape (n,)
    """
    from scipy.ndimage import gaussian_filter

    x, y = _grey(a), _grey(b)
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    s = (0, sigma, sigma)

    def blur(z):
        return gaussian_filter(z, s, mode="reflect", truncate=3.5)

    mx, my = blur(x), blur(y)
    vx = blur(x * x) - mx * mx
    vy = blur(y * y) - my * my
    cxy = blur(x * y) - mx * my
    m = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
    return m.reshape(len(m), -1).mean(axis=1)


def frame_changes(images: np.ndarray) -> np.ndarray:
    """RMSE between consecutive frames, shape (n - 1,)."""
    if len(images) < 2:
        return np.zeros(0)
    d = np.diff(images.astype(np.float32), axis=0)
    return np.sqrt(np.mean(d.reshape(len(d), -1) ** 2, axis=1)).astype(np.float64)


def natural_steps(os: np.ndarray, fn: np.ndarray) -> np.ndarray:
    """For each transition t-1 -> t, whether it continues a recording (same os, fn + 1)."""
    return (os[1:] == os[:-1]) & (fn[1:] - fn[:-1] == 1)


def run_lengths(os: np.ndarray, fn: np.ndarray) -> np.ndarray:
    """Lengths of the runs of consecutive recorded frames in a selected sequence."""
    if len(os) == 0:
        return np.zeros(0, int)
    breaks = np.flatnonzero(~natural_steps(os, fn)) + 1
    edges = np.concatenate([[0], breaks, [len(os)]])
    return np.diff(edges)


def pearson(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation; NaN when either trajectory is constant."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    if len(a) < 2 or a.std() == 0 or b.std() == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


def rmse(a, b) -> float:
    d = np.asarray(a, float) - np.asarray(b, float)
    return float(np.sqrt(np.mean(d * d)))


def sequence_metrics(*, rec_images, syn_images, rec_geometry, syn_geometry, syn_os, syn_fn,
                     fps, rec_features=None, syn_features=None, rec_articulation=None,
                     syn_articulation=None, select_seconds=float("nan")) -> dict:
    """All metrics of one synthesised sequence against its recording.

    Parameters
    ----------
    rec_images, syn_images : ndarray of shape (T, h, w, 3), uint8
    rec_geometry, syn_geometry : ndarray of shape (T, 2)
        Mouth height and width.
    syn_os, syn_fn : ndarray of shape (T,)
        Sequence and frame number of every selected sample.
    fps : float
    rec_features, syn_features : ndarray of shape (T, d), optional
        In the feature space under test (its distance is reported, not compared).
    rec_articulation, syn_articulation : ndarray of shape (T, a), optional
    select_seconds : float
        Time the selection took.
    """
    T = len(rec_images)
    duration = T / fps
    out = {
        "frames": T,
        "pixel_rmse": pixel_rmse(rec_images, syn_images),
        "ssim": float(np.mean(ssim(rec_images, syn_images))),
        "height_rmse": rmse(rec_geometry[:, 0], syn_geometry[:, 0]),
        "width_rmse": rmse(rec_geometry[:, 1], syn_geometry[:, 1]),
        "height_corr": pearson(rec_geometry[:, 0], syn_geometry[:, 0]),
        "width_corr": pearson(rec_geometry[:, 1], syn_geometry[:, 1]),
    }
    if rec_articulation is not None and syn_articulation is not None:
        out["articulation_rmse"] = rmse(rec_articulation, syn_articulation)
    rc, sc = frame_changes(rec_images), frame_changes(syn_images)
    if len(rc):
        out["change_mean_ratio"] = float(sc.mean() / max(rc.mean(), 1e-9))
        out["change_p95_ratio"] = float(np.percentile(sc, 95) / max(np.percentile(rc, 95), 1e-9))
    nat = natural_steps(np.asarray(syn_os), np.asarray(syn_fn))
    out["jumps"] = int((~nat).sum())
    out["jumps_per_s"] = out["jumps"] / duration
    out["mean_run"] = float(run_lengths(np.asarray(syn_os), np.asarray(syn_fn)).mean())
    if rec_features is not None and syn_features is not None:
        out["feature_distance"] = float(np.linalg.norm(rec_features - syn_features, axis=1).mean())
    out["select_seconds"] = float(select_seconds)
    out["rtf"] = float(duration / select_seconds) if select_seconds > 0 else float("nan")
    return out
