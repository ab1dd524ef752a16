"""Overlay pictures of one detection, like the paper's Figures 7-9: where the line was found, and why.

One picture per image and preset, three parts:

- **the frame** (downscaled to at most :data:`FULL_VIEW_WIDTH` px wide) with the detected wire
  drawn in red and the labelled wire, when given, in cyan. The wire is a vertical line
  ``x = const`` in the undistorted frame (contract 3: ``x`` at the middle row of
  ``cv2.undistort(img, K, D)``), so in the raw frame it is a curve, drawn through
  :meth:`CameraModel.distort_pixels` over all rows;
- **a zoom** of the raw pixels around the wire at the middle row (nearest-neighbour, contrast
  stretched): the wire is about half a pixel wide at 4000 x 3000, invisible in the downscaled frame.
  The lines are drawn only in the zoom's top and bottom quarters so the wire between stays visible;
- **the averaging head's evidence along x** (the paper's Figure 8), under each of the two: for the
  paper's presets (``gch``, ``gsch``, ``gech``, ``fch``) the histogram of the x of the vertical
  ``HoughLinesP`` segments that :func:`wirenet.reference.hough_average` averages, with the densest
  window shaded; for ``wirenet`` the ridge points of :func:`wirenet.plumb.plumb_line`, weighted by
  their votes, at their x on the middle row along the detector's tilt.

The evidence is recomputed from the image (:func:`compute_evidence`): OpenCV's reference pipeline
for the paper's presets (so it shows the reference's segments even when the detection came from
the torch engine), a pass of the plumb detector for ``wirenet``. Everything is drawn with OpenCV;
matplotlib is not needed.

Example:
    >>> import numpy as np
    >>> from wirenet.camera import CameraModel
    >>> from wirenet.detection import Detection
    >>> image = np.full((300, 400), 100, np.uint8)
    >>> picture = render_overlay(image, camera=CameraModel.preset("C2"), detection=Detection(True, 200.0, 9.0),
    ...                          preset="wirenet", view="RtoR")
    >>> picture.dtype, picture.ndim, picture.shape[2]
    (dtype('uint8'), 3, 3)
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import re
import unicodedata
from pathlib import Path

import cv2
import numpy as np

from wirenet import paper
from wirenet.camera import CameraError, CameraModel
from wirenet.data import read_gray, to_gray_u8
from wirenet.detection import Detection

__all__ = ["DETECTION_BGR", "FULL_VIEW_WIDTH", "HEADER_PX", "LABEL_BGR", "ZOOM", "Evidence", "OverlayError",
           "compute_evidence", "overlay_name", "render_overlay", "write_overlay"]

#: Colours (OpenCV's BGR order): the detection red, the label cyan (apart for most colour vision).
DETECTION_BGR: tuple[int, int, int] = (0, 0, 255)
LABEL_BGR: tuple[int, int, int] = (255, 255, 0)
WINDOW_BGR: tuple[int, int, int] = (60, 110, 140)
#: Widest the downscaled frame gets; a 4000 x 3000 frame becomes 800 x 600 (never upscaled).
FULL_VIEW_WIDTH = 800
#: Nearest-neighbour magnification of the zoom, and its size in raw pixels.
ZOOM = 4
_ZOOM_WIDTH_RAW = 48
_ZOOM_HEIGHT_RAW = 150
#: Height of the text band above the frame: the frame starts at this row of the picture.
HEADER_PX = 44
_HIST_PX = 140
_BACKGROUND = (32, 32, 32)
_TEXT = (235, 235, 235)


class OverlayError(ValueError):
    """An overlay that cannot be made or written; the message names the file and why."""


@dataclasses.dataclass(frozen=True)
class Evidence:
    """What the averaging head of a preset saw along x (undistorted frame, middle row).

    Attributes:
        xs: ``(N,)`` float64 positions: one per vertical segment (paper presets) or per ridge point (``wirenet``).
        weights: ``(N,)`` float64: 1 per segment, the vote of each ridge point.
        window: the densest window ``(lo, hi)`` of the paper's averaging, or ``None``.
        tilt: ``dx/dy`` of the detector's line (``wirenet``), else 0.
        what: a short caption of what ``xs`` are.
    """

    xs: np.ndarray
    weights: np.ndarray
    window: tuple[float, float] | None
    tilt: float
    what: str


def compute_evidence(image: np.ndarray, *, camera: CameraModel, preset: str, view: str | None = None,
                     plumb=None) -> Evidence:
    """Recompute the x-evidence of ``preset``'s averaging head on one raw grey image.

    Args:
        image: ``(H, W)`` uint8 raw (distorted) frame.
        camera: its camera (scaled to the image here).
        preset: ``wirenet`` or one of the paper's (``gch``, ``gsch``, ``gech``, ``fch``).
        view: picks the paper's per-view parameters (default: RtoR's, as ``wirenet detect`` does).
        plumb: the ``wirenet`` preset's settings, a :class:`wirenet.plumb.PlumbParams` (None: its
            defaults), as ``wirenet detect --plumb`` gave them.

    Returns:
        :class:`Evidence`.

    Example:
        >>> import numpy as np
        >>> image = np.full((300, 400), 100, np.uint8)
        >>> image[:, 200] = 200
        >>> camera = CameraModel(fx=400.0, fy=400.0, cx=199.5, cy=149.5, width=400, height=300)
        >>> ev = compute_evidence(image, camera=camera, preset="gch")
        >>> sorted(set(ev.xs.tolist())), ev.window
        ([199.0, 201.0], (199.0, 201.0))
    """
    height, width = image.shape
    camera = camera.for_image(width, height)
    if preset in paper.METHODS:
        from wirenet import reference

        # The reference pipeline's own debug output: the x of every vertical segment and the window.
        _, debug = reference.detect(image, camera, reference.paper_params(preset, view or "RtoR"), return_debug=True)
        return Evidence(np.asarray(debug.xs, np.float64), np.ones(len(debug.xs)), debug.window, 0.0,
                        f"x of vertical HoughLinesP segments ({len(debug.xs)}), window shaded")
    if preset != "wirenet":
        raise ValueError(f"preset {preset!r}: choose wirenet or one of {', '.join(paper.METHODS)}")
    return _plumb_evidence(image, camera, plumb)


def _plumb_evidence(image: np.ndarray, camera: CameraModel, params=None) -> Evidence:
    import torch

    from wirenet.plumb import PlumbParams, plumb_line, row_blocks
    from wirenet.plumb.blocks import _block_size, _ridge_response

    params = PlumbParams() if params is None else params
    tensor = torch.from_numpy(np.ascontiguousarray(image))[None, None]
    with torch.no_grad():
        tilt = float(plumb_line(tensor, camera, params=params)["tilt"][0])
        # The ridge points plumb_line votes with (the same block means, response and noise scale),
        # without its sub-pixel placement and band capping: an illustration of its evidence.
        height, width = image.shape
        y = row_blocks(tensor, params=params)
        block = _block_size(width, params)
        response = _ridge_response(y, params)[0, 0]
        laplace = y[0, 0, :, 1:-1] - 0.5 * (y[0, 0, :, :-2] + y[0, 0, :, 2:])
        noise = float(1.4826 * laplace.abs().median().clamp_min(1e-3))
        left = torch.nn.functional.pad(response, (1, 0))[..., :-1]
        right = torch.nn.functional.pad(response, (0, 1))[..., 1:]
        keep = (response > left) & (response >= right) & (response > params.point_snr * noise)
        row, col = torch.nonzero(keep, as_tuple=True)
        weight = torch.tanh(response[row, col] / (params.saturation_snr * noise)).double().numpy()
    v_raw = (row.double().numpy() + 0.5) * block - 0.5
    u, v = camera.undistort_pixels(col.double().numpy(), v_raw)
    xs = u - tilt * (v - (height - 1) / 2)
    return Evidence(xs, weight, None, tilt, f"ridge points' votes along the line's tilt ({len(xs)} points)")


# ----------------------------------------------------------------------------------------------- drawing
def _line_raw(camera: CameraModel, x: float, tilt: float, height: int, width: int, step: float = 2.0
              ) -> np.ndarray:
    """Raw-frame points ``(N, 2)`` of the undistorted line ``u = x + tilt (v - (H - 1) / 2)``, v over all rows."""
    # Rows a little beyond the frame: barrel distortion pulls the frame's top and bottom rows inwards.
    v = np.arange(-0.1 * height, 1.1 * height + step, step)
    u = x + tilt * (v - (height - 1) / 2)
    ud, vd = camera.distort_pixels(u, v)
    inside = (vd >= -0.5) & (vd <= height - 0.5) & (ud >= -0.5) & (ud <= width - 0.5)
    return np.stack([ud[inside], vd[inside]], axis=1)


def _draw_polyline(canvas: np.ndarray, points: np.ndarray, colour: tuple[int, int, int]) -> None:
    if len(points) < 2:
        return
    # 4 fractional bits: sub-pixel positions; LINE_8 so that the drawn pixels carry the exact colour.
    fixed = np.round(points * 16).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(canvas, [fixed], False, colour, 1, cv2.LINE_8, shift=4)


def _text(canvas: np.ndarray, text: str, org: tuple[int, int], *, scale: float = 0.42,
          colour: tuple[int, int, int] = _TEXT) -> None:
    # Hershey fonts are ASCII only: escape the rest instead of drawing question marks.
    text = text.encode("ascii", "backslashreplace").decode("ascii")
    cv2.putText(canvas, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def _histogram(evidence: Evidence | None, lo: float, hi: float, size: tuple[int, int], *,
               marks: list[tuple[float, tuple[int, int, int]]], bin_px: float, note: str = "") -> np.ndarray:
    """A ``(h, w, 3)`` panel: the evidence between ``lo`` and ``hi`` in bins of ``bin_px``, marks as lines."""
    w, h = size
    panel = np.full((h, w, 3), _BACKGROUND, np.uint8)
    top, bottom = 14, h - 16
    to_px = w / (hi - lo)
    if evidence is not None and evidence.window is not None:
        a, b = ((np.array(evidence.window) - lo) * to_px).round().astype(int)
        if b >= 0 and a < w:
            cv2.rectangle(panel, (max(a, 0), top), (min(max(b, a + 1), w - 1), bottom), WINDOW_BGR, -1)
    if evidence is not None and len(evidence.xs):
        bins = max(1, math.ceil((hi - lo) / bin_px))
        counts, edges = np.histogram(evidence.xs, bins=bins, range=(lo, lo + bins * bin_px), weights=evidence.weights)
        peak = counts.max()
        if peak > 0:
            for count, left in zip(counts, edges[:-1]):
                if count <= 0:
                    continue
                x0 = round((left - lo) * to_px)
                x1 = max(x0, round((left + bin_px - lo) * to_px) - 1)
                y0 = bottom - round((bottom - top) * count / peak)
                cv2.rectangle(panel, (x0, min(y0, bottom - 1)), (x1, bottom), (200, 200, 200), -1)
            _text(panel, f"max {peak:.3g}", (w - 70, 11), scale=0.35)
    for x, colour in marks:
        px = round((x - lo) * to_px)
        if 0 <= px < w:
            cv2.line(panel, (px, top), (px, bottom), colour, 1, cv2.LINE_8)
    _text(panel, f"{math.floor(lo + 0.5)}", (2, h - 3), scale=0.35)
    _text(panel, f"{math.floor(hi + 0.5)}", (w - 36, h - 3), scale=0.35)
    if note:
        _text(panel, note, (2, 11), scale=0.35)
    return panel


def _stretch(crop: np.ndarray) -> tuple[np.ndarray, float]:
    lo, hi = np.percentile(crop, (0.5, 99.5)) if crop.size else (0.0, 255.0)
    gain = 255.0 / max(hi - lo, 1.0)
    return np.clip((crop.astype(np.float32) - lo) * gain, 0, 255).astype(np.uint8), gain


def render_overlay(image: np.ndarray, *, camera: CameraModel, detection: Detection, preset: str,
                   view: str | None = None, label_x: float | None = None, label_tilt: float = 0.0,
                   evidence: Evidence | None = None, title: str = "", plumb=None) -> np.ndarray:
    """The overlay picture of one detection (see the module's docstring for its parts).

    Args:
        image: the raw frame, ``(H, W)`` uint8 grey (colour and 16-bit images are converted).
        camera: the frame's camera (scaled to the image; a camera of another aspect ratio is refused).
        detection: what the detector said; its ``x`` is at the middle row of the undistorted frame.
        preset: the preset that detected (``wirenet``, ``gch``, ``gsch``, ``gech``, ``fch``): picks the evidence.
        view: the view whose paper parameters the preset used (default RtoR's).
        label_x: the labelled x (same frame and row as ``detection.x``), drawn in cyan; ``None``: no label.
        label_tilt: the label's ``dx/dy`` in the undistorted frame (the twin's ``tilt`` column).
        evidence: the evidence to show; computed with :func:`compute_evidence` when ``None``.
            Its failure is written into the picture instead of raised.
        title: first line of the header (e.g. the file's path).
        plumb: the ``wirenet`` preset's settings for :func:`compute_evidence` (None: its defaults).

    Returns:
        ``(h, w, 3)`` uint8 in OpenCV's BGR order (write it with ``cv2.imencode``).

    Raises:
        OverlayError: an unusable image, camera or preset.

    Example:
        >>> import numpy as np
        >>> image = np.full((300, 400), 90, np.uint8)
        >>> camera = CameraModel(fx=400.0, fy=400.0, cx=199.5, cy=149.5, width=400, height=300)
        >>> picture = render_overlay(image, camera=camera, detection=Detection(True, 123.0, 1.0), preset="gch")
        >>> picture[HEADER_PX + 149, 123].tolist() == list(DETECTION_BGR)  # the middle row of the frame
        True
    """
    if not isinstance(detection, Detection):
        raise OverlayError(f"detection must be a wirenet.detection.Detection, got {type(detection).__name__}")
    if preset != "wirenet" and preset not in paper.METHODS:
        raise OverlayError(f"preset {preset!r}: choose wirenet or one of {', '.join(paper.METHODS)}")
    if view is not None and view not in paper.VIEWS:
        raise OverlayError(f"view {view!r}: choose one of {', '.join(paper.VIEWS)}")
    if not isinstance(image, np.ndarray) or image.size == 0:
        raise OverlayError(f"image must be a non-empty numpy array, got {getattr(image, 'shape', type(image).__name__)}")
    try:
        gray = to_gray_u8(image, name="image")
    except ValueError as exc:
        raise OverlayError(str(exc)) from None
    height, width = gray.shape
    try:
        camera = camera.for_image(width, height)
    except CameraError as exc:
        raise OverlayError(str(exc)) from None
    if evidence is None:
        try:
            evidence = compute_evidence(gray, camera=camera, preset=preset, view=view, plumb=plumb)
        except Exception as exc:  # noqa: BLE001 -- the picture is still useful without the histogram: say why it is missing
            evidence_note = f"evidence unavailable: {type(exc).__name__}: {exc}"
            evidence = None
        else:
            evidence_note = evidence.what
    else:
        evidence_note = evidence.what
    tilt = evidence.tilt if evidence is not None else 0.0
    y_mid = (height - 1) / 2

    # ---- the zoom around the wire at the middle row: the detection's, else the label's, else the evidence's peak
    if detection.found:
        centre_x = float(detection.x)
    elif label_x is not None and math.isfinite(label_x):
        centre_x = float(label_x)
    elif evidence is not None and len(evidence.xs):
        counts, edges = np.histogram(evidence.xs, bins=max(1, width), range=(-0.5, width - 0.5),
                                     weights=evidence.weights)
        centre_x = float(edges[int(np.argmax(counts))] + 0.5)
    else:
        centre_x = (width - 1) / 2
    cu, cv = camera.distort_pixels(np.array([centre_x]), np.array([y_mid]))
    zw, zh = min(_ZOOM_WIDTH_RAW, width), min(_ZOOM_HEIGHT_RAW, height)
    x0 = int(np.clip(round(float(cu[0]) - zw / 2), 0, width - zw))
    y0 = int(np.clip(round(float(cv[0]) - zh / 2), 0, height - zh))

    # ---- the downscaled frame
    scale = min(1.0, FULL_VIEW_WIDTH / width)
    view_w, view_h = max(1, round(width * scale)), max(1, round(height * scale))
    small = cv2.resize(gray, (view_w, view_h), interpolation=cv2.INTER_AREA) if scale < 1 else gray
    frame = cv2.cvtColor(small, cv2.COLOR_GRAY2BGR)
    sx, sy = view_w / width, view_h / height
    lines = []
    if label_x is not None and math.isfinite(label_x):
        lines.append((float(label_x), float(label_tilt), LABEL_BGR))
    if detection.found:
        lines.append((float(detection.x), tilt, DETECTION_BGR))  # last: drawn on top of the label
    # where the zoom is (drawn first: the lines go on top)
    cv2.rectangle(frame, (int(x0 * sx), int(y0 * sy)), (int((x0 + zw) * sx), int((y0 + zh) * sy)), (0, 200, 255), 1)
    for x, t, colour in lines:
        raw = _line_raw(camera, x, t, height, width)
        # Pixel centres at integers in both frames: raw u sits at (u + 0.5) * s - 0.5 in the view.
        _draw_polyline(frame, (raw + 0.5) * np.array([sx, sy]) - 0.5, colour)

    crop, gain = _stretch(gray[y0:y0 + zh, x0:x0 + zw])
    zoom = cv2.cvtColor(cv2.resize(crop, (zw * ZOOM, zh * ZOOM), interpolation=cv2.INTER_NEAREST), cv2.COLOR_GRAY2BGR)
    for x, t, colour in lines:
        raw = _line_raw(camera, x, t, height, width, step=0.25)
        # only the top and bottom quarters of the zoom: the wire itself must stay visible in between
        band = np.flatnonzero((raw[:, 1] < y0 + zh / 4) | (raw[:, 1] > y0 + 3 * zh / 4))
        pts = (raw - np.array([x0, y0]) + 0.5) * ZOOM - 0.5
        for run in np.split(band, np.flatnonzero(np.diff(band) > 1) + 1) if band.size else []:
            _draw_polyline(zoom, pts[run], colour)

    # ---- the evidence: the whole width under the frame, the zoom's range under the zoom
    marks = [(x, colour) for x, _, colour in lines]
    hist_full = _histogram(evidence, -0.5, width - 0.5, (view_w, _HIST_PX), marks=marks,
                           bin_px=max(1.0, 2 / sx), note=evidence_note)
    zlo = centre_x - zw / 2
    hist_zoom = _histogram(evidence, zlo, zlo + zw, (zw * ZOOM, _HIST_PX), marks=marks, bin_px=0.5,
                           note="x, undistorted frame")

    # ---- compose
    gap = 6
    total_w = view_w + gap + zw * ZOOM
    body_h = max(view_h, zh * ZOOM)
    canvas = np.full((HEADER_PX + body_h + gap + _HIST_PX, total_w, 3), _BACKGROUND, np.uint8)
    canvas[HEADER_PX:HEADER_PX + view_h, :view_w] = frame
    canvas[HEADER_PX:HEADER_PX + zh * ZOOM, view_w + gap:] = zoom
    canvas[HEADER_PX + body_h + gap:, :view_w] = hist_full
    canvas[HEADER_PX + body_h + gap:, view_w + gap:] = hist_zoom
    found = f"x = {detection.x:.2f}" if detection.found else "not found"
    label = "" if label_x is None or not math.isfinite(label_x) else f"   label x = {label_x:.2f}"
    error = f"   |error| = {abs(detection.x - label_x):.2f} px" if detection.found and label else ""
    if title:
        _text(canvas, title[-(view_w // 7):], (4, 16))
    _text(canvas, f"{preset} ({view or 'RtoR'}, camera {camera.name or '?'}): {found}, score {detection.score:.3g}"
                  f"{label}{error}", (4, 36))
    _text(canvas, f"zoom (orange box): x{ZOOM}, contrast x{gain:.1f}", (view_w + gap + 2, 16), scale=0.38,
          colour=(0, 200, 255))
    return canvas


# ----------------------------------------------------------------------------------------------- files
def overlay_name(path: str | os.PathLike, *, preset: str = "", suffix: str = ".jpg") -> str:
    """A safe, unique file name for the overlay of ``path``.

    The readable part is the last two folders and the stem, reduced to ASCII letters, digits and
    ``._-``; a hash of the absolute path keeps same-named files of different folders apart.

    Example:
        >>> a = overlay_name("/data/session1/RtoR/00001.jpg", preset="gch")
        >>> a.startswith("session1_RtoR_00001-gch-") and a.endswith(".jpg")
        True
        >>> a != overlay_name("/other/session1/RtoR/00001.jpg", preset="gch")
        True
    """
    full = os.path.abspath(os.fspath(path))
    digest = hashlib.sha1(os.fsencode(full)).hexdigest()[:10]
    parts = Path(full).parts
    readable = "_".join(list(parts[-3:-1]) + [Path(full).stem])
    ascii_only = unicodedata.normalize("NFKD", readable).encode("ascii", "ignore").decode("ascii")
    safe = re.sub(r"[^A-Za-z0-9._-]+", "_", ascii_only).strip("._-")[:80] or "image"
    tag = re.sub(r"[^A-Za-z0-9]+", "", preset)
    return f"{safe}-{tag}-{digest}{suffix}" if tag else f"{safe}-{digest}{suffix}"


def write_overlay(out_dir: str | os.PathLike, path: str | os.PathLike, image: np.ndarray | None = None, *,
                  camera: CameraModel, detection: Detection, preset: str, view: str | None = None,
                  label_x: float | None = None, label_tilt: float = 0.0, evidence: Evidence | None = None,
                  fmt: str = "jpg", quality: int = 85, plumb=None) -> Path:
    """Render the overlay of ``path`` and write it into ``out_dir`` under :func:`overlay_name`.

    Args:
        out_dir: the folder (created).
        path: the image file the detection belongs to (names the overlay; read when ``image`` is None).
        image: its decoded ``(H, W)`` uint8 frame, if already in memory.
        camera, detection, preset, view, label_x, label_tilt, evidence, plumb: see :func:`render_overlay`.
        fmt: ``jpg`` (small: about 100-200 KB at 4000 x 3000) or ``png``.
        quality: JPEG quality.

    Returns:
        The written file's path.

    Raises:
        wirenet.data.ImageError: ``path`` cannot be read as an image.
        OverlayError: the overlay cannot be made or written; the message names ``path``.

    Example:
        >>> import tempfile, numpy as np
        >>> camera = CameraModel(fx=400.0, fy=400.0, cx=199.5, cy=149.5, width=400, height=300)
        >>> out = write_overlay(tempfile.mkdtemp(), "a b/ü.png", np.full((300, 400), 80, np.uint8),
        ...                     camera=camera, detection=Detection(True, 50.0, 1.0), preset="gch")
        >>> "a_b_u-gch-" in out.name, out.stat().st_size > 0
        (True, True)
    """
    fmt = fmt.lower().lstrip(".")
    if fmt not in ("jpg", "jpeg", "png"):
        raise OverlayError(f"fmt {fmt!r}: choose jpg or png")
    if image is None:
        image = read_gray(path)  # ImageError names the file and the reason
    try:
        picture = render_overlay(image, camera=camera, detection=detection, preset=preset, view=view,
                                 label_x=label_x, label_tilt=label_tilt, evidence=evidence, title=os.fspath(path),
                                 plumb=plumb)
    except OverlayError as exc:
        raise OverlayError(f"{path}: {exc}") from None
    if fmt == "png":
        params = [cv2.IMWRITE_PNG_COMPRESSION, 6]
    else:
        params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
        # 4:4:4: JPEG's default chroma subsampling turns a one-pixel red line into a grey one
        sampling = getattr(cv2, "IMWRITE_JPEG_SAMPLING_FACTOR", None)
        if sampling is not None:
            params += [sampling, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444]
    ok, encoded = cv2.imencode(".png" if fmt == "png" else ".jpg", picture, params)
    if not ok:
        raise OverlayError(f"{path}: OpenCV could not encode the overlay as {fmt}")
    target = Path(out_dir) / overlay_name(path, preset=preset, suffix=".png" if fmt == "png" else ".jpg")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        # bytes through Python, not cv2.imwrite: non-ASCII folders work everywhere
        target.write_bytes(encoded.tobytes())
    except OSError as exc:
        raise OverlayError(f"{target}: cannot write the overlay of {path} ({exc.strerror or exc})") from None
    return target
