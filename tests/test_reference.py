import dataclasses
import math

import cv2
import numpy as np
import pytest
import skimage.data
from hypothesis import given, settings
from hypothesis import strategies as st

from wirenet import paper
from wirenet.camera import CameraError, CameraModel
from wirenet.data import ImageError
from wirenet.detection import Detection
from wirenet.reference import (
    ReferenceDebug, ReferenceParams, detect, detect_file, fft_highpass_numpy, find_segments, hough_average,
    paper_params, preprocess, segments_array, valid_roi,
)
from budget import examples

# --------------------------------------------------------------------------- references


def _reference_paper_script(raw, camera, method, view):
    """The paper's pipeline as a plain script: straight cv2 calls, loops for the averaging, no crop."""
    height, width = raw.shape
    undistorted = cv2.undistort(raw, camera.K, camera.dist_coeffs)
    scale = width / 4000
    if method == "gch":
        image = cv2.GaussianBlur(undistorted, (5, 5), 0)
    elif method == "gsch":
        image = cv2.filter2D(cv2.GaussianBlur(undistorted, (7, 7), 0), -1,
                             np.array([[0, -1, 0], [-1, 5, -1], [0, -1, 0]], np.float32))
    elif method == "gech":
        image = cv2.filter2D(cv2.GaussianBlur(undistorted, (5, 5), 0), -1,
                             np.array([[-5, -4, 0], [-4, -2, 4], [0, 4, 5]], np.float32))
    else:
        radius = {"LtoL": 500, "LtoR": 40, "RtoL": 400, "RtoR": 200}[view]
        image = _reference_fft_highpass(undistorted, round(radius * scale), "clip")
    edges = cv2.Canny(image, 1, 100)
    min_length = {"LtoL": 50, "LtoR": 160, "RtoL": 50, "RtoR": 150}[view]
    lines = cv2.HoughLinesP(edges, 1, np.pi / 180, max(1, round(100 * scale)),
                            minLineLength=round(min_length * scale), maxLineGap=round(10 * scale))
    lines = [] if lines is None else np.asarray(lines).reshape(-1, 4).tolist()
    return _reference_hough_average(lines, height, 20 * scale)


def _reference_hough_average(lines, height, window, *, tolerance_deg=5.0, by_length=False, midpoint=True):
    """Brute force: every window that starts at a segment's x, compared one by one."""
    middle = (height - 1) / 2
    points = []  # (the segment's x, its length)
    for x1, y1, x2, y2 in lines:
        if math.degrees(math.atan2(abs(x2 - x1), abs(y2 - y1))) <= tolerance_deg:
            x = (x1 + x2) / 2 if midpoint else (x1 if y1 == y2 else x1 + (middle - y1) * (x2 - x1) / (y2 - y1))
            points.append((x, max(abs(x2 - x1), abs(y2 - y1))))
    best_key, best = None, None
    for start, _ in points:
        members = [(x, length) for x, length in points if start <= x <= start + window]
        count, total = len(members), sum(length for _, length in members)
        key = (total, count, -start) if by_length else (count, total, -start)
        if best_key is None or key > best_key:
            best_key, best = key, members
    if best is None:
        return Detection.none()
    return Detection(True, sum(x for x, _ in best) / len(best), float(best_key[0]))


def _reference_fft_highpass(image, radius, to_uint8):
    """The high-pass written without fftshift: the mask in NumPy's native frequency order."""
    height, width = image.shape
    spectrum = np.fft.fft2(image.astype(np.float64))
    ky = (np.arange(height) + height // 2) % height - height // 2  # signed offset from the shifted centre
    kx = (np.arange(width) + width // 2) % width - width // 2
    removed = ky[:, None] ** 2 + kx[None, :] ** 2 <= radius ** 2
    back = np.abs(np.fft.ifft2(np.where(removed, 0, spectrum)))
    if to_uint8 == "clip":
        return np.clip(np.rint(back), 0, 255).astype(np.uint8)
    if back.max() - back.min() <= 1e-11 * float(image.max()):  # FFT round-off of a constant image
        return np.zeros(image.shape, np.uint8)
    return np.rint((back - back.min()) / (back.max() - back.min()) * 255).astype(np.uint8)


def _reference_preprocess(image, method, ksize, radius):
    if method == "fch":
        return _reference_fft_highpass(image, radius, "clip")
    blurred = cv2.GaussianBlur(image, (ksize, ksize), 0)
    if method == "gsch":
        return cv2.filter2D(blurred, -1, np.array(paper.SHARPEN_KERNEL, np.float32))
    if method == "gech":
        return cv2.filter2D(blurred, -1, np.array(paper.EMBOSS_KERNEL, np.float32))
    return blurred


def _assert_steps_match_reference(image, params):
    """preprocess and find_segments against the direct cv2 calls; returns the differing pixel count."""
    scaled = params.for_width(image.shape[1])
    expected = _reference_preprocess(image, params.method, params.gaussian_ksize, scaled.fourier_radius)
    got = preprocess(image, scaled)
    assert got.dtype == np.uint8 and got.shape == image.shape
    differing = int((got != expected).sum())
    assert differing == 0
    lines = cv2.HoughLinesP(cv2.Canny(expected, params.canny_low, params.canny_high), 1, np.pi / 180,
                            scaled.hough_threshold, minLineLength=scaled.min_line_length,
                            maxLineGap=scaled.max_line_gap)
    expected_segments = np.zeros((0, 4), np.int32) if lines is None else np.asarray(lines).reshape(-1, 4)
    np.testing.assert_array_equal(find_segments(image, params), expected_segments)
    return differing


def _assert_same_detection(got, expected):
    """Equal found and score; x equal up to the order of floating-point sums."""
    assert (got.found, got.score) == (expected.found, expected.score), (got, expected)
    if got.found:
        assert got.x == pytest.approx(expected.x, rel=0, abs=1e-9), (got, expected)


# --------------------------------------------------------------------------- images


def _photos():
    return {
        "camera": skimage.data.camera(),
        "coins": skimage.data.coins(),
        "astronaut": cv2.cvtColor(skimage.data.astronaut(), cv2.COLOR_RGB2GRAY),
        "brick": skimage.data.brick(),
    }


def _photo_camera(width, height):
    return CameraModel(fx=0.9 * width, fy=0.9 * width, cx=(width - 1) / 2 + 3, cy=(height - 1) / 2 - 2,
                       k1=-0.3, k2=0.05, p1=0.001, p2=-0.002, width=width, height=height, name="photo")


def _easy_frame(camera, wire_x, *, width, height, seed, relief=5.0, wire_width=1.5, contrast=70.0, noise=1.5):
    """A raw (distorted) frame: smooth noisy background plus a plumb bright line at ``wire_x``.

    The line is vertical in the undistorted frame; each raw pixel is shaded by the line's coverage
    of that pixel at its undistorted position (a box profile ``wire_width`` wide, anti-aliased).
    """
    rng = np.random.default_rng(seed)
    low = cv2.resize(rng.normal(0, 1, (6, 8)), (width, height), interpolation=cv2.INTER_CUBIC)
    background = 110 + relief * low + rng.normal(0, noise, (height, width))
    vd, ud = np.mgrid[:height, :width].astype(np.float64)
    u, _ = camera.undistort_pixels(ud, vd)
    coverage = np.clip(wire_width / 2 + 0.5 - np.abs(u - wire_x), 0, 1)
    return np.clip(np.rint(background + contrast * coverage), 0, 255).astype(np.uint8)


EASY_SIZE = (800, 600)  # the 20-px window becomes 4 px: both flanks of a 1.5-px line fit in it
EASY_WIRES = (183.4, 466.8, 655.1)


@pytest.fixture(scope="module")
def easy_frames():
    camera = CameraModel.preset("C2").for_image(*EASY_SIZE)
    return camera, [(x, _easy_frame(camera, x, width=EASY_SIZE[0], height=EASY_SIZE[1], seed=i))
                    for i, x in enumerate(EASY_WIRES)]


PINCUSHION = CameraModel(fx=700.0, fy=700.0, cx=399.5, cy=299.5, k1=0.1, width=800, height=600, name="pincushion")


@pytest.fixture(scope="module")
def pincushion_frame():
    return _easy_frame(PINCUSHION, 420.7, width=800, height=600, seed=7)


# --------------------------------------------------------------------------- parameters


@pytest.mark.parametrize("method", paper.METHODS)
@pytest.mark.parametrize("view", paper.VIEWS)
def test_paper_params_are_the_tables(method, view):
    p = paper_params(method, view)
    assert p.method == method
    assert p.gaussian_ksize == paper.GAUSSIAN_KSIZE.get(method, 0)
    assert p.fourier_radius == (paper.FOURIER_MASK_RADIUS[view] if method == "fch" else None)
    assert (p.canny_low, p.canny_high) == paper.CANNY_THRESHOLDS
    assert (p.hough_threshold, p.max_line_gap) == (paper.HOUGH_THRESHOLD, paper.HOUGH_MAX_LINE_GAP)
    assert p.min_line_length == paper.HOUGH_MIN_LINE_LENGTH[view]
    assert (p.hough_rho, p.hough_theta) == (1.0, math.pi / 180)
    assert p.window_px == paper.AVERAGING_WINDOW_PX and p.min_segments == 1
    assert p.sharpen_kernel == paper.SHARPEN_KERNEL and p.emboss_kernel == paper.EMBOSS_KERNEL


def test_defaults_are_the_paper_rtor_values():
    assert ReferenceParams() == paper_params("gch", "RtoR")
    for method in paper.METHODS:
        assert ReferenceParams(method=method) == paper_params(method, "RtoR")
    assert paper_params("GSCH", "rtol") == paper_params("gsch", "RtoL")
    assert paper_params("gch", gaussian_ksize=0).gaussian_ksize == 0  # 0: no blur
    assert dataclasses.replace(paper_params("fch", "LtoL"), canny_high=50).fourier_radius == 500


@pytest.mark.parametrize("kwargs, error, match", [
    ({"method": "sobel"}, ValueError, "method must be one of gch, gsch, gech, fch"),
    ({"view": "top"}, ValueError, "view must be one of LtoL"),
    ({"colour": 3}, TypeError, "unknown parameter.*colour"),
    ({"gaussian_ksize": 4}, ValueError, "gaussian_ksize must be odd"),
    ({"gaussian_ksize": -3}, ValueError, "gaussian_ksize must be an integer >= 0"),
    ({"fourier_radius": -1}, ValueError, "fourier_radius must be an integer >= 0"),
    ({"fft_to_uint8": "log"}, ValueError, "fft_to_uint8 must be one of minmax, clip"),
    ({"canny_low": float("nan")}, ValueError, "canny_low must be a finite number"),
    ({"hough_threshold": 0}, ValueError, "hough_threshold must be an integer >= 1"),
    ({"min_line_length": 2.5}, ValueError, "min_line_length must be an integer"),
    ({"vertical_tolerance_deg": 90}, ValueError, r"vertical_tolerance_deg must be a finite number in \[0.0, 90.0\)"),
    ({"segment_x": "top"}, ValueError, "segment_x must be one of middle_row, midpoint"),
    ({"window_weight": "votes"}, ValueError, "window_weight must be one of count, length"),
    ({"window_px": -1}, ValueError, "window_px must be"),
    ({"crop_roi": "yes"}, ValueError, "crop_roi must be True or False"),
    ({"min_segments": 0}, ValueError, "min_segments must be an integer >= 1"),
    ({"sharpen_kernel": [1, 2, 3]}, ValueError, "sharpen_kernel must be a non-empty 2-D array"),
])
def test_bad_parameters_are_named(kwargs, error, match):
    kwargs = dict(kwargs)
    view = kwargs.pop("view", "RtoR")
    method = kwargs.pop("method", "gch")
    with pytest.raises(error, match=match):
        paper_params(method, view, **kwargs)


def test_for_width_scales_lengths_threshold_window_and_radius():
    p = paper_params("fch", "LtoR")
    small = p.for_width(400)
    assert (small.min_line_length, small.max_line_gap, small.hough_threshold) == (16, 1, 10)
    assert small.window_px == pytest.approx(2.0) and small.fourier_radius == 4
    assert not small.scale_lengths_with_width and small.for_width(123) == small
    full = p.for_width(4000)
    assert dataclasses.replace(full, scale_lengths_with_width=True) == p
    assert paper_params("gch").for_width(7).hough_threshold == 1  # never below 1
    fixed = paper_params("gch", scale_lengths_with_width=False)
    assert fixed.for_width(400) is fixed


# --------------------------------------------------------------------------- OpenCV 4.x / 5.x shapes


def test_segments_array_accepts_4x_and_5x_shapes():
    four = np.array([[[1, 2, 3, 4]], [[5, 6, 7, 8]]], np.int32)
    for lines in (four, four[:, 0, :], four[:, 0, :].tolist(), four.astype(np.float32)):
        out = segments_array(lines)
        assert out.dtype == np.int32 and out.shape == (2, 4)
        np.testing.assert_array_equal(out, [[1, 2, 3, 4], [5, 6, 7, 8]])
    for empty in (None, np.zeros((0, 4), np.int32), np.zeros((0, 1, 4), np.int32), []):
        out = segments_array(empty)
        assert out.shape == (0, 4) and out.dtype == np.int32
    real = cv2.HoughLinesP(cv2.line(np.zeros((40, 40), np.uint8), (5, 3), (5, 35), 255), 1, np.pi / 180, 5,
                           minLineLength=5, maxLineGap=1)
    assert segments_array(real).shape == (1, 4)


@pytest.mark.parametrize("lines, match", [
    (np.zeros((3, 3)), r"shape \(N, 4\) or \(N, 1, 4\)"),
    (np.zeros((2, 2, 4)), r"shape \(N, 4\) or \(N, 1, 4\)"),
    (np.array([[1.5, 2, 3, 4]]), "integer pixel coordinates"),
])
def test_segments_array_rejects_other_shapes(lines, match):
    with pytest.raises(ValueError, match=match):
        segments_array(lines)


# --------------------------------------------------------------------------- pre-processing parity


_METHOD_VIEW = st.tuples(st.sampled_from(paper.METHODS), st.sampled_from(paper.VIEWS))


def _random_image(seed, height, width):
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, (height, width), dtype=np.uint8)
    if rng.random() < 0.5:  # smooth content with a few lines, so that Hough has something to find
        image = cv2.GaussianBlur(image, (0, 0), 3)
        for _ in range(3):
            p, q = rng.integers(0, [width, height], 2), rng.integers(0, [width, height], 2)
            cv2.line(image, tuple(map(int, p)), tuple(map(int, q)), int(rng.integers(0, 256)), 1, cv2.LINE_AA)
    return image


@settings(max_examples=examples(40), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), height=st.integers(1, 48), width=st.integers(1, 64), mv=_METHOD_VIEW)
def test_steps_match_direct_cv2_on_random_images(seed, height, width, mv):
    method, view = mv
    _assert_steps_match_reference(_random_image(seed, height, width), paper_params(method, view))


@pytest.mark.parametrize("name", ["camera", "coins", "astronaut", "brick"])
@pytest.mark.parametrize("method", paper.METHODS)
def test_steps_match_direct_cv2_on_photographs(name, method):
    image = _photos()[name]
    # Unscaled paper lengths (a 512-px photo is not a downscaled shaft image) and the LtoR radius.
    params = paper_params(method, "LtoR", scale_lengths_with_width=False)
    assert _assert_steps_match_reference(image, params) == 0
    assert _assert_steps_match_reference(image, paper_params(method, "RtoR")) == 0


def test_preprocess_options():
    image = _photos()["coins"]
    unblurred = paper_params("gsch", gaussian_ksize=0)
    np.testing.assert_array_equal(preprocess(image, unblurred),
                                  cv2.filter2D(image, -1, np.array(paper.SHARPEN_KERNEL, np.float32)))
    blurred_fft = paper_params("fch", gaussian_ksize=3, fft_to_uint8="clip")
    np.testing.assert_array_equal(preprocess(image, blurred_fft),
                                  _reference_fft_highpass(cv2.GaussianBlur(image, (3, 3), 0), 200, "clip"))
    identity = paper_params("gch", gaussian_ksize=0)
    np.testing.assert_array_equal(preprocess(image, identity), image)


@settings(max_examples=examples(40), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), height=st.integers(1, 40), width=st.integers(1, 40),
       radius=st.integers(0, 30), to_uint8=st.sampled_from(["minmax", "clip"]))
def test_fft_highpass_matches_unshifted_formulation(seed, height, width, radius, to_uint8):
    image = np.random.default_rng(seed).integers(0, 256, (height, width), dtype=np.uint8)
    out = fft_highpass_numpy(image, radius, to_uint8=to_uint8)
    assert out.dtype == np.uint8 and out.shape == image.shape
    np.testing.assert_array_equal(out, _reference_fft_highpass(image, radius, to_uint8))


@pytest.mark.parametrize("name", ["camera", "coins", "astronaut"])
@pytest.mark.parametrize("radius", [0, 40, 200])
def test_fft_highpass_matches_unshifted_formulation_on_photographs(name, radius):
    image = _photos()[name]
    for to_uint8 in ("minmax", "clip"):
        np.testing.assert_array_equal(fft_highpass_numpy(image, radius, to_uint8=to_uint8),
                                      _reference_fft_highpass(image, radius, to_uint8))


def test_fft_highpass_properties():
    # Radius 0 removes only DC: the magnitude of the image minus its mean, min-max scaled.
    for name in ("coins", "camera"):
        image = _photos()[name]
        centred = np.abs(image - image.mean())
        expected = np.rint((centred - centred.min()) / (centred.max() - centred.min()) * 255).astype(np.uint8)
        np.testing.assert_array_equal(fft_highpass_numpy(image, 0, to_uint8="minmax"), expected)
        np.testing.assert_array_equal(fft_highpass_numpy(image, 0), np.clip(np.rint(centred), 0, 255))
    # Min-max output spans the full range; "clip" keeps the magnitude, small once DC is gone.
    image = _photos()["coins"]
    out = fft_highpass_numpy(image, 20, to_uint8="minmax")
    assert out.min() == 0 and out.max() == 255
    assert fft_highpass_numpy(image, 20, to_uint8="clip").mean() < out.mean()
    # Constant images give zeros (not stretched FFT noise), in both modes and at any radius.
    for value in (0, 1, 37, 255):
        for radius in (0, 3, 1000):
            for to_uint8 in ("minmax", "clip"):
                flat = np.full((30, 41), value, np.uint8)
                np.testing.assert_array_equal(fft_highpass_numpy(flat, radius, to_uint8=to_uint8), 0)
    # A radius beyond the corners removes every frequency.
    np.testing.assert_array_equal(fft_highpass_numpy(image, 10_000), 0)


@pytest.mark.parametrize("call, error, match", [
    (lambda: fft_highpass_numpy(np.zeros((4, 4), np.float32), 3), TypeError, "image_u8 must have dtype uint8"),
    (lambda: fft_highpass_numpy(np.zeros((4, 4, 3), np.uint8), 3), ValueError, r"image_u8 must have shape \(H, W\)"),
    (lambda: fft_highpass_numpy(np.zeros((0, 4), np.uint8), 3), ValueError, "image_u8 is empty"),
    (lambda: fft_highpass_numpy(np.zeros((4, 4), np.uint8), -1), ValueError, "radius must be an integer >= 0"),
    (lambda: fft_highpass_numpy(np.zeros((4, 4), np.uint8), 2, to_uint8="x"), ValueError, "to_uint8 must be"),
    (lambda: preprocess([[1, 2]], ReferenceParams()), TypeError, "undistorted_u8 must be a numpy array"),
    (lambda: find_segments(np.zeros((5,), np.uint8), ReferenceParams()), ValueError, r"shape \(H, W\)"),
])
def test_bad_images_are_named(call, error, match):
    with pytest.raises(error, match=match):
        call()


# --------------------------------------------------------------------------- Hough averaging


def _average(segments, *, height=3000, width=4000, **overrides):
    return hough_average(np.array(segments, np.int32).reshape(-1, 4), image_height=height, image_width=width,
                         params=paper_params("gch", **overrides))


def test_hough_average_takes_the_densest_window_and_its_mean():
    segments = [[100, 0, 100, 3000], [112, 0, 112, 3000], [119, 500, 119, 900],  # 100..120: three
                [700, 0, 700, 3000], [705, 0, 705, 3000],                         # 700..720: two
                [2100, 0, 2100, 3000]]
    found = _average(segments)
    assert found == Detection(True, (100 + 112 + 119) / 3, 3.0)
    # The window is closed and 20 px wide: 121 falls outside.
    assert _average([[100, 0, 100, 50], [120, 0, 120, 50], [121, 0, 121, 50]]).x == pytest.approx(110.0)
    assert _average([[100, 0, 100, 50], [121, 0, 121, 50], [800, 0, 800, 50], [801, 0, 801, 50]]).x == 800.5


def test_hough_average_vertical_filter():
    tilted_5 = [1000, 0, 1000 + round(1000 * math.tan(math.radians(4.9))), 1000]
    tilted_6 = [3000, 0, 3000 + round(1000 * math.tan(math.radians(6))), 1000]
    horizontal = [10, 200, 900, 200]
    assert _average([tilted_6, horizontal]) == Detection.none()
    kept = _average([tilted_5, tilted_6, horizontal])
    assert kept.found and kept.score == 1.0
    assert _average([tilted_6], vertical_tolerance_deg=6.5).found
    assert not _average([[5, 0, 6, 100]], vertical_tolerance_deg=0).found  # 0: exactly vertical only
    assert _average([[5, 0, 5, 100]], vertical_tolerance_deg=0).x == 5.0


def test_hough_average_x_at_the_middle_row_or_the_midpoint():
    # A segment from (100, 0) to (110, 1000) in a 3001-row image crosses the middle row 1500 at x = 115.
    assert _average([[100, 0, 110, 1000]], height=3001, segment_x="middle_row").x == pytest.approx(115.0)
    assert _average([[110, 1000, 100, 0]], height=3001, segment_x="middle_row").x == pytest.approx(115.0)
    assert _average([[100, 0, 110, 1000]], height=3001).x == pytest.approx(105.0)  # the default: the midpoint
    assert _average([[7, 3, 7, 3]]).x == 7.0  # a single point: its own x


def test_hough_average_empty_and_min_segments():
    assert _average([]) == Detection.none()
    assert hough_average(None, image_height=10, image_width=10, params=ReferenceParams()) == Detection.none()
    two = [[100, 0, 100, 50], [104, 0, 104, 50]]
    assert _average(two, min_segments=2).found
    refused = _average(two, min_segments=3)
    assert not refused.found and refused.x is None and refused.score == 2.0


def test_hough_average_ties_and_length_weight():
    # Equal counts: the longer pair wins, else the leftmost.
    short_left = [[10, 0, 10, 40], [12, 0, 12, 40]]
    long_right = [[500, 0, 500, 2000], [502, 0, 502, 2000]]
    assert _average(short_left + long_right).x == 501.0
    assert _average(short_left + [[500, 0, 500, 40], [502, 0, 502, 40]]).x == 11.0
    # By count three short border pieces beat two long wire segments; by length the wire wins.
    border = [[1, 0, 1, 40], [1, 100, 1, 140], [2, 300, 2, 330]]
    assert _average(border + long_right).x == pytest.approx(4 / 3)
    by_length = _average(border + long_right, window_weight="length")
    assert by_length.x == 501.0 and by_length.score == pytest.approx(4000.0)


def test_hough_average_scales_the_window_with_width():
    segments = [[100, 0, 100, 300], [103, 0, 103, 300], [300, 0, 300, 300]]
    # At 400 px width the window is 2 px: 100 and 103 no longer share one.
    assert _average(segments, height=300, width=400).x == 100.0
    assert _average(segments, height=300, width=400, scale_lengths_with_width=False).x == 101.5
    assert _average(segments, height=300, width=800).x == 101.5  # 4 px


@settings(max_examples=examples(60), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(0, 25), height=st.integers(1, 400),
       by_length=st.booleans())
def test_hough_average_matches_brute_force(seed, n, height, by_length):
    rng = np.random.default_rng(seed)
    x1 = rng.integers(0, 60, n)  # crowded, so that windows overlap and ties happen
    y1 = rng.integers(0, height, n)
    x2 = x1 + rng.integers(-3, 4, n)
    y2 = rng.integers(0, height, n)
    segments = np.stack([x1, y1, x2, y2], axis=1)
    params = paper_params("gch", window_weight="length" if by_length else "count", scale_lengths_with_width=False,
                          window_px=float(rng.integers(1, 15)))
    got = hough_average(segments, image_height=height, image_width=4000, params=params)
    _assert_same_detection(got, _reference_hough_average(segments.tolist(), height, params.window_px,
                                                         by_length=by_length))


def test_hough_average_bad_sizes():
    with pytest.raises(ValueError, match="image_height must be an integer >= 1"):
        hough_average([], image_height=0, image_width=10, params=ReferenceParams())


# --------------------------------------------------------------------------- the whole pipeline


@pytest.mark.parametrize("method, overrides", [("gch", {}), ("gsch", {}), ("fch", {})])
def test_detect_finds_the_wire_on_easy_frames(easy_frames, method, overrides):
    # GECH is left out: its emboss relief hides the line (the paper's GECH rates are 0-34 %).
    # FCH with min-max scaling would fail here: see test_fch_minmax_turns_noise_into_edges.
    camera, frames = easy_frames
    for wire_x, raw in frames:
        found = detect(raw, camera, paper_params(method, "RtoR", **overrides))
        assert found.found and found.score >= 1
        assert abs(found.x - wire_x) <= 1.5, (method, wire_x, found)


def test_fch_minmax_turns_noise_into_edges():
    """Why "clip" is FCH's default: min-max lifts noise above Canny's high threshold."""
    flat = np.clip(np.rint(120 + np.random.default_rng(0).normal(0, 2, (300, 400))), 0, 255).astype(np.uint8)
    camera = CameraModel(fx=400.0, fy=400.0, cx=199.5, cy=149.5)
    _, stretched = detect(flat, camera, paper_params("fch", fft_to_uint8="minmax"), return_debug=True)
    _, clipped = detect(flat, camera, paper_params("fch"), return_debug=True)
    assert stretched.preprocessed.max() == 255 and (stretched.edges > 0).mean() > 0.2
    assert clipped.preprocessed.max() < 20 and not clipped.edges.any()


def test_detect_is_the_paper_script(easy_frames):
    """detect() equals the plain-cv2 script on the easy frames and on photographs (no crop needed there)."""
    camera, frames = easy_frames
    cases = [(raw, camera) for _, raw in frames[:1]]
    cases += [(photo, _photo_camera(photo.shape[1], photo.shape[0])) for photo in _photos().values()]
    for raw, cam in cases:
        assert valid_roi(cam, raw.shape[1], raw.shape[0]) == (0, 0, raw.shape[1], raw.shape[0])
        for method in paper.METHODS:
            for view in ("LtoL", "RtoR"):
                _assert_same_detection(detect(raw, cam, paper_params(method, view)),
                                       _reference_paper_script(raw, cam, method, view))


@settings(max_examples=examples(25), deadline=None)
@given(seed=st.integers(0, 2**32 - 1), height=st.integers(1, 60), width=st.integers(1, 80), mv=_METHOD_VIEW)
def test_detect_is_the_paper_script_on_random_images(seed, height, width, mv):
    raw = _random_image(seed, height, width)
    camera = CameraModel(fx=width + 1.0, fy=width + 1.0, cx=(width - 1) / 2, cy=(height - 1) / 2, k1=-0.2)
    params = paper_params(*mv, crop_roi=False)
    _assert_same_detection(detect(raw, camera, params), _reference_paper_script(raw, camera, *mv))


@pytest.mark.parametrize("method", paper.METHODS[:3])
def test_detect_reports_nothing_on_flat_noise(method):
    # FCH is left out on purpose: min-max scaling stretches pure noise to 0..255, so its Canny
    # marks about 37 % of the pixels and a vertical segment turns up on some noise frames.
    camera = CameraModel.preset("C2").for_image(400, 300)
    for seed in range(3):
        flat = np.clip(np.rint(120 + np.random.default_rng(seed).normal(0, 2, (300, 400))), 0, 255).astype(np.uint8)
        found, debug = detect(flat, camera, paper_params(method), return_debug=True)
        assert found == Detection.none() and debug.segments.shape == (0, 4)


def test_detect_debug(easy_frames):
    camera, frames = easy_frames
    wire_x, raw = frames[1]
    found, debug = detect(raw, camera, paper_params("gch"), return_debug=True)
    assert isinstance(debug, ReferenceDebug)
    assert found == detect(raw, camera, paper_params("gch"))
    np.testing.assert_array_equal(debug.undistorted, cv2.undistort(raw, camera.K, camera.dist_coeffs))
    assert debug.roi == (0, 0, 800, 600) and debug.params == paper_params("gch").for_width(800)
    np.testing.assert_array_equal(debug.edges, cv2.Canny(debug.preprocessed, 1, 100))
    assert debug.vertical.shape == (len(debug.segments),) and debug.xs.shape == (debug.vertical.sum(),)
    assert debug.histogram.shape == (800,) and debug.histogram.sum() == debug.xs.size
    lo, hi = debug.window
    assert hi - lo == pytest.approx(4.0) and lo <= found.x <= hi
    assert debug.histogram[int(round(wire_x)) - 3:int(round(wire_x)) + 4].sum() >= found.score


def test_detect_accepts_colour_and_scales_the_camera(easy_frames):
    camera, frames = easy_frames
    _, raw = frames[0]
    params = paper_params("gsch")
    expected = detect(raw, camera, params)
    colour = np.dstack([raw, raw, raw])
    assert detect(colour, camera, params) == expected
    assert detect(raw[:, :, None], camera, params) == expected
    assert detect(raw, CameraModel.preset("C2"), params) == expected  # 4000 x 3000 camera, scaled to 800 x 600
    rgb = cv2.cvtColor(skimage.data.astronaut(), cv2.COLOR_RGB2BGR)
    cam = _photo_camera(512, 512)
    assert detect(rgb, cam, params) == detect(cv2.cvtColor(rgb, cv2.COLOR_BGR2GRAY), cam, params)


# --------------------------------------------------------------------------- the valid-region crop


@pytest.mark.parametrize("name", sorted(paper.CAMERAS_TABLE_II))
def test_paper_cameras_have_no_black_border(name):
    camera = CameraModel.preset(name)
    assert valid_roi(camera, 1000, 750) == (0, 0, 1000, 750)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(paper.CAMERAS_TABLE_II))
def test_paper_cameras_have_no_black_border_at_full_size(name):
    assert valid_roi(CameraModel.preset(name), 4000, 3000) == (0, 0, 4000, 3000)


@pytest.mark.parametrize("camera", [
    PINCUSHION,
    dataclasses.replace(PINCUSHION, k1=0.3, p1=0.01, cx=380.0),
    CameraModel(fx=50.0, fy=60.0, cx=20.0, cy=14.0, k1=0.5, width=41, height=31),
])
def test_valid_roi_is_valid_and_cannot_grow(camera):
    width, height = camera.size
    x, y, w, h = valid_roi(camera, width, height)
    valid = cv2.undistort(np.full((height, width), 255, np.uint8), camera.K, camera.dist_coeffs) == 255
    assert 0 < w < width and 0 < h < height
    assert valid[y:y + h, x:x + w].all()
    assert x == 0 or not valid[y:y + h, x - 1].all()
    assert x + w == width or not valid[y:y + h, x + w].all()
    assert y == 0 or not valid[y - 1, x:x + w].all()
    assert y + h == height or not valid[y + h, x:x + w].all()


def test_crop_reports_x_in_the_uncropped_frame(pincushion_frame):
    x0, y0, w, h = valid_roi(PINCUSHION, 800, 600)
    assert x0 > 0 and y0 > 0
    params = paper_params("gch")
    found, debug = detect(pincushion_frame, PINCUSHION, params, return_debug=True)
    assert abs(found.x - 420.7) <= 1.5
    # The segments are those of the cropped image, shifted by the crop's offset.
    cropped = debug.undistorted[y0:y0 + h, x0:x0 + w]
    np.testing.assert_array_equal(debug.segments, find_segments(cropped, params.for_width(800)) + [x0, y0, x0, y0])
    assert found == hough_average(debug.segments, image_height=600, image_width=800, params=params)
    # Without the crop the same frame yields the same wire segments in the same frame...
    uncropped, debug_full = detect(pincushion_frame, PINCUSHION, paper_params("gch", crop_roi=False),
                                   return_debug=True)
    wire = np.abs(debug_full.xs - 420.7) <= 3
    assert wire.any() and np.abs(debug.xs - 420.7).min() <= 3
    # ...but the black border makes more vertical edges than the wire: why the crop is the default.
    assert not (x0 <= uncropped.x <= x0 + w - 1)


def test_crop_refuses_a_frame_without_valid_pixels():
    camera = CameraModel(fx=5.0, fy=5.0, cx=-500.0, cy=15.0, k1=5.0, width=40, height=30, name="offcentre")
    with pytest.raises(ValueError, match="offcentre: no valid pixels"):
        detect(np.zeros((30, 40), np.uint8), camera, ReferenceParams())
    assert detect(np.zeros((30, 40), np.uint8), camera, ReferenceParams(crop_roi=False)) == Detection.none()


# --------------------------------------------------------------------------- inputs and files


@pytest.mark.parametrize("raw, error, match", [
    (np.zeros((30, 40, 4), np.uint8), ValueError, r"raw_u8 must have shape \(H, W\) \(grey\) or \(H, W, 3\)"),
    (np.zeros((2, 30, 40), np.uint8), ValueError, r"raw_u8 must have shape"),
    (np.zeros((40,), np.uint8), ValueError, r"raw_u8 must have shape"),
    (np.zeros((30, 40), np.uint16), TypeError, "raw_u8 must have dtype uint8, got uint16"),
    (np.zeros((0, 40), np.uint8), ValueError, "raw_u8 is empty"),
    ([[0, 1]], TypeError, "raw_u8 must be a numpy array"),
])
def test_detect_bad_images(raw, error, match):
    with pytest.raises(error, match=match):
        detect(raw, CameraModel(fx=40.0, fy=40.0, cx=20.0, cy=15.0), ReferenceParams())


def test_detect_bad_camera_and_params():
    image = np.zeros((300, 300), np.uint8)
    with pytest.raises(CameraError, match=r"image is 300 x 300 .* camera C1 is 4000 x 3000"):
        detect(image, CameraModel.preset("C1"), ReferenceParams())
    with pytest.raises(TypeError, match="params must be a ReferenceParams"):
        detect(image, CameraModel.preset("C1"), {"method": "gch"})
    with pytest.raises(TypeError, match="camera must be a CameraModel"):
        detect(image, "C1", ReferenceParams())


def test_detect_file(tmp_path, easy_frames):
    camera, frames = easy_frames
    _, raw = frames[2]
    path = tmp_path / "frame.png"
    assert cv2.imwrite(str(path), raw)
    params = paper_params("gch")
    assert detect_file(path, camera, params) == detect(raw, camera, params)
    colour = tmp_path / "frame_bgr.png"
    cv2.imwrite(str(colour), cv2.merge([raw, raw, raw]))
    assert detect_file(str(colour), camera, params) == detect(raw, camera, params)
    junk = tmp_path / "junk.jpg"
    junk.write_bytes(b"this is not an image")
    with pytest.raises(ImageError, match=r"junk\.jpg"):
        detect_file(junk, camera, params)
    with pytest.raises(ImageError, match=r"missing\.png"):
        detect_file(tmp_path / "missing.png", camera, params)
