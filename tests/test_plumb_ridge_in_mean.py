"""A second-look line must be a ridge in the mean across it (`wirenet.plumb.ridge_in_mean`)."""


import functools

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from wirenet.plumb import PlumbParams, plumb_line
from wirenet.plumb.blocks import _block_size
from wirenet.plumb.line_sums import _rectifying_grid, _sum_along
from wirenet.plumb.ridge_in_mean import _mean_profile, _ridge_in_mean
from wirenet.synth import view_camera
from budget import examples


def _profile_means(profile: np.ndarray, *, blocks: int = 60, noise: float = 0.0, seed: int = 0) -> torch.Tensor:
    """Block means ``(1, 1, blocks, W)`` whose every row is ``profile`` plus Gaussian noise."""
    rng = np.random.default_rng(seed)
    rows = profile[None, :] + rng.normal(0, noise, (blocks, profile.size))
    return torch.from_numpy(rows).float()[None, None]


def _ridge_in_mean_at(means: torch.Tensor, x0: int, sign: float) -> bool:
    """:func:`plumb._ridge_in_mean` for the plumb line at column ``x0`` of ``means`` (no camera)."""
    params = PlumbParams()
    blocks, width = means.shape[-2:]
    block = _block_size(width, params)
    grid, rows_v = (torch.as_tensor(a) for a in _rectifying_grid(None, blocks * block, width, block))
    at = torch.full((1, rows_v.numel()), float(x0))
    return bool(_ridge_in_mean(means, grid, torch.tensor([0]), at, torch.tensor([sign]),
                                            params.line_flank_ratio, params.line_shoulder_ratio)[0])


@settings(max_examples=examples(25), deadline=None)
@given(contrast=st.floats(1.0, 30.0), sign=st.sampled_from([-1.0, 1.0]), offset=st.floats(-0.5, 0.5),
       sigma=st.floats(0.4, 0.9), slope=st.floats(-0.15, 0.15), step=st.floats(-3.0, 3.0),
       step_at=st.integers(5, 12), seed=st.integers(0, 2**16))
def test_a_thin_line_is_a_ridge_in_the_mean(contrast, sign, offset, sigma, slope, step, step_at, seed):
    """A line as thin as a wire, on a wall that slopes (up to 0.15 of its contrast per pixel) and
    steps (up to 3 times its contrast, 5-12 px to one side), with noise of 2 % of its contrast in
    each block: the second look's lines keep it. (A step within 4 px that is over 4 times the
    line's contrast puts the flanks apart: docs/detector.md, "A ridge in the mean".)"""
    x = np.arange(64, dtype=np.float64)
    x0 = 32
    wall = 80 + slope * contrast * (x - x0) + step * contrast * (x >= x0 + step_at)
    line = sign * contrast * np.exp(-0.5 * ((x - x0 - offset) / sigma) ** 2)
    assert _ridge_in_mean_at(_profile_means(wall + line, noise=0.02 * contrast, seed=seed), x0, sign)


@settings(max_examples=examples(25), deadline=None)
@given(height=st.floats(5.0, 60.0), soft=st.floats(0.5, 2.0), at=st.floats(-1.5, 1.5), half=st.floats(6.0, 14.0),
       kind=st.sampled_from(["step", "foot", "trough"]), sign=st.sampled_from([-1.0, 1.0]), seed=st.integers(0, 2**16))
def test_a_step_a_ramps_foot_or_a_round_trough_is_not(height, soft, at, half, kind, sign, seed):
    """What the second look's tolerant response adds up to a line along, and the mean across it
    does not show as one: a step (``height`` grey levels, ``soft`` px), the foot of a ramp
    ``height`` deep over ``half`` px, each within 1.5 px of the line, and the middle of a round
    trough ``half`` px wide; noise of 0.2 % of their height in each block; for either sign. (With
    1 % a gentle ramp's foot passes now and then: a line 1 px off it has the flat side 2 px out,
    which only noise puts a tenth of its contrast below it; docs/detector.md, "A ridge in the
    mean".)"""
    x = np.arange(64, dtype=np.float64)
    x0 = 32
    d = x - x0 - at
    if kind == "step":
        wall = height * 0.5 * (1 + np.tanh(d / soft))
    elif kind == "foot":
        wall = height * np.clip(d / half, 0, 1)
    else:
        wall = -height * np.clip(1 - (d / half) ** 2, 0, None)
    assert not _ridge_in_mean_at(_profile_means(80 + wall, noise=0.002 * height, seed=seed), x0, sign)


def _cable_scene(*, wire: bool, seed: int = 0) -> torch.Tensor:
    """4000 x 3000 wall (90, noise 5, JPEG 90) with a dark cable 12 levels deep and 17 px wide at
    x = 1600 (flat-bottomed: its borders are 7 px ramps), tilted 0.003; ``wire``: a thin bright
    line of 12 levels at x = 2400."""
    rng = np.random.default_rng(seed)
    height, width = 3000, 4000
    columns = np.arange(width)[None, :]
    d = columns - (1600 + 0.003 * (np.arange(height)[:, None] - height / 2))
    image = 90 - 12 * np.clip(1.2 - np.abs(d) / 7, 0, 1) + rng.normal(0, 5, (height, width))
    if wire:
        image += 12 * np.exp(-0.5 * ((columns - 2400.3) / 0.6) ** 2)
    _, encoded = cv2.imencode(".jpg", np.clip(np.rint(image), 0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 90])
    return torch.from_numpy(cv2.imdecode(encoded, cv2.IMREAD_GRAYSCALE))[None, None]


def test_the_border_of_a_cable_is_not_a_wire():
    """The second look's line along a cable's border, where its ramp meets the wall (z 11.6, the
    bar 9 where both kernels agree), is no ridge in the mean across it; a wire beside the cable is
    found as before."""
    bare, with_wire = _cable_scene(wire=False), _cable_scene(wire=True)
    unasked = PlumbParams(line_flank_ratio=None)
    old = plumb_line(bare, params=unasked)
    assert bool(old["found"][0]) and abs(float(old["x"][0]) - 1592) < 2
    assert not bool(plumb_line(bare)["found"][0])
    out = plumb_line(with_wire)
    assert bool(out["found"][0]) and abs(float(out["x"][0]) - 2400.3) < 0.25


def _reference_mean_profile(y: torch.Tensor, grid: torch.Tensor, b: torch.Tensor, at: torch.Tensor,
                            reach: int) -> torch.Tensor:
    """The whole block image rectified, then read along each line with :func:`plumb._sum_along`."""
    batch = y.shape[0]
    full = grid.expand(batch, -1, -1, -1)
    sample = functools.partial(torch.nn.functional.grid_sample, mode="bilinear", padding_mode="zeros",
                               align_corners=True)
    means, inside = sample(y, full)[:, 0], sample(torch.ones_like(y), full)[:, 0]
    ones = torch.ones_like(at, dtype=means.dtype)
    return torch.stack([_sum_along(means, b, at + d, ones)
                        / _sum_along(inside, b, at + d, ones).clamp_min(1e-6)
                        for d in range(-reach, reach + 1)], dim=1)


@settings(max_examples=examples(20), deadline=None)
@given(batch=st.integers(1, 3), lines=st.integers(1, 12), view=st.sampled_from([None, "LtoR", "RtoL"]),
       seed=st.integers(0, 2**16))
def test_mean_profile_reads_only_the_lines_strips(batch, lines, view, seed):
    """The mean profile from each line's strip of columns equals, to the bit, the whole block image
    rectified and read along the line: lines anywhere (some reaching past the frame's sides), of
    any image of the batch, with and without a camera's distortion."""
    rng = np.random.default_rng(seed)
    height, width = 960, 400
    params = PlumbParams()
    block = _block_size(width, params)
    camera = None if view is None else view_camera(view, scale=0.1)
    grid, rows_v = (torch.as_tensor(a) for a in _rectifying_grid(camera, height, width, block))
    y = torch.from_numpy(rng.normal(100, 10, (batch, 1, height // block, width))).float()
    b = torch.from_numpy(rng.integers(0, batch, lines))
    x0 = torch.from_numpy(rng.uniform(-8, width + 8, lines)).float()
    tilt = torch.from_numpy(rng.uniform(-0.02, 0.02, lines)).float()
    at = x0[:, None] + tilt[:, None] * (rows_v[None, :] - (height - 1) / 2)
    got = _mean_profile(y, grid, b, at, 5)
    assert torch.equal(got, _reference_mean_profile(y, grid, b, at, 5))


def test_ridge_in_mean_options_are_checked():
    for name in ("line_flank_ratio", "line_shoulder_ratio"):
        for bad in (0, -1.0, float("nan"), float("inf"), True, "4"):
            with pytest.raises(ValueError, match=name):
                PlumbParams(**{name: bad})
        assert getattr(PlumbParams(**{name: None}), name) is None
