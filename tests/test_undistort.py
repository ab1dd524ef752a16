"""Parity of wirenet.ops.undistort with the installed cv2: undistort, remap, points, optimal new K.

Measured (cv2 5.1.0, x86-64 AVX2 build): 0 differing pixels on every image here, including
constructed 1/64-pixel ties, source positions far outside the image (int16 wrap and saturation) and
NaN maps; ``undistortPoints`` and ``getOptimalNewCameraMatrix`` agree to the last bit.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from skimage import color, data

from wirenet.camera import CameraError, CameraModel
from wirenet.ops import undistort as undistort_module
from wirenet.ops.undistort import (
    Undistort,
    distort_points,
    get_optimal_new_camera_matrix,
    remap_bilinear,
    remap_bilinear_exact,
    undistort,
    undistort_maps,
    undistort_points,
)
from budget import examples

PRESETS = ("C1", "C2", "C3", "C4")


# ----------------------------------------------------------------------------- references and helpers
def _reference_opencv_undistort(images: np.ndarray, camera: CameraModel, new_k: np.ndarray | None) -> np.ndarray:
    """cv2.undistort per image of a (B, H, W) uint8 stack, with the camera matched to the image size."""
    height, width = images.shape[1:]
    cam = camera.for_image(width, height)
    return np.stack([cv2.undistort(img, cam.K, cam.dist_coeffs, None, new_k) for img in images])


def _assert_matches_opencv(images: np.ndarray, camera: CameraModel, new_k: np.ndarray | None = None,
                           dtype: torch.dtype = torch.uint8) -> None:
    """Function and module, on a (B, H, W) uint8 stack given as ``dtype``, equal cv2.undistort exactly."""
    expected = _reference_opencv_undistort(images, camera, new_k)
    batch = torch.from_numpy(images)[:, None].to(dtype)
    for out in (undistort(batch, camera, new_camera_matrix=new_k),
                Undistort(camera, new_camera_matrix=new_k)(batch)):
        assert out.shape == batch.shape
        assert out.dtype == (dtype if dtype.is_floating_point else torch.float32)
        assert torch.equal(out, out.round()), "exact mode must give integers"
        got = out[:, 0].to(torch.uint8).numpy()
        differing = int((got != expected).sum())
        assert differing == 0, f"{differing} pixels differ from cv2.undistort"


def _photo(name: str) -> np.ndarray:
    img = getattr(data, name)()
    if img.ndim == 3:
        img = (color.rgb2gray(img) * 255).round().astype(np.uint8)
    return img


def _crop(name: str, width: int, height: int, x0: int = 0, y0: int = 0) -> np.ndarray:
    img = _photo(name)
    return np.ascontiguousarray(img[y0:y0 + height, x0:x0 + width])


def _cv_map_as_int(camera: CameraModel, new_k: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """cv2.initUndistortRectifyMap's CV_16SC2 map as 32 * position integers."""
    m1, m2 = cv2.initUndistortRectifyMap(camera.K, camera.dist_coeffs, None, new_k, size, cv2.CV_16SC2)
    return (m1[..., 0].astype(np.int64) * 32 + (m2 & 31), m1[..., 1].astype(np.int64) * 32 + (m2 >> 5))


def _tie_camera(width: int, height: int, seed: int) -> tuple[CameraModel, np.ndarray]:
    """No distortion and a new K shifted by 1/64 px: every source position is a 1/32-pixel rounding tie."""
    rng = np.random.default_rng(seed)
    fx, fy = rng.uniform(80, 300, 2)
    cam = CameraModel(fx=float(fx), fy=float(fy), cx=float(rng.uniform(0.3, 0.7) * width),
                      cy=float(rng.uniform(0.3, 0.7) * height))
    new_k = cam.K.copy()
    new_k[0, 2] += 1 / 64
    new_k[1, 2] += 1 / 64
    return cam, new_k


# ----------------------------------------------------------------------------- undistort: parity
@pytest.mark.parametrize("name", PRESETS)
@pytest.mark.parametrize("size", [(160, 120), (200, 150), (161, 121), (97, 73)])
def test_undistort_presets_on_photographs(name, size):
    width, height = size
    images = np.stack([_crop("camera", width, height, 150, 100), _crop("coins", width, height, 50, 60),
                       _crop("astronaut", width, height, 200, 30), _crop("moon", width, height, 100, 300)])
    _assert_matches_opencv(images, CameraModel.preset(name))


@pytest.mark.parametrize("name", PRESETS)
@pytest.mark.parametrize("alpha", [0.0, 0.5, 1.0])
def test_undistort_with_new_camera_matrix(name, alpha):
    width, height = 161, 121
    cam = CameraModel.preset(name).for_image(width, height)
    new_k, _ = cv2.getOptimalNewCameraMatrix(cam.K, cam.dist_coeffs, (width, height), alpha)
    images = np.stack([_crop("camera", width, height, 10, 300),
                       np.random.default_rng(int(alpha * 10)).integers(0, 256, (height, width), dtype=np.uint8)])
    _assert_matches_opencv(images, cam, new_k)


@st.composite
def _cameras(draw):
    width = draw(st.integers(1, 64))
    height = draw(st.integers(1, 64))
    unit = st.floats(-1, 1)
    cam = CameraModel(
        fx=draw(st.floats(0.3, 3)) * width + 1, fy=draw(st.floats(0.3, 3)) * width + 1,
        cx=draw(st.floats(-0.2, 1.2)) * width, cy=draw(st.floats(-0.2, 1.2)) * height,
        k1=draw(unit), k2=draw(unit) * 0.8, p1=draw(unit) * 0.05, p2=draw(unit) * 0.05, k3=draw(unit) * 3,
        k4=draw(unit) * 0.5, k5=draw(unit) * 0.5, k6=draw(unit) * 0.5)
    return cam, width, height


@st.composite
def _images(draw, width, height):
    kind = draw(st.sampled_from(["random", "constant", "extremes", "stripes", "ramp"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if kind == "random":
        return rng.integers(0, 256, (height, width), dtype=np.uint8)
    if kind == "constant":
        return np.full((height, width), draw(st.sampled_from([0, 1, 128, 254, 255])), np.uint8)
    if kind == "extremes":
        return (rng.integers(0, 2, (height, width)) * 255).astype(np.uint8)
    if kind == "stripes":
        return np.broadcast_to((np.arange(width) % 2 * 255).astype(np.uint8), (height, width)).copy()
    return ((np.arange(width)[None, :] * 7 + np.arange(height)[:, None] * 3) % 256).astype(np.uint8)


@settings(max_examples=examples(40), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_undistort_random_cameras(data):
    cam, width, height = data.draw(_cameras())
    images = np.stack([data.draw(_images(width, height)), data.draw(_images(width, height))])
    new_k = None
    choice = data.draw(st.sampled_from(["none", "optimal", "shifted"]))
    if choice == "optimal" and width > 1 and height > 1:
        new_k, _ = cv2.getOptimalNewCameraMatrix(cam.K, cam.dist_coeffs, (width, height), data.draw(st.floats(0, 1)))
    elif choice == "shifted":
        scale_x, scale_y = data.draw(st.floats(0.5, 2)), data.draw(st.floats(0.5, 2))
        new_k = cam.K * np.array([[scale_x, 1, 1], [1, scale_y, 1], [1, 1, 1]])
        new_k[:2, 2] += [data.draw(st.floats(-5, 5)), data.draw(st.floats(-5, 5))]
    batch = torch.from_numpy(images)[:, None]
    if new_k is not None and not np.isfinite(new_k).all():
        # getOptimalNewCameraMatrix can return NaN for extreme cameras: refused, by name
        with pytest.raises(ValueError, match="new_camera_matrix"):
            undistort(batch, cam, new_camera_matrix=new_k)
        return
    try:
        cv2.initUndistortRectifyMap(cam.K, cam.dist_coeffs, None, new_k, (width, height), cv2.CV_16SC2)
    except cv2.error as exc:
        assert "singular" in str(exc), exc  # e.g. fx of 1e-23 and fy of 1e-87 from getOptimalNewCameraMatrix
        with pytest.raises(ValueError, match="new_camera_matrix is singular"):
            undistort(batch, cam, new_camera_matrix=new_k)
        return
    _assert_matches_opencv(images, cam, new_k)


def test_undistort_scalar_tail_keeps_thin_prism_terms_finite():
    # Found by hypothesis: getOptimalNewCameraMatrix(alpha=1) gives fy = 4e-87 here, so y ~ 1e86 and
    # r2 * r2 overflows. OpenCV's scalar tail (all of a 2-px row) evaluates s2 * r2 * r2 from the
    # left, 0 * r2 * r2 = 0, and its rational model divides to a finite 0: the source is (cx, cy).
    # The vector loop's s2 * (r2 * r2) would be NaN instead.
    # (OpenCV 4.10's getOptimalNewCameraMatrix gives another, singular matrix here, so the one of
    # 4.13 and 5.1 is written out.)
    cam = CameraModel(fx=3.0, fy=3.0, cx=0.0, cy=2.0, k1=-1.0, k6=-0.5)
    images = np.array([[[95, 130], [194, 217]]], np.uint8)
    new_k = np.array([[5.386532383478929e-23, 0.0, -0.0], [0.0, 4.420609110847686e-87, 0.9999999999999999],
                      [0.0, 0.0, 1.0]])
    _assert_matches_opencv(images, cam, new_k)


@pytest.mark.parametrize("size", [(161, 121), (160, 120), (33, 200), (5, 300), (1, 1)])
def test_undistort_exact_at_constructed_ties(size):
    """Every position is a 1/32-px tie: only OpenCV's exact float64 operation sequence rounds like it."""
    width, height = size
    for seed in range(3):
        cam, new_k = _tie_camera(width, height, seed)
        rng = np.random.default_rng(seed)
        _assert_matches_opencv(rng.integers(0, 256, (2, height, width), dtype=np.uint8), cam, new_k)


def test_ties_are_decided_by_evaluation_order():
    """The tie test has teeth: plain float64 evaluation rounds many of these positions the other way."""
    width, height = 161, 121
    cam, new_k = _tie_camera(width, height, 0)
    iu, iv = _cv_map_as_int(cam, new_k, (width, height))
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    plain_x = (u - new_k[0, 2]) / new_k[0, 0] * cam.fx + cam.cx
    assert (np.rint(plain_x * 32) != iu).sum() > 100  # measured: 242 of 19481 positions
    map_x, map_y = undistort_maps(cam, new_camera_matrix=new_k, size=(width, height), striped=False)
    assert np.array_equal(torch.round(map_x * 32).long().numpy(), iu)
    assert np.array_equal(torch.round(map_y * 32).long().numpy(), iv)


@pytest.mark.parametrize("shift", [65536.0, -65556.0, 1e7, 1e8, -1e8])
def test_undistort_far_source_positions(shift):
    """Positions beyond int16/int32: OpenCV saturates in its vector columns and wraps in the scalar tail."""
    width, height = 21, 13
    cam = CameraModel(fx=100.0, fy=100.0, cx=10.0 + shift, cy=6.0)
    new_k = np.array([[100.0, 0, 10.0], [0, 100.0, 6.0], [0, 0, 1]])
    images = np.random.default_rng(1).integers(1, 256, (1, height, width), dtype=np.uint8)
    _assert_matches_opencv(images, cam, new_k)


@pytest.mark.parametrize("new_fx, k", [(1e-150, (1.0, 0.0, 0.0)), (1e-200, (1.0, 1.0, 0.0)),
                                       (1e-60, (0.0, 0.0, 1e-300))])
def test_undistort_non_finite_positions(new_fx, k):
    """Overflowing coordinates give NaN through OpenCV's zero thin-prism terms (0 * inf); NaN saturates."""
    width, height = 21, 5
    cam = CameraModel(fx=100.0, fy=100.0, cx=10.0, cy=2.0, k1=k[0], k4=k[1], k6=k[2])
    new_k = np.array([[new_fx, 0, 10.5], [0, 1.0, 2.0], [0, 0, 1]])
    images = np.random.default_rng(2).integers(1, 256, (1, height, width), dtype=np.uint8)
    assert (_reference_opencv_undistort(images, cam, new_k) > 0).any()
    _assert_matches_opencv(images, cam, new_k)


@pytest.mark.parametrize("int_min", [False, True], ids=["opencv-5-saturates", "opencv-4-int-min"])
def test_fixed_point_positions_beyond_int32_follow_the_installed_opencv(monkeypatch, int_min):
    """OpenCV 5 saturates a quantised position beyond int32 (NaN to INT32_MAX); 4.x makes all of them
    INT32_MIN. Both rules are run; the whole op is compared with the installed cv2 above."""
    monkeypatch.setattr(undistort_module, "overflow_gives_int_min", lambda: int_min)
    positions = torch.tensor([math.nan, 1e8, -1e8, 2**31 / 32, 5.0, -0.015625], dtype=torch.float64)
    lo, hi = -(2**31), 2**31 - 1
    expected = [lo, lo, lo, lo, 160, 0] if int_min else [hi, hi, lo, hi, 160, 0]
    assert undistort_module._quantize(positions).tolist() == expected


def test_undistort_batch_invariance():
    width, height = 160, 120
    images = np.stack([_crop("camera", width, height, 200, 200), np.zeros((height, width), np.uint8),
                       np.full((height, width), 255, np.uint8),
                       np.random.default_rng(3).integers(0, 256, (height, width), dtype=np.uint8)])
    cam = CameraModel.preset("C4")
    batch = undistort(torch.from_numpy(images)[:, None], cam)
    for i in range(len(images)):
        alone = undistort(torch.from_numpy(images[i:i + 1])[:, None], cam)
        assert torch.equal(batch[i:i + 1], alone)
    _assert_matches_opencv(images, cam)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.float16])
def test_undistort_float_input(dtype):
    images = np.stack([_crop("coins", 97, 73, 100, 100), _crop("astronaut", 97, 73, 300, 300)])
    _assert_matches_opencv(images, CameraModel.preset("C2"), dtype=dtype)


def test_undistort_output_dtype():
    images = np.stack([_crop("coins", 97, 73, 10, 200)])
    expected = _reference_opencv_undistort(images, CameraModel.preset("C4"), None)
    batch = torch.from_numpy(images)[:, None]
    for dtype in (torch.uint8, torch.int16, torch.float64):
        out = undistort(batch, CameraModel.preset("C4"), dtype=dtype)
        assert out.dtype == dtype and np.array_equal(out[:, 0].to(torch.uint8).numpy(), expected)
    maps = undistort_maps(CameraModel.preset("C4").for_image(97, 73))
    out = remap_bilinear_exact(batch, *maps, dtype=torch.uint8)
    assert out.dtype == torch.uint8 and np.array_equal(out[:, 0].numpy(), expected)
    soft = undistort(batch, CameraModel.preset("C4"), exact=False, dtype=torch.float64)
    assert soft.dtype == torch.float64


@pytest.mark.slow
def test_undistort_full_resolution():
    cam = CameraModel.preset("C1")
    img = cv2.resize(_photo("astronaut"), (4000, 3000), interpolation=cv2.INTER_CUBIC)
    _assert_matches_opencv(img[None], cam)


# ----------------------------------------------------------------------------- maps and remap
@pytest.mark.parametrize("name", PRESETS)
def test_maps_match_init_undistort_rectify_map(name):
    width, height = 203, 151
    cam = CameraModel.preset(name).for_image(width, height)
    new_k, _ = cv2.getOptimalNewCameraMatrix(cam.K, cam.dist_coeffs, (width, height), 0.5)
    for k in (cam.K, new_k):
        map_x, map_y = undistort_maps(cam, new_camera_matrix=k, size=(width, height), striped=False)
        assert map_x.dtype == torch.float64 and map_x.shape == (height, width)
        iu, iv = _cv_map_as_int(cam, k, (width, height))
        assert np.array_equal(torch.round(map_x * 32).long().numpy(), iu)
        assert np.array_equal(torch.round(map_y * 32).long().numpy(), iv)
        f1, f2 = cv2.initUndistortRectifyMap(cam.K, cam.dist_coeffs, None, k, (width, height), cv2.CV_32FC1)
        assert np.array_equal(map_x.float().numpy(), f1) and np.array_equal(map_y.float().numpy(), f2)


def test_maps_are_cached(monkeypatch):
    undistort_module.clear_undistort_cache()
    calls = []
    original = undistort_module._opencv_source_positions
    monkeypatch.setattr(undistort_module, "_opencv_source_positions",
                        lambda *a, **k: calls.append(1) or original(*a, **k))
    cam = CameraModel.preset("C3")
    img = torch.zeros(1, 1, 30, 40, dtype=torch.uint8)
    undistort(img, cam)
    undistort(img + 1, cam)
    undistort(img, cam, exact=False)
    undistort_maps(cam.for_image(40, 30))
    assert len(calls) == 1
    undistort(img, cam, new_camera_matrix=cam.for_image(40, 30).K * [[1.1], [1.1], [1]])
    assert len(calls) == 2


def _opencv_weight_table() -> np.ndarray:
    """OpenCV's 32 x 32 table of int16 bilinear weights (initInterTab2D, INTER_LINEAR, fixed point).

    Each weight is ``saturate_cast<short>(wy * wx * 2**15)`` of float32 1-D weights; when the four do not
    sum to 2**15 the difference goes to a chosen tap. Only entry (0, 0) needs it: its 32768 saturates to
    32767 and, since OpenCV's search for the largest tap starts at the bottom-right one (all others 0
    there), the missing 1 lands on the bottom-right tap.
    """
    table = np.zeros((32 * 32, 4), np.int64)
    one_d = [(np.float32(1) - np.float32(i) / np.float32(32), np.float32(i) / np.float32(32)) for i in range(32)]
    for a in range(32):
        for b in range(32):
            w = [np.float32(one_d[a][r] * one_d[b][c]) * np.float32(32768) for r in (0, 1) for c in (0, 1)]
            w = [min(int(v), 32767) for v in w]
            if sum(w) != 32768:
                w[3] -= sum(w) - 32768
            table[a * 32 + b] = w
    return table


def test_fixed_point_weights_equal_opencv_table():
    table = _opencv_weight_table()
    rng = np.random.default_rng(4)
    taps = np.concatenate([rng.integers(0, 256, (3000, 4)), np.array(np.meshgrid(*[[0, 255]] * 4)).reshape(4, -1).T])
    expected = (taps @ table.T + (1 << 14)) >> 15  # (taps, fractions)
    # Each row of `taps` is a 2 x 2 source; output pixel f reads it at fraction f with all four taps inside.
    code = torch.arange(1024, dtype=torch.int16) | (0b1111 << undistort_module._TAP_BITS)
    got = undistort_module._bilinear_fixed_point(torch.from_numpy(taps.astype(np.uint8)),
                                                 torch.zeros(1024, dtype=torch.int32), code, 2, torch.int64)
    assert np.array_equal(got.numpy(), expected)


def _reference_opencv_remap(images: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    m1, m2 = cv2.convertMaps(map_x.astype(np.float32), map_y.astype(np.float32), cv2.CV_16SC2)
    return np.stack([cv2.remap(img, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT) for img in images])


@settings(max_examples=examples(40), deadline=None)
@given(src=st.tuples(st.integers(1, 40), st.integers(1, 40)), out=st.tuples(st.integers(1, 40), st.integers(1, 40)),
       seed=st.integers(0, 2**32 - 1), ties=st.booleans())
def test_remap_bilinear_exact_matches_cv2_remap(src, out, seed, ties):
    rng = np.random.default_rng(seed)
    (sh, sw), (oh, ow) = src, out
    images = rng.integers(0, 256, (2, sh, sw), dtype=np.uint8)
    map_x = rng.uniform(-3, sw + 2, (oh, ow)).astype(np.float32)
    map_y = rng.uniform(-3, sh + 2, (oh, ow)).astype(np.float32)
    if ties:  # odd multiples of 1/64: every rounding is a tie
        map_x = ((np.floor(map_x * 32) + 0.5) / 32).astype(np.float32)
        map_y = ((np.floor(map_y * 32) + 0.5) / 32).astype(np.float32)
    expected = _reference_opencv_remap(images, map_x, map_y)
    for dtype in (torch.uint8, torch.float32):
        got = remap_bilinear_exact(torch.from_numpy(images)[:, None].to(dtype), torch.from_numpy(map_x),
                                   torch.from_numpy(map_y))
        assert int((got[:, 0].to(torch.uint8).numpy() != expected).sum()) == 0


@settings(max_examples=examples(40), deadline=None)
@given(src=st.tuples(st.integers(1, 40), st.integers(1, 40)), out=st.tuples(st.integers(1, 60), st.integers(1, 60)),
       batch=st.integers(1, 3), seed=st.integers(0, 2**32 - 1),
       kind=st.sampled_from(["inside", "border", "far", "nan"]))
def test_remap_loop_equals_the_tensor_kernel(src, out, batch, seed, kind):
    """The C++ loop (``compile=None`` on uint8) gives the eager tensor kernel's values to the bit, for
    uint8 and float32 outputs: positions inside, on the border, far outside (int16 wrap and
    saturation in the plan) and NaN."""
    from wirenet.ops._native import native_available

    assert native_available("remap")  # this machine builds it; CI too
    rng = np.random.default_rng(seed)
    (sh, sw), (oh, ow) = src, out
    images = torch.from_numpy(rng.integers(0, 256, (batch, 1, sh, sw), dtype=np.uint8))
    spread = {"inside": 0.0, "border": 2.0, "far": 1e5, "nan": 2.0}[kind]
    map_x = torch.from_numpy(rng.uniform(-spread, sw - 1 + spread, (oh, ow)))
    map_y = torch.from_numpy(rng.uniform(-spread, sh - 1 + spread, (oh, ow)))
    if kind == "nan":
        map_x[torch.from_numpy(rng.random((oh, ow)) < 0.2)] = float("nan")
    for dtype in (torch.uint8, torch.float32):
        loop = remap_bilinear_exact(images, map_x, map_y, dtype=dtype)
        tensor = remap_bilinear_exact(images, map_x, map_y, dtype=dtype, compile=False)
        assert loop.dtype == dtype and torch.equal(loop, tensor), (kind, dtype)


def test_remap_loop_is_used_and_can_be_turned_off(monkeypatch):
    """``compile=None`` on uint8 runs the loop; ``WIRENET_NATIVE=0`` the tensor kernel, same values."""
    from wirenet.ops import _native

    calls = []
    real = _native.native_module

    def counting(name):
        calls.append(name)
        return real(name)

    images = torch.from_numpy(_crop("camera", 200, 150))[None, None]
    cam = CameraModel.preset("C2")
    monkeypatch.setattr(undistort_module, "native_module", counting)
    with_loop = undistort(images, cam, dtype=torch.uint8)
    assert calls == ["remap"]
    monkeypatch.setenv("WIRENET_NATIVE", "0")
    monkeypatch.setattr(_native, "_BUILT", {})
    assert torch.equal(undistort(images, cam, dtype=torch.uint8), with_loop)
    assert calls == ["remap"]
    assert np.array_equal(with_loop[0, 0].numpy(), _reference_opencv_undistort(images[:, 0].numpy(), cam, None)[0])


def test_remap_bilinear_exact_border_taps_count_as_zero():
    img = np.full((4, 5), 200, np.uint8)
    map_x = np.array([[-1.5, -1.0, -0.5, 4.0, 4.5, 2.0, -1.0, 5.0]], np.float32)
    map_y = np.array([[1.0, 1.0, 1.0, 1.0, 1.0, -0.5, -1.0, 2.0]], np.float32)
    expected = _reference_opencv_remap(img[None], map_x, map_y)
    got = remap_bilinear_exact(torch.from_numpy(img)[None, None], torch.from_numpy(map_x), torch.from_numpy(map_y))
    assert np.array_equal(got[0, 0].to(torch.uint8).numpy(), expected[0])
    assert expected[0, 0].tolist() == [0, 0, 100, 200, 100, 100, 0, 0]


def test_remap_bilinear_float_is_plain_bilinear():
    img = torch.tensor([[[[0.0, 10.0, 20.0], [30.0, 40.0, 50.0]]]], dtype=torch.float64)
    map_x = torch.tensor([[0.25, 1.5, -0.5, 2.5, -2.0]], dtype=torch.float64)
    map_y = torch.tensor([[0.5, 0.0, 0.0, 1.0, 0.0]], dtype=torch.float64)
    out = remap_bilinear(img, map_x, map_y)[0, 0]
    assert torch.allclose(out, torch.tensor([17.5, 15.0, 0.0, 25.0, 0.0], dtype=torch.float64))


# ----------------------------------------------------------------------------- float mode and gradients
@pytest.mark.parametrize("name", PRESETS)
def test_float_mode_close_to_exact(name):
    """Float mode vs exact, per pixel: ``|diff| <= 0.5 + 2 L / 64``.

    0.5 is the exact mode's final rounding; positions move by at most 1/64 px per axis in the 1/32
    quantisation, and ``L`` bounds the bilinear surface's slope: the largest difference of neighbouring
    source pixels (zeros outside) in the 4 x 4 block around the position. Measured on these
    photographs: max |diff| 3.6, mean 0.2 grey levels.
    """
    width, height = 200, 150
    images = np.stack([_crop("camera", width, height, 100, 50), _crop("coins", width, height, 20, 20)])
    batch = torch.from_numpy(images)[:, None]
    cam = CameraModel.preset(name)
    exact = undistort(batch, cam)
    soft = undistort(batch, cam, exact=False)
    diff = (soft - exact).abs()[:, 0].numpy()
    map_x, map_y = undistort_maps(cam.for_image(width, height))
    pad = 3
    for img, d in zip(images, diff):
        src = np.pad(img.astype(np.int64), pad)
        step = np.zeros_like(src)
        step[:, :-1] = np.abs(np.diff(src, axis=1))
        step[:-1, :] = np.maximum(step[:-1, :], np.abs(np.diff(src, axis=0)))
        block = np.lib.stride_tricks.sliding_window_view(step, (4, 4)).max(axis=(-1, -2))
        cx = np.clip(np.floor(map_x.numpy()).astype(np.int64) - 1 + pad, 0, block.shape[1] - 1)
        cy = np.clip(np.floor(map_y.numpy()).astype(np.int64) - 1 + pad, 0, block.shape[0] - 1)
        bound = 0.5 + 2 * block[cy, cx] / 64 + 1e-4
        assert (d <= bound).all(), f"float mode exceeds its bound by {float((d - bound).max())}"
    assert float(diff.mean()) < 0.3


def test_gradcheck_image():
    cam = CameraModel(fx=8.0, fy=7.5, cx=3.2, cy=2.6, k1=-0.3, k2=0.1, p1=0.01, p2=-0.02, k3=0.05)
    img = torch.rand(2, 1, 6, 7, dtype=torch.float64, requires_grad=True) * 255
    img = img.detach().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: undistort(x, cam, exact=False), (img,))


def test_gradcheck_distortion_coefficients():
    cam = CameraModel(fx=8.0, fy=7.5, cx=3.2, cy=2.6, k1=-0.3, k2=0.1, p1=0.01, p2=-0.02, k3=0.05)
    img = torch.rand(1, 1, 6, 7, dtype=torch.float64) * 255
    rest = torch.tensor([0.1, 0.01, -0.02, 0.05], dtype=torch.float64)
    k1 = torch.tensor([-0.3], dtype=torch.float64, requires_grad=True)

    def f(k1):
        coeffs = torch.cat([k1, rest])
        return undistort(img, cam, exact=False, dist_coeffs=coeffs)

    assert torch.autograd.gradcheck(f, (k1,))
    full = torch.tensor(cam.dist_coeffs, dtype=torch.float64, requires_grad=True)
    undistort(img, cam, exact=False, dist_coeffs=full).sum().backward()
    assert full.grad is not None and bool(torch.isfinite(full.grad).all()) and float(full.grad.abs().sum()) > 0


def test_exact_forward_surrogate_backward():
    images = torch.from_numpy(_crop("camera", 97, 73, 300, 300))[None, None].float()
    cam = CameraModel.preset("C1")
    x_exact = images.clone().requires_grad_(True)
    x_soft = images.clone().requires_grad_(True)
    out = undistort(x_exact, cam)
    assert torch.equal(out.detach(), undistort(images, cam))
    weights = torch.rand_like(out)
    (out * weights).sum().backward()
    (undistort(x_soft, cam, exact=False) * weights).sum().backward()
    assert torch.allclose(x_exact.grad, x_soft.grad)


def test_module_learnable_distortion():
    cam = CameraModel.preset("C2")
    layer = Undistort(cam, learn_distortion=True)
    assert isinstance(layer.dist_coeffs, torch.nn.Parameter)
    images = np.stack([_crop("coins", 97, 73, 40, 40)])
    out = layer(torch.from_numpy(images)[:, None].float())
    assert np.array_equal(out[:, 0].detach().to(torch.uint8).numpy(), _reference_opencv_undistort(images, cam, None))
    out.mean().backward()
    assert layer.dist_coeffs.grad is not None and float(layer.dist_coeffs.grad.abs().sum()) > 0
    soft_layer = Undistort(cam, exact=False)
    assert list(soft_layer.parameters()) == []
    assert soft_layer(torch.zeros(1, 1, 30, 40)).shape == (1, 1, 30, 40)


# ----------------------------------------------------------------------------- points
def _reference_opencv_undistort_points(points: np.ndarray, camera: CameraModel, p: np.ndarray | None) -> np.ndarray:
    return cv2.undistortPoints(points[:, None, :], camera.K, camera.dist_coeffs, P=p)[:, 0]


def _raw_points(seed: int, n: int = 500) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts = np.c_[rng.uniform(-100, 4100, n), rng.uniform(-100, 3100, n)]
    return np.r_[pts, [[0, 0], [3999, 0], [0, 2999], [3999, 2999], [1950, 1500]]]


@pytest.mark.parametrize("name", PRESETS)
def test_undistort_points_opencv_method_matches_cv2(name):
    """Measured difference: 0 px (same float64 operations); asserted <= 1e-9 px."""
    cam = CameraModel.preset(name)
    pts = _raw_points(PRESETS.index(name))
    new_k, _ = cv2.getOptimalNewCameraMatrix(cam.K, cam.dist_coeffs, (4000, 3000), 0.7)
    for p in (cam.K, new_k):
        got = undistort_points(torch.from_numpy(pts), cam, new_camera_matrix=p, method="opencv").numpy()
        assert np.abs(got - _reference_opencv_undistort_points(pts, cam, p)).max() <= 1e-9
    got = undistort_points(torch.from_numpy(pts), cam, method="opencv", normalized=True).numpy()
    assert np.abs(got - _reference_opencv_undistort_points(pts, cam, None)).max() <= 1e-12


def _reference_opencv_undistort_points_iter(points: np.ndarray, camera: CameraModel, iterations: int) -> np.ndarray:
    """cv2's fixed-point undistortion with ``iterations`` steps, in pixels of ``camera.K``: OpenCV 5 takes
    the criteria in ``undistortPoints``, 4.x in ``undistortPointsIter``."""
    criteria = (cv2.TERM_CRITERIA_COUNT, iterations, 0.01)
    src = points[:, None, :]
    if hasattr(cv2, "undistortPointsIter"):
        return cv2.undistortPointsIter(src, camera.K, camera.dist_coeffs, None, camera.K, criteria)[:, 0]
    return cv2.undistortPoints(src, camera.K, camera.dist_coeffs, P=camera.K, criteria=criteria)[:, 0]


@settings(max_examples=examples(25), deadline=None)
@given(camera=_cameras(), seed=st.integers(0, 2**32 - 1), iterations=st.integers(1, 12))
def test_undistort_points_opencv_method_random_cameras(camera, seed, iterations):
    cam, width, height = camera
    rng = np.random.default_rng(seed)
    pts = np.c_[rng.uniform(-0.2, 1.2, 50) * width, rng.uniform(-0.2, 1.2, 50) * height]
    expected = _reference_opencv_undistort_points_iter(pts, cam, iterations)
    got = undistort_points(torch.from_numpy(pts), cam, method="opencv", iterations=iterations).numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12, equal_nan=True)  # NaN where cv2 has NaN


@pytest.mark.parametrize("name", PRESETS)
def test_undistort_points_newton_is_accurate(name):
    """Newton agrees with CameraModel.undistort_pixels (measured <= 2e-12 px) and inverts distort_points."""
    cam = CameraModel.preset(name)
    pts = _raw_points(10 + PRESETS.index(name))
    got = undistort_points(torch.from_numpy(pts), cam).numpy()
    expected = np.stack(cam.undistort_pixels(pts[:, 0], pts[:, 1]), -1)
    assert np.abs(got - expected).max() <= 1e-6
    back = distort_points(torch.from_numpy(got), cam).numpy()
    assert np.abs(back - pts).max() <= 1e-6
    batched = undistort_points(torch.from_numpy(np.stack([pts, pts[::-1]])).float(), cam)
    assert batched.shape == (2, len(pts), 2) and batched.dtype == torch.float32
    assert np.abs(batched[1].double().numpy() - got[::-1]).max() <= 1e-3


@pytest.mark.parametrize("name", PRESETS)
def test_distort_points_matches_project_points(name):
    cam = CameraModel.preset(name)
    rng = np.random.default_rng(20)
    pix = np.c_[rng.uniform(0, 4000, 300), rng.uniform(0, 3000, 300)]
    normalised = np.c_[(pix[:, 0] - cam.cx) / cam.fx, (pix[:, 1] - cam.cy) / cam.fy]
    expected = cv2.projectPoints(np.c_[normalised, np.ones(len(pix))], np.zeros(3), np.zeros(3), cam.K,
                                 cam.dist_coeffs)[0][:, 0]
    got = distort_points(torch.from_numpy(pix), cam).numpy()
    assert np.abs(got - expected).max() <= 1e-9
    assert np.abs(got - np.stack(cam.distort_pixels(pix[:, 0], pix[:, 1]), -1)).max() <= 1e-9
    got_n = distort_points(torch.from_numpy(normalised), cam, normalized=True).numpy()
    assert np.abs(got_n - expected).max() <= 1e-9
    new_k, _ = cv2.getOptimalNewCameraMatrix(cam.K, cam.dist_coeffs, (4000, 3000), 1.0)
    in_new = undistort_points(torch.from_numpy(pix), cam, new_camera_matrix=new_k)
    assert np.abs(distort_points(in_new, cam, new_camera_matrix=new_k).numpy() - pix).max() <= 1e-6


# ----------------------------------------------------------------------------- optimal new camera matrix
@pytest.mark.parametrize("name", PRESETS)
@pytest.mark.parametrize("alpha", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("center", [False, True])
@pytest.mark.parametrize("new_size", [None, (2000, 1500), (3001, 2999)])
def test_get_optimal_new_camera_matrix_matches_cv2(name, alpha, center, new_size):
    """Measured: identical matrices (relative difference 0) and identical ROIs."""
    cam = CameraModel.preset(name)
    expected_k, expected_roi = cv2.getOptimalNewCameraMatrix(cam.K, cam.dist_coeffs, cam.size, alpha,
                                                             new_size or cam.size, center)
    got_k, got_roi = get_optimal_new_camera_matrix(cam, alpha, new_size=new_size, center_principal_point=center)
    assert got_k.dtype == np.float64 and got_k.shape == (3, 3)
    np.testing.assert_array_equal(got_k, expected_k)
    assert tuple(got_roi) == tuple(expected_roi)


@settings(max_examples=examples(40), deadline=None)
@given(camera=_cameras(), alpha=st.sampled_from([0.0, 0.5, 1.0]) | st.floats(-0.5, 1.5), center=st.booleans())
def test_get_optimal_new_camera_matrix_random_cameras(camera, alpha, center):
    """Random cameras and sizes from 1 x 1 (a 1-px side divides by 0, as in cv2): identical matrices,
    NaN where cv2 has NaN, and identical ROIs. Measured: 4,800 of 4,800 cases each with 5.1 and 4.10."""
    cam, width, height = camera
    cam = dataclasses.replace(cam, width=width, height=height)
    if tuple(int(p) for p in cv2.__version__.split(".")[:2]) < (4, 12):
        # Before 4.12, undistortPoints gives NaN where 4.12 on give +-inf for a point whose fixed-point
        # iteration overflows (a 1-px-wide image with k5 = k6 = 0.5); wirenet follows 4.12 on. Such
        # cameras are left out here, and only here (_opencv_version.py names the difference).
        grid = np.array([[gx * (width - 1) / 8, gy * (height - 1) / 8] for gy in range(9) for gx in range(9)])
        assume(np.isfinite(cv2.undistortPoints(grid[:, None, :], cam.K, cam.dist_coeffs)).all())
    expected_k, expected_roi = cv2.getOptimalNewCameraMatrix(cam.K, cam.dist_coeffs, (width, height), alpha,
                                                             (width, height), center)
    got_k, got_roi = get_optimal_new_camera_matrix(cam, alpha, center_principal_point=center)
    np.testing.assert_array_equal(got_k, expected_k)
    assert tuple(got_roi) == tuple(expected_roi)


@pytest.mark.parametrize("alpha", [0.0, 0.5, 1.0])
def test_get_optimal_new_camera_matrix_of_a_folding_distortion(alpha):
    """A distortion that folds the frame: interior grid points undistort up to 1e165 px away. OpenCV
    bounds the outer rectangle by the grid's border points from 4.12 on and by all of its points
    before; wirenet follows the installed cv2. (Before 4.12 the matrix for ``alpha = 1`` has a
    determinant that underflows to 0; its ROI comes from applying it forward, which needs no inverse.)"""
    cam = CameraModel(fx=3.0, fy=3.0, cx=0.0, cy=2.0, k1=-1.0, k6=-0.5, width=2, height=2)
    expected_k, expected_roi = cv2.getOptimalNewCameraMatrix(cam.K, cam.dist_coeffs, (2, 2), alpha)
    got_k, got_roi = get_optimal_new_camera_matrix(cam, alpha)
    np.testing.assert_array_equal(got_k, expected_k)
    assert tuple(got_roi) == tuple(expected_roi)


# ----------------------------------------------------------------------------- errors
def _img(*shape, dtype=torch.uint8):
    return torch.zeros(*shape, dtype=dtype)


@pytest.mark.parametrize("call, error, match", [
    (lambda: undistort(_img(30, 40), CameraModel.preset("C1")), ValueError, "image must have shape"),
    (lambda: undistort(_img(1, 2, 30, 40), CameraModel.preset("C1")), ValueError, "one channel"),
    (lambda: undistort(_img(0, 1, 30, 40), CameraModel.preset("C1")), ValueError, "empty"),
    (lambda: undistort(torch.full((1, 1, 3, 4), math.nan), CameraModel.preset("C1")), ValueError, "NaN"),
    (lambda: undistort(torch.full((1, 1, 3, 4), 0.5), CameraModel.preset("C1")), ValueError, "8-bit"),
    (lambda: undistort(torch.full((1, 1, 3, 4), 300.0), CameraModel.preset("C1")), ValueError, "8-bit"),
    (lambda: undistort(_img(1, 1, 30, 40), "C1"), TypeError, "camera must be a CameraModel"),
    (lambda: undistort(_img(1, 1, 30, 30), CameraModel.preset("C1")), CameraError, "aspect"),
    (lambda: undistort(_img(1, 1, 30, 40), CameraModel.preset("C1"), new_camera_matrix=np.eye(2)),
     ValueError, "new_camera_matrix must have shape"),
    (lambda: undistort(_img(1, 1, 30, 40), CameraModel.preset("C1"), new_camera_matrix=np.zeros((3, 3))),
     ValueError, "new_camera_matrix is singular"),
    (lambda: undistort(_img(1, 1, 30, 40), CameraModel.preset("C1"), new_camera_matrix=np.full((3, 3), np.nan)),
     ValueError, "new_camera_matrix holds NaN"),
    (lambda: undistort(_img(1, 1, 30, 40), CameraModel.preset("C1"), dist_coeffs=torch.zeros(3)),
     ValueError, "dist_coeffs must be a 1-D tensor"),
    (lambda: undistort(_img(1, 1, 30, 40), CameraModel.preset("C1"), dist_coeffs=[0.0] * 5),
     TypeError, "dist_coeffs must be a torch.Tensor"),
    (lambda: undistort(_img(1, 1, 30, 40), CameraModel.preset("C1"), exact=False, dtype=torch.uint8),
     ValueError, "dtype must be a floating dtype"),
    (lambda: undistort(_img(1, 1, 30, 40), CameraModel.preset("C1"), dtype="uint8"), TypeError,
     "dtype must be a torch.dtype"),
    (lambda: undistort_maps(CameraModel(fx=1.0, fy=1.0, cx=0.0, cy=0.0)), CameraError, "has no size"),
    (lambda: undistort_maps(CameraModel.preset("C1"), size=(0, 3)), ValueError, "size must be"),
    (lambda: remap_bilinear_exact(_img(1, 1, 3, 4), torch.zeros(2, 2), torch.zeros(2, 3)), ValueError,
     "same shape"),
    (lambda: remap_bilinear_exact(_img(1, 1, 3, 4), torch.zeros(2, 2, dtype=torch.int64), torch.zeros(2, 2)),
     TypeError, "map_x must be a floating"),
    (lambda: remap_bilinear(_img(1, 1, 3, 4), torch.zeros(2), torch.zeros(2)), ValueError, "map_x must be a non-empty"),
    (lambda: remap_bilinear(_img(1, 1, 3, 4), torch.full((1, 1), math.inf), torch.zeros(1, 1)), ValueError, "finite"),
    (lambda: undistort_points(torch.zeros(3, 3), CameraModel.preset("C1")), ValueError, "points must have shape"),
    (lambda: undistort_points(torch.zeros(3, 2, dtype=torch.int64), CameraModel.preset("C1")), TypeError, "floating"),
    (lambda: undistort_points(torch.full((3, 2), math.nan), CameraModel.preset("C1")), ValueError, "NaN"),
    (lambda: undistort_points(torch.zeros(3, 2), CameraModel.preset("C1"), method="lm"), ValueError, "method"),
    (lambda: undistort_points(torch.zeros(3, 2), CameraModel.preset("C1"), iterations=-1), ValueError, "iterations"),
    (lambda: distort_points(np.zeros((3, 2)), CameraModel.preset("C1")), TypeError, "points must be a torch.Tensor"),
    (lambda: get_optimal_new_camera_matrix(CameraModel(fx=1.0, fy=1.0, cx=0.0, cy=0.0), 0.0), CameraError,
     "has no size"),
    (lambda: get_optimal_new_camera_matrix(CameraModel.preset("C1"), math.nan), ValueError, "alpha"),
    (lambda: get_optimal_new_camera_matrix(CameraModel.preset("C1"), 0.0, new_size=(10,)), ValueError, "size must be"),
])
def test_bad_input_raises_clear_error(call, error, match):
    with pytest.raises(error, match=match):
        call()


def test_float_mode_accepts_non_integer_values():
    out = undistort(torch.full((1, 1, 30, 40), 0.5), CameraModel.preset("C1"), exact=False)
    assert out.shape == (1, 1, 30, 40) and 0.0 <= float(out.min()) and float(out.max()) <= 0.5


@pytest.mark.slow
def test_compiled_kernel_matches_eager():
    images = np.stack([_crop("astronaut", 400, 300, 50, 50), _crop("camera", 400, 300, 0, 100)])
    batch = torch.from_numpy(images)[:, None]
    cam = CameraModel.preset("C3")
    compiled = undistort(batch, cam, compile=True)
    assert torch.equal(compiled, undistort(batch, cam, compile=False))
    assert np.array_equal(compiled[:, 0].to(torch.uint8).numpy(), _reference_opencv_undistort(images, cam, None))


# ----------------------------------------------------------------------------- the valid region


PINCUSHION = CameraModel(fx=700.0, fy=700.0, cx=399.5, cy=299.5, k1=0.1, width=800, height=600, name="pincushion")


def _reference_opencv_invalid(camera: CameraModel, width: int, height: int) -> np.ndarray:
    """The pixels :func:`wirenet.reference.valid_roi` calls invalid: ``cv2.undistort`` of white is not 255."""
    white = np.full((height, width), 255, np.uint8)
    return cv2.undistort(white, camera.K, camera.dist_coeffs) != 255


def _valid_region_case(camera: CameraModel, width: int, height: int):
    from wirenet import reference

    camera = camera.for_image(width, height)
    white = torch.full((1, 1, height, width), 255, dtype=torch.uint8)
    invalid = undistort(white, camera, dtype=torch.uint8)[0, 0].numpy() != 255
    np.testing.assert_array_equal(invalid, _reference_opencv_invalid(camera, width, height))
    _, roi = get_optimal_new_camera_matrix(camera, 0.0)
    _, expected_roi = cv2.getOptimalNewCameraMatrix(camera.K, camera.dist_coeffs, (width, height), 0.0)
    assert tuple(roi) == tuple(expected_roi)
    return reference.valid_roi(camera, width, height), tuple(roi)


_SIZES = [(2000, 1500), (1000, 750), (1001, 751), (333, 250), (640, 479)]


@pytest.mark.parametrize("name", PRESETS)
@pytest.mark.parametrize("size", _SIZES + [pytest.param((4000, 3000), marks=pytest.mark.slow)])
def test_valid_roi_is_not_the_optimal_matrix_roi(name, size):
    """Why the pipeline's crop cannot come from ``getOptimalNewCameraMatrix``: its ROI is the valid
    region of an image undistorted with the *new* matrix it returns, ``(w - 1, h - 1)`` wide for
    ``alpha = 0`` (OpenCV maps the inner rectangle onto ``out_w - 1`` pixel widths), while
    :func:`wirenet.reference.valid_roi` is the valid region of ``cv2.undistort(img, K, D)`` with
    the same ``K``. Measured on C1-C4 at these sizes (4000 x 3000 and 0.5, 0.25, odd sizes):
    ``valid_roi`` is the whole frame, the alpha-0 ROI (torch, equal to cv2's) one pixel short on
    both sides. What the torch engine has exactly is ``valid_roi``'s input: wirenet's undistort
    of a white frame equals cv2's bit for bit, so its validity mask is the same."""
    width, height = size
    valid, optimal = _valid_region_case(CameraModel.preset(name), width, height)
    assert valid == (0, 0, width, height)
    assert optimal == (0, 0, width - 1, height - 1)


def test_valid_roi_with_black_corners_is_not_any_optimal_matrix_roi():
    """Pincushion distortion (k1 > 0) blackens the corners: ``valid_roi`` crops them, (18, 14, 764,
    572) here, while the alpha-0 and alpha-1 ROIs are (0, 0, 799, 599) and (6, 8, 787, 583)."""
    valid, optimal = _valid_region_case(PINCUSHION, 800, 600)
    assert valid == (18, 14, 764, 572) and optimal == (0, 0, 799, 599)
    assert tuple(get_optimal_new_camera_matrix(PINCUSHION, 1.0)[1]) == (6, 8, 787, 583)
