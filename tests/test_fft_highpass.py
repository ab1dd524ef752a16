"""FFT high-pass (the paper's FCH pre-processing) against the NumPy reference; gradients; bad input."""

from __future__ import annotations

import importlib
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from skimage import color, data, transform

from wirenet import paper, reference
from wirenet.ops.fft_highpass import FFTHighPass, fft_highpass
from budget import examples

fft_highpass_module = importlib.import_module("wirenet.ops.fft_highpass")

#: The paper's recipe in NumPy; integer radii only.
_reference_numpy_fft_highpass = reference.fft_highpass_numpy


def _numpy_unrounded(image: np.ndarray, radius: float, to_uint8: str) -> np.ndarray:
    """The recipe's value just before ``np.rint`` (to tell exact ties from real differences)."""
    height, width = image.shape
    f = np.fft.fftshift(np.fft.fft2(image.astype(np.float64)))
    y, x = np.ogrid[:height, :width]
    f[(y - height // 2) ** 2 + (x - width // 2) ** 2 <= radius ** 2] = 0
    back = np.abs(np.fft.ifft2(np.fft.ifftshift(f)))
    if to_uint8 == "clip":
        return back
    span = back.max() - back.min()
    return (back - back.min()) / (span if span > 0 else 1.0) * 255


#: A pixel whose unrounded value lies this close to k + 1/2 is an exact tie in exact arithmetic:
#: NumPy rounds it by the sign of its FFT round-off (~1e-13), so either neighbour is right.
_TIE_BAND = 1e-6


def _assert_matches_reference(images: np.ndarray, radius, *, to_uint8: str,
                              dtype: torch.dtype = torch.uint8, op_radius=None) -> int:
    """Run :func:`fft_highpass` and :class:`FFTHighPass` on a ``(B, H, W)`` uint8 batch and compare
    each image with :func:`_reference_numpy_fft_highpass`.

    ``radius``: an int or one int per image, for the reference; the ops get ``op_radius`` when
    given (a float or tensor naming the same disk). Equal pixel for pixel, except that a pixel at
    an exact tie may be either neighbour. Returns the number of differing pixels.
    """
    batch = torch.from_numpy(images).unsqueeze(1).to(dtype)
    radii = np.broadcast_to(np.asarray(radius), (len(images),))
    op_radius = radius if op_radius is None else op_radius
    if isinstance(op_radius, np.ndarray):
        op_radius = torch.from_numpy(op_radius)
    out_function = fft_highpass(batch, op_radius, to_uint8=to_uint8)
    expected_dtype = dtype if dtype.is_floating_point else torch.float32
    assert out_function.dtype == expected_dtype and out_function.shape == batch.shape
    outputs = [out_function]
    if np.ndim(op_radius) == 0:
        with torch.no_grad():
            outputs.append(FFTHighPass(float(op_radius), to_uint8=to_uint8)(batch))
    differing = 0
    for out in outputs:
        assert bool((out == out.round()).all()) and float(out.min()) >= 0 and float(out.max()) <= 255
        got = out[:, 0].to(torch.uint8).numpy()
        for image, r, mine in zip(images, radii, got):
            ref = _reference_numpy_fft_highpass(image, int(r), to_uint8=to_uint8)
            diff = np.abs(mine.astype(np.int16) - ref)
            if not diff.any():
                continue
            unrounded = _numpy_unrounded(image, int(r), to_uint8)
            tie = np.abs(unrounded - np.floor(unrounded) - 0.5) < _TIE_BAND
            assert not diff[~tie].any(), (
                f"{int((diff[~tie] > 0).sum())} pixels differ (max {int(diff.max())}), radius {r}, {to_uint8}")
            assert int(diff.max()) <= 1
            differing += int((diff > 0).sum())
    return differing


def _grey(rgb: np.ndarray) -> np.ndarray:
    return np.rint(color.rgb2gray(rgb) * 255).astype(np.uint8)


def _photographs() -> dict[str, np.ndarray]:
    return {"camera": data.camera(), "coins": data.coins(), "astronaut": _grey(data.astronaut()),
            "moon": data.moon(), "text": data.text(), "chelsea": _grey(data.chelsea())}


@st.composite
def _images(draw, max_side: int = 64) -> np.ndarray:
    """A ``(B, H, W)`` uint8 batch of one kind: random, constant, extremes or structured."""
    b, h, w = draw(st.integers(1, 3)), draw(st.integers(1, max_side)), draw(st.integers(1, max_side))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(["random", "constant", "extremes", "stripes", "dot", "ramp"]))
    if kind == "random":
        return rng.integers(0, 256, (b, h, w), dtype=np.uint8)
    if kind == "constant":
        return np.full((b, h, w), draw(st.integers(0, 255)), np.uint8)
    if kind == "extremes":
        return (rng.integers(0, 2, (b, h, w)) * 255).astype(np.uint8)
    y, x = np.mgrid[:h, :w]
    if kind == "stripes":
        period = draw(st.integers(1, 8))
        pattern = ((x + draw(st.integers(0, 1)) * y) // period) % 2 * 255
    elif kind == "dot":
        pattern = np.zeros((h, w), np.int64)
        pattern[draw(st.integers(0, h - 1)), draw(st.integers(0, w - 1))] = draw(st.integers(1, 255))
    else:
        pattern = (x * 255) // max(w - 1, 1)
    return np.broadcast_to(pattern.astype(np.uint8), (b, h, w)).copy()


_radii = st.integers(0, 80)
_modes = st.sampled_from(["minmax", "clip"])


@settings(max_examples=examples(60), deadline=None)
@given(images=_images(), radius=_radii, to_uint8=_modes)
def test_matches_reference_on_random_images(images, radius, to_uint8):
    _assert_matches_reference(images, radius, to_uint8=to_uint8)


@settings(max_examples=examples(15), deadline=None)
@given(images=_images(max_side=24), radius=_radii, to_uint8=_modes,
       dtype=st.sampled_from([torch.float32, torch.float64]))
def test_matches_reference_on_float_input(images, radius, to_uint8, dtype):
    _assert_matches_reference(images, radius, to_uint8=to_uint8, dtype=dtype)


@settings(max_examples=examples(25), deadline=None)
@given(images=_images(max_side=40), radius=st.integers(0, 40), fraction=st.floats(0, 0.999), to_uint8=_modes)
def test_a_float_radius_names_the_disk_of_its_square(images, radius, fraction, to_uint8):
    """Radius ``sqrt(R**2 + f)``, ``0 <= f < 1``, holds the same bins as ``R``: the reference's output."""
    _assert_matches_reference(images, radius, to_uint8=to_uint8, op_radius=math.sqrt(radius ** 2 + fraction))


@pytest.mark.parametrize("shape", [(1, 1), (6, 9), (7, 8), (31, 46)])
@pytest.mark.parametrize("radius", [0, 1.5, math.sqrt(2), 2.25, 7.9, 100])
def test_mask_is_the_centred_disk_in_unshifted_coordinates(shape, radius):
    """The hard mask is NumPy's centred one moved back by ``ifftshift``, for even and odd sizes."""
    height, width = shape
    y, x = np.ogrid[:height, :width]
    centred = ((y - height // 2) ** 2 + (x - width // 2) ** 2 > radius ** 2).astype(np.float64)
    expected = np.fft.ifftshift(centred)[:, :width // 2 + 1]
    r = torch.tensor(float(radius), dtype=torch.float64).reshape(1, 1, 1)
    weight = fft_highpass_module._pass_weight(r, height, width // 2 + 1, soft=False, temperature=1.0)
    np.testing.assert_array_equal(weight[0].numpy(), expected)


@pytest.mark.parametrize("to_uint8", ["minmax", "clip"])
def test_matches_reference_on_photographs(to_uint8):
    """0 differing pixels on odd-size crops of real photographs, radii up to the paper's (scaled).

    Radius 0 removes the mean only: ``|x - mean|`` takes few rational values, some exact ties
    (e.g. 425/2 on ``text``, which NumPy's round-off sends to 213 and exact rounding to 212); those
    pixels are checked by the tie rule only.
    """
    width = 161
    radii = sorted({1, 3, 60} | {round(paper.FOURIER_MASK_RADIUS[v] * width / 4000) for v in paper.VIEWS})
    for name, photo in _photographs().items():
        crop = photo[13:13 + 127, 7:7 + width][None]
        _assert_matches_reference(crop, 0, to_uint8=to_uint8)
        for radius in radii:
            assert _assert_matches_reference(crop, radius, to_uint8=to_uint8) == 0, (name, radius)


def test_matches_reference_on_a_mixed_batch_with_per_image_radii():
    rng = np.random.default_rng(5)
    images = np.stack([data.camera()[:90, :75], rng.integers(0, 256, (90, 75), dtype=np.uint8),
                       np.full((90, 75), 77, np.uint8), data.coins()[100:190, 200:275]])
    radii = np.array([0, 3, 7, 30])
    for to_uint8 in ("minmax", "clip"):
        assert _assert_matches_reference(images, radii, to_uint8=to_uint8, op_radius=radii.astype(np.float64)) == 0


@pytest.mark.slow
@pytest.mark.parametrize("view", paper.VIEWS)
def test_matches_reference_at_paper_resolution(view):
    """A photograph resized to 4000 x 3000 with the paper's radius for the view: 0 differing pixels."""
    photo = np.rint(transform.resize(data.camera(), (3000, 4000), order=1) * 255).astype(np.uint8)
    for to_uint8 in ("minmax", "clip"):
        assert _assert_matches_reference(photo[None], paper.FOURIER_MASK_RADIUS[view], to_uint8=to_uint8) == 0


@pytest.mark.parametrize("shape", [(1, 1), (1, 2), (7, 9), (30, 45), (64, 64), (300, 400)])
@pytest.mark.parametrize("value", [0, 1, 37, 255])
def test_flat_images_give_zeros(shape, value):
    """A constant image has no high frequencies: zeros, by the flat rule where "minmax" would
    stretch FFT round-off (the reference's rule, same tolerance)."""
    image = torch.full((1, 1, *shape), value, dtype=torch.uint8)
    assert fft_highpass_module._FLAT_RTOL[torch.float64] == reference.FFT_FLAT_RTOL
    for radius in (0, 3):
        for to_uint8 in ("minmax", "clip"):
            assert not fft_highpass(image, radius, to_uint8=to_uint8).any()
            assert not _reference_numpy_fft_highpass(image[0, 0].numpy(), radius, to_uint8=to_uint8).any()


def test_disk_covering_the_spectrum_gives_zeros():
    image = torch.randint(0, 256, (2, 1, 9, 12), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    for to_uint8 in ("minmax", "clip"):
        assert not fft_highpass(image, 8.0, to_uint8=to_uint8).any()
        assert not _reference_numpy_fft_highpass(image[0, 0].numpy(), 8, to_uint8=to_uint8).any()


def test_batch_invariance():
    rng = np.random.default_rng(3)
    images = np.stack([data.camera()[200:263, 100:181], rng.integers(0, 256, (63, 81), dtype=np.uint8),
                       np.zeros((63, 81), np.uint8), np.full((63, 81), 255, np.uint8),
                       data.moon()[:63, :81]])
    batch = torch.from_numpy(images).unsqueeze(1)
    for to_uint8 in ("minmax", "clip"):
        for kwargs in ({}, {"exact": False}, {"soft": True}):
            together = fft_highpass(batch, 6.0, to_uint8=to_uint8, **kwargs)
            for i in range(len(images)):
                alone = fft_highpass(batch[i:i + 1], 6.0, to_uint8=to_uint8, **kwargs)
                assert torch.equal(together[i:i + 1], alone), (to_uint8, kwargs, i)


def _paths_batch() -> torch.Tensor:
    rng = np.random.default_rng(11)
    images = np.stack([data.camera()[:45, :61], rng.integers(0, 256, (45, 61), dtype=np.uint8),
                       np.full((45, 61), 200, np.uint8)])
    return torch.from_numpy(images).unsqueeze(1)


@pytest.mark.parametrize("to_uint8", ["minmax", "clip"])
@pytest.mark.parametrize("kwargs", [{}, {"exact": False}, {"soft": True}])
@pytest.mark.parametrize("row_block", [128, 7, 1])
def test_autograd_path_gives_the_same_values(to_uint8, kwargs, row_block, monkeypatch):
    """Without autograd the op works through blocks of rows in place, with it on whole images out
    of place: the same values bit for bit, whatever the blocks (45 rows: one block, seven, 45)."""
    batch = _paths_batch()
    monkeypatch.setattr(fft_highpass_module, "_BLOCK_VALUES", row_block * batch.shape[0] * batch.shape[-1])
    plain = fft_highpass(batch, 4.5, to_uint8=to_uint8, **kwargs)
    radius = torch.tensor(4.5, dtype=torch.float64, requires_grad=True)
    tracked = fft_highpass(batch, radius, to_uint8=to_uint8, **kwargs)
    assert torch.equal(tracked.detach(), plain)
    if kwargs == {}:
        assert _assert_matches_reference(batch[:, 0].numpy(), 4, to_uint8=to_uint8) == 0


def test_uint8_output_on_request():
    """``dtype=torch.uint8`` gives the exact values as 8 bits; refused where they are not exact."""
    batch = _paths_batch()
    for to_uint8 in ("minmax", "clip"):
        out = fft_highpass(batch, 4.5, to_uint8=to_uint8, dtype=torch.uint8)
        assert out.dtype == torch.uint8
        assert torch.equal(out, fft_highpass(batch, 4.5, to_uint8=to_uint8).to(torch.uint8))
        with torch.no_grad():
            assert torch.equal(FFTHighPass(4.5, to_uint8=to_uint8)(batch, dtype=torch.uint8), out)
    for kwargs in ({"exact": False}, {"soft": True}):
        with pytest.raises(ValueError, match="dtype must be"):
            fft_highpass(batch, 4.5, dtype=torch.uint8, **kwargs)
    with pytest.raises(ValueError, match="with gradients tracked"):
        fft_highpass(batch, torch.tensor(4.5, requires_grad=True), dtype=torch.uint8)


def test_uint8_and_float_input_agree_and_keep_the_float_dtype():
    image = torch.from_numpy(data.coins()[:40, :57].copy())[None, None]
    out = fft_highpass(image, 4)
    assert out.dtype == torch.float32
    for dtype in (torch.float32, torch.float64, torch.float16):
        out_float = fft_highpass(image.to(dtype), 4)
        assert out_float.dtype == dtype
        assert torch.equal(out_float.to(torch.float32), out)


def test_float_path_is_close_to_the_unrounded_recipe():
    """exact=False skips the rounding: float64 input gives the recipe's value to 1e-9, float32
    (float32 FFTs) to the measured 2e-4 grey levels on this photograph."""
    photo = data.camera()[100:229, 50:211]
    image = torch.from_numpy(photo.copy())[None, None]
    for to_uint8 in ("minmax", "clip"):
        expected = np.clip(_numpy_unrounded(photo, 9.0, to_uint8), 0, 255)
        out64 = fft_highpass(image.double(), 9.0, to_uint8=to_uint8, exact=False)[0, 0].numpy()
        out32 = fft_highpass(image.float(), 9.0, to_uint8=to_uint8, exact=False)[0, 0].numpy()
        assert np.abs(out64 - expected).max() < 1e-9
        assert np.abs(out32 - expected).max() < 2e-4


def test_float_path_takes_any_real_values():
    image = torch.rand(1, 1, 20, 30, generator=torch.Generator().manual_seed(1), dtype=torch.float64) * 300 - 20
    out = fft_highpass(image, 3.0, to_uint8="minmax", exact=False)
    assert torch.isfinite(out).all() and float(out.min()) == 0.0 and float(out.max()) == 255.0


def test_soft_mask_tends_to_the_hard_mask():
    """With a radius away from every bin distance, a cold sigmoid is the hard disk."""
    image = torch.from_numpy(data.camera()[:50, :70].astype(np.float64))[None, None]
    radius = 7.55  # distances sqrt(ky^2 + kx^2) near 7.55: 7.5498 (57), 7.6158 (58): 2e-4 away at least
    hard = fft_highpass(image, radius, exact=False)
    soft = fft_highpass(image, radius, soft=True, temperature=1e-6)
    assert float((hard - soft).abs().max()) < 1e-9


def test_gradcheck_soft_path():
    gen = torch.Generator().manual_seed(2)
    image = (torch.rand(1, 1, 5, 6, generator=gen, dtype=torch.float64) * 255).requires_grad_()
    radius = torch.tensor(1.3, dtype=torch.float64, requires_grad=True)
    for to_uint8 in ("minmax", "clip"):
        assert torch.autograd.gradcheck(
            lambda img, r: fft_highpass(img, r, to_uint8=to_uint8, soft=True, temperature=0.7), (image, radius))


def test_gradcheck_hard_float_path_wrt_image():
    gen = torch.Generator().manual_seed(4)
    image = (torch.rand(2, 1, 6, 5, generator=gen, dtype=torch.float64) * 255).requires_grad_()
    assert torch.autograd.gradcheck(lambda img: fft_highpass(img, 1.5, exact=False), (image,))


def _energy(image: torch.Tensor, radius: torch.Tensor, **kwargs) -> torch.Tensor:
    return fft_highpass(image, radius, to_uint8="clip", **kwargs).double().pow(2).sum()


@pytest.mark.parametrize("kwargs", [{}, {"soft": True}, {"exact": False}])
def test_radius_gradient_is_finite_nonzero_and_points_the_right_way(kwargs):
    """A larger radius removes more low-frequency energy: d energy / d radius < 0, and a step up in
    radius lowers the energy."""
    image = torch.from_numpy(data.astronaut()[100:164, 200:280, 1].copy())[None, None]
    radius = torch.tensor(6.0, dtype=torch.float64, requires_grad=True)
    energy = _energy(image, radius, temperature=1.0, **kwargs)
    (grad,) = torch.autograd.grad(energy, radius)
    assert torch.isfinite(grad) and float(grad) < 0
    with torch.no_grad():
        assert float(_energy(image, radius + 2.0, **kwargs)) < float(energy)


def test_exact_forward_is_unchanged_by_tracking_gradients():
    image = torch.from_numpy(data.coins()[50:111, 60:143].copy())[None, None].float().requires_grad_()
    radius = torch.tensor(5.0, requires_grad=True)
    for to_uint8 in ("minmax", "clip"):
        tracked = fft_highpass(image, radius, to_uint8=to_uint8)
        with torch.no_grad():
            plain = fft_highpass(image, 5.0, to_uint8=to_uint8)
        assert torch.equal(tracked.detach(), plain)
        tracked.sum().backward()
    assert torch.isfinite(image.grad).all() and bool(image.grad.abs().sum() > 0)
    assert torch.isfinite(radius.grad) and float(radius.grad) != 0


def test_module_radius_is_learnable():
    module = FFTHighPass(6.0, to_uint8="clip")
    assert isinstance(module.radius, torch.nn.Parameter) and "radius" in dict(module.named_parameters())
    image = torch.from_numpy(data.camera()[:40, :48].copy())[None, None]
    energy = module(image).pow(2).sum()
    energy.backward()
    assert torch.isfinite(module.radius.grad) and float(module.radius.grad) < 0
    frozen = FFTHighPass(6.0, learnable=False)
    assert not list(frozen.parameters()) and "radius" in frozen.state_dict()
    assert "radius=6" in repr(frozen)


@pytest.mark.parametrize("image, kwargs, error, match", [
    (torch.zeros(4, 4, dtype=torch.uint8), {}, ValueError, "image must have shape"),
    (torch.zeros(1, 3, 4, 4, dtype=torch.uint8), {}, ValueError, "one channel"),
    (torch.zeros(1, 1, 0, 4, dtype=torch.uint8), {}, ValueError, "empty"),
    (torch.full((1, 1, 4, 4), float("nan")), {}, ValueError, "NaN"),
    (torch.full((1, 1, 4, 4), 0.5), {}, ValueError, "8-bit"),
    (torch.full((1, 1, 4, 4), 256.0), {}, ValueError, "8-bit"),
    (torch.zeros(1, 1, 4, 4), {"radius": -1.0}, ValueError, "radius must be finite and >= 0"),
    (torch.zeros(1, 1, 4, 4), {"radius": float("inf")}, ValueError, "radius must be finite"),
    (torch.zeros(1, 1, 4, 4), {"radius": "5"}, TypeError, "radius must be a number"),
    (torch.zeros(1, 1, 4, 4), {"radius": True}, TypeError, "radius must be a number"),
    (torch.zeros(2, 1, 4, 4), {"radius": torch.ones(3)}, ValueError, r"radius must be .* \(2,\) tensor"),
    (torch.zeros(1, 1, 4, 4), {"to_uint8": "scale"}, ValueError, "to_uint8 must be one of"),
    (torch.zeros(1, 1, 4, 4), {"temperature": 0.0}, ValueError, "temperature must be"),
    (torch.zeros(1, 1, 4, 4), {"temperature": float("nan")}, ValueError, "temperature must be"),
])
def test_bad_input_raises_a_clear_error(image, kwargs, error, match):
    kwargs = {"radius": 2.0, **kwargs}
    with pytest.raises(error, match=match):
        fft_highpass(image, kwargs.pop("radius"), **kwargs)


def test_module_rejects_bad_options():
    with pytest.raises(ValueError, match="radius must be finite and >= 0"):
        FFTHighPass(-3.0)
    with pytest.raises(ValueError, match="to_uint8"):
        FFTHighPass(3.0, to_uint8="none")
    with pytest.raises(ValueError, match="temperature"):
        FFTHighPass(3.0, temperature=-1.0)
