"""filter2d / sharpen / emboss against the installed cv2.filter2D, bit for bit."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import wirenet.ops.filter2d as filter2d_module
from wirenet import paper
from wirenet.ops.filter2d import (
    LAPLACIAN_4,
    OPENCV_DFT_KERNEL_AREA,
    CompiledKernel,
    Emboss,
    Filter2D,
    Sharpen,
    emboss,
    filter2d,
    sharpen,
)
from budget import examples
from images import assert_exact, photographs, synthetic_images

SHARPEN = np.array(paper.SHARPEN_KERNEL, np.float32)
EMBOSS = np.array(paper.EMBOSS_KERNEL, np.float32)


def _reference_opencv_filter2d(images: np.ndarray, kernel: np.ndarray, anchor=None) -> np.ndarray:
    """cv2.filter2D(src, -1, kernel, anchor) per image of a (B, H, W) uint8 stack."""
    anchor = (-1, -1) if anchor is None else anchor
    return np.stack([cv2.filter2D(im, -1, np.asarray(kernel, np.float32), anchor=anchor) for im in images])


def _assert_matches_opencv(images: np.ndarray, kernel: np.ndarray, anchor=None) -> None:
    """filter2d on uint8 and on float32 input, and the Filter2D module, all equal cv2 exactly."""
    expected = _reference_opencv_filter2d(images, kernel, anchor)
    batch = torch.from_numpy(images).unsqueeze(1)
    outputs = {
        "uint8": filter2d(batch, torch.from_numpy(kernel), anchor=anchor),
        "float32": filter2d(batch.float(), torch.from_numpy(kernel).double(), anchor=anchor),
        "module": Filter2D(torch.from_numpy(kernel), anchor=anchor, learnable=False)(batch),
        "uint8 out": filter2d(batch, torch.from_numpy(kernel), anchor=anchor, dtype=torch.uint8),
        "module, uint8 out": Filter2D(torch.from_numpy(kernel), anchor=anchor, learnable=False)(batch,
                                                                                              dtype=torch.uint8),
    }
    assert_exact(outputs, expected, batch, uint8_outputs=("uint8 out", "module, uint8 out"))




def _kernel(seed: int, kind: str, kh: int, kw: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    if kind == "integer":
        return rng.integers(-5, 6, (kh, kw)).astype(np.float32)
    if kind == "dyadic":  # binary fractions: exact float32 sums, many exact ties (x.5)
        return (rng.integers(-16, 17, (kh, kw)) / 32).astype(np.float32)
    if kind == "decimal":  # 0.1 steps: not representable, the FMA order decides near-ties
        return (rng.integers(-5, 6, (kh, kw)) * 0.1).astype(np.float32)
    if kind == "tiny":  # magnitudes far apart: the float64 emulation's round-to-odd matters
        return (rng.normal(0, 1, (kh, kw)) * 10.0 ** rng.integers(-12, 3, (kh, kw))).astype(np.float32)
    return (rng.normal(0, 1, (kh, kw)) * 3 / np.sqrt(kh * kw)).astype(np.float32)




# ------------------------------------------------------------------ parity


@settings(max_examples=examples(60), deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    batch=st.integers(1, 3),
    height=st.integers(1, 64),
    width=st.integers(1, 64),
    kh=st.integers(1, 11),
    kw=st.integers(1, 11),
    image_kind=st.sampled_from(["random", "constant", "extremes", "structured"]),
    kernel_kind=st.sampled_from(["integer", "dyadic", "decimal", "tiny", "normal"]),
    anchored=st.booleans(),
)
def test_matches_opencv_on_randomsynthetic_images(seed, batch, height, width, kh, kw, image_kind, kernel_kind, anchored):
    images = synthetic_images(seed, image_kind, batch, height, width)
    kernel = _kernel(seed, kernel_kind, kh, kw)
    anchor = None
    if anchored:
        rng = np.random.default_rng(seed + 1)
        anchor = (int(rng.integers(0, kw)), int(rng.integers(0, kh)))
    _assert_matches_opencv(images, kernel, anchor)


@pytest.mark.parametrize("name", ["camera", "coins", "moon", "astronaut", "text"])
@pytest.mark.parametrize("kernel_name", ["sharpen", "emboss", "box", "decimal5x5", "normal7x7", "integer11x11"])
def test_matches_opencv_on_photographs(name, kernel_name):
    kernels = {
        "sharpen": SHARPEN,
        "emboss": EMBOSS,
        "box": np.full((3, 3), 1 / 9, np.float32),
        "decimal5x5": _kernel(5, "decimal", 5, 5),
        "normal7x7": _kernel(7, "normal", 7, 7),
        "integer11x11": _kernel(11, "integer", 11, 11) / 16,
    }
    photo = photographs()[name]
    crops = np.stack([photo[50:146, 150:277], photo[:96, -127:]])  # odd width: the scalar tail
    _assert_matches_opencv(crops, kernels[kernel_name])


@pytest.mark.slow
@pytest.mark.parametrize("name", ["camera", "coins", "astronaut"])
def test_matches_opencv_on_full_photographs(name):
    photo = photographs()[name][None]
    for kernel in (SHARPEN, EMBOSS, _kernel(3, "normal", 5, 5)):
        _assert_matches_opencv(photo, kernel)


def test_sharpen_and_emboss_match_opencv_with_the_papers_kernels():
    images = np.stack([photographs()["coins"][:80, :90], synthetic_images(3, "random", 1, 80, 90)[0]])
    batch = torch.from_numpy(images).unsqueeze(1)
    for out in (sharpen(batch), Sharpen()(batch)):
        assert np.array_equal(out.squeeze(1).to(torch.uint8).numpy(), _reference_opencv_filter2d(images, SHARPEN))
    for out in (emboss(batch), Emboss()(batch)):
        assert np.array_equal(out.squeeze(1).to(torch.uint8).numpy(), _reference_opencv_filter2d(images, EMBOSS))


def test_sharpen_amount_one_is_the_papers_kernel():
    delta = np.zeros((3, 3))
    delta[1, 1] = 1
    assert np.array_equal(delta + 1.0 * np.array(LAPLACIAN_4), np.array(paper.SHARPEN_KERNEL))
    images = synthetic_images(9, "random", 2, 17, 23)
    for amount in (0.0, 0.5, 2.0, 0.3):
        kernel = (delta + amount * np.array(LAPLACIAN_4)).astype(np.float32)
        got = sharpen(torch.from_numpy(images).unsqueeze(1), amount).squeeze(1).to(torch.uint8).numpy()
        assert np.array_equal(got, _reference_opencv_filter2d(images, kernel)), amount


@pytest.mark.parametrize("tail_fused", [False, True], ids=["opencv-4.13-on", "opencv-4.10-4.12"])
def test_float32_fma_body_and_unfused_tail_like_opencv(monkeypatch, tail_fused):
    """cv2 rounds ``0.5 * 1 + w * 205`` once (FMA) in its SIMD body and, from 4.13 on, twice in the
    last W % 4 columns (the 4.10-4.12 wheels fuse those too). With ``w * 205 = 2**-25 + 2**-55`` the
    exact sum lies just above the float32 midpoint 0.5 + 2**-25: one rounding gives 0.5 + 2**-24
    (then 1), two roundings give 0.5 (then 0), and a plain float64 sum (which drops the 2**-55)
    would give 0 everywhere. Both rules are run; the installed cv2's is compared with cv2."""
    monkeypatch.setattr(filter2d_module, "filter2d_tail_is_fused", lambda: tail_fused)
    weight = np.float32(10475530 * 2.0**-56)
    assert float(weight) * 205 == 2.0**-25 + 2.0**-55
    kernel = np.array([[0.5, weight]], np.float32)
    for width in range(1, 10):
        images = np.array([[1, 205] * 5], np.uint8)[None, :, :width]
        if tail_fused == (tuple(int(p) for p in cv2.__version__.split(".")[:2]) < (4, 13)):
            _assert_matches_opencv(images, kernel, anchor=(0, 0))
        got = filter2d(torch.from_numpy(images).unsqueeze(1), torch.from_numpy(kernel), anchor=(0, 0))
        # (one column alone is its own right neighbour: 0.5 + w, which rounds to 0 either way)
        fused = width if tail_fused and width > 1 else width - width % 4
        assert (got[0, 0, 0, 0:fused:2] == 1).all() and (got[0, 0, 0, fused::2] == 0).all()


def test_batch_invariance():
    photo = photographs()["camera"][200:240, 180:233]
    images = np.stack([photo, np.zeros_like(photo), np.full_like(photo, 255), synthetic_images(1, "random", 1, 40, 53)[0]])
    kernel = torch.from_numpy(_kernel(2, "decimal", 5, 4))
    together = filter2d(torch.from_numpy(images).unsqueeze(1), kernel, anchor=(1, 3))
    for i in range(len(images)):
        alone = filter2d(torch.from_numpy(images[i : i + 1]).unsqueeze(1), kernel, anchor=(1, 3))
        assert torch.equal(together[i : i + 1], alone)


@pytest.mark.slow
@pytest.mark.parametrize("widen", [False, True], ids=["uint8-taps", "float32-taps"])
def test_compiled_path_matches_opencv(monkeypatch, widen):
    """The fused kernel compiled for large CPU images, forced here on a small one (compiling takes
    10-30 s on 2 cores, hence slow), reading its taps as uint8 (AVX-512) and as float32 (AVX2)."""
    monkeypatch.setattr(filter2d_module, "COMPILE_MIN_PIXELS", 0)
    monkeypatch.setattr(filter2d_module, "WIDEN_8BIT_TAPS", widen)
    images = np.stack([photographs()["moon"][:72, :81], synthetic_images(4, "random", 1, 72, 81)[0]])
    for kernel in (SHARPEN, EMBOSS):
        _assert_matches_opencv(images, kernel)
    assert filter2d_module._FILTER2D_8U_COMPILED.compiled is not None or filter2d_module._FILTER2D_8U_COMPILED.failed


def test_compiler_failure_falls_back_to_eager(monkeypatch):
    def broken_compile(*args, **kwargs):
        raise RuntimeError("no compiler here")

    monkeypatch.setattr(filter2d_module, "COMPILE_MIN_PIXELS", 0)
    monkeypatch.setattr(filter2d_module, "_FILTER2D_8U_COMPILED", CompiledKernel(filter2d_module._filter2d_8u_fused))
    monkeypatch.setattr(torch, "compile", broken_compile)
    images = synthetic_images(8, "random", 2, 30, 31)
    with pytest.warns(RuntimeWarning, match="torch.compile unavailable"):
        _assert_matches_opencv(images, SHARPEN)
    _assert_matches_opencv(images, EMBOSS)  # no second warning needed: stays eager


def test_compiled_kernel_stops_at_its_shape_limit(monkeypatch):
    """Past ``max_shapes`` distinct argument shapes the caller is sent to its eager path."""
    monkeypatch.setattr(torch, "compile", lambda fn, **kwargs: fn)
    kernel = CompiledKernel(lambda x, n: x * n, max_shapes=2)
    assert kernel(torch.ones(2), 3).tolist() == [3.0, 3.0]
    assert kernel(torch.ones(3), 3) is not None
    assert kernel(torch.ones(4), 3) is None  # a third shape
    assert kernel(torch.ones(2), 3) is not None  # known shapes keep their compiled code


def test_float_input_keeps_its_dtype():
    images = synthetic_images(2, "random", 2, 9, 12)
    out = filter2d(torch.from_numpy(images).unsqueeze(1).double(), SHARPEN.tolist())
    assert out.dtype == torch.float64
    assert np.array_equal(out.squeeze(1).to(torch.uint8).numpy(), _reference_opencv_filter2d(images, SHARPEN))


def test_soft_mode_is_the_float_correlation():
    """exact=False equals cv2.filter2D in float64 (no rounding, no saturation) to float64 rounding."""
    images = synthetic_images(6, "random", 2, 20, 27).astype(np.float64)
    kernel = _kernel(6, "normal", 4, 5).astype(np.float64) * 40  # large: saturation would show
    expected = np.stack([cv2.filter2D(im, cv2.CV_64F, kernel, anchor=(3, 1)) for im in images])
    got = filter2d(torch.from_numpy(images).unsqueeze(1), torch.from_numpy(kernel), anchor=(3, 1), exact=False)
    assert got.dtype == torch.float64
    assert expected.min() < 0 and expected.max() > 255
    np.testing.assert_allclose(got.squeeze(1).numpy(), expected, rtol=0, atol=1e-9)


# ------------------------------------------------------------------ cv2's DFT path for large kernels


@pytest.mark.parametrize("shape", [(12, 11), (13, 13), (1, 131), (131, 1), (25, 25)])
def test_large_kernels_differ_from_opencv_dft_only_on_ties(shape):
    """Kernels of area >= 130: cv2 correlates by DFT; the rounding noise moves exact ties by 1.

    Integer kernels: 0 differing pixels. Other kernels: at most 1 grey level, and only where the
    exact correlation lies within 1e-3 of a half-integer (measured: up to ~15% of the pixels
    for kernels made of halves, ~0.01% for random float kernels).
    """
    assert shape[0] * shape[1] >= OPENCV_DFT_KERNEL_AREA
    images = np.stack([synthetic_images(1, "random", 1, 70, 150)[0], photographs()["coins"][:70, :150]])
    batch = torch.from_numpy(images).unsqueeze(1)
    rng = np.random.default_rng(shape[0] * 1000 + shape[1])
    halves = np.zeros(shape, np.float32).reshape(-1)
    halves[rng.choice(halves.size, 2, replace=False)] = 0.5
    kernels = {"integer": rng.integers(-1, 2, shape).astype(np.float32), "halves": halves.reshape(shape),
               "normal": _kernel(shape[1], "normal", *shape)}
    for name, kernel in kernels.items():
        expected = _reference_opencv_filter2d(images, kernel)
        got = filter2d(batch, torch.from_numpy(kernel)).squeeze(1).to(torch.uint8).numpy()
        diff = np.abs(got.astype(int) - expected)
        if name == "integer":
            assert diff.max() == 0
            continue
        assert diff.max() <= 1, name
        exact_value = filter2d(batch.double(), torch.from_numpy(kernel).double(), exact=False).squeeze(1).numpy()
        distance_to_tie = np.abs(exact_value - np.floor(exact_value) - 0.5)
        assert (distance_to_tie[diff > 0] < 1e-3).all(), name
        if name == "halves":
            assert diff.any()  # the ties are common enough to be hit: the bound is not vacuous


# ------------------------------------------------------------------ gradients


def test_gradcheck_soft_mode():
    image = torch.rand(2, 1, 4, 5, dtype=torch.float64, requires_grad=True)
    kernel = torch.randn(3, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda im, k: filter2d(im, k, anchor=(0, 2), exact=False), (image, kernel))
    amount = torch.tensor(0.7, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda im, a: sharpen(im, a, exact=False), (image, amount))


def test_exact_mode_is_straight_through():
    """Forward: cv2's value; backward: the gradient of the float correlation."""
    images = synthetic_images(3, "random", 2, 12, 13)
    kernel = torch.tensor(_kernel(3, "decimal", 3, 3), dtype=torch.float64)
    grads = {}
    for exact in (True, False):
        image = torch.from_numpy(images).unsqueeze(1).float().requires_grad_()
        k = kernel.clone().requires_grad_()
        out = filter2d(image, k, exact=exact)
        if exact:
            assert np.array_equal(out.detach().squeeze(1).to(torch.uint8).numpy(),
                                  _reference_opencv_filter2d(images, kernel.numpy()))
        weights = torch.linspace(-1, 1, out.numel()).reshape(out.shape)
        (out * weights).sum().backward()
        grads[exact] = (image.grad, k.grad)
    for g_exact, g_soft in zip(grads[True], grads[False]):
        torch.testing.assert_close(g_exact, g_soft)


def test_sharpen_amount_gradient_raises_edge_contrast():
    """d(contrast across an edge)/d(amount) > 0 on a real photograph, and the exact output agrees."""
    photo = torch.from_numpy(photographs()["coins"][60:140, 40:160].copy()).reshape(1, 1, 80, 120).float()

    def edge_contrast(out):  # mean |horizontal difference|: grows as edges get steeper
        return (out[..., 1:] - out[..., :-1]).abs().mean()

    amount = torch.tensor(0.5, dtype=torch.float64, requires_grad=True)
    contrast = edge_contrast(sharpen(photo, amount))
    contrast.backward()
    assert torch.isfinite(amount.grad) and amount.grad > 0
    with torch.no_grad():
        contrasts = [edge_contrast(sharpen(photo, a)).item() for a in (0.4, 0.5, 0.6)]
    assert contrasts[0] < contrasts[1] < contrasts[2]


def test_modules_hold_their_parameters():
    sharpener = Sharpen(0.8)
    assert [n for n, _ in sharpener.named_parameters()] == ["amount"]
    image = torch.from_numpy(photographs()["camera"][:40, :40].copy()).reshape(1, 1, 40, 40)
    sharpener(image).std().backward()
    assert sharpener.amount.grad is not None and torch.isfinite(sharpener.amount.grad)
    learnt = Filter2D(torch.ones(3, 3) / 9)
    learnt(image).mean().backward()
    assert learnt.kernel.grad is not None and learnt.kernel.grad.shape == (3, 3)
    embosser = Emboss()
    assert list(embosser.parameters()) == [] and "kernel" in dict(embosser.named_buffers())
    assert list(Emboss(learnable=True).parameters())[0].shape == (3, 3)


# ------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    ("call", "error", "match"),
    [
        (lambda: filter2d(torch.zeros(4, 4, dtype=torch.uint8), SHARPEN.tolist()), ValueError, "shape"),
        (lambda: filter2d(torch.zeros(1, 2, 4, 4), SHARPEN.tolist()), ValueError, "one channel"),
        (lambda: filter2d(torch.zeros(1, 1, 0, 4), SHARPEN.tolist()), ValueError, "empty"),
        (lambda: filter2d(torch.full((1, 1, 3, 3), float("nan")), SHARPEN.tolist()), ValueError, "NaN"),
        (lambda: filter2d(torch.full((1, 1, 3, 3), 0.5), SHARPEN.tolist()), ValueError, "8-bit"),
        (lambda: filter2d(torch.full((1, 1, 3, 3), 256.0), SHARPEN.tolist()), ValueError, "8-bit"),
        (lambda: filter2d(torch.zeros(1, 1, 3, 3), torch.ones(3)), ValueError, "kernel must have shape"),
        (lambda: filter2d(torch.zeros(1, 1, 3, 3), torch.ones(0, 3)), ValueError, "kernel is empty"),
        (lambda: filter2d(torch.zeros(1, 1, 3, 3), [[1.0, float("inf")]]), ValueError, "kernel holds NaN"),
        (lambda: filter2d(torch.zeros(1, 1, 3, 3), "abc"), TypeError, "kernel"),
        (lambda: filter2d(torch.zeros(1, 1, 3, 3), torch.ones(3, 3), anchor=(3, 0)), ValueError, "anchor"),
        (lambda: filter2d(torch.zeros(1, 1, 3, 3), torch.ones(3, 3), anchor=(0, -2)), ValueError, "anchor"),
        (lambda: filter2d(torch.zeros(1, 1, 3, 3), torch.ones(3, 3), anchor=5), TypeError, "anchor"),
        (lambda: sharpen(torch.zeros(1, 1, 3, 3), float("nan")), ValueError, "amount"),
        (lambda: sharpen(torch.zeros(1, 1, 3, 3), torch.ones(2)), ValueError, "amount"),
        (lambda: filter2d(torch.zeros(1, 1, 3, 3), SHARPEN.tolist(), dtype=torch.float16), ValueError, "dtype"),
        (lambda: emboss(torch.zeros(1, 1, 3, 3), exact=False, dtype=torch.uint8), ValueError, "dtype"),
        (lambda: sharpen(torch.zeros(1, 1, 3, 3), torch.tensor(1.0, requires_grad=True), dtype=torch.uint8),
         ValueError, "dtype.*with gradients"),
    ],
)
def test_bad_input_raises_clear_errors(call, error, match):
    with pytest.raises(error, match=match):
        call()


def test_soft_mode_takes_any_real_values():
    image = torch.full((1, 1, 4, 4), 0.5)
    assert torch.allclose(filter2d(image, torch.ones(3, 3), exact=False), torch.full((1, 1, 4, 4), 4.5))
