import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from budget import examples
from wirenet.ops.impulse_pixels import FillImpulsePixels, fill_impulse_pixels, impulse_pixels

_NEIGHBOURS = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)]


def _reference_impulse_pixels(image: np.ndarray, threshold: float) -> np.ndarray:
    """Pixel by pixel: at least ``threshold`` above all eight neighbours, or below all eight."""
    out = np.zeros(image.shape, dtype=bool)
    values = image.astype(np.float64)
    for b in range(image.shape[0]):
        for y in range(1, image.shape[2] - 1):
            for x in range(1, image.shape[3] - 1):
                around = [values[b, 0, y + dy, x + dx] for dy, dx in _NEIGHBOURS]
                centre = values[b, 0, y, x]
                out[b, 0, y, x] = centre - max(around) >= threshold or min(around) - centre >= threshold
    return out


def _reference_fill(image: np.ndarray, threshold: float) -> np.ndarray:
    out = image.astype(np.float64)
    for b, _, y, x in zip(*np.nonzero(_reference_impulse_pixels(image, threshold))):
        out[b, 0, y, x] = (float(image[b, 0, y - 1, x]) + float(image[b, 0, y + 1, x])) / 2
    return out


def _both(image: torch.Tensor, **options) -> torch.Tensor:
    out = fill_impulse_pixels(image, **options)
    assert torch.equal(FillImpulsePixels(**options)(image), out)
    return out


def _with_impulses(rng: np.random.Generator, shape: tuple[int, ...], level: int, noise: float, count: int) -> np.ndarray:
    image = np.clip(np.rint(level + rng.normal(0, noise, shape)), 0, 255)
    flat = image.reshape(-1)
    flat[rng.integers(0, flat.size, count)] = rng.choice([0, 255], count)
    return image.astype(np.uint8)


@settings(max_examples=examples(15))
@given(batch=st.integers(1, 3), height=st.integers(1, 14), width=st.integers(1, 17), level=st.integers(0, 255),
       noise=st.floats(0, 40), count=st.integers(0, 12), threshold=st.floats(0.5, 300),
       seed=st.integers(0, 2**31 - 1))
def test_impulses_and_fill_equal_the_reference(batch, height, width, level, noise, count, threshold, seed):
    image = _with_impulses(np.random.default_rng(seed), (batch, 1, height, width), level, noise, count)
    expected = _reference_impulse_pixels(image, threshold)
    for tensor in (torch.from_numpy(image), torch.from_numpy(image).float(), torch.from_numpy(image).double()):
        assert np.array_equal(impulse_pixels(tensor, threshold=threshold).numpy(), expected)
    filled = _both(torch.from_numpy(image).double(), threshold=threshold)
    assert np.array_equal(filled.numpy(), _reference_fill(image, threshold))
    assert torch.equal(_both(torch.from_numpy(image), threshold=threshold), filled.float())


def test_a_hot_pixel_is_found_and_its_column_kept():
    image = torch.full((1, 1, 7, 9), 70.0)
    image[..., 4] = 100.0  # a bright vertical line
    image[0, 0, 3, 4] = 255.0  # a hot pixel on it
    image[0, 0, 5, 1] = 0.0  # a dead pixel beside it
    assert impulse_pixels(image).nonzero().tolist() == [[0, 0, 3, 4], [0, 0, 5, 1]]
    filled = _both(image)
    assert filled[0, 0, 3, 4] == 100.0 and filled[0, 0, 5, 1] == 70.0  # the line goes on through it
    assert torch.equal(filled[..., :, 5:], image[..., :, 5:])


def test_what_is_not_an_impulse():
    image = torch.full((1, 1, 8, 8), 60, dtype=torch.uint8)
    image[0, 0, 0, 3] = image[0, 0, 4, 0] = 255  # on the border: no eight neighbours
    image[0, 0, 3, 4] = image[0, 0, 3, 5] = 255  # two side by side
    image[0, 0, 6, 2] = 119  # 59 above: under the threshold
    assert not impulse_pixels(image).any()
    assert impulse_pixels(image, threshold=59).nonzero().tolist() == [[0, 0, 6, 2]]
    image[0, 0, 2, 2] = 0
    image[0, 0, 5, 5] = 255
    assert impulse_pixels(image, threshold=60).nonzero().tolist() == [[0, 0, 2, 2], [0, 0, 5, 5]]
    assert not impulse_pixels(image, threshold=255.5).any()  # more than a byte can differ by


def test_frames_of_a_batch_do_not_see_each_other():
    image = torch.full((2, 1, 4, 5), 200, dtype=torch.uint8)
    image[1] = 20
    image[0, 0, -2, 2] = image[1, 0, 1, 2] = 120  # below the first frame's pixels, above the second's
    assert impulse_pixels(image).nonzero().tolist() == [[0, 0, 2, 2], [1, 0, 1, 2]]


def test_fill_gradient():
    image = torch.full((1, 1, 5, 5), 50.0, dtype=torch.float64) + torch.rand(1, 1, 5, 5, dtype=torch.float64)
    image[0, 0, 2, 2] = 250.0
    image.requires_grad_(True)
    assert torch.autograd.gradcheck(fill_impulse_pixels, (image,))
    grad, = torch.autograd.grad(fill_impulse_pixels(image)[0, 0, 2, 2], image)
    assert grad[0, 0, 2, 2] == 0 and grad[0, 0, 1, 2] == grad[0, 0, 3, 2] == 0.5 and grad.sum() == 1


@pytest.mark.parametrize("threshold", [0, -3.0, float("nan"), float("inf"), True, "40"])
def test_bad_threshold_is_named(threshold):
    with pytest.raises(ValueError, match="threshold"):
        impulse_pixels(torch.zeros(1, 1, 4, 4), threshold=threshold)
    with pytest.raises(ValueError, match="threshold"):
        FillImpulsePixels(threshold=threshold)


def test_bad_image_is_named():
    with pytest.raises(ValueError, match=r"image must have shape \(B, 1, H, W\)"):
        impulse_pixels(torch.zeros(4, 4))
