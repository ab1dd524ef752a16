import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from budget import examples
from wirenet.ops.impulse_pixels import (FillImpulsePixels, _codes_tensor, _find, fill_impulse_pixels,
                                        impulse_pixels, impulse_spots)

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


def _reference_impulse_spots(image: np.ndarray, threshold: float, spread: float) -> np.ndarray:
    """Pixel by pixel: at least its eight neighbours, and beyond the ring two out by ``threshold`` and ``spread``
    times the ring's range."""
    out = np.zeros(image.shape, dtype=bool)
    values = image.astype(np.float64)
    for b in range(image.shape[0]):
        for y in range(2, image.shape[2] - 2):
            for x in range(2, image.shape[3] - 2):
                near = [values[b, 0, y + dy, x + dx] for dy, dx in _NEIGHBOURS]
                ring = [values[b, 0, y + dy, x + dx] for dy in range(-2, 3) for dx in range(-2, 3)
                        if max(abs(dy), abs(dx)) == 2]
                centre, width = values[b, 0, y, x], max(ring) - min(ring)
                hot = centre >= max(near) and centre - max(ring) >= max(threshold, spread * width)
                dead = centre <= min(near) and min(ring) - centre >= max(threshold, spread * width)
                out[b, 0, y, x] = hot or dead
    return out


def _reference_fill(image: np.ndarray, threshold: float | None, spot_threshold: float | None,
                    spread: float) -> np.ndarray:
    """Spots' 3 x 3 from the rows two above and below, then single pixels from the rows above and below;
    the first fill wins."""
    values = image.astype(np.float64)
    out = values.copy()
    filled = np.zeros(image.shape, dtype=bool)
    if spot_threshold is not None:
        for b, _, y, x in zip(*np.nonzero(_reference_impulse_spots(image, spot_threshold, spread))):
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    if not filled[b, 0, y + dy, x + dx]:
                        above, below = values[b, 0, y - 2, x + dx], values[b, 0, y + 2, x + dx]
                        out[b, 0, y + dy, x + dx] = above + (dy + 2) / 4 * (below - above)
                        filled[b, 0, y + dy, x + dx] = True
    if threshold is not None:
        for b, _, y, x in zip(*np.nonzero(_reference_impulse_pixels(image, threshold))):
            if not filled[b, 0, y, x]:
                out[b, 0, y, x] = (values[b, 0, y - 1, x] + values[b, 0, y + 1, x]) / 2
    return out


def _both(image: torch.Tensor, **options) -> torch.Tensor:
    out = fill_impulse_pixels(image, **options)
    assert torch.equal(FillImpulsePixels(**options)(image), out)
    return out


def _with_impulses(rng: np.random.Generator, shape: tuple[int, ...], level: int, noise: float,
                   count: int) -> np.ndarray:
    image = np.clip(np.rint(level + rng.normal(0, noise, shape)), 0, 255)
    flat = image.reshape(-1)
    flat[rng.integers(0, flat.size, count)] = rng.choice([0, 255], count)
    return image.astype(np.uint8)


def _with_spots(rng: np.random.Generator, image: np.ndarray, count: int) -> np.ndarray:
    """``image`` with ``count`` 3 x 3 spots (a stuck site of a Bayer mosaic, demosaiced) added or taken off."""
    out = image.astype(np.float64)
    batch, _, height, width = image.shape
    for _ in range(count if height >= 5 and width >= 5 else 0):
        b, y, x = rng.integers(batch), rng.integers(2, height - 2), rng.integers(2, width - 2)
        step = rng.choice([-1, 1]) * rng.uniform(20, 150)
        out[b, 0, y - 1:y + 2, x - 1:x + 2] += step / 4
        out[b, 0, y, x] += 3 * step / 4
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


@settings(max_examples=examples(15))
@given(batch=st.integers(1, 3), height=st.integers(1, 14), width=st.integers(1, 17), level=st.integers(0, 255),
       noise=st.floats(0, 40), count=st.integers(0, 12), spots=st.integers(0, 4), threshold=st.floats(0.5, 300),
       spot_threshold=st.floats(0.5, 120), spread=st.sampled_from([0.0, 1.0, 2.5, 3.0, 1e12]),
       seed=st.integers(0, 2**31 - 1))
def test_impulses_spots_and_fill_equal_the_reference(batch, height, width, level, noise, count, spots, threshold,
                                                     spot_threshold, spread, seed):
    rng = np.random.default_rng(seed)
    image = _with_spots(rng, _with_impulses(rng, (batch, 1, height, width), level, noise, count), spots)
    expected = _reference_impulse_pixels(image, threshold)
    expected_spots = _reference_impulse_spots(image, spot_threshold, spread)
    for tensor in (torch.from_numpy(image), torch.from_numpy(image).float(), torch.from_numpy(image).double()):
        assert np.array_equal(impulse_pixels(tensor, threshold=threshold).numpy(), expected)
        assert np.array_equal(impulse_spots(tensor, threshold=spot_threshold, spread=spread).numpy(), expected_spots)
    options = dict(threshold=threshold, spot_threshold=spot_threshold, spread=spread)
    filled = _both(torch.from_numpy(image).double(), **options)
    assert np.array_equal(filled.numpy(), _reference_fill(image, threshold, spot_threshold, spread))
    assert torch.equal(_both(torch.from_numpy(image), **options), filled.float())
    for off in (dict(threshold=None), dict(spot_threshold=None)):
        alone = {**options, **off}
        assert np.array_equal(fill_impulse_pixels(torch.from_numpy(image).double(), **alone).numpy(),
                              _reference_fill(image, alone["threshold"], alone["spot_threshold"], spread))


@settings(max_examples=examples(10))
@given(batch=st.integers(1, 2), height=st.integers(1, 30), width=st.integers(1, 40), level=st.integers(0, 255),
       noise=st.floats(0, 30), count=st.integers(0, 20), spots=st.integers(0, 8), seed=st.integers(0, 2**31 - 1))
def test_the_cpp_loop_and_the_tensor_code_agree(batch, height, width, level, noise, count, spots, seed):
    # uint8 frames on the CPU take csrc/impulses.cpp where it builds; the tensor code is the reference
    rng = np.random.default_rng(seed)
    image = torch.from_numpy(_with_spots(rng, _with_impulses(rng, (batch, 1, height, width), level, noise, count),
                                         spots))
    rows = torch.arange(1, max(1, height - 1))
    for single, spot, spread in ((60, 30, 3.0), (25, None, 3.0), (None, 12, 1.0), (5, 5, 0.0)):
        positions, codes = _find(image, rows, single_min=single, spot_min=spot, spread=spread)
        reference = _codes_tensor(image, rows, single or 0, spot or 0, spread)
        frame, row, column = reference.nonzero(as_tuple=True)
        assert torch.equal(positions, (frame * height + rows[row]) * width + column)
        assert torch.equal(codes, reference[frame, row, column])


def test_a_spot_is_filled_and_a_line_through_it_kept():
    image = torch.full((1, 1, 9, 9), 100.0)
    image[..., 4] = 110.0  # a faint vertical line
    image[0, 0, 3:6, 3:6] += 23.0  # a stuck site of a mosaic, spread over 3 x 3
    image[0, 0, 4, 4] += 30.0
    assert impulse_spots(image).nonzero().tolist() == [[0, 0, 4, 4]]
    assert not impulse_pixels(image).any()  # 30 above its brightest neighbour: not a single pixel
    filled = _both(image)
    assert torch.equal(filled[0, 0, :, 4], torch.full((9,), 110.0))  # the line goes on through it
    assert torch.equal(filled[0, 0, 3:6, 3], torch.full((3,), 100.0))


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
    image = torch.full((1, 1, 7, 7), 50.0, dtype=torch.float64) + torch.rand(1, 1, 7, 7, dtype=torch.float64)
    image[0, 0, 3, 3] = 250.0
    image.requires_grad_(True)
    for options in (dict(spot_threshold=None), dict(threshold=None), {}):
        assert torch.autograd.gradcheck(lambda x: fill_impulse_pixels(x, **options), (image,))
    grad, = torch.autograd.grad(fill_impulse_pixels(image, spot_threshold=None)[0, 0, 3, 3], image)
    assert grad[0, 0, 3, 3] == 0 and grad[0, 0, 2, 3] == grad[0, 0, 4, 3] == 0.5 and grad.sum() == 1
    grad, = torch.autograd.grad(fill_impulse_pixels(image)[0, 0, 2, 3], image)  # a spot's pixel, a row above its centre
    assert grad[0, 0, 1, 3] == 0.75 and grad[0, 0, 5, 3] == 0.25 and grad.sum() == 1


@pytest.mark.parametrize("threshold", [0, -3.0, float("nan"), float("inf"), True, "40"])
def test_bad_threshold_is_named(threshold):
    with pytest.raises(ValueError, match="threshold"):
        impulse_pixels(torch.zeros(1, 1, 4, 4), threshold=threshold)
    with pytest.raises(ValueError, match="threshold"):
        FillImpulsePixels(threshold=threshold)
    with pytest.raises(ValueError, match="threshold"):
        impulse_spots(torch.zeros(1, 1, 4, 4), threshold=threshold)
    with pytest.raises(ValueError, match="spot_threshold"):
        fill_impulse_pixels(torch.zeros(1, 1, 4, 4), spot_threshold=threshold)


@pytest.mark.parametrize("spread", [-1.0, float("nan"), True])
def test_bad_spread_is_named(spread):
    with pytest.raises(ValueError, match="spread"):
        impulse_spots(torch.zeros(1, 1, 4, 4), spread=spread)


def test_bad_image_is_named():
    with pytest.raises(ValueError, match=r"image must have shape \(B, 1, H, W\)"):
        impulse_pixels(torch.zeros(4, 4))
