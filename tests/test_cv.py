"""wirenet.cv against the installed cv2: same names, same parameters, same pixels."""

import math

import cv2
import numpy as np
import pytest
import skimage.data
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from wirenet import cv, paper
from wirenet.camera import CameraModel
from budget import examples


def _batch(seed, count, height, width):
    rng = np.random.default_rng(seed)
    kinds = [lambda: rng.integers(0, 256, (height, width)),
             lambda: np.full((height, width), rng.integers(0, 256)),
             lambda: cv2.resize(skimage.data.camera(), (width, height), interpolation=cv2.INTER_AREA),
             lambda: (rng.random((height, width)) < 0.5) * 255]
    return np.stack([kinds[i % len(kinds)]() for i in range(count)]).astype(np.uint8)


def _run_both(images, wirenet_fn, cv2_fn, *, as_float, four_d):
    src = torch.from_numpy(images)
    if as_float:
        src = src.float()
    if four_d:
        src = src[:, None]
    out = wirenet_fn(src)
    assert out.dtype == src.dtype and out.shape == src.shape
    got = (out[:, 0] if four_d else out).to(torch.uint8).numpy()
    expected = np.stack([cv2_fn(im) for im in images])
    differing = int((got != expected).sum())
    assert differing == 0, f"{differing} differing pixels of {expected.size}"


_layout = dict(as_float=st.booleans(), four_d=st.booleans())


@settings(max_examples=examples(20), deadline=None)
@given(seed=st.integers(0, 2**31), h=st.integers(1, 40), w=st.integers(1, 40), k=st.sampled_from([1, 3, 5, 7, 9, 11]),
       sigma=st.sampled_from([0, 0.6, 1.3, 2.5]), **_layout)
def test_gaussian_blur(seed, h, w, k, sigma, as_float, four_d):
    _run_both(_batch(seed, 3, h, w), lambda s: cv.GaussianBlur(s, (k, k), sigma),
              lambda im: cv2.GaussianBlur(im, (k, k), sigma), as_float=as_float, four_d=four_d)


@settings(max_examples=examples(20), deadline=None)
@given(seed=st.integers(0, 2**31), h=st.integers(1, 40), w=st.integers(1, 40),
       kernel=st.sampled_from([paper.SHARPEN_KERNEL, paper.EMBOSS_KERNEL, ((0.25, 0.5, 0.25),)]), **_layout)
def test_filter2d(seed, h, w, kernel, as_float, four_d):
    k = np.array(kernel, np.float32)
    _run_both(_batch(seed, 3, h, w), lambda s: cv.filter2D(s, -1, k), lambda im: cv2.filter2D(im, -1, k),
              as_float=as_float, four_d=four_d)


@settings(max_examples=examples(20), deadline=None)
@given(seed=st.integers(0, 2**31), h=st.integers(1, 40), w=st.integers(1, 40), t1=st.integers(0, 300),
       t2=st.integers(0, 300), aperture=st.sampled_from([3, 5]), l2=st.booleans(), **_layout)
def test_canny(seed, h, w, t1, t2, aperture, l2, as_float, four_d):
    _run_both(_batch(seed, 3, h, w), lambda s: cv.Canny(s, t1, t2, aperture, l2),
              lambda im: cv2.Canny(im, t1, t2, apertureSize=aperture, L2gradient=l2),
              as_float=as_float, four_d=four_d)


@settings(max_examples=examples(10), deadline=None)
@given(seed=st.integers(0, 2**31), view=st.sampled_from(paper.VIEWS), **_layout)
def test_undistort(seed, view, as_float, four_d):
    camera = CameraModel.preset(paper.VIEW_CAMERA[view]).for_image(160, 120)
    _run_both(_batch(seed, 2, 120, 160), lambda s: cv.undistort(s, camera.K, camera.dist_coeffs),
              lambda im: cv2.undistort(im, camera.K, camera.dist_coeffs), as_float=as_float, four_d=four_d)


def test_undistort_with_new_camera_matrix_and_short_coefficients():
    images = _batch(3, 2, 90, 120)
    K = np.array([[100.0, 0, 60], [0, 100, 45], [0, 0, 1]])
    for D in ([-0.3, 0.1, 0.001, -0.002], [-0.3, 0.1, 0.001, -0.002, 0.05]):
        new_k = K.copy()
        new_k[0, 0] = new_k[1, 1] = 80.0
        _run_both(images, lambda s: cv.undistort(s, K, np.array(D), new_k),
                  lambda im: cv2.undistort(im, K, np.array(D), None, new_k), as_float=False, four_d=False)


@settings(max_examples=examples(20), deadline=None)
@given(seed=st.integers(0, 2**31), h=st.integers(1, 40), w=st.integers(1, 40), threshold=st.integers(0, 15),
       rho=st.sampled_from([1.0, 2.0]), theta=st.sampled_from([math.pi / 180, 0.05]))
def test_hough_lines(seed, h, w, threshold, rho, theta):
    images = (_batch(seed, 2, h, w) > 200).astype(np.uint8) * 255
    src = torch.from_numpy(images)
    for i, (with_acc, plain) in enumerate(zip(cv.HoughLinesWithAccumulator(src, rho, theta, threshold),
                                              cv.HoughLines(src, rho, theta, threshold))):
        ref = cv2.HoughLinesWithAccumulator(images[i], rho, theta, threshold)
        ref = np.zeros((0, 3), np.float32) if ref is None else ref.reshape(-1, 3)
        np.testing.assert_array_equal(with_acc.numpy(), ref)
        np.testing.assert_array_equal(plain.numpy(), ref[:, :2])


def _reference_opencv_houghlinesp(edges_u8: np.ndarray, rho, theta, threshold, min_line_length=0,
                                   max_line_gap=0) -> np.ndarray:
    """What the installed OpenCV says, as (N, 4) int32 (cv2 returns None or an empty array for none)."""
    lines = cv2.HoughLinesP(edges_u8, rho, theta, threshold, minLineLength=min_line_length, maxLineGap=max_line_gap)
    return np.zeros((0, 4), np.int32) if lines is None else lines.reshape(-1, 4).astype(np.int32)


@st.composite
def _edge_maps(draw):
    """One to three edge maps: sparse random pixels and lines at any angle, with cv2's float
    ``minLineLength`` and ``maxLineGap`` (it rounds them half to even)."""
    count, height, width = draw(st.integers(1, 3)), draw(st.integers(1, 90)), draw(st.integers(1, 60))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    maps = ((rng.random((count, height, width)) < draw(st.sampled_from([0.0, 0.02, 0.1]))) * 255).astype(np.uint8)
    for edges in maps:
        for _ in range(draw(st.integers(0, 3))):
            p, q = rng.integers(0, [width, height], 2), rng.integers(0, [width, height], 2)
            cv2.line(edges, (int(p[0]), int(p[1])), (int(q[0]), int(q[1])), 255)
    options = {"threshold": draw(st.integers(0, 12)),
               "min_line_length": draw(st.sampled_from([0, 1, 2.5, 3.5, 5, 7.4, 12, 20.5, 30])),
               "max_line_gap": draw(st.sampled_from([0, 1, 1.5, 2, 2.5, 3, 3.4]))}
    return maps, options


@settings(max_examples=examples(30), deadline=None)
@given(case=_edge_maps(), as_float=st.booleans(), four_d=st.booleans())
def test_hough_lines_p_equals_opencv(case, as_float, four_d):
    maps, options = case
    src = torch.from_numpy(maps)
    src = src.float() if as_float else src
    src = src[:, None] if four_d else src
    got = cv.HoughLinesP(src, 1, math.pi / 180, options["threshold"], minLineLength=options["min_line_length"],
                         maxLineGap=options["max_line_gap"])
    assert len(got) == len(maps)
    for edges, segments in zip(maps, got):
        assert segments.dtype == torch.int32 and segments.dim() == 2 and segments.shape[1] == 4
        expected = _reference_opencv_houghlinesp(edges, 1, math.pi / 180, options["threshold"],
                                                 options["min_line_length"], options["max_line_gap"])
        np.testing.assert_array_equal(segments.numpy(), expected)  # rows in cv2's order


def test_hough_lines_p_empty_and_layout():
    empty = torch.zeros(2, 1, 12, 9, dtype=torch.uint8)
    for segments in cv.HoughLinesP(empty, 1, math.pi / 180, 1):
        assert segments.shape == (0, 4) and segments.dtype == torch.int32
    assert _reference_opencv_houghlinesp(empty[0, 0].numpy(), 1, math.pi / 180, 1).shape == (0, 4)
    edges = np.zeros((30, 20), np.uint8)
    edges[3:25, 7] = 255
    for threshold in (0, 1, 22, 23):  # 0 acts as 1; a line needs `threshold` votes
        got = cv.HoughLinesP(torch.from_numpy(edges)[None], 1, math.pi / 180, threshold)[0].numpy()
        np.testing.assert_array_equal(got, _reference_opencv_houghlinesp(edges, 1, math.pi / 180, threshold))
    assert cv.HoughLinesP(torch.from_numpy(edges)[None], 1, math.pi / 180, 22)[0].tolist() == [[7, 24, 7, 3]]


def test_hough_lines_p_walks_off_a_short_horizontal_line_as_opencv_does():
    """A short horizontal line: its partial votes tie with the angles just below 90 degrees, and
    OpenCV walks the first of them, leaving the row after 20 pixels."""
    edges = np.zeros((37, 51), np.uint8)
    edges[15, 14:46] = 255
    expected = _reference_opencv_houghlinesp(edges, 1, math.pi / 180, 8, 7)
    got = cv.HoughLinesP(torch.from_numpy(edges)[None], 1, math.pi / 180, 8, minLineLength=7)[0].numpy()
    assert expected.tolist() == [[14, 15, 33, 15]] and got.tolist() == expected.tolist()


@pytest.mark.parametrize("kwargs,match,opencv_refuses", [
    ({"rho": 0}, "rho", "always"), ({"rho": float("nan")}, "rho", "always"), ({"theta": -0.1}, "theta", "always"),
    ({"threshold": -1}, "threshold", "from 5"), ({"threshold": 2.5}, "threshold", "not checked"),
    ({"threshold": True}, "threshold", "always"),
    ({"minLineLength": -1}, "minLineLength", "from 5"), ({"maxLineGap": -0.5}, "maxLineGap", "from 5"),
    ({"maxLineGap": float("inf")}, "maxLineGap", "from 5"),
])
def test_hough_lines_p_bad_arguments_are_named(kwargs, match, opencv_refuses):
    """wirenet refuses them all, naming the argument. cv2 refuses most as well; OpenCV 4.x runs with a
    negative threshold, length or gap (or an infinite gap) and here finds nothing."""
    args = {"rho": 1.0, "theta": math.pi / 180, "threshold": 5} | kwargs
    image = torch.zeros(1, 8, 8, dtype=torch.uint8)
    with pytest.raises(ValueError, match=match):
        cv.HoughLinesP(image, **args)
    if opencv_refuses == "not checked":  # whether cv2's binding takes a float threshold varies by version
        return
    if opencv_refuses == "always" or int(cv2.__version__.split(".")[0]) >= 5:
        with pytest.raises(cv2.error):
            cv2.HoughLinesP(image[0].numpy(), **args)
    else:
        assert cv2.HoughLinesP(image[0].numpy(), **args) is None


def test_hough_lines_p_bad_images():
    with pytest.raises(ValueError, match="8-bit"):
        cv.HoughLinesP(torch.full((1, 4, 4), 256.0), 1, 0.1, 1)
    with pytest.raises(ValueError, match="single-channel"):
        cv.HoughLinesP(torch.zeros(1, 3, 4, 4), 1, 0.1, 1)


def test_bad_input():
    with pytest.raises(ValueError, match="8-bit values"):
        cv.GaussianBlur(torch.full((1, 4, 4), 300.0), (3, 3), 0)
    with pytest.raises(ValueError, match="shape"):
        cv.Canny(torch.zeros(4, 4, dtype=torch.uint8), 1, 2)
    with pytest.raises(ValueError, match="ddepth"):
        cv.filter2D(torch.zeros(1, 4, 4, dtype=torch.uint8), cv2.CV_32F, np.ones((3, 3)))
    with pytest.raises(ValueError, match="no skew"):
        cv.undistort(torch.zeros(1, 4, 4, dtype=torch.uint8), [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]], [0, 0, 0, 0])
    with pytest.raises(ValueError, match="srn and stn"):
        cv.HoughLines(torch.zeros(1, 4, 4, dtype=torch.uint8), 1, 0.1, 1, srn=2, stn=2)
