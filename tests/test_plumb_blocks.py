"""The detector's row blocks (`wirenet.plumb.blocks`): hot and dead pixels filled in, and the row median."""



import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from wirenet.plumb import PlumbParams, plumb_line, row_blocks
from wirenet.plumb.blocks import _block_size
from wirenet.ops.impulse_pixels import fill_impulse_pixels, impulse_pixels, impulse_spots
from budget import examples
from plumb_scenes import faint_line


NO_HOT_PIXEL_CHECK = PlumbParams(hot_pixel_min=None, hot_spot_min=None)


def _with_hot_pixels(image: torch.Tensor, share: float, seed: int) -> torch.Tensor:
    """``image`` with a ``share`` of its pixels stuck at 255 or 0 (a third of them), through a JPEG of quality 92."""
    pixels = image[0, 0].numpy().copy()
    rng = np.random.default_rng(seed)
    stuck = rng.random(pixels.shape) < share
    pixels[stuck] = np.where(rng.random(int(stuck.sum())) < 2 / 3, 255, 0)
    _, encoded = cv2.imencode(".jpg", pixels, [cv2.IMWRITE_JPEG_QUALITY, 92])
    return torch.from_numpy(cv2.imdecode(encoded, cv2.IMREAD_GRAYSCALE))[None, None]


@pytest.mark.parametrize("seed", [0, 1, 3])
def test_hot_and_dead_pixels_do_not_drown_a_faint_wire(seed):
    # Each stuck pixel is a thin bump in its row block: 960 of them give the votes and the line
    # sums a floor that a faint wire (the second look's case, no ridge point of its own) drowns in.
    image = _with_hot_pixels(faint_line(4.0, seed=seed), 0.002, seed + 50)
    assert int(impulse_pixels(image, threshold=60).sum()) > 500
    unrepaired = plumb_line(image, params=NO_HOT_PIXEL_CHECK)
    assert not bool(unrepaired["found"][0])
    out = plumb_line(image)
    assert bool(out["found"][0]) and abs(float(out["x"][0]) - 400.3) < 0.25
    assert float(out["z"][0]) > 2 * PlumbParams().z_min


@settings(max_examples=examples(12))
@given(batch=st.integers(1, 3), height=st.integers(24, 90), width=st.integers(400, 1300),
       share=st.sampled_from([0.0, 0.0003, 0.003, 0.02]), spots=st.sampled_from([0, 2, 30]),
       level=st.integers(0, 255), noise=st.floats(0, 30), seed=st.integers(0, 2**31 - 1))
def test_row_blocks_repair_the_frames_that_show_stuck_pixels(batch, height, width, share, spots, level, noise, seed):
    rng = np.random.default_rng(seed)
    pixels = level + rng.normal(0, noise, (batch, 1, height, width))
    stuck = rng.random(pixels.shape) < share
    pixels[stuck] = rng.choice([0.0, 255.0], int(stuck.sum()))
    for _ in range(spots):  # stuck sites of a colour camera's mosaic, demosaiced: 3 x 3 spots
        b, y, x = rng.integers(batch), rng.integers(2, height - 2), rng.integers(2, width - 2)
        step = rng.choice([-1, 1]) * rng.uniform(60, 200)
        pixels[b, 0, y - 1:y + 2, x - 1:x + 2] += step / 4
        pixels[b, 0, y, x] += 3 * step / 4
    image = torch.from_numpy(np.clip(np.rint(pixels), 0, 255).astype(np.uint8))
    blocks = row_blocks(image)
    assert torch.equal(row_blocks(image.float()), blocks)  # bytes or floats of the same values: the same blocks
    block = _block_size(width, PlumbParams())
    rows = image[:, :, :min(height, height // block * block + 3)]
    plain = row_blocks(image, params=NO_HOT_PIXEL_CHECK)
    found = impulse_pixels(rows, threshold=60.0) | impulse_spots(rows, threshold=30.0, spread=3.0)
    for frame in range(batch):
        # the documented rule: every 16th row from row 8 is checked; where 2 or more stuck pixels or
        # spots are found there, the frame is filled, as fill_impulse_pixels fills it
        sampled = int(found[frame, 0, 8:rows.shape[2] - 1:16].sum())
        if sampled >= 2:
            filled = fill_impulse_pixels(rows[frame:frame + 1])
            expected = row_blocks(torch.cat([filled, image[frame:frame + 1, :, rows.shape[2]:].float()], dim=2),
                                  params=NO_HOT_PIXEL_CHECK)[0]
        else:
            expected = plain[frame]
        assert torch.equal(blocks[frame], expected), (frame, sampled)


def test_row_blocks_gradient_through_stuck_pixels():
    image = 100 + torch.rand(1, 1, 26, 40, dtype=torch.float64)  # 40 px wide: blocks of one row
    image[0, 0, 8, 10:30:8] = 250.0  # on a checked row, so the frame is repaired
    image[0, 0, 8, 14] = image[0, 0, 8, 22] = image[0, 0, 20, 33] = 0.0
    image.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: row_blocks(x), (image,))
    singles = PlumbParams(hot_spot_min=None)
    assert torch.autograd.gradcheck(lambda x: row_blocks(x, params=singles), (image,))
    grad, = torch.autograd.grad(row_blocks(image, params=singles).sum(), image)
    for row, column in ((8, 18), (20, 33)):  # a hot and a dead pixel: their neighbours above and below stand in
        assert grad[0, 0, row, column] == 0 and grad[0, 0, row - 1, column] == grad[0, 0, row + 1, column] == 1.5
    grad, = torch.autograd.grad(row_blocks(image).sum(), image)  # as spots: 3 x 3 from two rows out
    assert (grad[0, 0, 7:10, 17:20] == 0).all() and grad[0, 0, 6, 18] == grad[0, 0, 10, 18] == 2.5


def test_hot_pixel_option_is_checked():
    for bad in (0, -1.0, float("nan"), float("inf"), True, "60"):
        with pytest.raises(ValueError, match="hot_pixel_min"):
            PlumbParams(hot_pixel_min=bad)
        with pytest.raises(ValueError, match="hot_spot_min"):
            PlumbParams(hot_spot_min=bad)


@settings(max_examples=examples(25), deadline=None)
@given(batch=st.integers(1, 3), count=st.integers(1, 60), levels=st.integers(1, 1000),
       dtype=st.sampled_from([torch.float32, torch.float64]), seed=st.integers(0, 2 ** 16))
def test_row_median_is_torch_median(batch, count, levels, dtype, seed):
    # the detector's noise scales take NumPy's selection on the CPU: the same lower median as
    # torch.median, ties included; with gradients or NaNs it is torch.median itself
    from wirenet.plumb.blocks import _row_median

    g = torch.Generator().manual_seed(seed)
    x = torch.randint(0, levels, (batch, count), generator=g).to(dtype) / 7
    assert torch.equal(_row_median(x), x.median(dim=1).values)
    x.requires_grad_(True)
    _row_median(x).sum().backward()
    assert x.grad is not None and float(x.grad.sum()) == batch
    y = x.detach().clone()
    y[0, 0] = float("nan")
    assert torch.equal(_row_median(y).isnan(), y.median(dim=1).values.isnan())
    half = x.detach().to(torch.bfloat16)  # no NumPy dtype: torch.median
    assert torch.equal(_row_median(half), half.median(dim=1).values)
