"""The second look's sums along lines (`wirenet.plumb.line_sums`): the C++ loops against the tensor
operations, and each line's noise predicted from the geometry."""


import math

import numpy as np
import pytest
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st

from wirenet import paper
from wirenet.plumb import PlumbParams
from wirenet.plumb.blocks import _block_size, _ridge_response
from wirenet.plumb.line_sums import _line_noise, _line_sums, _rectifying_grid, _split_border, _split_scores
from wirenet.camera import CameraModel
from wirenet.synth import view_camera
from budget import examples


def _reference_split_scores(parts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|sum| and the best |sum above| + |sum below| over every split, one split at a time."""
    total = np.abs(parts.sum(axis=-2))
    changed = np.max([np.abs(parts[..., :k + 1, :].sum(axis=-2)) + np.abs(parts[..., k + 1:, :].sum(axis=-2))
                      for k in range(parts.shape[-2])], axis=0)
    return total, changed


@settings(max_examples=examples(25), deadline=None)
@given(bands=st.integers(1, 12), width=st.integers(1, 6), seed=st.integers(0, 2 ** 16))
def test_split_scores_equal_every_split_tried(bands, width, seed):
    parts = np.random.default_rng(seed).normal(size=(2, bands, width))
    total, changed = _split_scores(torch.from_numpy(parts))
    split = _split_border(torch.from_numpy(parts))
    want_total, want_changed = _reference_split_scores(parts)
    np.testing.assert_allclose(total.numpy(), want_total, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(changed.numpy(), want_changed, rtol=1e-12, atol=1e-12)
    # the split it names gives that score
    at_split = np.take_along_axis(np.cumsum(parts, axis=1), split.numpy()[:, None], axis=1)[:, 0]
    np.testing.assert_allclose(np.abs(at_split) + np.abs(parts.sum(axis=1) - at_split), want_changed, atol=1e-12)
    assert (changed.numpy() >= want_total - 1e-12).all()


@settings(max_examples=examples(6), deadline=None)
@example(groups=1, batch=2, rows=60, width=90, max_tilt=0.035, view=None, seed=1)
@example(groups=3, batch=1, rows=37, width=70, max_tilt=0.02, view="LtoR", seed=2)
@given(groups=st.sampled_from([1, 3, 8]), batch=st.integers(0, 2), rows=st.integers(1, 60),
       width=st.integers(1, 90), max_tilt=st.floats(0.0, 0.05), view=st.sampled_from([None, *paper.VIEWS]),
       seed=st.integers(0, 2 ** 16))
def test_the_line_sum_loops_equal_the_tensor_operations(groups, batch, rows, width, max_tilt, view, seed):
    """The second look's band sums and sums along lines: wirenet's C++ loops (float32 CPU
    tensors) and the tensor operations they stand in for give the same sums to the bit, for any
    band grouping, batch (none included), size, tilt range and camera; with autograd the tensor
    path is taken."""
    from wirenet.ops._native import native_available
    from wirenet.plumb.line_sums import (_band_sums, _band_sums_tensor, _line_geometry, _sum_along_lines,
                                         _sum_along_lines_tensor)

    assert native_available("line_sums")  # this machine builds it; CI too
    height = rows * 16
    if view is not None:  # the camera's 4:3 frame, 3 rows of blocks per 64 columns
        rows, width, height = 3 * math.ceil(rows / 3), 64 * math.ceil(rows / 3), 48 * math.ceil(rows / 3)
    camera = None if view is None else view_camera(view).for_image(width, height)
    params = PlumbParams(max_tilt=max_tilt)
    block = 16
    _, rows_v = (torch.as_tensor(a) for a in _rectifying_grid(camera, height, width, block))
    generator = torch.Generator().manual_seed(seed)
    shape = (batch,) if batch else ()
    response = torch.randn(*shape, rows, width, generator=generator)
    response[..., ::3, : width // 2] = 0.0  # flat stretches, whose zeros keep their sign
    geometry = _line_geometry(rows_v, y_mid=(height - 1) / 2, max_tilt=params.max_tilt)
    bands = _band_sums(response if batch else response[None], rows_v, geometry)
    assert torch.equal(bands.view(torch.int32),
                       _band_sums_tensor(response if batch else response[None], rows_v, geometry).view(torch.int32))
    lines = _line_sums(response if batch else response[None], rows_v, y_mid=(height - 1) / 2, max_tilt=params.max_tilt,
                       groups=groups)
    phases = lines.phases if batch else lines.phases[0]
    native = _sum_along_lines(phases, geometry, groups, width)
    tensor = _sum_along_lines_tensor(phases, geometry, groups, width)
    assert native.shape == tensor.shape and torch.equal(native, tensor)
    if batch:
        assert torch.equal(lines.sums, native)
    learnable = phases.clone().requires_grad_()
    summed = _sum_along_lines(learnable, geometry, groups, width)
    summed.sum().backward()
    assert summed.grad_fn is not None and torch.equal(summed.detach(), tensor)
    assert torch.isfinite(learnable.grad).all()


def _reference_band_parts(lines, tilt_index: np.ndarray, shift: int) -> np.ndarray:
    """Each band's part of the line through every ``x0 + shift`` at tilt ``tilt_index[b, x0]``, read
    from the band sums one cell at a time."""
    phases = lines.phases.numpy()
    batch, _, _, nbands, _ = phases.shape
    width = tilt_index.shape[1]
    out = np.zeros((batch, nbands, width), dtype=phases.dtype)
    for b in range(batch):
        for x0 in range(width):
            t = tilt_index[b, x0]
            for band in range(nbands):
                at = int(lines.offsets[t, band]) + min(max(x0 + shift, 0), width - 1)
                out[b, band, x0] = phases[b, int(lines.band_tilt[t]), int(lines.phase[t, band]), band, at]
    return out


@settings(max_examples=examples(10), deadline=None)
@given(batch=st.integers(1, 2), rows=st.integers(1, 40), width=st.integers(1, 30), max_tilt=st.floats(0.0, 0.05),
       shift=st.sampled_from([-2, 0, 2]), seed=st.integers(0, 2 ** 16))
def test_band_parts_are_the_parts_the_line_sums_add(batch, rows, width, max_tilt, shift, seed):
    """A line's band parts (read for every x0 at its own tilt) are the band sums' cells the line
    passes, and the parts at one tilt add up to that tilt's line sums."""
    from wirenet.plumb.line_sums import _band_parts

    height = rows * 16
    _, rows_v = (torch.as_tensor(a) for a in _rectifying_grid(None, height, width, 16))
    generator = torch.Generator().manual_seed(seed)
    response = torch.randn(batch, rows, width, generator=generator)
    lines = _line_sums(response, rows_v, y_mid=(height - 1) / 2, max_tilt=max_tilt, groups=1)
    tilt_index = torch.randint(0, lines.tilts.numel(), (batch, width), generator=generator)
    parts = _band_parts(lines, tilt_index, shift)
    assert torch.equal(parts, torch.from_numpy(_reference_band_parts(lines, tilt_index.numpy(), shift)))
    for t in {0, lines.tilts.numel() // 2, lines.tilts.numel() - 1}:
        at_t = _band_parts(lines, torch.full((batch, width), t), 0).sum(dim=1)
        torch.testing.assert_close(at_t, lines.sums[:, t, 0], rtol=1e-5, atol=1e-4)


def _reference_shift_rows(a: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
    """Row r of ``a`` read at x + shift[r] by a gather, linear interpolation, 0 where a neighbour is outside."""
    width = a.shape[-1]
    low = torch.floor(shift)
    frac = (shift - low)[:, None].to(a.dtype)
    index = torch.arange(width)[None, :] + low.long()[:, None]
    inside = (index >= 0) & (index <= width - 2)
    index = index.clamp(0, width - 2).expand(a.shape[:-2] + index.shape)
    return (torch.gather(a, -1, index) * (1 - frac) + torch.gather(a, -1, index + 1) * frac) * inside


@settings(max_examples=examples(25), deadline=None)
@given(batch=st.integers(1, 3), rows=st.integers(1, 12), width=st.integers(2, 40),
       shifts=st.lists(st.floats(-6.0, 6.0, allow_nan=False), min_size=12, max_size=12),
       pre_padded=st.booleans(), seed=st.integers(0, 2 ** 16))
def test_shift_rows_equals_a_gather_bit_for_bit(batch, rows, width, shifts, pre_padded, seed):
    # the second look's band sums read rows through grouped slices instead of a gather: the same
    # values to the bit, with or without a padded copy made once for several calls
    from wirenet.plumb.line_sums import _shift_rows

    a = torch.randn(batch, rows, width, generator=torch.Generator().manual_seed(seed))
    shift = torch.tensor(shifts[:rows], dtype=torch.float32)
    kwargs = {}
    if pre_padded:
        kwargs = dict(padded=torch.nn.functional.pad(a, (8, 8)), before=8)
    ours = _shift_rows(a, shift, **kwargs)
    assert torch.equal(ours, _reference_shift_rows(a, shift))


def _reference_line_spread(camera: CameraModel | None, width: int, height: int, frames: int,
                           seed: int, kernel: str = "laplace") -> torch.Tensor:
    """The spread of the second look's line sums over frames of white noise, measured: ``(T, W)``,
    in units of the response's own spread (what ``_line_noise`` predicts)."""
    params = PlumbParams()
    block = _block_size(width, params)
    grid, rows_v = (torch.as_tensor(a) for a in _rectifying_grid(camera, height, width, block))
    generator = torch.Generator().manual_seed(seed)
    total, batch = 0.0, 50
    for _ in range(frames // batch):
        y = 100 + torch.randn(batch, 1, height // block, width, generator=generator)
        steps = (y[..., 1:] - y[..., :-1]).abs().flatten(1)
        response = _ridge_response(y, params, tolerance=params.line_tolerance * 1.4826 * steps.median(dim=1).values,
                                   signed=True, kernel=kernel)
        response = response / response[..., 10:-10].std(dim=(1, 2, 3), keepdim=True)
        rectified = torch.nn.functional.grid_sample(response, grid.expand(batch, -1, -1, -1), align_corners=True)
        sums = _line_sums(rectified[:, 0], rows_v, y_mid=(height - 1) / 2, max_tilt=params.max_tilt, groups=1)
        total = total + (sums.sums[:, :, 0].double() ** 2).sum(0)
    return (total / (frames // batch * batch)).sqrt().float()


@pytest.mark.parametrize("kernel", ["laplace", "blurred"])
@pytest.mark.parametrize("view", ["LtoL", "RtoR", None])
def test_each_line_noise_is_the_spread_of_its_sum_over_noise(view, kernel):
    """The predicted spread of every line's sum equals the one measured over 200 frames of white
    noise, within the measurement's own error (5 % per line at 200 frames; measured: medians of the
    ratio 0.995-0.997, 1st and 99th percentiles 0.87-0.88 and 1.11-1.12): lines read between pixel
    columns have less noise than lines along them (2.3x between the extremes with a camera; 1.46x
    with the blurred kernel, whose taps two pixels apart average fewer anticorrelated neighbours)."""
    width, height = 400, 300
    camera = None if view is None else view_camera(view).for_image(width, height)
    predicted = _line_noise(camera, height, width, _block_size(width, PlumbParams()), PlumbParams().max_tilt, kernel)
    measured = _reference_line_spread(camera, width, height, frames=200, seed=7, kernel=kernel)
    inner = (slice(None), slice(12, width - 12))  # the look leaves its edge columns out
    ratio = (measured / predicted)[inner].numpy()
    assert 0.98 < np.median(ratio) < 1.02
    assert 0.85 < np.percentile(ratio, 1) and np.percentile(ratio, 99) < 1.15
    if view is not None:  # measured: 2.28-2.30x with the Laplacian, 1.46x with the blurred kernel
        assert float(predicted[inner].max() / predicted[inner].min()) > (2 if kernel == "laplace" else 1.3)
