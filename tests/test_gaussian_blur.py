"""gaussian_blur against the installed cv2.GaussianBlur (8-bit fixed point), bit for bit."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import wirenet.ops.filter2d as filter2d_module
from wirenet import paper
from wirenet.ops.gaussian_blur import (
    OPENCV_SMALL_KERNELS,
    GaussianBlur,
    gaussian_blur,
    gaussian_kernel1d,
    opencv_gaussian_kernel,
    opencv_gaussian_kernel_fixed_point,
    opencv_gaussian_ksize,
)
from budget import examples
from images import assert_exact, photographs, synthetic_images


def _reference_opencv_gaussian_blur(images: np.ndarray, ksize, sigma: float, sigma_y: float = 0.0) -> np.ndarray:
    """cv2.GaussianBlur(src, ksize, sigma, sigmaY=sigma_y) per image of a (B, H, W) uint8 stack."""
    ksize = (ksize, ksize) if isinstance(ksize, int) else tuple(ksize)
    return np.stack([cv2.GaussianBlur(im, ksize, sigma, sigmaY=sigma_y) for im in images])


def _assert_matches_opencv(images: np.ndarray, ksize, sigma: float = 0.0, sigma_y: float = 0.0) -> None:
    """gaussian_blur on uint8 and float32 input, and the GaussianBlur module, all equal cv2 exactly."""
    expected = _reference_opencv_gaussian_blur(images, ksize, sigma, sigma_y)
    batch = torch.from_numpy(images).unsqueeze(1)
    sy = None if sigma_y <= 0 else sigma_y
    outputs = {
        "uint8": gaussian_blur(batch, ksize, sigma, sigma_y=sy),
        "float32": gaussian_blur(batch.float(), ksize, torch.tensor(sigma), sigma_y=sy),
        "module": GaussianBlur(ksize, sigma, sigma_y=sy, learnable=False)(batch),
        "uint8 out": gaussian_blur(batch, ksize, sigma, sigma_y=sy, dtype=torch.uint8),
        "module, uint8 out": GaussianBlur(ksize, sigma, sigma_y=sy, learnable=False)(batch, dtype=torch.uint8),
    }
    assert_exact(outputs, expected, batch, uint8_outputs=("uint8 out", "module, uint8 out"))






# ------------------------------------------------------------------ kernels


@settings(max_examples=examples(40), deadline=None)
@given(batch=st.integers(1, 3), h=st.integers(1, 150), w=st.integers(1, 70), seed=st.integers(0, 2**32 - 1),
       kx=st.sampled_from([1, 3, 5, 7, 9, 15]), ky=st.sampled_from([1, 3, 5, 7, 9, 15]),
       sigma=st.sampled_from([0.0, 0.6, 1.3, 4.0]), threads=st.sampled_from([1, 2, 3]))
def test_loop_equals_the_tensor_path_and_cv2(batch, h, w, seed, kx, ky, sigma, threads):
    """The C++ loop (CPU) gives the tensor path's values and cv2's, uint8 and float32 out: kernels
    larger than the image (reflected several times), stripes of rows split among 1-3 threads."""
    from wirenet.ops import gaussian_blur as blur_module
    from wirenet.ops._native import native_available

    assert native_available("gaussian_blur")  # this machine builds it; CI too
    rng = np.random.default_rng(seed)
    images = rng.integers(0, 256, (batch, h, w), dtype=np.uint8)
    x = torch.from_numpy(images)[:, None]
    threads_before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        loops = [gaussian_blur(x, (kx, ky), sigma, dtype=dtype) for dtype in (torch.uint8, None)]
    finally:
        torch.set_num_threads(threads_before)
    real = blur_module.native_available
    blur_module.native_available = lambda name: False
    try:
        tensors = [gaussian_blur(x, (kx, ky), sigma, dtype=dtype) for dtype in (torch.uint8, None)]
    finally:
        blur_module.native_available = real
    for loop, tensor in zip(loops, tensors):
        assert loop.dtype == tensor.dtype and torch.equal(loop, tensor)
    expected = _reference_opencv_gaussian_blur(images, (kx, ky), sigma)
    assert np.array_equal(loops[0][:, 0].numpy(), expected)


@pytest.mark.parametrize("ksize", [1, 3, 5, 7, 9, 11, 13, 15, 21, 31, 51, 101])
@pytest.mark.parametrize("sigma", [0.0, -1.0, 0.01, 0.3, 0.8, 1.0, 1.1, 1.5, 2.0, 3.7, 10.0, 1000.0])
def test_kernel_is_opencvs_bit_for_bit(ksize, sigma):
    expected = cv2.getGaussianKernel(ksize, sigma, ktype=cv2.CV_64F).ravel()
    assert np.array_equal(np.array(opencv_gaussian_kernel(ksize, max(sigma, 0.0))), expected)


@settings(max_examples=examples(100), deadline=None)
@given(ksize=st.integers(0, 40).map(lambda k: 2 * k + 1), sigma=st.floats(0.01, 50.0))
def test_kernel_is_opencvs_bit_for_bit_random_sigma(ksize, sigma):
    expected = cv2.getGaussianKernel(ksize, sigma, ktype=cv2.CV_64F).ravel()
    assert np.array_equal(np.array(opencv_gaussian_kernel(ksize, sigma)), expected)


def test_small_tables_and_fixed_point_kernels():
    assert opencv_gaussian_kernel_fixed_point(5, 0.0) == (16, 64, 96, 64, 16)
    assert opencv_gaussian_kernel_fixed_point(7, 0.0) == (8, 28, 56, 72, 56, 28, 8)
    assert opencv_gaussian_kernel_fixed_point(9, 0.0) == (4, 13, 30, 51, 60, 51, 30, 13, 4)
    for ksize, table in OPENCV_SMALL_KERNELS.items():
        assert np.array_equal(cv2.getGaussianKernel(ksize, 0, ktype=cv2.CV_64F).ravel(), np.array(table))
    for ksize in (3, 11, 31):
        for sigma in (0.0, 0.2, 1.3, 40.0):
            taps = opencv_gaussian_kernel_fixed_point(ksize, sigma)
            assert sum(taps) == 256 and taps == taps[::-1] and min(taps) >= 0


def test_ksize_from_sigma_is_opencvs():
    images = synthetic_images(0, "random", 1, 40, 50)
    for sigma in (0.3, 0.5, 0.9, 1.25, 2.0):
        assert opencv_gaussian_ksize(sigma) == round(6 * sigma + 1) | 1
        _assert_matches_opencv(images, 0, sigma)
    _assert_matches_opencv(images, (0, 5), 1.3)
    _assert_matches_opencv(images, (3, 0), 1.0, 2.2)


# ------------------------------------------------------------------ parity


KSIZES = [1, 3, 5, 7, 9, 11, 13, 15, 21, 31]


@settings(max_examples=examples(60), deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    batch=st.integers(1, 3),
    height=st.integers(1, 64),
    width=st.integers(1, 64),
    kx=st.sampled_from(KSIZES),
    ky=st.sampled_from(KSIZES),
    square=st.booleans(),
    sigma=st.one_of(st.just(0.0), st.floats(0.05, 12.0)),
    sigma_y=st.one_of(st.just(0.0), st.floats(0.05, 12.0)),
    image_kind=st.sampled_from(["random", "constant", "extremes", "structured"]),
)
def test_matches_opencv_on_randomsynthetic_images(seed, batch, height, width, kx, ky, square, sigma, sigma_y, image_kind):
    images = synthetic_images(seed, image_kind, batch, height, width)
    _assert_matches_opencv(images, kx if square else (kx, ky), sigma, sigma_y)


@pytest.mark.parametrize("shape", [(1, 1), (1, 2), (2, 1), (1, 37), (37, 1), (2, 3), (3, 3), (4, 9)])
@pytest.mark.parametrize("ksize", [3, 5, 9, 31, (21, 3), (1, 15)])
def test_images_smaller_than_the_kernel(shape, ksize):
    images = np.stack([synthetic_images(1, "random", 1, *shape)[0], synthetic_images(2, "extremes", 1, *shape)[0]])
    _assert_matches_opencv(images, ksize, 0.0)
    _assert_matches_opencv(images, ksize, 2.5, 0.7)


@pytest.mark.parametrize("name", ["camera", "coins", "moon", "astronaut", "text"])
@pytest.mark.parametrize(("ksize", "sigma", "sigma_y"), [(5, 0.0, 0.0), (7, 0.0, 0.0), (3, 0.0, 0.0),
                                                         (5, 1.0, 0.0), (9, 2.0, 0.5), ((3, 7), 0.0, 0.0),
                                                         (15, 3.0, 0.0)])
def test_matches_opencv_on_photographs(name, ksize, sigma, sigma_y):
    photo = photographs()[name]
    crops = np.stack([photo[40:136, 150:277], photo[:96, -127:]])
    _assert_matches_opencv(crops, ksize, sigma, sigma_y)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["camera", "coins", "astronaut"])
def test_matches_opencv_on_full_photographs(name):
    photo = photographs()[name][None]
    for ksize, sigma in ((5, 0.0), (7, 0.0), (51, 8.0), (201, 30.0)):
        _assert_matches_opencv(photo, ksize, sigma)


def test_papers_kernel_sizes():
    images = np.stack([photographs()["coins"][:90, :100], synthetic_images(5, "random", 1, 90, 100)[0]])
    for ksize in set(paper.GAUSSIAN_KSIZE.values()):
        _assert_matches_opencv(images, ksize, 0.0)


def test_batch_invariance():
    photo = photographs()["camera"][200:240, 180:233]
    images = np.stack([photo, np.zeros_like(photo), np.full_like(photo, 255), synthetic_images(1, "random", 1, 40, 53)[0]])
    together = gaussian_blur(torch.from_numpy(images).unsqueeze(1), (7, 3), 1.7, sigma_y=0.9)
    for i in range(len(images)):
        alone = gaussian_blur(torch.from_numpy(images[i : i + 1]).unsqueeze(1), (7, 3), 1.7, sigma_y=0.9)
        assert torch.equal(together[i : i + 1], alone)


@pytest.mark.slow
@pytest.mark.parametrize("widen", [False, True], ids=["uint8-taps", "float32-taps"])
def test_compiled_path_matches_opencv(monkeypatch, widen):
    """The fused kernel compiled for large CPU images, forced here on a small one (compiling takes
    10-30 s on 2 cores, hence slow), reading its taps as uint8 (AVX-512) and as float32 (AVX2)."""
    monkeypatch.setattr(filter2d_module, "COMPILE_MIN_PIXELS", 0)
    monkeypatch.setattr(filter2d_module, "WIDEN_8BIT_TAPS", widen)
    images = np.stack([photographs()["moon"][:72, :81], synthetic_images(4, "random", 1, 72, 81)[0]])
    _assert_matches_opencv(images, 5, 0.0)
    _assert_matches_opencv(images, (7, 3), 1.4, 0.6)


def test_float64_input_keeps_its_dtype():
    images = synthetic_images(2, "random", 2, 9, 12)
    out = gaussian_blur(torch.from_numpy(images).unsqueeze(1).double(), 5)
    assert out.dtype == torch.float64
    assert np.array_equal(out.squeeze(1).to(torch.uint8).numpy(), _reference_opencv_gaussian_blur(images, 5, 0))


def test_soft_mode_is_the_float_gaussian():
    """exact=False equals cv2.GaussianBlur on float64 images (cv2's double kernel) to rounding."""
    images = synthetic_images(3, "random", 2, 30, 41).astype(np.float64)
    for ksize, sigma, sigma_y in ((5, 0.0, 0.0), (7, 1.3, 0.0), ((5, 9), 0.8, 2.1)):
        expected = _reference_opencv_gaussian_blur(images, ksize, sigma, sigma_y)
        got = gaussian_blur(torch.from_numpy(images).unsqueeze(1), ksize, sigma,
                            sigma_y=sigma_y or None, exact=False)
        assert got.dtype == torch.float64
        np.testing.assert_allclose(got.squeeze(1).numpy(), expected, rtol=0, atol=1e-10)
    # the exact (fixed-point) result stays within one grey level of the float blur
    rounded = gaussian_blur(torch.from_numpy(images).unsqueeze(1), 5, 1.0)
    smooth = gaussian_blur(torch.from_numpy(images).unsqueeze(1), 5, 1.0, exact=False)
    assert (rounded - smooth).abs().max() <= 1.5


# ------------------------------------------------------------------ gradients


def test_gradcheck_soft_mode():
    image = (torch.rand(2, 1, 4, 5, dtype=torch.float64) * 255).requires_grad_()
    sigma = torch.tensor(1.3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda im, s: gaussian_blur(im, 5, s, exact=False), (image, sigma))
    assert torch.autograd.gradcheck(
        lambda im, s: gaussian_blur(im, (3, 5), s, sigma_y=0.5 * s, exact=False), (image, sigma)
    )
    assert torch.autograd.gradcheck(lambda s: gaussian_kernel1d(7, s), (sigma,))


def test_exact_mode_is_straight_through():
    """Forward: cv2's value; backward: the gradient of the float blur, for the image and sigma."""
    images = synthetic_images(3, "random", 2, 12, 13)
    grads = {}
    for exact in (True, False):
        image = torch.from_numpy(images).unsqueeze(1).float().requires_grad_()
        sigma = torch.tensor(1.2, requires_grad=True)
        out = gaussian_blur(image, 5, sigma, exact=exact)
        if exact:
            assert np.array_equal(out.detach().squeeze(1).to(torch.uint8).numpy(),
                                  _reference_opencv_gaussian_blur(images, 5, 1.2))
        weights = torch.linspace(-1, 1, out.numel()).reshape(out.shape)
        (out * weights).sum().backward()
        grads[exact] = (image.grad, sigma.grad)
    for g_exact, g_soft in zip(grads[True], grads[False]):
        torch.testing.assert_close(g_exact, g_soft)


@pytest.mark.parametrize("exact", [True, False])
def test_larger_sigma_lowers_the_variance_of_noise(exact):
    """d var(blur(noise)) / d sigma < 0, finite, and the forward values agree in direction."""
    noise = torch.from_numpy(synthetic_images(7, "random", 2, 40, 40)).unsqueeze(1)
    sigma = torch.tensor(1.0, dtype=torch.float64, requires_grad=True)
    variance = gaussian_blur(noise, 9, sigma, exact=exact).var()
    variance.backward()
    assert torch.isfinite(sigma.grad) and sigma.grad < 0
    with torch.no_grad():
        variances = [gaussian_blur(noise, 9, s, exact=exact).var().item() for s in (0.8, 1.0, 1.2)]
    assert variances[0] > variances[1] > variances[2]


def test_module_learns_log_sigma():
    blur = GaussianBlur(7, 1.5)
    assert [n for n, _ in blur.named_parameters()] == ["log_sigma"]
    assert math.isclose(blur.sigma.item(), 1.5, rel_tol=1e-12)
    noise = torch.from_numpy(synthetic_images(1, "random", 1, 32, 32)).unsqueeze(1)
    blur(noise).var().backward()
    assert torch.isfinite(blur.log_sigma.grad) and blur.log_sigma.grad < 0
    separate = GaussianBlur((5, 3), 1.5, sigma_y=0.7)
    assert sorted(n for n, _ in separate.named_parameters()) == ["log_sigma", "log_sigma_y"]
    separate(noise).var().backward()
    assert separate.log_sigma_y.grad is not None and separate.log_sigma_y.grad < 0
    fixed = GaussianBlur(5)  # sigma 0: cv2's [1, 4, 6, 4, 1] / 16, nothing to learn
    assert list(fixed.parameters()) == [] and fixed.sigma == 0.0
    frozen = GaussianBlur(5, 1.1, learnable=False)
    assert list(frozen.parameters()) == [] and "log_sigma" in dict(frozen.named_buffers())


# ------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    ("call", "error", "match"),
    [
        (lambda: gaussian_blur(torch.zeros(4, 4, dtype=torch.uint8), 5), ValueError, "shape"),
        (lambda: gaussian_blur(torch.zeros(1, 3, 4, 4), 5), ValueError, "one channel"),
        (lambda: gaussian_blur(torch.zeros(0, 1, 4, 4), 5), ValueError, "empty"),
        (lambda: gaussian_blur(torch.full((1, 1, 3, 3), float("nan")), 5), ValueError, "NaN"),
        (lambda: gaussian_blur(torch.full((1, 1, 3, 3), 1.5), 5), ValueError, "8-bit"),
        (lambda: gaussian_blur(torch.full((1, 1, 3, 3), -1.0), 5), ValueError, "8-bit"),
        (lambda: gaussian_blur(torch.zeros(1, 1, 3, 3), 4), ValueError, "odd"),
        (lambda: gaussian_blur(torch.zeros(1, 1, 3, 3), -3), ValueError, "odd"),
        (lambda: gaussian_blur(torch.zeros(1, 1, 3, 3), (3, 6)), ValueError, r"ksize \(y\)"),
        (lambda: gaussian_blur(torch.zeros(1, 1, 3, 3), (3, 3, 3)), ValueError, "pair"),
        (lambda: gaussian_blur(torch.zeros(1, 1, 3, 3), 2.5), TypeError, "int"),
        (lambda: gaussian_blur(torch.zeros(1, 1, 3, 3), 0), ValueError, "sigma"),
        (lambda: gaussian_blur(torch.zeros(1, 1, 3, 3), 5, float("nan")), ValueError, "sigma must be finite"),
        (lambda: gaussian_blur(torch.zeros(1, 1, 3, 3), 5, 1.0, sigma_y=float("inf")), ValueError, "sigma_y"),
        (lambda: gaussian_blur(torch.zeros(1, 1, 3, 3), 5, torch.ones(2)), ValueError, "one-element"),
        (lambda: gaussian_blur(torch.zeros(1, 1, 3, 3), 5, "wide"), TypeError, "sigma"),
        (lambda: GaussianBlur(0), ValueError, "sigma"),
        (lambda: gaussian_blur(torch.zeros(1, 1, 3, 3), 5, dtype=torch.int16), ValueError, "dtype"),
        (lambda: gaussian_blur(torch.zeros(1, 1, 3, 3), 5, exact=False, dtype=torch.uint8), ValueError, "dtype"),
        (lambda: gaussian_blur(torch.zeros(1, 1, 3, 3), 5, torch.tensor(1.0, requires_grad=True), dtype=torch.uint8),
         ValueError, "dtype.*with gradients"),
    ],
)
def test_bad_input_raises_clear_errors(call, error, match):
    with pytest.raises(error, match=match):
        call()
