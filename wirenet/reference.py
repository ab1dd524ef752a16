"""The paper's pipeline written directly with OpenCV and NumPy, one image at a time.

This is the baseline every later number is compared with and the oracle for the torch engine:
undistort -> (crop the valid region) -> pre-process (GCH, GSCH, GECH or FCH) -> ``cv2.Canny`` ->
``cv2.HoughLinesP`` -> keep the vertical segments -> "Hough averaging" (the mean x inside the
densest 20-px window). Every choice the paper leaves open is a field of :class:`ReferenceParams`,
with the paper's value (Tables III-VIII) as default.

Example:
    >>> import numpy as np
    >>> from wirenet.camera import CameraModel
    >>> image = np.full((300, 400), 100, np.uint8)
    >>> image[:, 200] = 200  # a bright vertical line, one pixel wide
    >>> camera = CameraModel(fx=400.0, fy=400.0, cx=199.5, cy=149.5, width=400, height=300)
    >>> found = detect(image, camera, paper_params("gch", "RtoR"))
    >>> found.found, round(found.x, 1)
    (True, 200.0)

References:
    Hong, Jung, Bae, Song, Kang: *Robust Detection of Extremely Thin Lines Using 0.2mm Piano Wire*,
    sections III.E and IV (pre-processing, Canny, Hough, Hough averaging), Tables III-VIII.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from typing import Any

import cv2
import numpy as np

from wirenet import paper
from wirenet.camera import CameraModel
from wirenet.data import read_gray
from wirenet.detection import Detection

__all__ = [
    "ReferenceParams", "ReferenceDebug", "paper_params", "fft_highpass_numpy", "preprocess", "segments_array",
    "find_segments", "hough_average", "valid_roi", "detect", "detect_file", "FFT_FLAT_RTOL",
]

#: ``fft_highpass_numpy(to_uint8="minmax")`` treats a result as constant (all zeros) when its range
#: ``max - min`` is at most this fraction of the input's peak: the high-pass of a constant image is
#: zero up to FFT round-off (about 3e-16 of the peak, measured up to 4000 x 3000), which min-max
#: scaling would otherwise stretch to 0..255.
FFT_FLAT_RTOL = 1e-11

_FFT_TO_UINT8 = ("minmax", "clip")
_SEGMENT_X = ("middle_row", "midpoint")
_WINDOW_WEIGHT = ("count", "length")


def _check_choice(value: Any, choices: tuple[str, ...], name: str) -> str:
    if not isinstance(value, str) or value.lower() not in {c.lower() for c in choices}:
        raise ValueError(f"{name} must be one of {', '.join(choices)}; got {value!r}")
    return next(c for c in choices if c.lower() == value.lower())


def _check_int(value: Any, name: str, *, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_number(value: Any, name: str, *, minimum: float, maximum: float = math.inf,
                  below_maximum: bool = False, above_minimum: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    too_low = value <= minimum if above_minimum else value < minimum
    too_high = value >= maximum if below_maximum else value > maximum
    if not math.isfinite(value) or too_low or too_high:
        lo = "(" if above_minimum else "["
        hi = ")" if below_maximum else "]"
        raise ValueError(f"{name} must be a finite number in {lo}{minimum}, {maximum}{hi}, got {value!r}")
    return value


def _check_kernel(kernel: Any, name: str) -> tuple[tuple[float, ...], ...]:
    try:
        array = np.asarray(kernel, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a 2-D array of numbers, got {kernel!r}") from None
    if array.ndim != 2 or array.size == 0 or not np.isfinite(array).all():
        raise ValueError(f"{name} must be a non-empty 2-D array of finite numbers, got shape {array.shape}")
    return tuple(tuple(float(v) for v in row) for row in array)


@dataclasses.dataclass(frozen=True)
class ReferenceParams:
    """Every parameter of the paper's pipeline; the defaults are the paper's GCH values for RtoR.

    Build the paper's presets with :func:`paper_params`; construct directly (or use
    ``dataclasses.replace``) to change single choices.

    Attributes:
        method: ``"gch"``, ``"gsch"``, ``"gech"`` or ``"fch"`` (Table I).
        gaussian_ksize: side of the ``cv2.GaussianBlur`` kernel (sigma 0) applied first; ``0``
            means no blur; ``None`` takes the paper's for the method (5, 7, 5, none).
        sharpen_kernel: the ``filter2D`` kernel of GSCH (the paper's "centre pixel 5").
        emboss_kernel: the ``filter2D`` kernel of GECH.
        fourier_radius: FCH's high-pass mask radius in frequency bins; ``None`` takes the paper's
            RtoR value (200) for ``fch`` and stays ``None`` for the other methods.
        fft_to_uint8: how FCH brings the high-passed magnitude to 8 bits (see
            :func:`fft_highpass_numpy`).
        canny_low, canny_high: ``cv2.Canny`` thresholds (Table VII).
        hough_rho, hough_theta: ``cv2.HoughLinesP`` resolution (1 px, 1 degree).
        hough_threshold, min_line_length, max_line_gap: ``cv2.HoughLinesP`` (Table VIII), at
            4000 px width when ``scale_lengths_with_width``.
        vertical_tolerance_deg: a segment is vertical when its angle from the vertical,
            ``atan2(|dx|, |dy|)``, is at most this many degrees. The paper only says "vertical";
            5 degrees admits a camera roll of a few degrees.
        segment_x: the x each vertical segment contributes to the averaging: ``"midpoint"``
            (``(x1 + x2) / 2``, the paper's "x-coordinates of the lines") or ``"middle_row"``
            (its line's x extrapolated to the image's middle row ``(H - 1) / 2``). The midpoint is
            the default: extrapolation multiplies the integer rounding of HoughLinesP's endpoints
            (a 150-px segment's slope is known to 1/150) by the distance to the middle row, which
            put the paper's GCH 3 px off on clean full-size twin frames.
        window_px: width of the averaging window (the paper's 20 px at 4000 px width).
        window_weight: which window wins: ``"count"`` (the most segments, the paper's) or
            ``"length"`` (the longest in total: on synthetic frames FCH's wrap-around border
            breaks into many short vertical segments that can outnumber a wire found as two
            long ones).
        crop_roi: run steps 2-4 on the inner rectangle of valid pixels of the undistorted frame
            (see :func:`valid_roi`) so that the black border never makes edges. Coordinates are
            always reported in the uncropped frame.
        scale_lengths_with_width: scale ``min_line_length``, ``max_line_gap``, ``window_px``,
            ``hough_threshold`` (it counts pixels along a line) and ``fourier_radius`` by
            ``width / 4000`` (see :meth:`for_width`), so that one preset runs on downscaled images.
        min_segments: how many segments the densest window must hold to report a wire; the paper
            reports one whenever any vertical segment exists (1).
    """

    method: str = "gch"
    gaussian_ksize: int | None = None
    sharpen_kernel: tuple[tuple[float, ...], ...] = paper.SHARPEN_KERNEL
    emboss_kernel: tuple[tuple[float, ...], ...] = paper.EMBOSS_KERNEL
    fourier_radius: int | None = None
    fft_to_uint8: str = "clip"
    canny_low: float = float(paper.CANNY_THRESHOLDS[0])
    canny_high: float = float(paper.CANNY_THRESHOLDS[1])
    hough_rho: float = 1.0
    hough_theta: float = math.pi / 180
    hough_threshold: int = paper.HOUGH_THRESHOLD
    min_line_length: int = paper.HOUGH_MIN_LINE_LENGTH["RtoR"]
    max_line_gap: int = paper.HOUGH_MAX_LINE_GAP
    vertical_tolerance_deg: float = 5.0
    segment_x: str = "midpoint"
    window_px: float = float(paper.AVERAGING_WINDOW_PX)
    window_weight: str = "count"
    crop_roi: bool = True
    scale_lengths_with_width: bool = True
    min_segments: int = 1

    def __post_init__(self) -> None:
        def put(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        method = _check_choice(self.method, paper.METHODS, "method")
        put("method", method)
        if self.gaussian_ksize is None:
            put("gaussian_ksize", paper.GAUSSIAN_KSIZE.get(method, 0))
        else:
            ksize = _check_int(self.gaussian_ksize, "gaussian_ksize", minimum=0)
            if ksize and ksize % 2 == 0:
                raise ValueError(f"gaussian_ksize must be odd (or 0 for no blur), got {ksize}")
            put("gaussian_ksize", ksize)
        put("sharpen_kernel", _check_kernel(self.sharpen_kernel, "sharpen_kernel"))
        put("emboss_kernel", _check_kernel(self.emboss_kernel, "emboss_kernel"))
        if self.fourier_radius is None:
            put("fourier_radius", paper.FOURIER_MASK_RADIUS["RtoR"] if method == "fch" else None)
        else:
            put("fourier_radius", _check_int(self.fourier_radius, "fourier_radius", minimum=0))
        put("fft_to_uint8", _check_choice(self.fft_to_uint8, _FFT_TO_UINT8, "fft_to_uint8"))
        put("canny_low", _check_number(self.canny_low, "canny_low", minimum=0.0))
        put("canny_high", _check_number(self.canny_high, "canny_high", minimum=0.0))
        put("hough_rho", _check_number(self.hough_rho, "hough_rho", minimum=0.0, above_minimum=True))
        put("hough_theta", _check_number(self.hough_theta, "hough_theta", minimum=0.0, maximum=math.pi,
                                         above_minimum=True))
        put("hough_threshold", _check_int(self.hough_threshold, "hough_threshold", minimum=1))
        put("min_line_length", _check_int(self.min_line_length, "min_line_length", minimum=0))
        put("max_line_gap", _check_int(self.max_line_gap, "max_line_gap", minimum=0))
        put("vertical_tolerance_deg", _check_number(self.vertical_tolerance_deg, "vertical_tolerance_deg",
                                                    minimum=0.0, maximum=90.0, below_maximum=True))
        put("segment_x", _check_choice(self.segment_x, _SEGMENT_X, "segment_x"))
        put("window_px", _check_number(self.window_px, "window_px", minimum=0.0))
        put("window_weight", _check_choice(self.window_weight, _WINDOW_WEIGHT, "window_weight"))
        for name in ("crop_roi", "scale_lengths_with_width"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
            put(name, bool(getattr(self, name)))
        put("min_segments", _check_int(self.min_segments, "min_segments", minimum=1))

    def for_width(self, width: int) -> "ReferenceParams":
        """These parameters for an image ``width`` pixels wide, with the scaling applied and switched off.

        With ``scale_lengths_with_width`` the paper's pixel lengths at 4000 px width become
        ``round(value * width / 4000)`` (Python's rounding, half to even): ``min_line_length``,
        ``max_line_gap`` and ``fourier_radius`` (at least 0) and ``hough_threshold`` (at least 1);
        ``window_px`` is scaled without rounding. Without it, the parameters are returned as they are.

        Notes:
            The Fourier radius is scaled for the same reason as the lengths: it is a frequency
            bin, and bin ``r`` of a ``W``-wide spectrum is a wavelength of ``W / r`` pixels. Scaling
            ``r`` with ``W`` keeps the cut-off wavelength in pixels (20 px for the paper's RtoR
            radius), so a wire drawn one or two pixels wide survives the high-pass at any width;
            at 400 px width the unscaled radius (200 bins) would keep only wavelengths under 2 px
            and erase it. Kernel sizes (Gaussian, Sobel) are pixel-scale and are not scaled.

        Example:
            >>> p = paper_params("fch", "RtoR").for_width(400)
            >>> p.min_line_length, p.max_line_gap, p.hough_threshold, p.window_px, p.fourier_radius
            (15, 1, 10, 2.0, 20)
        """
        _check_int(width, "width", minimum=1)
        if not self.scale_lengths_with_width:
            return self
        scale = width / paper.PAPER_IMAGE_SIZE[0]
        return dataclasses.replace(
            self,
            hough_threshold=max(1, round(self.hough_threshold * scale)),
            min_line_length=round(self.min_line_length * scale),
            max_line_gap=round(self.max_line_gap * scale),
            window_px=self.window_px * scale,
            fourier_radius=None if self.fourier_radius is None else round(self.fourier_radius * scale),
            scale_lengths_with_width=False,
        )


def paper_params(method: str, view: str = "RtoR", **overrides: Any) -> ReferenceParams:
    """The paper's parameters for one method and view (Tables III-VIII), with optional overrides.

    Args:
        method: ``"gch"``, ``"gsch"``, ``"gech"`` or ``"fch"`` (any case).
        view: ``"LtoL"``, ``"LtoR"``, ``"RtoL"`` or ``"RtoR"``: picks the minimum line length
            (Table VIII) and, for FCH, the Fourier mask radius (Table VI).
        **overrides: any :class:`ReferenceParams` field.

    Example:
        >>> p = paper_params("fch", "LtoR")
        >>> p.fourier_radius, p.min_line_length, p.gaussian_ksize
        (40, 160, 0)
    """
    method = _check_choice(method, paper.METHODS, "method")
    view = _check_choice(view, paper.VIEWS, "view")
    known = {f.name for f in dataclasses.fields(ReferenceParams)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise TypeError(f"paper_params: unknown parameter(s) {', '.join(unknown)}; "
                        f"ReferenceParams has {', '.join(sorted(known))}")
    values: dict[str, Any] = {
        "method": method,
        "gaussian_ksize": paper.GAUSSIAN_KSIZE.get(method, 0),
        "fourier_radius": paper.FOURIER_MASK_RADIUS[view] if method == "fch" else None,
        "min_line_length": paper.HOUGH_MIN_LINE_LENGTH[view],
    }
    values.update(overrides)
    return ReferenceParams(**values)


def _check_gray_u8(image: Any, name: str) -> np.ndarray:
    if not isinstance(image, np.ndarray):
        raise TypeError(f"{name} must be a numpy array of shape (H, W), dtype uint8; got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise TypeError(f"{name} must have dtype uint8 (8-bit grey), got {image.dtype}")
    if image.ndim != 2:
        raise ValueError(f"{name} must have shape (H, W) (one grey channel), got {image.shape}")
    if image.size == 0:
        raise ValueError(f"{name} is empty: shape {image.shape}")
    return image


def fft_highpass_numpy(image_u8: np.ndarray, radius: int, *, to_uint8: str = "clip") -> np.ndarray:
    """FCH's pre-processing: remove the frequencies within ``radius`` bins of DC, back to 8 bits.

    Args:
        image_u8: ``(H, W)`` uint8 grey image.
        radius: mask radius in frequency bins; every bin with
            ``(y - H // 2)^2 + (x - W // 2)^2 <= radius^2`` of the ``fftshift``-ed spectrum is zeroed
            (radius 0 removes DC only, i.e. the mean).
        to_uint8: ``"minmax"``: ``(back - min) / (max - min) * 255``, rounded half to even
            (``np.rint``); all zeros when ``max - min <= FFT_FLAT_RTOL * image_u8.max()``.
            ``"clip"``: ``clip(rint(back), 0, 255)``.

    Returns:
        ``(H, W)`` uint8: the magnitude of the inverse transform, brought to 8 bits.

    Notes:
        ``back = |ifft2(ifftshift(fftshift(fft2(image)) * mask))|`` in float64 with NumPy's FFT,
        as the paper did. The magnitude of a high-passed image is small (the mean is gone), so
        "clip" leaves a dark image; min-max scaling, the common recipe, stretches it to the full
        range. The paper does not say which it used; "clip" is our default, because the stretch
        cannot be what the paper ran: on a flat frame with noise of 2 grey levels,
        ``cv2.Canny(img, 1, 100)`` marks about 37 % of the min-max output's pixels (and none of
        the "clip" output's), which leaves no room for FCH's 99 % detection rates in LtoL; and a
        brightness-dependent output is what the paper blames for FCH's collapse in the dark
        session 3. A torch version must follow these semantics exactly, the flat tolerance included.

    Example:
        >>> image = np.zeros((8, 8), np.uint8)
        >>> image[:, 4] = 255
        >>> fft_highpass_numpy(image, 0, to_uint8="minmax")[0]  # |image - mean|, stretched to 0..255
        array([  0,   0,   0,   0, 255,   0,   0,   0], dtype=uint8)
        >>> fft_highpass_numpy(image, 0, to_uint8="clip")[0]
        array([ 32,  32,  32,  32, 223,  32,  32,  32], dtype=uint8)
    """
    image = _check_gray_u8(image_u8, "image_u8")
    radius = _check_int(radius, "radius", minimum=0)
    to_uint8 = _check_choice(to_uint8, _FFT_TO_UINT8, "to_uint8")
    height, width = image.shape
    spectrum = np.fft.fftshift(np.fft.fft2(image.astype(np.float64)))
    yy, xx = np.ogrid[:height, :width]
    spectrum[(yy - height // 2) ** 2 + (xx - width // 2) ** 2 <= radius * radius] = 0
    back = np.abs(np.fft.ifft2(np.fft.ifftshift(spectrum)))
    if to_uint8 == "clip":
        return np.clip(np.rint(back), 0, 255).astype(np.uint8)
    lo, hi = back.min(), back.max()
    if hi - lo <= FFT_FLAT_RTOL * float(image.max()):
        return np.zeros(image.shape, np.uint8)
    return np.rint((back - lo) / (hi - lo) * 255).astype(np.uint8)


def preprocess(undistorted_u8: np.ndarray, params: ReferenceParams) -> np.ndarray:
    """Step 2: the method's pre-processing of an undistorted ``(H, W)`` uint8 image.

    ``cv2.GaussianBlur(img, (k, k), 0)`` when ``params.gaussian_ksize`` is not 0, then
    GCH: nothing more; GSCH: ``cv2.filter2D(img, -1, sharpen_kernel)``; GECH:
    ``cv2.filter2D(img, -1, emboss_kernel)`` (kernels as float32); FCH:
    :func:`fft_highpass_numpy` with ``fourier_radius``. No length scaling happens here:
    pass ``params.for_width(...)`` to scale the Fourier radius.

    Returns:
        ``(H, W)`` uint8.
    """
    image = _check_gray_u8(undistorted_u8, "undistorted_u8")
    if params.gaussian_ksize:
        image = cv2.GaussianBlur(image, (params.gaussian_ksize, params.gaussian_ksize), 0)
    if params.method == "gsch":
        image = cv2.filter2D(image, -1, np.asarray(params.sharpen_kernel, np.float32))
    elif params.method == "gech":
        image = cv2.filter2D(image, -1, np.asarray(params.emboss_kernel, np.float32))
    elif params.method == "fch":
        image = fft_highpass_numpy(image, params.fourier_radius, to_uint8=params.fft_to_uint8)
    return image


def segments_array(lines: np.ndarray | None) -> np.ndarray:
    """``cv2.HoughLinesP``'s result as an ``(N, 4)`` int32 array of ``x1, y1, x2, y2``.

    OpenCV 4.x returns ``(N, 1, 4)`` or ``None`` when nothing is found; 5.x returns ``(N, 4)``
    (``(0, 4)`` when empty). Both, and plain ``(N, 4)`` sequences, are accepted.

    Example:
        >>> segments_array(None).shape
        (0, 4)
        >>> segments_array(np.array([[[1, 2, 3, 4]]], np.int32)).tolist()
        [[1, 2, 3, 4]]
    """
    if lines is None:
        return np.zeros((0, 4), np.int32)
    try:
        array = np.asarray(lines)
    except ValueError:
        raise ValueError("lines must be an (N, 4) or (N, 1, 4) array (cv2.HoughLinesP), "
                         "got a ragged sequence") from None
    if array.size == 0 and array.ndim <= 3:
        return np.zeros((0, 4), np.int32)
    if array.ndim == 3 and array.shape[1:] == (1, 4):
        array = array[:, 0, :]
    if array.ndim != 2 or array.shape[1] != 4:
        raise ValueError(f"lines must have shape (N, 4) or (N, 1, 4) (cv2.HoughLinesP), got {array.shape}")
    if not np.issubdtype(array.dtype, np.integer):
        if not np.issubdtype(array.dtype, np.number) or not np.isfinite(array).all() \
                or (array != np.round(array)).any():
            raise ValueError("lines must hold integer pixel coordinates")
    return np.ascontiguousarray(array, dtype=np.int32)


def _edges_and_segments(undistorted_u8: np.ndarray, params: ReferenceParams) -> tuple[np.ndarray, np.ndarray,
                                                                                        np.ndarray]:
    preprocessed = preprocess(undistorted_u8, params)
    edges = cv2.Canny(preprocessed, params.canny_low, params.canny_high)
    lines = cv2.HoughLinesP(edges, params.hough_rho, params.hough_theta, params.hough_threshold,
                            minLineLength=params.min_line_length, maxLineGap=params.max_line_gap)
    return preprocessed, edges, segments_array(lines)


def find_segments(undistorted_u8: np.ndarray, params: ReferenceParams) -> np.ndarray:
    """Steps 2-4: pre-process, ``cv2.Canny``, ``cv2.HoughLinesP`` on one undistorted image.

    Args:
        undistorted_u8: ``(H, W)`` uint8, already undistorted (and cropped, if wanted).
        params: the pipeline's parameters; lengths are scaled to this image's width when
            ``params.scale_lengths_with_width``.

    Returns:
        ``(N, 4)`` int32 segments ``x1, y1, x2, y2`` in this image's pixel coordinates.
    """
    image = _check_gray_u8(undistorted_u8, "undistorted_u8")
    return _edges_and_segments(image, params.for_width(image.shape[1]))[2]


@dataclasses.dataclass(frozen=True)
class _Averaging:
    detection: Detection
    vertical: np.ndarray  # (N,) bool
    xs: np.ndarray  # (V,) float64, one per vertical segment, in segment order
    window: tuple[float, float] | None  # the chosen window [lo, lo + width]


def _hough_average(segments: Any, image_height: int, image_width: int, params: ReferenceParams) -> _Averaging:
    segs = segments_array(segments).astype(np.float64)
    x1, y1, x2, y2 = segs.T
    dx, dy = x2 - x1, y2 - y1
    vertical = np.degrees(np.arctan2(np.abs(dx), np.abs(dy))) <= params.vertical_tolerance_deg
    if params.segment_x == "midpoint":
        xs = (x1 + x2) / 2
    else:
        # A vertical segment with dy == 0 is a single point (tolerance < 90 degrees): its x is x1.
        middle_row = (image_height - 1) / 2
        slope = np.divide(dx, dy, out=np.zeros_like(dx), where=dy != 0)
        xs = x1 + (middle_row - y1) * slope
    xs = xs[vertical]
    if xs.size == 0:
        return _Averaging(Detection.none(), vertical, xs, None)
    window = params.for_width(image_width).window_px
    order = np.argsort(xs, kind="stable")
    ordered = xs[order]
    # A segment's length is its extent along its major axis, as HoughLinesP's minLineLength
    # measures it: an integer, so that sums and their ties are exact.
    lengths = np.maximum(np.abs(dx), np.abs(dy))[vertical][order]
    # The best window [x_i, x_i + window] starts at a data point (more points never hurt).
    starts = np.arange(ordered.size)
    ends = np.searchsorted(ordered, ordered + window, side="right")
    counts = ends - starts
    cumulative = np.concatenate([[0.0], np.cumsum(lengths)])
    totals = cumulative[ends] - cumulative[starts]
    primary, secondary = (counts, totals) if params.window_weight == "count" else (totals, counts)
    candidates = np.flatnonzero(primary == primary.max())
    start = int(candidates[int(np.argmax(secondary[candidates]))])  # argmax: the first, i.e. leftmost
    members = ordered[start:ends[start]]
    in_window = int(counts[start])
    score = float(primary[start])
    if in_window < params.min_segments:
        detection = Detection.none(score=score)
    else:
        detection = Detection(True, float(members.mean()), score)
    return _Averaging(detection, vertical, xs, (float(ordered[start]), float(ordered[start]) + window))


def hough_average(segments: Any, *, image_height: int, image_width: int, params: ReferenceParams) -> Detection:
    """Steps 5-6: the paper's "Hough averaging" of ``cv2.HoughLinesP`` segments.

    Args:
        segments: ``(N, 4)`` or ``(N, 1, 4)`` ``x1, y1, x2, y2`` (or ``None``), in the coordinates
            the reported x should have (the uncropped undistorted frame).
        image_height: height of that frame; its middle row ``(H - 1) / 2`` is where x is measured.
        image_width: width of that frame; scales the window when ``params.scale_lengths_with_width``.
        params: ``vertical_tolerance_deg``, ``segment_x``, ``window_px``, ``window_weight``,
            ``min_segments``.

    Returns:
        :class:`Detection`: ``x`` is the mean of the segments' x inside the densest window;
        ``score`` the number of segments in it (``window_weight="count"``) or their total length
        (``"length"``; a segment's length is ``max(|dx|, |dy|)``, the extent ``minLineLength``
        tests); ``found`` when the window holds at least ``params.min_segments``
        segments (so by default whenever a vertical segment exists, as in the paper).

    Notes:
        1. Keep the segments whose angle from the vertical, ``atan2(|dx|, |dy|)``, is at most
           ``vertical_tolerance_deg``.
        2. Each contributes one x (``segment_x``): by default its midpoint's.
        3. Among the closed windows ``[x_i, x_i + window_px]`` that start at one of those x, take
           the one holding the most segments (``window_weight="count"``, the paper's "most
           x-coordinates"); on ties, the one whose segments are longer in total, then the leftmost.
           With ``window_weight="length"`` the total length decides first and the count breaks ties.
        4. Report the plain (unweighted) mean of the x inside that window.

    Example:
        >>> segs = np.array([[100, 0, 100, 299], [104, 0, 104, 299], [300, 0, 300, 299], [10, 50, 200, 60]])
        >>> hough_average(segs, image_height=300, image_width=4000, params=ReferenceParams())
        Detection(found=True, x=102.0, score=2.0)
    """
    _check_int(image_height, "image_height", minimum=1)
    _check_int(image_width, "image_width", minimum=1)
    return _hough_average(segments, image_height, image_width, params).detection


def valid_roi(camera: CameraModel, width: int, height: int) -> tuple[int, int, int, int]:
    """The inner rectangle of valid pixels of ``cv2.undistort(img, K, D)`` for a ``width x height`` image.

    Args:
        camera: the camera (scaled to the image with :meth:`CameraModel.for_image`).
        width, height: the image size.

    Returns:
        ``(x, y, w, h)`` like OpenCV's ``Rect``: columns ``x .. x + w - 1``, rows ``y .. y + h - 1``.

    Raises:
        ValueError: no valid rectangle (the camera maps the whole frame outside the image), or
            invalid pixels in the middle of the frame (use ``crop_roi=False``).

    Notes:
        A pixel is valid when undistorting an all-white image leaves it white (255), i.e. the
        remap's black border does not darken it by half a grey level or more. Starting from the
        whole frame, the side whose edge line has the largest fraction of invalid pixels moves in
        by one until no invalid pixel is left; then every side moves back out while it can without
        taking in an invalid pixel (greedy and deterministic; the result cannot grow by one pixel
        on any side). The paper's cameras at 4000 x 3000 (and scaled) have no invalid pixel in the
        same-K frame (their barrel distortion maps the whole frame inside the sensor), so the crop
        is the whole frame for them; pincushion distortion (k1 > 0) gives black corners that the
        crop removes.
    """
    _check_int(width, "width", minimum=1)
    _check_int(height, "height", minimum=1)
    return _valid_roi(camera.for_image(width, height), int(width), int(height))


@functools.lru_cache(maxsize=16)
def _valid_roi(camera: CameraModel, width: int, height: int) -> tuple[int, int, int, int]:
    white = np.full((height, width), 255, np.uint8)
    return roi_of_valid_pixels(cv2.undistort(white, camera.K, camera.dist_coeffs) != 255, name=camera.name)


def roi_of_valid_pixels(invalid: np.ndarray, *, name: str | None = None) -> tuple[int, int, int, int]:
    """The rectangle :func:`valid_roi` keeps, from the ``(H, W)`` bool mask of invalid pixels.

    The mask is the undistorted all-white frame's pixels that are not 255 (any implementation of
    ``cv2.undistort`` that is bit-exact gives the same rectangle: the torch engine feeds it
    :func:`wirenet.ops.undistort.undistort`'s). See :func:`valid_roi`'s Notes for the rule.
    """
    height, width = invalid.shape
    if not invalid.any():
        return 0, 0, width, height
    table = np.zeros((height + 1, width + 1), np.int64)  # summed-area table of invalid pixels
    table[1:, 1:] = invalid.cumsum(axis=0, dtype=np.int64).cumsum(axis=1)

    def count(x0: int, y0: int, x1: int, y1: int) -> int:  # invalid pixels in [x0, x1) x [y0, y1)
        return int(table[y1, x1] - table[y0, x1] - table[y1, x0] + table[y0, x0])

    x0, y0, x1, y1 = 0, 0, width, height
    while count(x0, y0, x1, y1):
        rows, cols = y1 - y0, x1 - x0
        fractions = (count(x0, y0, x0 + 1, y1) / rows, count(x1 - 1, y0, x1, y1) / rows,
                     count(x0, y0, x1, y0 + 1) / cols, count(x0, y1 - 1, x1, y1) / cols)
        side = int(np.argmax(fractions))
        if fractions[side] == 0:
            raise ValueError(f"camera {name or '(unnamed)'}: the undistorted {width} x {height} frame has "
                             f"invalid pixels away from its border; use crop_roi=False")
        if side == 0:
            x0 += 1
        elif side == 1:
            x1 -= 1
        elif side == 2:
            y0 += 1
        else:
            y1 -= 1
        if x0 >= x1 or y0 >= y1:
            raise ValueError(f"camera {name or '(unnamed)'}: no valid pixels in the undistorted "
                             f"{width} x {height} frame")
    # A side moved in early may have become movable out again once the others moved in: regrow.
    grown = True
    while grown:
        grown = False
        if x0 > 0 and not count(x0 - 1, y0, x0, y1):
            x0, grown = x0 - 1, True
        if x1 < width and not count(x1, y0, x1 + 1, y1):
            x1, grown = x1 + 1, True
        if y0 > 0 and not count(x0, y0 - 1, x1, y0):
            y0, grown = y0 - 1, True
        if y1 < height and not count(x0, y1, x1, y1 + 1):
            y1, grown = y1 + 1, True
    return x0, y0, x1 - x0, y1 - y0


@dataclasses.dataclass(frozen=True, eq=False)
class ReferenceDebug:
    """What :func:`detect` saw on the way (``return_debug=True``).

    Attributes:
        undistorted: ``(H, W)`` uint8, ``cv2.undistort(raw, K, D)`` (uncropped).
        roi: ``(x, y, w, h)`` of the crop steps 2-4 ran on (the whole frame without ``crop_roi``).
        preprocessed, edges: ``(h, w)`` uint8 in the cropped frame.
        segments: ``(N, 4)`` int32 ``HoughLinesP`` segments in the uncropped frame.
        vertical: ``(N,)`` bool, which segments passed the vertical test.
        xs: ``(V,)`` float64, the x each vertical segment contributed.
        histogram: ``(W,)`` int64, ``histogram[c]`` = how many ``xs`` lie in ``[c - 0.5, c + 0.5)``
            (x outside the frame are not counted).
        window: ``(lo, hi)`` of the densest window, or ``None`` without vertical segments.
        params: the parameters after :meth:`ReferenceParams.for_width`.
    """

    undistorted: np.ndarray
    roi: tuple[int, int, int, int]
    preprocessed: np.ndarray
    edges: np.ndarray
    segments: np.ndarray
    vertical: np.ndarray
    xs: np.ndarray
    histogram: np.ndarray
    window: tuple[float, float] | None
    params: ReferenceParams


def _raw_to_gray(raw_u8: Any) -> np.ndarray:
    if not isinstance(raw_u8, np.ndarray):
        raise TypeError(f"raw_u8 must be a numpy array (H, W) or (H, W, 3), got {type(raw_u8).__name__}")
    if raw_u8.dtype != np.uint8:
        raise TypeError(f"raw_u8 must have dtype uint8, got {raw_u8.dtype} (bring 16-bit images to 8 bits first, "
                        f"e.g. with wirenet.data.read_gray)")
    if raw_u8.ndim == 3 and raw_u8.shape[2] == 1:
        raw_u8 = raw_u8[:, :, 0]
    elif raw_u8.ndim == 3 and raw_u8.shape[2] == 3:
        if raw_u8.size == 0:
            raise ValueError(f"raw_u8 is empty: shape {raw_u8.shape}")
        raw_u8 = cv2.cvtColor(raw_u8, cv2.COLOR_BGR2GRAY)
    elif raw_u8.ndim != 2:
        raise ValueError(f"raw_u8 must have shape (H, W) (grey) or (H, W, 3) (BGR), got {raw_u8.shape}")
    return _check_gray_u8(np.ascontiguousarray(raw_u8), "raw_u8")


def detect(raw_u8: np.ndarray, camera: CameraModel, params: ReferenceParams, *,
           return_debug: bool = False) -> Detection | tuple[Detection, ReferenceDebug]:
    """The paper's whole pipeline on one raw (distorted) image.

    Args:
        raw_u8: ``(H, W)`` grey or ``(H, W, 3)`` BGR (converted with ``cv2.COLOR_BGR2GRAY``), uint8.
        camera: the camera that took it; scaled to the image's size (or refused when the aspect
            ratio differs) by :meth:`CameraModel.for_image`.
        params: from :func:`paper_params` or :class:`ReferenceParams`.
        return_debug: also return a :class:`ReferenceDebug`.

    Returns:
        :class:`Detection` with ``x`` at the middle row of the uncropped frame of
        ``cv2.undistort(raw, K, D)`` (contract 3), in this image's pixels; with ``return_debug``,
        ``(detection, debug)``.

    Raises:
        TypeError, ValueError: a bad image (the message names what is wrong).
        wirenet.camera.CameraError: a camera whose aspect ratio differs from the image's.
    """
    gray = _raw_to_gray(raw_u8)
    if not isinstance(params, ReferenceParams):
        raise TypeError(f"params must be a ReferenceParams (see paper_params), got {type(params).__name__}")
    if not isinstance(camera, CameraModel):
        raise TypeError(f"camera must be a CameraModel, got {type(camera).__name__}")
    height, width = gray.shape
    camera = camera.for_image(width, height)
    params = params.for_width(width)
    undistorted = cv2.undistort(gray, camera.K, camera.dist_coeffs)
    roi = valid_roi(camera, width, height) if params.crop_roi else (0, 0, width, height)
    x0, y0, roi_w, roi_h = roi
    preprocessed, edges, segments = _edges_and_segments(undistorted[y0:y0 + roi_h, x0:x0 + roi_w], params)
    segments = segments + np.array([x0, y0, x0, y0], np.int32)
    averaging = _hough_average(segments, height, width, params)
    if not return_debug:
        return averaging.detection
    histogram = np.histogram(averaging.xs, bins=width, range=(-0.5, width - 0.5))[0]
    return averaging.detection, ReferenceDebug(
        undistorted=undistorted, roi=roi, preprocessed=preprocessed, edges=edges, segments=segments,
        vertical=averaging.vertical, xs=averaging.xs, histogram=histogram, window=averaging.window, params=params)


def detect_file(path: str | os.PathLike, camera: CameraModel, params: ReferenceParams) -> Detection:
    """:func:`detect` on an image file, decoded to 8-bit grey by :func:`wirenet.data.read_gray`.

    Raises:
        wirenet.data.ImageError: missing, unreadable, truncated or non-image files (a ``ValueError``
            whose message names the file and the reason).
    """
    return detect(read_gray(path), camera, params)
