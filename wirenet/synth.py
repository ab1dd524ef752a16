"""A synthetic twin of the paper's elevator-shaft dataset, with exact ground truth.

The paper's images cannot be shared, so wirenet renders a twin with the same layout (sessions
1-4 x views LtoL/LtoR/RtoL/RtoR, 828/801/805/811 frames per camera per session), the same
cameras (Table II, :data:`wirenet.paper.VIEW_CAMERA`) and the distractors the paper names, and
labels every frame with the wire's position in the undistorted frame of contract 3.

What one frame is made of, in the order it is rendered (linear light, grey levels):

1. **Wall**: concrete albedo (multi-scale value noise and pits) under a smooth illumination
   (exposure, low-frequency shading, a vertical light gradient, cos^4-like vignetting).
2. **Behind the wire**: cracks (thin dark random-walk polylines, half of them roughly
   vertical), electric cables (thicker, dark, gently curved, many near-vertical, with a
   highlight) and, in LtoR, the elevator's ropes (several thick near-vertical ropes with a
   strand texture, blurred vertically by their motion, swaying and moving between frames).
3. **The wire**: 0.2 mm of steel at 1570 mm (straight views) or 1740 mm (diagonal), i.e.
   ``fx * 0.2 / Z`` px wide (:func:`wirenet.paper.wire_width_px`, ~0.48 px at 4000 x 3000).
   It is a straight line ``u = x + tilt * (v - (H - 1) / 2)`` in the undistorted (pinhole)
   frame, drawn directly into the distorted raw frame as exact area coverage: every raw pixel
   near the wire is mapped to undistorted coordinates with :meth:`CameraModel.undistort_pixels`
   (an exact Newton inverse), the signed distance to the line is linearised over the pixel's
   footprint through the local Jacobian of the distortion, and the covered fraction of the
   footprint, blurred by the PSF first, is integrated in closed form. So the wire keeps its
   width and its straightness in the frame ``cv2.undistort(img, K, D)`` produces, and its
   sub-pixel position is not locked to the raw pixel grid. Steel is specular: the wire is
   brighter or darker than the wall depending on the light, catches the light near the top and
   fades (or turns dark) lower down, with slow glints along it, and its contrast drifts along
   the sequence.
4. **In front of the wire**: the filming rig's safety bars (thick, out of focus, near the image
   edges; fixed to the rig, so they persist through a sequence) and, in session 3, glare off the
   camera mounting (a blooming blob with a streak, clipped at white). Session 3 is also dark:
   low exposure and a higher sensor gain, so the relative noise is higher.
5. **Optics and sensor**: a Gaussian PSF (sigma 0.5-0.8 px at full size; on the wire before
   pixel integration, on the rest with pixel-integrated taps), signal-dependent
   shot noise and read noise, clipping, 8-bit quantisation; :func:`render_twin` then writes
   a grey JPEG (``cv2.imencode``, quality 92 by default). The response is linear (no gamma
   curve), so a pixel's value is the coverage-weighted mix of wire and background.

Sequences: the cameras ride a platform, so within a (session, view) sequence the wire's image
position and tilt (camera roll, ``|tilt| <= 0.01``) drift slowly and smoothly with the frame
index, and about 3 % of the frames, in short runs, hold no wire at all. Every frame is a pure
function of ``(seed, session, view, index)``: frames can be rendered in any order or in
parallel, and the frames of a small twin are the same frames as in the full twin.

Resolution: at ``scale=S`` the scene is rendered at ``round(4000 S) x round(3000 S)`` directly,
as if the full-size frame were area-averaged: the wire's width in pixels scales with ``S``, so
a sub-pixel line gets **fainter, not wider** (its per-pixel coverage drops by ``S``); the PSF
sigma scales with ``S``, texture finer than a pixel averages out, and the per-pixel noise
standard deviation scales with ``S`` (a pixel at scale ``S`` averages ``1 / S^2`` full-size ones).

The physics is a set of honest guesses (noted beside each constant), not a fit: nothing here is
tuned to reproduce the paper's Table IX.

Example:
    >>> image, truth = render_frame("RtoR", 1, 0, scale=0.05)
    >>> image.shape, image.dtype.name
    ((150, 200), 'uint8')
    >>> sorted(truth)[:4]
    ['bars', 'cables', 'camera', 'cracks']
"""

from __future__ import annotations

import concurrent.futures
import csv
import dataclasses
import functools
import math
import multiprocessing
import os
import threading
import time
from pathlib import Path
from typing import Any, Iterable, NamedTuple, Sequence

import cv2
import numpy as np
from scipy import special

from wirenet import paper
from wirenet.camera import CameraModel

__all__ = ["render_twin", "render_frame", "add_wire", "frame_size", "frame_indices", "frames_without_wire",
           "view_camera", "LABEL_COLUMNS"]

#: Columns of ``labels.csv``: contract 4's ``file,x`` first, then the rest of the ground truth.
LABEL_COLUMNS: tuple[str, ...] = (
    "file", "x", "tilt", "session", "view", "camera", "width", "height", "wire_width_px", "index",
    "wire_contrast", "cracks", "cables", "ropes", "bars", "glare")

_NO_WIRE_FRACTION = 0.03          # frames without a wire, in short runs
_MAX_TILT = 0.01                  # |dx/dy| of the wire from camera roll
_PSF_SIGMA_FULL = (0.5, 0.8)      # optics blur, px at 4000 x 3000
_VALID_RADIUS_MARGIN = 1.15       # geometry is kept inside this multiple of the raw corners' radius
_DN_PER_ELECTRON = 0.06           # sensor gain at normal exposure: ~4,000 e- full well
_READ_NOISE_E = 12.0              # read noise, electrons

#: Per-view distractor rates: mean cracks and cables per frame, bars per sequence, ropes.
#: RtoR is the clean view; only LtoR sees the elevator's ropes.
_VIEW_SCENE: dict[str, dict[str, Any]] = {
    "LtoL": {"cracks": 3.0, "cables": 0.7, "bars": (1, 2), "ropes": (0, 0)},
    "LtoR": {"cracks": 2.0, "cables": 0.5, "bars": (0, 2), "ropes": (3, 6)},
    "RtoL": {"cracks": 3.0, "cables": 0.9, "bars": (1, 2), "ropes": (0, 0)},
    "RtoR": {"cracks": 1.0, "cables": 0.2, "bars": (0, 1), "ropes": (0, 0)},
}

#: Per-session light: the wall's mean grey level, the sensor gain relative to normal, glare.
_SESSION_LIGHT: dict[int, dict[str, Any]] = {
    1: {"level": (105.0, 150.0), "gain": 1.0, "glare": False},
    2: {"level": (95.0, 140.0), "gain": 1.0, "glare": False},
    3: {"level": (22.0, 40.0), "gain": 3.5, "glare": True},
    4: {"level": (100.0, 145.0), "gain": 1.0, "glare": False},
}

#: Concrete albedo octaves: (correlation length in px at full size, relative amplitude).
_CONCRETE_OCTAVES: tuple[tuple[float, float], ...] = (
    (700.0, 0.05), (220.0, 0.045), (70.0, 0.04), (22.0, 0.035), (7.0, 0.035), (2.2, 0.03))


# --------------------------------------------------------------------------- public helpers
def frame_size(scale: float = 1.0) -> tuple[int, int]:
    """``(width, height)`` of a twin frame: ``round(4000 * scale) x round(3000 * scale)``.

    Example:
        >>> frame_size(0.25)
        (1000, 750)
    """
    _check_scale(scale)
    width, height = paper.PAPER_IMAGE_SIZE
    return int(round(width * scale)), int(round(height * scale))


def view_camera(view: str, *, scale: float = 1.0) -> CameraModel:
    """The Table II camera that films ``view``, at the twin's resolution for ``scale``.

    Example:
        >>> view_camera("LtoR", scale=0.5).name, view_camera("LtoR", scale=0.5).size
        ('C1', (2000, 1500))
    """
    _check_view(view)
    return _camera(view, *frame_size(scale))


def frame_indices(session: int, *, per_cell: int = 4, full: bool = False) -> list[int]:
    """Frame indices of one (session, view) sequence that a twin renders.

    ``full`` gives all of the paper's frames (:data:`wirenet.paper.IMAGES_PER_SESSION`);
    otherwise ``per_cell`` frames spread evenly over the sequence, so that a small twin samples
    the whole drift of the wire and its frames are the same as the full twin's.

    Example:
        >>> frame_indices(1, per_cell=3)
        [0, 414, 827]
    """
    _check_session(session)
    n_frames = paper.IMAGES_PER_SESSION[session]
    if full:
        return list(range(n_frames))
    if not isinstance(per_cell, (int, np.integer)) or isinstance(per_cell, bool) or not 1 <= per_cell <= n_frames:
        raise ValueError(f"per_cell must be an integer from 1 to {n_frames} (the frames of session {session}), "
                         f"got {per_cell!r}; use full=True for every frame")
    return [int(i) for i in np.round(np.linspace(0, n_frames - 1, int(per_cell)))]


def frames_without_wire(view: str, session: int, *, seed: int = 0) -> list[int]:
    """The frame indices of a (view, session) sequence that hold no wire (short runs, about 3 %).

    Example:
        >>> absent = frames_without_wire("LtoL", 3, seed=2024)
        >>> absent[:3], len(absent) < 0.06 * 805
        ([50, 51, 52], True)
    """
    _check_view(view)
    _check_session(session)
    _check_seed(seed)
    return sorted(_sequence(int(seed), session, view, paper.IMAGES_PER_SESSION[session]).absent)


# --------------------------------------------------------------------------- validation
def _check_scale(scale: Any) -> None:
    if not isinstance(scale, (int, float, np.floating)) or isinstance(scale, bool) or not math.isfinite(scale) \
            or not 0 < scale <= 2:
        raise ValueError(f"scale must be a number in (0, 2] (1 = 4000 x 3000), got {scale!r}")
    if round(3000 * scale) < 12:
        raise ValueError(f"scale {scale} gives frames of {round(4000 * scale)} x {round(3000 * scale)} px; "
                         f"the twin needs at least 16 x 12 (scale >= 0.004)")


def _check_view(view: Any) -> None:
    if view not in paper.VIEWS:
        raise ValueError(f"view must be one of {', '.join(paper.VIEWS)}, got {view!r}")


def _check_session(session: Any) -> None:
    if isinstance(session, bool) or session not in paper.SESSIONS:
        raise ValueError(f"session must be one of {', '.join(map(str, paper.SESSIONS))}, got {session!r}")


def _check_seed(seed: Any) -> None:
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")


# --------------------------------------------------------------------------- per-process caches
@functools.lru_cache(maxsize=32)
def _camera(view: str, width: int, height: int) -> CameraModel:
    return CameraModel.preset(paper.VIEW_CAMERA[view]).scaled(width, height)


@functools.lru_cache(maxsize=32)
def _valid_radius2(camera: CameraModel) -> float:
    """Squared normalised radius, in the undistorted frame, inside which geometry is drawn.

    Every raw pixel lies within the raw corners' radius; the radial map of the Table II
    cameras is monotone well past it, so points beyond a margin over it fall outside the raw
    frame and are dropped rather than distorted (the polynomial folds back far outside).
    """
    w, h = camera.size
    u, v = camera.undistort_pixels(np.array([0.0, w - 1, 0.0, w - 1]), np.array([0.0, 0.0, h - 1, h - 1]))
    r2 = ((u - camera.cx) / camera.fx) ** 2 + ((v - camera.cy) / camera.fy) ** 2
    return float(r2.max()) * _VALID_RADIUS_MARGIN ** 2


def _inside(camera: CameraModel, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    r2 = ((u - camera.cx) / camera.fx) ** 2 + ((v - camera.cy) / camera.fy) ** 2
    return r2 <= _valid_radius2(camera)


def _runs(mask: np.ndarray) -> list[slice]:
    """Contiguous True runs of a 1-D mask."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return [slice(a, b) for a, b in zip(edges[::2], edges[1::2])]


# --------------------------------------------------------------------------- sequences
class _Bar(NamedTuple):
    vertical: bool
    centre: float       # fraction of the width (vertical) or height (horizontal)
    half_width: float   # px at full size
    slope: float
    rho: float          # reflectance relative to the wall's mean albedo
    defocus: float      # blur sigma, px at full size


class _Rope(NamedTuple):
    x: float            # fraction of the width at the middle row
    half_width: float   # px at full size
    slope: float
    rho: float
    lay: float          # strand period along the rope, px at full size
    sway: float         # px at full size
    sway_period: float  # frames
    sway_phase: float


class _Glare(NamedTuple):
    x: float            # centre, fractions of width and height (may lie just outside)
    y: float
    radius: float       # px at full size
    strength: float     # peak, in multiples of white
    angle: float        # direction of the streak
    length: float       # streak decay length, fraction of the width
    streak_width: float  # px at full size


@dataclasses.dataclass(frozen=True)
class _Sequence:
    """What stays put (or drifts slowly) through one (session, view) sequence."""

    wire_x: float                                   # fraction of the width at the middle row
    drift: tuple[tuple[float, float, float], ...]   # (amplitude as fraction of width, period, phase)
    tilt: tuple[float, float, float, float]         # (mean, amplitude, period, phase)
    absent: frozenset[int]                          # frames without a wire
    wall_level: float                               # grey level of the wall at unit albedo
    roughness: float
    vignetting: float                               # exponent on cos^4
    light_gradient: float
    gain: float
    psf_sigma: float                                # px at full size
    wire_sign: float                                # +1: catches the light near the top; -1: dark
    wire_top: float                                 # relative contrast at the top
    wire_decay: float                               # fraction of the height it fades over
    wire_low: float                                 # relative contrast lower down (may be negative)
    wire_cycle: tuple[float, float]                 # (period, phase) of its drift along the sequence
    bars: tuple[_Bar, ...]                          # fixed to the rig
    ropes: tuple[_Rope, ...]                        # LtoR only
    glare: _Glare | None                            # session 3 only


def _view_id(view: str) -> int:
    return paper.VIEWS.index(view)


@functools.lru_cache(maxsize=64)
def _sequence(seed: int, session: int, view: str, n_frames: int) -> _Sequence:
    rng = np.random.default_rng([seed, session, _view_id(view), 0x5E0])
    scene, light = _VIEW_SCENE[view], _SESSION_LIGHT[session]
    drift = tuple((rng.uniform(0.003, 0.012), rng.uniform(200, 1500), rng.uniform(0, 2 * math.pi)) for _ in range(3))
    tilt = (rng.uniform(-0.006, 0.006), rng.uniform(0, 0.003), rng.uniform(200, 900), rng.uniform(0, 2 * math.pi))

    absent: set[int] = set()
    target = round(_NO_WIRE_FRACTION * n_frames)
    while len(absent) < target:
        length = int(rng.integers(2, 13))
        start = int(rng.integers(0, max(1, n_frames - length)))
        absent.update(range(start, min(n_frames, start + length)))

    bars = []
    for _ in range(int(rng.integers(scene["bars"][0], scene["bars"][1] + 1))):
        vertical = rng.random() < 0.7
        edge = rng.uniform(-0.04, 0.12)
        centre = edge if rng.random() < 0.5 else 1 - edge
        bars.append(_Bar(bool(vertical), centre, rng.uniform(40, 160), rng.uniform(-0.03, 0.03),
                         rng.uniform(0.15, 1.4), rng.uniform(4, 14)))

    ropes = []
    n_ropes = int(rng.integers(scene["ropes"][0], scene["ropes"][1] + 1))
    if n_ropes:
        x, spacing = rng.uniform(0.12, 0.88), rng.uniform(40, 90) / paper.PAPER_IMAGE_SIZE[0]
        for k in range(n_ropes):
            half = rng.uniform(7, 13)
            ropes.append(_Rope(x + (k - (n_ropes - 1) / 2) * spacing, half, rng.uniform(-0.01, 0.01),
                               rng.uniform(0.25, 0.6), rng.uniform(1.4, 2.2) * half, rng.uniform(2, 8),
                               rng.uniform(20, 80), rng.uniform(0, 2 * math.pi)))

    glare = None
    if light["glare"]:
        side = rng.uniform(-0.05, 0.22)
        gx = side if rng.random() < 0.5 else 1 - side
        gy = rng.uniform(0.55, 1.05)
        towards_centre = math.atan2(0.5 - gy, 0.5 - gx)
        glare = _Glare(gx, gy, rng.uniform(80, 250), rng.uniform(0.8, 2.5),
                       towards_centre + rng.uniform(-0.4, 0.4), rng.uniform(0.3, 0.8), rng.uniform(15, 50))

    return _Sequence(
        wire_x=rng.uniform(0.35, 0.65), drift=drift, tilt=tilt, absent=frozenset(absent),
        wall_level=rng.uniform(*light["level"]), roughness=rng.uniform(0.7, 1.4),
        vignetting=rng.uniform(0.3, 0.8), light_gradient=rng.uniform(-0.3, 0.3), gain=light["gain"],
        psf_sigma=rng.uniform(*_PSF_SIGMA_FULL),
        # A lit steel wire is specular: where it catches the light it is several times as bright
        # as the diffuse wall. The lower bound is set by the paper's own evidence: GCH (5x5 blur,
        # Canny high threshold 100, 150-px segments) finds the wire in 98 % of the clean RtoR
        # frames, which a 0.45-px line needs about 1.5x the wall's radiance to pass.
        wire_sign=1.0 if rng.random() < 0.7 else -1.0, wire_top=rng.uniform(1.5, 4.0),
        wire_decay=rng.uniform(0.25, 0.8), wire_low=rng.uniform(-0.35, 0.25),
        wire_cycle=(rng.uniform(80, 400), rng.uniform(0, 2 * math.pi)),
        bars=tuple(bars), ropes=tuple(ropes), glare=glare)


def _wire_line(seq: _Sequence, index: int, width: int) -> tuple[float, float]:
    """The wire's x at the middle row (undistorted px) and its tilt dx/dy, at frame ``index``."""
    frac = seq.wire_x + sum(a * math.sin(2 * math.pi * index / p + ph) for a, p, ph in seq.drift)
    mean, amp, period, phase = seq.tilt
    tilt = float(np.clip(mean + amp * math.sin(2 * math.pi * index / period + phase), -_MAX_TILT, _MAX_TILT))
    return frac * width - 0.5, tilt


# --------------------------------------------------------------------------- geometry
def _raw_crossings(camera: CameraModel, x_mid: float, tilt: float) -> tuple[np.ndarray, np.ndarray]:
    """Raw rows crossed by the undistorted line ``u = x_mid + tilt (v - yc)``, and the raw x there."""
    height = camera.size[1]
    yc = (height - 1) / 2
    v = np.linspace(-0.5 * height, 1.5 * height, 4 * height + 1)
    u = x_mid + tilt * (v - yc)
    keep = _inside(camera, u, v)
    centre = len(v) // 2
    run = next((r for r in _runs(keep) if r.start <= centre < r.stop), None)
    if run is None:
        return np.zeros(0, np.int64), np.zeros(0)
    xd, yd = camera.distort_pixels(u[run], v[run])
    rows = np.arange(max(0, math.ceil(yd[0])), min(height - 1, math.floor(yd[-1])) + 1)
    return rows, np.interp(rows, yd, xd)


def _band_fraction(d0: np.ndarray, gx: np.ndarray, gy: np.ndarray, width: float, psf_sigma: float) -> np.ndarray:
    """Mean over a unit pixel of the PSF-blurred band ``|d| <= width / 2``, ``d = d0 + gx dx + gy dy``.

    Args:
        d0: signed distance of the pixel centre from the line, in the line's own units.
        gx, gy: gradient of that distance per raw pixel (the local Jacobian of the distortion).
        width: the band's width, same units as ``d0``.
        psf_sigma: standard deviation of an isotropic Gaussian PSF in raw pixels (0: none).

    Notes:
        Over the footprint ``dx, dy ~ U(-1/2, 1/2)`` and the PSF ``N(0, psf_sigma^2 I)``, the
        distance is ``d0 + a U + b V + s Z`` with ``s = psf_sigma |g|``. Its CDF is exact in
        closed form: inclusion-exclusion over the square's corners of ``psi``, the second
        antiderivative of the blurred step (``max(x, 0)^2 / 2`` without blur,
        ``s^2 ((z^2 + 1) Phi(z) + z phi(z)) / 2`` with ``z = x / s``). Applying the PSF before the
        pixel integration matters for a sub-pixel line: blurring pixel values afterwards leaves
        its centroid locked to the pixel grid. ``a, b`` are floored at 1e-6 so an axis-aligned
        line stays finite (the footprint changes by 1e-6 px).
    """
    a = np.maximum(np.abs(gx), 1e-6)
    b = np.maximum(np.abs(gy), 1e-6)
    p, q = (a + b) / 2, (a - b) / 2
    s = psf_sigma * np.hypot(gx, gy)

    def psi(x: np.ndarray) -> np.ndarray:
        if psf_sigma <= 1e-9:  # no blur (below 1e-9 px, x / s would overflow)
            return np.square(np.maximum(x, 0.0)) / 2
        z = x / s
        return s * s * ((z * z + 1) * special.ndtr(z) + z * np.exp(-z * z / 2) / math.sqrt(2 * math.pi)) / 2

    def below(t: np.ndarray) -> np.ndarray:  # P(d - d0 <= t)
        return (psi(t + p) - psi(t + q) - psi(t - q) + psi(t - p)) / (a * b)

    return np.clip(below(width / 2 - d0) - below(-width / 2 - d0), 0.0, 1.0)


def _wire_coverage(camera: CameraModel, x_mid: float, tilt: float, wire_width: float, psf_sigma: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Raw pixels the wire reaches: ``(rows, cols, covered fraction of the pixel, PSF included)``.

    The wire is the band ``|u - x_mid - tilt (v - yc)| / sqrt(1 + tilt^2) <= wire_width / 2`` of
    the undistorted frame. Each raw pixel near it is mapped to undistorted coordinates (exact
    Newton inverse), the signed distance is linearised over the pixel through the inverse of
    the distortion's local Jacobian, and the blurred band's area is integrated exactly
    (:func:`_band_fraction`).
    """
    width, height = camera.size
    rows, xr = _raw_crossings(camera, x_mid, tilt)
    reach = math.ceil(wire_width / 2 + 4 * psf_sigma) + 2
    cols = np.floor(xr).astype(np.int64)[:, None] + np.arange(-reach, reach + 1)
    rows = np.broadcast_to(rows[:, None], cols.shape)
    keep = (cols >= 0) & (cols < width)
    rows, cols = rows[keep], cols[keep]
    yc = (height - 1) / 2
    norm = math.hypot(1.0, tilt)

    u, v = camera.undistort_pixels(cols.astype(np.float64), rows.astype(np.float64))
    d0 = (u - x_mid - tilt * (v - yc)) / norm
    # Jacobian of the (polynomial, cheap) forward distortion at (u, v) by central differences;
    # its inverse carries the distance's gradient (1, -tilt) / norm back to raw pixels.
    h = 0.5
    xa, ya = camera.distort_pixels(u + h, v)
    xb, yb = camera.distort_pixels(u - h, v)
    xc, yc_ = camera.distort_pixels(u, v + h)
    xe, ye = camera.distort_pixels(u, v - h)
    j11, j21 = (xa - xb) / (2 * h), (ya - yb) / (2 * h)
    j12, j22 = (xc - xe) / (2 * h), (yc_ - ye) / (2 * h)
    det = (j11 * j22 - j12 * j21) * norm
    gx = (j22 + tilt * j21) / det
    gy = -(j12 + tilt * j11) / det
    fraction = _band_fraction(d0, gx, gy, wire_width, psf_sigma)
    hit = fraction > 1e-7
    return rows[hit], cols[hit], fraction[hit]


def add_wire(image: np.ndarray, camera: CameraModel, x: float, *, contrast: float | np.ndarray, tilt: float = 0.0,
             width_px: float = 0.46, psf_sigma: float = 0.5) -> np.ndarray:
    """Draw a thin plumb wire into any grey image, through the camera's distortion.

    The wire is the straight band of the undistorted frame through ``x`` at the middle row, as
    :func:`render_frame` draws it: every raw pixel near it gets ``contrast`` grey levels times the
    fraction of the pixel the PSF-blurred band covers (exact area integration), so a 0.46 px
    wire of contrast 10 raises its pixels by about 3 to 5 levels. Use it to test a detector on
    one's own walls (``bench/real_texture.py`` does so on photographs).

    Args:
        image: ``(H, W)`` grey image, any real dtype.
        camera: the camera whose raw frame ``image`` is; one of another size with the same aspect
            ratio is scaled to it (:meth:`CameraModel.for_image`), any other is refused.
        x: the wire's x at the middle row ``(H - 1) / 2`` of ``cv2.undistort(image, K, D)``'s frame.
        contrast: grey levels the wire adds where it covers a whole pixel (negative: a dark
            wire); a number, or an ``(H,)`` array giving it per raw row (a wire whose lighting
            changes down the shaft).
        tilt: ``dx/dy`` of the wire in the undistorted frame.
        width_px: the wire's width in pixels (the twin's is 0.44-0.48 at 4000 px).
        psf_sigma: the lens's Gaussian blur in pixels, applied to the wire alone.

    Returns:
        ``(H, W)`` float32: the image with the wire added, unclipped, before any noise.

    Example:
        >>> cam = view_camera("RtoR", scale=0.05)
        >>> out = add_wire(np.zeros((150, 200), np.uint8), cam, 100.0, contrast=10.0)
        >>> out.shape, round(float(out.sum() / 150), 1)   # about contrast x width per row
        ((150, 200), 4.5)
    """
    image = np.asarray(image)
    if image.ndim != 2 or not np.issubdtype(image.dtype, np.number) or np.issubdtype(image.dtype, np.complexfloating):
        raise ValueError(f"image must be an (H, W) real grey image, got shape {image.shape} dtype {image.dtype}")
    height, width = image.shape
    camera = camera.for_image(width, height)  # scaled to the image, or refused (CameraError)
    if camera.width is None:
        camera = dataclasses.replace(camera, width=width, height=height)
    for name, value in (("x", x), ("tilt", tilt), ("width_px", width_px), ("psf_sigma", psf_sigma)):
        if not isinstance(value, (int, float, np.floating, np.integer)) or isinstance(value, bool) \
                or not math.isfinite(value):
            raise ValueError(f"{name} must be a finite number, got {value!r}")
    if width_px <= 0 or psf_sigma < 0:
        raise ValueError(f"width_px must be > 0 and psf_sigma >= 0, got {width_px!r} and {psf_sigma!r}")
    gain = np.asarray(contrast, dtype=np.float64)
    if gain.shape not in ((), (height,)) or not np.isfinite(gain).all():
        raise ValueError(f"contrast must be a finite number or an array of shape ({height},), "
                         f"got shape {gain.shape}")
    out = image.astype(np.float32, copy=True)
    rows, cols, cover = _wire_coverage(camera, float(x), float(tilt), float(width_px), float(psf_sigma))
    added = cover * (gain[rows] if gain.ndim else gain)
    np.add.at(out, (rows, cols), added.astype(np.float32))
    return out


def _psf_blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian PSF on pixel values with pixel-integrated taps ``Phi((n + 1/2) / s) - Phi((n - 1/2) / s)``
    (a sampled Gaussian degenerates below sigma ~0.5 px)."""
    if sigma < 0.05:
        return image
    radius = math.ceil(3 * sigma + 0.5)
    n = np.arange(-radius, radius + 1)
    taps = special.ndtr((n + 0.5) / sigma) - special.ndtr((n - 0.5) / sigma)
    taps = (taps / taps.sum()).astype(np.float32)
    return cv2.sepFilter2D(image, cv2.CV_32F, taps, taps)


def _distorted_runs(camera: CameraModel, u: np.ndarray, v: np.ndarray) -> list[np.ndarray]:
    """Sampled undistorted curve -> raw-frame polylines (``(N, 2)`` float), one per valid run."""
    out = []
    for run in _runs(_inside(camera, u, v)):
        if run.stop - run.start >= 2:
            xd, yd = camera.distort_pixels(u[run], v[run])
            out.append(np.stack([xd, yd], axis=1))
    return out


# --------------------------------------------------------------------------- drawing helpers
def _roi(points: np.ndarray, pad: float, shape: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """Integer bounding box ``(x0, y0, x1, y1)`` of points plus ``pad``, clipped to the frame."""
    height, width = shape
    x0 = max(0, int(math.floor(points[:, 0].min() - pad)))
    y0 = max(0, int(math.floor(points[:, 1].min() - pad)))
    x1 = min(width, int(math.ceil(points[:, 0].max() + pad)) + 1)
    y1 = min(height, int(math.ceil(points[:, 1].max() + pad)) + 1)
    return None if x0 >= x1 or y0 >= y1 else (x0, y0, x1, y1)


def _fixed(points: np.ndarray, x0: int, y0: int) -> np.ndarray:
    """Float points -> int32 points with 4 fractional bits (cv2 drawing's ``shift=4``)."""
    return np.round((points - (x0, y0)) * 16).astype(np.int32)


def _stroke(points: np.ndarray, width: float, shape: tuple[int, int]
            ) -> tuple[tuple[slice, slice], np.ndarray] | None:
    """Anti-aliased polyline of ``width`` px: ``(roi slices, alpha in [0, 1])``, or None off-frame.

    Strokes thinner than a pixel are drawn one pixel wide at proportionally lower alpha (their
    area coverage), so thin cracks fade rather than vanish at low resolution.
    """
    thickness = max(1, int(round(width)))
    box = _roi(points, thickness + 2, shape)
    if box is None:
        return None
    x0, y0, x1, y1 = box
    canvas = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.polylines(canvas, [_fixed(points, x0, y0)], False, 255, thickness, cv2.LINE_AA, shift=4)
    alpha = canvas.astype(np.float32) * np.float32(min(1.0, width) / 255)
    return (slice(y0, y1), slice(x0, x1)), alpha


#: Standard-normal quantiles at 65,536 equally likely levels: per-pixel Gaussian noise by table
#: lookup of 16-bit uniform draws, ~3x faster than ``standard_normal`` on 12 MP frames (the
#: tails are cut at 4.3 sigma, far below what 8-bit quantisation resolves).
_NORMAL_LEVELS = special.ndtri((np.arange(65536) + 0.5) / 65536).astype(np.float32)


def _pixel_noise(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """Independent standard-normal float32 values per pixel."""
    return _NORMAL_LEVELS.take(rng.integers(0, 65536, size=shape, dtype=np.uint16))


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cell: float) -> np.ndarray:
    """Unit-variance-ish value noise with correlation length ``cell`` px, float32 ``shape``."""
    height, width = shape
    grid = rng.standard_normal((max(2, math.ceil(height / cell) + 1), max(2, math.ceil(width / cell) + 1)),
                               dtype=np.float32)
    return cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC)


# --------------------------------------------------------------------------- scene layers
def _concrete(rng: np.random.Generator, shape: tuple[int, int], scale: float, roughness: float) -> np.ndarray:
    """Concrete albedo around 1: octaves of value noise summed coarse to fine, then pits.

    Octaves finer than two pixels at this scale become one per-pixel noise whose amplitude is
    scaled by ``cell * scale`` (what averaging them over a pixel leaves).
    """
    height, width = shape
    field, fine = None, 0.0
    for cell_full, amplitude in _CONCRETE_OCTAVES:
        cell = cell_full * scale
        if cell < 2:
            fine = math.hypot(fine, roughness * amplitude * min(1.0, cell))
            continue
        grid = (max(2, math.ceil(height / cell) + 1), max(2, math.ceil(width / cell) + 1))
        layer = rng.standard_normal(grid, dtype=np.float32) * np.float32(roughness * amplitude)
        field = layer if field is None else cv2.resize(field, grid[::-1], interpolation=cv2.INTER_CUBIC) + layer
    albedo = cv2.resize(field, (width, height), interpolation=cv2.INTER_CUBIC)
    albedo += np.float32(1.0)
    if fine > 0:
        albedo += _pixel_noise(rng, shape) * np.float32(fine)
    # Pits (air voids, ~9 px at full size, ~1 % of the wall), fainter where smaller than a pixel.
    cell = max(9.0 * scale, 1.0)
    grid = (math.ceil(height / cell) + 1, math.ceil(width / cell) + 1)
    voids = np.zeros(grid, np.float32)
    count = int(rng.poisson(0.01 * voids.size))
    voids.flat[rng.integers(0, voids.size, count)] = rng.uniform(0.3, 0.6, count) * min(1.0, 9.0 * scale) ** 2
    albedo *= 1 - cv2.resize(voids, (width, height), interpolation=cv2.INTER_LINEAR)
    return np.maximum(albedo, np.float32(0.05), out=albedo)


def _grid_coords(shape: tuple[int, int], step: float) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """A coarse grid over the frame: raw pixel coordinates of its nodes as cv2.resize aligns them."""
    height, width = shape
    gh, gw = max(2, math.ceil(height / step) + 1), max(2, math.ceil(width / step) + 1)
    x = (np.arange(gw) + 0.5) * (width / gw) - 0.5
    y = (np.arange(gh) + 0.5) * (height / gh) - 0.5
    return x[None, :], y[:, None], (gh, gw)


def _illumination(rng: np.random.Generator, seq: _Sequence, camera: CameraModel) -> np.ndarray:
    """Grey level of unit albedo per pixel: exposure, shading, light gradient, vignetting."""
    width, height = camera.size
    x, y, grid = _grid_coords((height, width), max(4.0, height / 96))
    r2 = ((x - camera.cx) / camera.fx) ** 2 + ((y - camera.cy) / camera.fy) ** 2
    vignette = (1 + r2) ** (-2 * seq.vignetting)
    gradient = 1 + (seq.light_gradient + 0.05 * rng.standard_normal()) * (y / height - 0.5)
    shading = 1 + 0.18 * _smooth_noise(rng, grid, max(grid) / 3)
    level = seq.wall_level * (1 + 0.04 * rng.standard_normal())  # auto-exposure jitter
    low = (level * vignette * gradient * shading).astype(np.float32)
    return cv2.resize(low, (width, height), interpolation=cv2.INTER_CUBIC)


def _cracks(rng: np.random.Generator, albedo: np.ndarray, rate: float, scale: float) -> int:
    """Darken the albedo along random-walk cracks; half start roughly vertical. Returns the count."""
    height, width = albedo.shape
    count = int(rng.poisson(rate))
    for _ in range(count):
        steps = int(rng.integers(15, 150))
        heading = math.pi / 2 + 0.25 * rng.standard_normal() if rng.random() < 0.5 else rng.uniform(0, math.pi)
        turns = rng.standard_normal(steps)
        angle, angles = heading, np.empty(steps)
        for k in range(steps):  # mean-reverting walk, so cracks meander but keep a direction
            angle += 0.3 * turns[k] - 0.1 * (angle - heading)
            angles[k] = angle
        step = 12.0 * scale
        start = np.array([rng.uniform(0, width), rng.uniform(0, height)])
        points = start + np.cumsum(step * np.stack([np.cos(angles), np.sin(angles)], axis=1), axis=0)
        darkness, crack_width = rng.uniform(0.25, 0.6), rng.uniform(0.8, 3.5) * scale
        stroke = _stroke(np.vstack([start, points]), crack_width, albedo.shape)
        if stroke is not None:
            roi, alpha = stroke
            albedo[roi] *= 1 - np.float32(darkness) * alpha
    return count


def _cables(rng: np.random.Generator, albedo: np.ndarray, camera: CameraModel, rate: float, scale: float) -> int:
    """Dark electric cables with a highlight, gently curved straight-ish runs drawn through the
    lens distortion (defined in the undistorted frame). Most hang near-vertically. Returns the count."""
    width, height = camera.size
    count = int(rng.poisson(rate))
    t = np.linspace(-0.8, 0.8, 241)
    for _ in range(count):
        if rng.random() < 0.6:  # hanging: x(v) with a small slope and a slight bow
            v = (height - 1) / 2 + t * height
            u = rng.uniform(0, width) + width * (rng.uniform(-0.08, 0.08) * t + rng.uniform(-0.05, 0.05) * t * t)
        else:  # strung across, sagging
            u = (width - 1) / 2 + t * width
            v = rng.uniform(0, height) + height * (rng.uniform(-0.4, 0.4) * t + rng.uniform(0.02, 0.12) * t * t)
        cable_width = rng.uniform(5, 18) * scale
        rho = rng.uniform(0.06, 0.3)
        highlight = rho + rng.uniform(0.1, 0.4)
        for line in _distorted_runs(camera, u, v):
            for stroke_width, value in ((cable_width, rho), (cable_width / 4, highlight)):
                stroke = _stroke(line, stroke_width, albedo.shape)
                if stroke is not None:
                    roi, alpha = stroke
                    albedo[roi] += alpha * (np.float32(value) - albedo[roi])
    return count


def _ropes(rng: np.random.Generator, albedo: np.ndarray, camera: CameraModel, seq: _Sequence, index: int,
           scale: float) -> int:
    """The elevator's hoist ropes: near-vertical textured cylinders, swaying, their strands
    blurred by the vertical motion (a box blur of length L turns a strand cosine of period P
    into ``sinc(L / P)`` times it; the pixel's own extent adds ``sinc(1 / P)``)."""
    width, _ = camera.size
    motion = rng.uniform(5, 60) * scale  # px the rope travels during the exposure
    for rope in seq.ropes:
        sway = rope.sway * math.sin(2 * math.pi * index / rope.sway_period + rope.sway_phase)
        x_mid = rope.x * width + scale * (sway + 1.5 * rng.standard_normal())
        rows, xr = _raw_crossings(camera, x_mid, rope.slope)
        half, lay = rope.half_width * scale, rope.lay * scale
        reach = math.ceil(half) + 2
        cols = np.round(xr).astype(np.int64)[:, None] + np.arange(-reach, reach + 1)
        across = cols - xr[:, None]
        alpha = np.clip(half + 0.5 - np.abs(across), 0, 1)
        s = np.clip(across / half, -1, 1)
        along = rows[:, None] + s * half * 0.8  # strands lie at a helix angle
        strands = 0.35 * abs(np.sinc(motion / lay)) * abs(np.sinc(1 / lay))
        value = rope.rho * (0.35 + 0.65 * np.sqrt(1 - s * s)) * (
            1 + strands * np.cos(2 * math.pi * along / lay + rng.uniform(0, 2 * math.pi)))
        keep = (cols >= 0) & (cols < width) & (alpha > 0)
        r, c = np.broadcast_to(rows[:, None], cols.shape)[keep], cols[keep]
        a = alpha[keep].astype(np.float32)
        albedo[r, c] += a * (value[keep].astype(np.float32) - albedo[r, c])
    return len(seq.ropes)


def _bars(rng: np.random.Generator, radiance: np.ndarray, illumination: np.ndarray, camera: CameraModel,
          seq: _Sequence, scale: float) -> int:
    """The rig's safety bars, close to the lens: straight in the undistorted frame, filled through
    the distortion, defocused, occluding everything behind them. Returns the count."""
    width, height = camera.size
    t = np.linspace(-0.3, 1.3, 161)
    drawn = 0
    for bar in seq.bars:
        jitter = 1.5 * scale * rng.standard_normal()  # rig vibration
        half = bar.half_width * scale
        edges = []
        for side in (-1.0, 1.0):
            if bar.vertical:
                v = t * height
                u = bar.centre * width + jitter + side * half + bar.slope * (v - height / 2)
            else:
                u = t * width
                v = bar.centre * height + jitter + side * half + bar.slope * (u - width / 2)
            runs = _distorted_runs(camera, u, v)
            edges.append(max(runs, key=len) if runs else None)
        if edges[0] is None or edges[1] is None:
            continue
        polygon = np.vstack([edges[0], edges[1][::-1]])
        sigma = bar.defocus * scale
        box = _roi(polygon, 3 * sigma + 2, radiance.shape)
        if box is None:
            continue
        x0, y0, x1, y1 = box
        # The defocus blur is wide and smooth: draw and blur at 1/f resolution, then upsample.
        f = max(1, int(sigma // 2))
        small = (math.ceil((y1 - y0) / f), math.ceil((x1 - x0) / f))
        mask = np.zeros(small, np.uint8)
        cv2.fillPoly(mask, [_fixed((polygon - (x0, y0) + 0.5) / f - 0.5, 0, 0)], 255, cv2.LINE_AA, shift=4)
        alpha = mask.astype(np.float32) * np.float32(1 / 255)
        if sigma / f >= 0.3:
            alpha = cv2.GaussianBlur(alpha, (0, 0), sigma / f)
        if f > 1:
            alpha = cv2.resize(alpha, (small[1] * f, small[0] * f), interpolation=cv2.INTER_LINEAR)
        alpha = alpha[:y1 - y0, :x1 - x0]
        roi = (slice(y0, y1), slice(x0, x1))
        radiance[roi] += alpha * (np.float32(bar.rho) * illumination[roi] - radiance[roi])
        drawn += 1
    return drawn


def _glare(rng: np.random.Generator, seq: _Sequence, shape: tuple[int, int], scale: float) -> np.ndarray:
    """Light reflected off the camera mounting (session 3): a blob with a halo, a vertical bloom
    and a streak, additive grey levels strong enough to clip."""
    height, width = shape
    glare = seq.glare
    x, y, _ = _grid_coords(shape, max(1.0, 8.0 * scale))
    x, y = x.astype(np.float32), y.astype(np.float32)
    cx, cy, radius = glare.x * width, glare.y * height, glare.radius * scale
    peak = 255.0 * glare.strength * (0.75 + 0.5 * rng.random())  # flicker
    dx, dy = x - cx, y - cy
    r2 = dx * dx + dy * dy
    blob = np.exp(-r2 / (2 * radius ** 2)) + 0.2 * np.exp(-r2 / (2 * (2.5 * radius) ** 2))
    bloom = 0.5 * np.exp(-dx * dx / (2 * (0.3 * radius) ** 2)) * np.exp(-np.abs(dy) / (1.5 * radius))
    along = dx * math.cos(glare.angle) + dy * math.sin(glare.angle)
    across = -dx * math.sin(glare.angle) + dy * math.cos(glare.angle)
    reach = glare.length * width
    streak = 0.4 * np.exp(-across ** 2 / (2 * (glare.streak_width * scale) ** 2)) * np.where(
        along >= 0, np.exp(-np.maximum(along, 0) / reach), np.exp(-along ** 2 / (2 * radius ** 2)))
    low = (peak * (blob + bloom + streak)).astype(np.float32)
    return cv2.resize(low, (width, height), interpolation=cv2.INTER_CUBIC)


def _wire_profile(rng: np.random.Generator, seq: _Sequence, index: int, height: int) -> np.ndarray:
    """Relative contrast of the wire against unit albedo per raw row (radiance = E (1 + k))."""
    t = np.arange(height) / max(1, height - 1)
    period, phase = seq.wire_cycle
    top = seq.wire_top * (0.65 + 0.35 * math.sin(2 * math.pi * index / period + phase))
    glints = np.interp(t, np.linspace(0, 1, 21), 0.15 * rng.standard_normal(21))
    k = seq.wire_sign * top * np.exp(-t / seq.wire_decay) + seq.wire_low + glints
    return np.maximum(k, -0.9)


# --------------------------------------------------------------------------- one frame
def render_frame(view: str, session: int, index: int, *, scale: float = 1.0, seed: int = 0,
                 n_frames: int | None = None, with_wire: bool = True, noise: bool = True,
                 distractors: bool = True, contrast: float | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """Render one frame of the twin and its ground truth.

    Args:
        view: ``LtoL``, ``LtoR``, ``RtoL`` or ``RtoR`` (the camera is ``paper.VIEW_CAMERA[view]``).
        session: 1..4 (session 3 is dark, with glare).
        index: frame number in the sequence, ``0 <= index < n_frames``.
        scale: resolution relative to 4000 x 3000 (see the module notes on downscaling).
        seed: the twin's seed; the frame is a pure function of ``(seed, session, view, index)``.
        n_frames: length of the sequence (default: the paper's, ``paper.IMAGES_PER_SESSION``);
            it places the runs of frames without a wire.
        with_wire: ``False`` renders the same frame with the wire left out (same wall, same
            distractors, same noise draws).
        noise: ``False`` leaves out shot and read noise.
        distractors: ``False`` leaves out cracks, cables, ropes, bars and glare (the wall stays).
        contrast: ``None`` for the physical wire; a number makes the wire add exactly
            ``contrast`` grey levels times its (PSF-blurred) coverage over whatever is behind
            it, before noise: a controlled wire for tests and sensitivity studies.

    Returns:
        ``(image, truth)``: the grey frame, ``(H, W)`` uint8, and a dict with ``x`` (the wire's x
        at the middle row ``(H - 1) / 2`` of the ``cv2.undistort(img, K, D)`` frame, pixel-centre
        convention; ``None`` without a wire), ``tilt`` (dx/dy there; ``None`` without a wire),
        ``has_wire``, ``session``, ``view``, ``camera``, ``width``, ``height``, ``index``,
        ``wire_width_px`` (``fx * 0.2 / Z`` at this resolution), ``wire_contrast`` (the mean grey
        level the wire adds where it fully covers a pixel, before blur; signed; ``None`` without
        a wire) and the counts of ``cracks``, ``cables``, ``ropes``, ``bars`` and ``glare``.

    Example:
        >>> image, truth = render_frame("LtoL", 2, 100, scale=0.05, seed=3)
        >>> truth["camera"], round(truth["wire_width_px"], 4)
        ('C3', 0.0243)
    """
    _check_view(view)
    _check_session(session)
    _check_scale(scale)
    _check_seed(seed)
    n_frames = paper.IMAGES_PER_SESSION[session] if n_frames is None else n_frames
    if not isinstance(n_frames, (int, np.integer)) or isinstance(n_frames, bool) or n_frames < 1:
        raise ValueError(f"n_frames must be a positive integer, got {n_frames!r}")
    if not isinstance(index, (int, np.integer)) or isinstance(index, bool) or not 0 <= index < n_frames:
        raise ValueError(f"index must be an integer in [0, {n_frames}) for session {session}, got {index!r}")
    if contrast is not None and (not isinstance(contrast, (int, float, np.floating)) or isinstance(contrast, bool)
                                 or not math.isfinite(contrast)):
        raise ValueError(f"contrast must be None (the physical wire) or a finite number of grey levels, "
                         f"got {contrast!r}")
    seed, index, n_frames = int(seed), int(index), int(n_frames)

    camera = view_camera(view, scale=scale)
    width, height = camera.size
    shape = (height, width)
    seq = _sequence(seed, session, view, n_frames)
    # Independent streams, so switching one part off leaves the others' draws unchanged.
    wall_rng, scene_rng, wire_rng, noise_rng = (
        np.random.default_rng([seed, session, _view_id(view), index, stream]) for stream in range(4))

    illumination = _illumination(wall_rng, seq, camera)
    albedo = _concrete(wall_rng, shape, scale, seq.roughness)
    counts = {"cracks": 0, "cables": 0, "ropes": 0, "bars": 0, "glare": 0}
    rates = _VIEW_SCENE[view]
    if distractors:
        counts["cracks"] = _cracks(scene_rng, albedo, rates["cracks"], scale)
        counts["cables"] = _cables(scene_rng, albedo, camera, rates["cables"], scale)
        counts["ropes"] = _ropes(scene_rng, albedo, camera, seq, index, scale)
    albedo *= illumination
    # The PSF acts on everything; behind the wire it is applied to pixel values here, the
    # wire carries its own exact blur, and the bars in front are far more defocused than it.
    sigma = seq.psf_sigma * scale
    radiance = _psf_blur(albedo, sigma)

    wire_width = paper.wire_width_px(view, camera.fx)
    has_wire = with_wire and index not in seq.absent
    x_mid, tilt = _wire_line(seq, index, width)
    wire_contrast = None
    if has_wire:
        rows, cols, cover = _wire_coverage(camera, x_mid, tilt, wire_width, sigma)
        if contrast is None:
            k = _wire_profile(wire_rng, seq, index, height)
            added = illumination[rows, cols] * (1 + k[rows]) - radiance[rows, cols]
        else:
            added = np.full(cover.shape, float(contrast))
        radiance[rows, cols] += (cover * added).astype(np.float32)
        wire_contrast = float(np.average(added, weights=cover)) if cover.size else 0.0

    if distractors:
        counts["bars"] = _bars(scene_rng, radiance, illumination, camera, seq, scale)
        if seq.glare is not None:
            radiance += _glare(scene_rng, seq, shape, scale)
            counts["glare"] = 1

    if noise:
        # Shot noise (variance proportional to the signal) and read noise, for a full-size pixel;
        # a pixel at scale S averages 1 / S^2 of them, so the variance drops by S^2.
        gain = _DN_PER_ELECTRON * seq.gain
        sd = np.maximum(radiance, 0)
        sd *= np.float32(gain * scale * scale)
        sd += np.float32((_READ_NOISE_E * gain * scale) ** 2)
        np.sqrt(sd, out=sd)
        sd *= _pixel_noise(noise_rng, shape)
        radiance += sd
    np.clip(radiance, 0, 255, out=radiance)
    image = np.rint(radiance, out=radiance).astype(np.uint8)

    truth = {
        "x": float(x_mid) if has_wire else None, "tilt": float(tilt) if has_wire else None,
        "has_wire": has_wire, "session": session, "view": view, "camera": camera.name,
        "width": width, "height": height, "index": index, "wire_width_px": wire_width,
        "wire_contrast": wire_contrast, **counts}
    return image, truth


# --------------------------------------------------------------------------- the twin
def _label_row(truth: dict[str, Any], file: str) -> dict[str, str]:
    def number(value: float | None, digits: int) -> str:
        return "" if value is None else f"{value:.{digits}f}"

    return {"file": file, "x": number(truth["x"], 4), "tilt": number(truth["tilt"], 6),
            "session": str(truth["session"]), "view": truth["view"], "camera": truth["camera"],
            "width": str(truth["width"]), "height": str(truth["height"]),
            "wire_width_px": number(truth["wire_width_px"], 4), "index": str(truth["index"]),
            "wire_contrast": number(truth["wire_contrast"], 2),
            **{key: str(truth[key]) for key in ("cracks", "cables", "ropes", "bars", "glare")}}


def _render_chunk(tasks: Sequence[tuple[int, str, int]], out_dir: str, scale: float, seed: int,
                  jpeg_quality: int) -> list[dict[str, str]]:
    """Render, encode and write frames; return their label rows. Runs in a worker process."""
    rows = []
    for session, view, index in tasks:
        image, truth = render_frame(view, session, index, scale=scale, seed=seed)
        file = f"session{session}/{view}/{index:05d}.jpg"
        ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        if not ok:
            raise RuntimeError(f"JPEG encoding failed for {file}")
        path = os.path.join(out_dir, file)
        partial = path + ".part"
        with open(partial, "wb") as handle:
            handle.write(encoded.tobytes())
        os.replace(partial, path)  # never leave a truncated JPEG behind
        rows.append(_label_row(truth, file))
    return rows


def _init_worker(parent: int) -> None:
    cv2.setNumThreads(1)  # one process per core already; nested thread pools only contend
    threading.Thread(target=_exit_with, args=(parent,), daemon=True, name="parent-watch").start()


def _exit_with(parent: int) -> None:
    """End this worker when the process that started the pool is gone.

    A pool's workers wait on their task queue for ever once their parent is killed (SIGKILL leaves
    no chance to shut the pool down), and a forkserver's workers are not even its children.
    """
    while True:
        time.sleep(1.0)
        try:
            os.kill(parent, 0)
        except ProcessLookupError:
            os._exit(1)
        except PermissionError:  # the pid was reused by another user's process: the parent is gone
            os._exit(1)


def _pool_context() -> multiprocessing.context.BaseContext:
    """A start method that gives workers a fresh interpreter: a forked child inherits OpenCV's
    thread pool without its threads, and reconfiguring or using it can hang."""
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def _chunks(tasks: list[tuple[int, str, int]], size: int) -> Iterable[list[tuple[int, str, int]]]:
    """Consecutive tasks of one (session, view) together, so a worker reuses its sequence cache."""
    chunk: list[tuple[int, str, int]] = []
    for task in tasks:
        if chunk and (len(chunk) == size or chunk[-1][:2] != task[:2]):
            yield chunk
            chunk = []
        chunk.append(task)
    if chunk:
        yield chunk


def render_twin(out_dir: str | os.PathLike, *, scale: float = 1.0, per_cell: int = 4, seed: int = 0,
                full: bool = False, sessions: Sequence[int] = (1, 2, 3, 4),
                views: Sequence[str] = ("LtoL", "LtoR", "RtoL", "RtoR"), progress: bool = True,
                jpeg_quality: int = 92, workers: int | None = None) -> Path:
    """Render a synthetic twin of the dataset: grey JPEGs plus ``labels.csv``.

    Layout: ``out_dir/session{S}/{VIEW}/{index:05d}.jpg`` and ``out_dir/labels.csv`` with one row
    per image, columns :data:`LABEL_COLUMNS` (``file`` relative to ``out_dir`` with forward
    slashes; ``x``/``tilt`` blank where the frame holds no wire; see :func:`render_frame`).
    Files are byte-identical for the same arguments, whatever the number of workers.

    Args:
        out_dir: output folder (created; existing twin files are overwritten).
        scale: resolution relative to 4000 x 3000.
        per_cell: frames per (session, view), spread evenly over the sequence (ignored with ``full``).
        seed: non-negative integer; every frame's randomness derives from (seed, session, view, index).
        full: all of the paper's frames: 828/801/805/811 per camera per session, 12,980 in all.
        sessions: which sessions (subset of 1..4).
        views: which views (subset of LtoL, LtoR, RtoL, RtoR).
        progress: show a tqdm progress bar.
        jpeg_quality: 1..100.
        workers: rendering processes; default ``min(2, os.cpu_count())``; 1 renders in this process.
            Workers start fresh interpreters (forkserver, or spawn where there is none), so a
            script that calls this with ``workers > 1`` should do so under
            ``if __name__ == "__main__":``.

    Returns:
        The path of ``labels.csv``, written atomically once every image is on disk.

    Raises:
        ValueError: an argument out of its range.
        RuntimeError: the rendering workers stopped (most often a script without the
            ``__main__`` guard above); ``labels.csv`` is then not written.

    Example:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as out:
        ...     labels = render_twin(out, scale=0.05, per_cell=1, sessions=(1,), views=("RtoR",),
        ...                          progress=False, workers=1)
        ...     print(labels.read_text().splitlines()[1].split(",")[:2])
        ['session1/RtoR/00000.jpg', '90.0984']
    """
    _check_scale(scale)
    _check_seed(seed)
    if isinstance(sessions, (int, str)) or not sessions:
        raise ValueError(f"sessions must be a non-empty sequence of session numbers, got {sessions!r}")
    if isinstance(views, str) or not views:
        raise ValueError(f"views must be a non-empty sequence of view names, got {views!r}")
    for session in sessions:
        _check_session(session)
    for view in views:
        _check_view(view)
    if len(set(sessions)) != len(sessions) or len(set(views)) != len(views):
        raise ValueError(f"sessions and views must not repeat, got sessions={sessions!r}, views={views!r}")
    if not isinstance(jpeg_quality, (int, np.integer)) or isinstance(jpeg_quality, bool) \
            or not 1 <= jpeg_quality <= 100:
        raise ValueError(f"jpeg_quality must be an integer from 1 to 100, got {jpeg_quality!r}")
    if workers is None:
        workers = min(2, os.cpu_count() or 1)
    if not isinstance(workers, (int, np.integer)) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"workers must be a positive integer or None, got {workers!r}")

    tasks = [(int(session), view, index) for session in sessions
             for index in frame_indices(session, per_cell=per_cell, full=full) for view in views]
    tasks.sort(key=lambda task: (task[0], views.index(task[1]), task[2]))
    out = Path(out_dir)
    for session in sessions:
        for view in views:
            (out / f"session{session}" / view).mkdir(parents=True, exist_ok=True)

    from tqdm import tqdm

    rows: list[dict[str, str]] = []
    job = functools.partial(_render_chunk, out_dir=str(out), scale=float(scale), seed=int(seed),
                            jpeg_quality=int(jpeg_quality))
    with tqdm(total=len(tasks), disable=not progress, unit="img", desc="twin") as bar:
        if workers == 1 or len(tasks) == 1:
            for chunk in _chunks(tasks, 1):
                rows += job(chunk)
                bar.update(len(chunk))
        else:
            try:
                with concurrent.futures.ProcessPoolExecutor(workers, mp_context=_pool_context(),
                                                            initializer=_init_worker, initargs=(os.getpid(),)) as pool:
                    futures = {pool.submit(job, chunk): len(chunk) for chunk in _chunks(tasks, 8)}
                    for future in concurrent.futures.as_completed(futures):
                        rows += future.result()
                        bar.update(futures[future])
            except concurrent.futures.BrokenExecutor as exc:  # a worker died: BrokenProcessPool
                raise RuntimeError(
                    f"the {workers} rendering workers stopped before the twin in {out} was done. Each "
                    "imports the main script: a script must call render_twin (or wirenet synth) under "
                    "`if __name__ == \"__main__\":`, or pass workers=1") from exc

    order = {(s, v, i): k for k, (s, v, i) in enumerate(tasks)}
    rows.sort(key=lambda row: order[(int(row["session"]), row["view"], int(row["index"]))])
    labels = out / "labels.csv"
    partial = out / "labels.csv.part"
    with open(partial, "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=LABEL_COLUMNS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    os.replace(partial, labels)
    return labels
