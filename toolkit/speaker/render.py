"""Rendering of the built-in speaker: articulation -> mouth images, and the background face.

Mouth model. Every frame's articulation (see :mod:`toolkit.speaker.articulation`) is turned
into lip contours in *relative* coordinates of the normalised mouth image (``(0, 0)`` its top
left corner, ``(1, 1)`` its bottom right, ``(0.5, 0.5)`` its centre): outer and inner
contours of both lips meeting at the mouth corners, a Cupid's bow, the dark oral cavity with
a throat shadow, the tongue, upper teeth (fixed to the head) and lower teeth (moving with the
jaw), the shadow under the lower lip, nasolabial folds that deepen with spreading, and the
nostrils at the top. The appearance is a nonlinear function of the articulation: teeth show
only when the lips part beyond them and are hidden again by a tucked lower lip, the contours
are powers of the parameters, pressed lips turn pale, the tongue tip shows at the dentals.

Drawing is done with OpenCV polygons at ``supersample`` times the output size (with 4 bits
of sub-pixel precision), then reduced by area averaging, so edges are anti-aliased and
geometry is sub-pixel accurate.

Pixel convention and poses: those of :mod:`toolkit.data.pose` (pixel ``(i, j)`` has its
centre at ``(x, y) = (i, j)``; a pose ``(cx, cy, scale, angle)`` places a mouth image in a
frame through :func:`toolkit.data.pose.pose_matrix`), so the background face's own mouth
sits exactly where the renderer pastes the selected ones.
"""

from __future__ import annotations

import numpy as np

from toolkit.data.pose import pose_matrix
from toolkit.speaker.articulation import CLOSURE, JAW, PROTRUSION, SPREAD, TONGUE, TUCK

#: Skin, lip and mouth colours (RGB, 0..255) of the built-in speaker.
SKIN = np.array([210.0, 156.0, 130.0])
LIP_UPPER = np.array([152.0, 66.0, 74.0])
LIP_LOWER = np.array([180.0, 86.0, 94.0])
LIP_PALE = np.array([192.0, 118.0, 114.0])
LIP_HIGHLIGHT = np.array([206.0, 124.0, 126.0])
LIP_EDGE = np.array([104.0, 42.0, 50.0])
CAVITY = np.array([62.0, 18.0, 24.0])
THROAT = np.array([16.0, 4.0, 7.0])
TONGUE_COLOUR = np.array([192.0, 86.0, 98.0])
TEETH = np.array([234.0, 228.0, 214.0])
LOWER_TEETH = np.array([204.0, 196.0, 184.0])
TEETH_GAP = np.array([168.0, 158.0, 148.0])
NOSTRIL = np.array([112.0, 68.0, 60.0])

LIP_LINE_Y = 0.45      # rest position of the lip line (relative)
TEETH_EDGE_Y = 0.48    # edge of the upper incisors (fixed to the head)
TEETH_HALF = 0.2       # half width of the visible teeth arch
DEFAULT_SUPERSAMPLE = 4
_SHIFT = 4             # sub-pixel bits of the OpenCV polygon coordinates
_M = 25                # points per contour


def mouth_shape(params) -> dict:
    """Lip contour landmarks (relative units) of every frame's articulation.

    Parameters
    ----------
    params : array of shape (n, 6)
        Articulation in the order of ``ARTICULATION_NAMES``.

    Returns
    -------
    dict of ndarray of shape (n,)
        ``width`` (outer corner to corner), ``inner_width``, ``gap`` (lip opening at the
        midline), ``y_uo, y_ui, y_li, y_lo`` (outer/inner upper, inner/outer lower lip at the
        midline), ``y_co, y_ci`` (outer and inner corner height), contour exponents
        ``e_uo, e_lo, e_i``, ``pressed`` (how hard the lips press together, 0..1),
        ``height`` (``y_lo - y_uo``: the outer contour height at the midline).
    """
    p = np.atleast_2d(np.asarray(params, dtype=float))
    j, sp, pr, cl, tk = p[:, JAW], p[:, SPREAD], p[:, PROTRUSION], p[:, CLOSURE], p[:, TUCK]
    pressed = np.clip((cl - 0.6) / 0.4, 0.0, 1.0) ** 2
    width = 0.50 + 0.13 * sp - 0.17 * pr + 0.04 * j
    # The lips part only as far as the closure lets them (a power: closure acts strongly).
    gap = 0.30 * j * (1.0 - cl) ** 1.5 + 0.02 * sp * j
    y_ui = LIP_LINE_Y - 0.2 * gap - 0.025 * tk - 0.01 * sp
    y_li_open = y_ui + gap
    # A tucked lower lip rises to touch the upper incisors.
    y_li = (1.0 - tk) * y_li_open + tk * (TEETH_EDGE_Y + 0.005)
    y_li = np.maximum(y_li, y_ui)
    h_u = 0.085 + 0.035 * pr - 0.02 * sp - 0.02 * pressed
    h_l = (0.11 + 0.04 * pr - 0.025 * sp - 0.025 * pressed) * (1.0 - 0.45 * tk)
    y_uo, y_lo = y_ui - h_u, y_li + h_l
    g = y_li - y_ui
    y_co = LIP_LINE_Y + 0.15 * g - 0.025 * sp + 0.01 * pr
    y_ci = y_ui + 0.4 * g
    return {
        "width": width, "inner_width": width * (0.86 - 0.40 * pr), "gap": g,
        "y_uo": y_uo, "y_ui": y_ui, "y_li": y_li, "y_lo": y_lo, "y_co": y_co, "y_ci": y_ci,
        "e_uo": 0.55 - 0.15 * pr, "e_lo": 0.6 - 0.15 * pr,
        "e_i": 0.5 - 0.25 * sp + 0.1 * pr, "pressed": pressed, "height": y_lo - y_uo,
    }


#: Where the 20 mouth points of the 68-point scheme sit on the model's lip contours: the
#: abscissa ``u`` (-1 image-left corner, +1 image-right corner) along the outer contour of
#: points 48-59 (upper lip left to right, then lower lip right to left), and along the inner
#: contour of points 60-67, in units of that contour's half width.
OUTER_U = (-1.0, -2 / 3, -1 / 3, 0.0, 1 / 3, 2 / 3, 1.0, 2 / 3, 1 / 3, 0.0, -1 / 3, -2 / 3)
INNER_U = (-1.0, -0.5, 0.0, 0.5, 1.0, 0.5, 0.0, -0.5)


def mouth_points(params) -> np.ndarray:
    """The 20 mouth points (48-67 of the 68-point scheme) of the model's lips, exactly.

    The points lie on the contours the renderer fills (:func:`mouth_layers`): point 48 is
    the outer left corner ``(0.5 - width / 2, y_co)``, 54 the outer right one, 49-53 the
    upper lip's outer contour (with its Cupid's bow) at the abscissae :data:`OUTER_U`, 51
    at the midline (``y_uo``), 55-59 the lower lip's outer contour (57 at the midline,
    ``y_lo``); 60 and 64 are the inner corners ``(0.5 -+ inner_width / 2, y_ci)``, 61-63
    the upper inner contour (62 at ``y_ui``), 65-67 the lower one (66 at ``y_li``), at
    :data:`INNER_U`. So the outer height 57 - 51 is the stored mouth height, 54 - 48 the
    width, and 66 - 62 the lip opening ``gap``.

    Parameters
    ----------
    params : array of shape (n, 6)

    Returns
    -------
    ndarray of shape (n, 20, 2)
        ``(x, y)`` in relative mouth coordinates (see the module docstring).
    """
    s = mouth_shape(params)
    n = len(s["width"])
    half = s["width"][:, None] / 2
    u = np.asarray(OUTER_U)
    x_o = 0.5 + u[None] * half
    up_o = s["y_co"][:, None] + (s["y_uo"] - s["y_co"])[:, None] * _arch(u, s["e_uo"]) * _bow(u)
    lo_o = s["y_co"][:, None] + (s["y_lo"] - s["y_co"])[:, None] * _arch(u, s["e_lo"])
    y_o = np.where(np.arange(12)[None] <= 6, up_o, lo_o)
    v = np.asarray(INNER_U)
    xi = v[None] * s["inner_width"][:, None] / 2
    up_i, lo_i = _inner(s, xi)
    y_i = np.where(np.arange(8)[None] <= 4, up_i, lo_i)
    out = np.empty((n, 20, 2))
    out[:, :12, 0], out[:, :12, 1] = x_o, y_o
    out[:, 12:, 0], out[:, 12:, 1] = 0.5 + xi, y_i
    return out


def mouth_landmarks(params, size: int, jitter=None) -> np.ndarray:
    """The 20 mouth points of :func:`mouth_points` in pixels of rendered mouth images.

    Parameters
    ----------
    params : array of shape (n, 6)
    size : int
    jitter : array of shape (n, 4), optional
        The residual pose the images were rendered with (see :func:`render_clean`).

    Returns
    -------
    ndarray of shape (n, 20, 2), float32
        Pixel coordinates (pixel centres at integers), through the very map the painter
        uses, so each point lies where the rendered contour is.
    """
    p = np.atleast_2d(np.asarray(params, dtype=float))
    if jitter is None:
        jitter = np.tile([0.0, 0.0, 1.0, 0.0], (len(p), 1))
    matrix = pose_matrix(jitter_pose(np.asarray(jitter, float), size), size)
    return _to_pixels(mouth_points(p), matrix, size).astype(np.float32)


def _arch(u, e):
    """(1 - u^2)^e for u of shape (m,) and exponents e of shape (n,): shape (n, m)."""
    return np.power(np.clip(1.0 - u[None, :] ** 2, 0.0, 1.0), e[:, None])


def _bow(u):
    """Cupid's bow: peaks either side of the midline, exactly 1 at the midline."""
    return 1.0 + 0.06 * (np.exp(-((np.abs(u) - 0.22) / 0.1) ** 2) - np.exp(-(0.22 / 0.1) ** 2))


def _mix(a, b, t):
    """Colour a (3,) mixed towards b (3,) by t (n,): shape (n, 3)."""
    return a[None, :] + (b - a)[None, :] * np.asarray(t, float)[:, None]


def _pts(x, y):
    return np.stack([x, y], axis=-1)


def _inner(s, x):
    """Inner upper and lower contour heights at abscissae x (n, m) (clipped to the opening)."""
    half = s["inner_width"][:, None] / 2
    v = np.clip(x / half, -1.0, 1.0)
    a = np.power(np.clip(1.0 - v ** 2, 0.0, 1.0), s["e_i"][:, None])
    up = s["y_ci"][:, None] + (s["y_ui"] - s["y_ci"])[:, None] * a
    lo = s["y_ci"][:, None] + (s["y_li"] - s["y_ci"])[:, None] * a
    return up, lo


def mouth_layers(params) -> list:
    """The drawing of every frame as layers of polygons, in painting order.

    Parameters
    ----------
    params : array of shape (n, 6)

    Returns
    -------
    list of (kind, points, colours, thickness)
        ``kind`` is ``"fill"`` or ``"line"``; ``points`` has shape (n, m, 2) in relative
        mouth coordinates (x, y); ``colours`` shape (n, 3) RGB; ``thickness`` is the line
        width in output pixels (0 for fills).
    """
    p = np.atleast_2d(np.asarray(params, dtype=float))
    n = len(p)
    s = mouth_shape(p)
    sp, pr, tg, j = p[:, SPREAD], p[:, PROTRUSION], p[:, TONGUE], p[:, JAW]
    u = np.linspace(-1.0, 1.0, _M)
    cx = 0.5
    layers = []

    def const(c):
        return np.broadcast_to(c, (n, 3))

    # Nose base, nostrils, philtrum and nasolabial folds (skin details that move with pose).
    t = np.linspace(0, 2 * np.pi, _M, endpoint=False)
    nose = _pts(cx + 0.21 * np.cos(t), -0.01 + 0.125 * np.sin(t))
    layers.append(("fill", np.broadcast_to(nose, (n, _M, 2)), const(SKIN * 0.95), 0))
    tip = _pts(cx + 0.08 * np.cos(t), 0.0 + 0.06 * np.sin(t))
    layers.append(("fill", np.broadcast_to(tip, (n, _M, 2)), const(SKIN * 1.02), 0))
    for side in (-1, 1):
        nostril = _pts(cx + side * 0.088 + 0.042 * np.cos(t) - side * 0.012 * np.sin(t),
                       0.078 + 0.026 * np.sin(t))
        layers.append(("fill", np.broadcast_to(nostril, (n, _M, 2)), const(NOSTRIL), 0))
    for side in (-1, 1):
        a = np.linspace(0, 1, 8)
        x0, y0 = cx + side * 0.25, 0.13
        x1 = cx + side * (s["width"] / 2 + 0.06)
        y1 = s["y_co"] + 0.1
        xs = x0 + (x1 - x0)[:, None] * a[None] + side * 0.03 * np.sin(np.pi * a)[None]
        ys = y0 + (y1 - y0)[:, None] * a[None]
        fold = _mix(SKIN * 0.96, SKIN * 0.84, sp ** 2)        # deepens with spreading
        layers.append(("line", _pts(xs, ys), fold, 1.0))
        ph = _pts(np.broadcast_to(cx + side * np.array([0.03, 0.04]), (n, 2)),
                  np.stack([np.full(n, 0.15), s["y_uo"] + 0.01], axis=1))
        layers.append(("line", ph, const(SKIN * 0.95), 0.8))

    # Shadow under the lower lip (it deepens as the lower lip protrudes).
    half = s["width"][:, None] / 2
    xo = cx + u[None] * half
    y_lo_c = s["y_co"][:, None] + (s["y_lo"] - s["y_co"])[:, None] * _arch(u, s["e_lo"])
    sh = (0.03 + 0.04 * pr)[:, None] * np.clip(1 - u ** 2, 0, 1)[None] ** 0.7
    shadow = np.concatenate([_pts(xo, y_lo_c), _pts(xo[:, ::-1], (y_lo_c + sh)[:, ::-1])], 1)
    layers.append(("fill", shadow, _mix(SKIN * 0.9, SKIN * 0.8, pr), 0))

    # Cavity, throat, tongue, teeth: all built from the inner contour, so inside the opening.
    xi = u[None] * s["inner_width"][:, None] / 2
    up_i, lo_i = _inner(s, xi)
    cavity = np.concatenate([_pts(cx + xi, up_i), _pts(cx + xi[:, ::-1], lo_i[:, ::-1])], 1)
    open_ = np.clip(s["gap"] / 0.25, 0, 1)
    layers.append(("fill", cavity, _mix(CAVITY * 0.7, CAVITY * 1.2, open_ ** 0.5), 0))
    mid = (s["y_ui"] + s["y_li"]) / 2
    throat = _pts(cx + 0.3 * s["inner_width"][:, None] / 2 * np.cos(t)[None],
                  mid[:, None] + 0.25 * s["gap"][:, None] * np.sin(t)[None])
    layers.append(("fill", throat, _mix(CAVITY, THROAT, 0.7 * open_), 0))

    tw = np.minimum(s["inner_width"] / 2, 0.22)
    xt = u[None] * tw[:, None]
    up_t, lo_t = _inner(s, xt)
    reach = np.maximum(s["y_li"] - TEETH_EDGE_Y, 0.0)
    th = (0.3 * s["gap"] + tg * reach)[:, None] * np.clip(1 - (xt / 0.22) ** 2, 0, 1)
    top = np.clip(lo_t - th, up_t, lo_t)
    tongue = np.concatenate([_pts(cx + xt, top), _pts(cx + xt[:, ::-1], lo_t[:, ::-1])], 1)
    layers.append(("fill", tongue, _mix(TONGUE_COLOUR * 0.65, TONGUE_COLOUR, tg), 0))

    tw = np.minimum(s["inner_width"] / 2, TEETH_HALF)
    xt = u[None] * tw[:, None]
    up_t, lo_t = _inner(s, xt)
    edge_l = TEETH_EDGE_Y - 0.005 + 0.17 * j[:, None] + 0.01 * (xt / TEETH_HALF) ** 2
    top = np.clip(edge_l, up_t, lo_t)
    lower = np.concatenate([_pts(cx + xt, top), _pts(cx + xt[:, ::-1], lo_t[:, ::-1])], 1)
    layers.append(("fill", lower, const(LOWER_TEETH), 0))
    edge_u = TEETH_EDGE_Y - 0.012 * (xt / TEETH_HALF) ** 2
    bottom = np.clip(edge_u, up_t, lo_t)
    upper = np.concatenate([_pts(cx + xt, up_t), _pts(cx + xt[:, ::-1], bottom[:, ::-1])], 1)
    layers.append(("fill", upper, const(TEETH), 0))
    for gx in (-0.13, -0.065, 0.0, 0.065, 0.13):
        xg = np.full((n, 1), gx)
        inside = np.abs(gx) < tw[:, None]
        ug, lg = _inner(s, xg)
        e = np.clip(TEETH_EDGE_Y - 0.012 * (gx / TEETH_HALF) ** 2, ug, lg)
        e = np.where(inside, e, ug)           # outside the opening: a zero-length line
        layers.append(("line", _pts(cx + np.concatenate([xg, xg], 1),
                                    np.concatenate([ug, e], 1)), const(TEETH_GAP), 0.5))

    # At the dentals the tongue tip shows between (in front of) the teeth.
    tip = np.clip((tg - 0.6) / 0.4, 0.0, 1.0)
    tx = u[None] * (0.13 * tip)[:, None]
    up_t, lo_t = _inner(s, tx)
    tip_top = np.clip(TEETH_EDGE_Y - 0.03, up_t, lo_t)
    tip_top = lo_t - (lo_t - tip_top) * np.clip(1 - u ** 2, 0, 1)[None] ** 0.5
    tongue_tip = np.concatenate([_pts(cx + tx, tip_top), _pts(cx + tx[:, ::-1], lo_t[:, ::-1])], 1)
    layers.append(("fill", tongue_tip, const(TONGUE_COLOUR), 0))

    # The lips: upper and lower, each between its outer and inner contour.
    xo = cx + u[None] * half
    y_uo_c = s["y_co"][:, None] + (s["y_uo"] - s["y_co"])[:, None] * _arch(u, s["e_uo"]) * _bow(u)
    xi = cx + u[None] * s["inner_width"][:, None] / 2
    up_i, lo_i = _inner(s, xi - cx)
    pale = s["pressed"]
    upper_lip = np.concatenate([_pts(xo, y_uo_c), _pts(xi[:, ::-1], up_i[:, ::-1])], 1)
    lower_lip = np.concatenate([_pts(xo, y_lo_c), _pts(xi[:, ::-1], lo_i[:, ::-1])], 1)
    layers.append(("fill", upper_lip, _mix(LIP_UPPER, LIP_PALE, 0.35 * pale), 0))
    layers.append(("fill", lower_lip, _mix(LIP_LOWER, LIP_PALE, 0.35 * pale), 0))
    # Highlight on the lower lip: wider and brighter on a protruded (everted) lip.
    hu = np.linspace(-1, 1, 13)
    rel = hu[None] * (0.3 + 0.2 * pr)[:, None]
    hx = cx + rel * half
    _, hl_lo = _inner(s, hx - cx)
    hl_out = s["y_co"][:, None] + (s["y_lo"] - s["y_co"])[:, None] * np.power(
        np.clip(1 - rel ** 2, 0, 1), s["e_lo"][:, None])
    a0 = hl_lo + 0.35 * (hl_out - hl_lo)
    a1 = hl_lo + (0.55 + 0.1 * pr[:, None]) * (hl_out - hl_lo)
    bump = np.clip(1 - hu ** 2, 0, 1)[None] ** 0.5      # tapers to a point at both ends
    hmid = (a0 + a1) / 2
    a0, a1 = hmid + (a0 - hmid) * bump, hmid + (a1 - hmid) * bump
    hl = np.concatenate([_pts(hx, a0), _pts(hx[:, ::-1], a1[:, ::-1])], 1)
    hcol = _mix(LIP_LOWER * 1.06, LIP_HIGHLIGHT, 0.4 + 0.6 * pr)
    hcol = hcol + (LIP_PALE - hcol) * (0.3 * pale)[:, None]
    layers.append(("fill", hl, hcol, 0))
    # Dark edge where the lips meet (the lip line when closed, the rim of the opening else).
    line_col = _mix(LIP_EDGE, LIP_EDGE * 1.4, pale)
    layers.append(("line", _pts(xi, up_i), line_col, 0.7))
    layers.append(("line", _pts(xi, lo_i), line_col, 0.5))
    return layers


def _to_pixels(points, matrix, size):
    """Relative mouth points (n, m, 2) -> target pixels through per-frame matrices (n, 2, 3)."""
    px = points * size - 0.5
    return np.einsum("nij,nmj->nmi", matrix[:, :, :2], px) + matrix[:, None, :, 2]


def _fixed_point(p, k):
    """Output pixel coordinates -> supersampled OpenCV fixed-point integers."""
    return np.round((k * (p + 0.5) - 0.5) * (1 << _SHIFT)).astype(np.int32)


def paint(canvas, layers, matrix, size, k, frames=None):
    """Draw ``layers`` (see :func:`mouth_layers`) into supersampled canvases, frame by frame.

    Parameters
    ----------
    canvas : callable
        ``canvas(i) -> ndarray (k*H, k*W, 3) uint8``: a fresh canvas for frame ``i``.
    layers : list
        From :func:`mouth_layers`, with ``n`` frames.
    matrix : ndarray of shape (n, 2, 3)
        Mouth pixel -> target pixel of every frame (see :func:`pose_matrix`).
    size : int
        Mouth image size (for the relative -> pixel conversion).
    k : int
        Supersampling factor of the canvas.
    frames : iterable of int, optional
        Which frames to draw (default all).

    Yields
    ------
    i, ndarray
        The frame index and its painted supersampled canvas.
    """
    import cv2

    n = len(matrix)
    scale = np.hypot(matrix[:, 0, 0], matrix[:, 0, 1])
    prepared = []
    for kind, pts, col, thick in layers:
        q = _fixed_point(_to_pixels(np.asarray(pts, float), matrix, size), k)
        col = np.rint(np.broadcast_to(col, (n, 3))).clip(0, 255).astype(int)
        thick_px = np.maximum(1, np.rint(thick * k * scale)).astype(int)
        # Degenerate shapes (a closed mouth's cavity, hidden teeth) would still set a row of
        # pixels in OpenCV; they are skipped instead.
        qf = q.astype(float) / (1 << _SHIFT)
        if kind == "fill":
            x, y = qf[..., 0], qf[..., 1]
            size_ = 0.5 * np.abs((x * np.roll(y, -1, 1) - np.roll(x, -1, 1) * y).sum(1))
        else:
            size_ = np.hypot(*np.diff(qf, axis=1).transpose(2, 0, 1)).sum(1)
        prepared.append((kind == "fill", q, col.tolist(), thick_px.tolist(),
                         (size_ >= 0.5).tolist()))
    for i in (range(n) if frames is None else frames):
        img = canvas(i)
        for fill, q, col, thick, visible in prepared:
            if not visible[i]:
                continue
            if fill:
                cv2.fillPoly(img, [q[i]], col[i], cv2.LINE_8, _SHIFT)
            else:
                cv2.polylines(img, [q[i]], False, col[i], thick[i], cv2.LINE_8, _SHIFT)
        yield i, img


def skin_base(size: int, k: int) -> np.ndarray:
    """The static supersampled skin background of a mouth image (uint8, (k*S, k*S, 3))."""
    n = k * size
    r = (np.arange(n) + 0.5) / n
    y, x = r[:, None], r[None, :]
    # Cheeks fall off to the sides, the chin below the lower lip is lit from above.
    shade = (1.0 - 0.07 * ((x - 0.5) * 2) ** 2) * (1.0 - 0.06 * np.clip(y - 0.6, 0, 1) / 0.4)
    return np.clip(SKIN[None, None, :] * shade[..., None], 0, 255).astype(np.uint8)


def draw_jitter(n: int, size: int, rng) -> np.ndarray:
    """Residual pose error of the normalisation: smooth plus frame-to-frame jitter.

    Returns
    -------
    ndarray of shape (n, 4)
        ``(dx, dy, scale, angle)``: translation in output pixels, scale factor, rotation (rad).
    """
    def ar1(sigma, rho=0.85):
        e = rng.normal(0.0, sigma * np.sqrt(1 - rho ** 2), size=n)
        x = np.empty(n)
        x[0] = rng.normal(0.0, sigma)
        for t in range(1, n):
            x[t] = rho * x[t - 1] + e[t]
        return x

    px = size / 64.0
    dx = ar1(0.4 * px) + rng.normal(0, 0.12 * px, n)
    dy = ar1(0.4 * px) + rng.normal(0, 0.12 * px, n)
    sc = np.exp(ar1(0.012) + rng.normal(0, 0.004, n))
    ang = np.deg2rad(ar1(1.0) + rng.normal(0, 0.25, n))
    return np.stack([dx, dy, sc, ang], axis=1)


def jitter_pose(jitter, size: int) -> np.ndarray:
    """Mouth-image poses ``(cx, cy, scale, angle)`` of jitter ``(dx, dy, scale, angle)``."""
    jitter = np.atleast_2d(np.asarray(jitter, float))
    c0 = (size - 1) / 2.0
    return np.stack([c0 + jitter[:, 0], c0 + jitter[:, 1], jitter[:, 2], jitter[:, 3]], 1)


def render_clean(params, size: int, jitter=None, supersample: int = DEFAULT_SUPERSAMPLE,
                 out=None):
    """Render mouths without photometric nuisances.

    Parameters
    ----------
    params : array of shape (n, 6)
    size : int
    jitter : array of shape (n, 4), optional
        Residual pose ``(dx, dy, scale, angle)`` per frame (default: none).
    supersample : int
    out : ndarray of shape (n, size, size, 3), uint8, optional
        Written in place if given.

    Returns
    -------
    images : ndarray of shape (n, size, size, 3), uint8
    geometry : ndarray of shape (n, 2), float32
        Outer lip contour height and width in output pixels (midline height, corner to
        corner width), including the jitter's scale.
    """
    import cv2

    p = np.atleast_2d(np.asarray(params, dtype=float))
    n = len(p)
    if jitter is None:
        jitter = np.tile([0.0, 0.0, 1.0, 0.0], (n, 1))
    jitter = np.asarray(jitter, float)
    k = int(supersample)
    base = skin_base(size, k)
    matrix = pose_matrix(jitter_pose(jitter, size), size)
    images = np.empty((n, size, size, 3), np.uint8) if out is None else out
    for i, img in paint(lambda i: base.copy(), mouth_layers(p), matrix, size, k):
        images[i] = cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA) if k > 1 else img
    s = mouth_shape(p)
    geometry = np.stack([s["height"], s["width"]], axis=1) * size * jitter[:, 2:3]
    return images, geometry.astype(np.float32)


def render_mouth(params, size: int = 64, rng=None, *, jitter=None, noise: float = 2.0,
                 supersample: int = DEFAULT_SUPERSAMPLE):
    """Render mouth images of articulation parameters (the built-in speaker's appearance).

    Parameters
    ----------
    params : array of shape (n, 6) or (6,)
        Articulation in the order of ``ARTICULATION_NAMES``, values in [0, 1].
    size : int
        Output image size in pixels.
    rng : numpy.random.Generator, optional
        With a generator, residual pose jitter (unless ``jitter`` is given) and sensor noise
        of standard deviation ``noise`` are added; without, the rendering is clean and
        centred.
    jitter : array of shape (n, 4), optional
        Explicit residual pose ``(dx, dy, scale, angle)`` (pixels, factor, radians).
    noise : float
        Sensor noise standard deviation in grey levels (only with ``rng``).
    supersample : int
        Drawing resolution factor.

    Returns
    -------
    images : ndarray of shape (n, size, size, 3), uint8, RGB
    geometry : ndarray of shape (n, 2), float32
        Outer lip contour height and width in pixels of the image.
    """
    p = np.atleast_2d(np.asarray(params, dtype=float))
    if p.shape[1] != 6:
        raise ValueError(f"params must have shape (n, 6), got {p.shape}")
    if jitter is None and rng is not None:
        jitter = draw_jitter(len(p), size, rng)
    images, geometry = render_clean(p, size, jitter, supersample)
    if rng is not None and noise > 0:
        f = images.astype(np.float32) + rng.standard_normal(images.shape, np.float32) * noise
        images = np.clip(np.rint(f), 0, 255).astype(np.uint8)
    return images, geometry
