"""A sensor's column offsets and gains (`wirenet.plumb.column_noise`): found, taken off, and not a wire."""


import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from wirenet.plumb import PlumbParams, column_gain, column_pattern, detect_plumb, plumb_line, row_blocks
from wirenet.plumb import detector as plumb_detector
from wirenet.plumb.column_noise import _gains_fit_better
from wirenet.synth import view_camera
from budget import examples
from plumb_scenes import column_noise_scene




NO_COLUMN_PATTERN = PlumbParams(column_pattern_stripes=None)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_sensors_column_noise_is_not_a_wire(seed):
    # 0.35 grey levels of column noise: summed down a pixel column near the principal point, where
    # undistortion leaves it straight, it is a plumb line of z 16-33, taken for the wire with the
    # pattern left in, in the frame without a wire and (seed 0) in the one with it.
    bare, camera = column_noise_scene(seed, 0.35, wire=False)
    left_in = detect_plumb(bare[None], camera, NO_COLUMN_PATTERN)[0]
    assert left_in.found and abs(left_in.x - 943) < 40, left_in  # what the pattern's removal is for
    blocks = row_blocks(torch.from_numpy(bare)[None, None])
    assert bool(column_pattern(blocks).any())
    assert not bool(_gains_fit_better(blocks, torch.tensor([True]))[0])  # offsets, whatever the gains' check says
    assert not detect_plumb(bare[None], camera)[0].found
    wired, _ = column_noise_scene(seed, 0.35, wire=True)
    found = detect_plumb(wired[None], camera)[0]
    assert found.found and abs(found.x - 1400.0) < 0.25, found


@pytest.mark.parametrize("tilt", [0.0, 0.001])
def test_a_plumb_wire_on_the_principal_point_is_kept_beside_column_noise(tilt):
    # The one wire the check could take for the sensor's pattern: on the principal point, where it
    # follows a pixel column. Spread over two columns by the lens, it stands beyond the pattern's
    # offsets there and is found, within half a pixel at this size: the offsets of the two columns
    # it covers, about a sixth of its own contrast there, move its centre (0.26 px here).
    camera = view_camera("LtoL", scale=0.5)
    cx = float(camera.for_image(*camera.size).K[0][2])
    for sd, bound in ((0.0, 0.25), (0.35, 0.5)):
        image, _ = column_noise_scene(0, sd, wire=True, x_wire=cx + 0.3, tilt=tilt, contrast=8.0)
        found = detect_plumb(image[None], camera)[0]
        assert found.found and abs(found.x - (cx + 0.3)) < bound, (sd, found)


@settings(max_examples=examples(8), deadline=None)
@given(sd=st.floats(0.3, 3.0), noise=st.floats(0.5, 4.0), width=st.integers(200, 1200), blocks=st.integers(40, 200),
       seed=st.integers(0, 2 ** 16))
def test_column_pattern_recovers_a_columns_offsets(sd, noise, width, blocks, seed):
    # Row blocks of noise (``noise`` per block) over a smooth wall, every column offset by N(0, sd),
    # sd at least 0.3 of a grey level and five times the noise of a half's mean: found, and the
    # fine-scale part of the offsets (what the detector's kernels see) is taken off to a tenth.
    rng = np.random.default_rng(seed)
    sd = max(sd, 5 * noise / math.sqrt(blocks // 2))
    columns = rng.normal(0, sd, width)
    x = np.arange(width)
    wall = 80 + 20 * np.sin(x / 97.0)[None, :] * np.cos(np.arange(blocks) / 31.0)[:, None]
    means = torch.tensor(wall + columns + rng.normal(0, noise, (blocks, width)), dtype=torch.float32)[None, None]
    offsets = column_pattern(means)
    assert offsets.shape == (1, width) and bool(offsets.any())

    def fine(profile):  # the Laplacian across x, away from the ends
        return profile[2:-2] - 0.5 * (profile[1:-3] + profile[3:-1])

    left = fine(columns - offsets[0].double().numpy())
    assert np.std(left) < 0.1 * np.std(fine(columns)) + 3 * noise / math.sqrt(blocks), (np.std(left), sd)


def test_a_wire_crossing_the_columns_survives_the_patterns_removal():
    # Column noise and a tilted wire: the offsets taken off are the columns', not the wire's (it
    # crosses each column over under a quarter of the height, which the middle half of the blocks leaves out).
    rng = np.random.default_rng(5)
    blocks, width = 187, 1000
    columns = rng.normal(0, 0.5, width)
    means = 60 + columns + rng.normal(0, 0.3, (blocks, width))
    path = 300 + 0.01 * 16 * (np.arange(blocks) - blocks / 2)  # 0.01 px per row, 16 rows per block
    means += 10 * np.exp(-0.5 * ((np.arange(width)[None, :] - path[:, None]) / 0.6) ** 2)
    offsets = column_pattern(torch.tensor(means, dtype=torch.float32)[None, None])[0].double().numpy()
    near = slice(280, 321)
    assert np.abs(offsets[near] - (columns[near] - np.mean(columns[near]))).max() < 0.6
    assert np.abs(offsets[near]).max() < 2.5  # the wire's 10 grey levels do not enter


def test_a_strong_line_on_one_pixel_column_is_left_in_place():
    # A plumb line of 10 grey levels on one pixel column over the whole height, in a frame with 0.5
    # grey levels of column noise: far beyond twice the 99th percentile of the offsets found, so
    # it is a structure, not the sensor's, and stays (a faint one would go with the pattern).
    rng = np.random.default_rng(8)
    height, width = 600, 800
    pixels = 100 + rng.normal(0, 1, (height, width)) + rng.normal(0, 0.5, width)
    pixels[:, 400] += 10
    image = torch.tensor(pixels, dtype=torch.float32)[None, None]
    offsets = column_pattern(row_blocks(image))[0]
    assert bool(offsets.any()) and float(offsets[400]) == 0.0
    out = plumb_line(image, None)
    assert bool(out["found"][0]) and abs(float(out["x"][0]) - 400) < 0.25, out


@pytest.mark.parametrize("seed", [0, 1])
def test_a_sensors_column_gains_are_not_a_wire(seed):
    # Odd and even columns read with gains 1 -+ 0.01, on a wall lit from below: near the principal
    # point a plumb line of z 25-27 with the pattern left in. The halves' offsets differ with their
    # light (and the JPEG keeps them unevenly), so column_pattern does not find it; column_gain does.
    bare, camera = column_noise_scene(seed, 0.0, wire=False, gain=0.01)
    left_in = detect_plumb(bare[None], camera, NO_COLUMN_PATTERN)[0]
    assert left_in.found and abs(left_in.x - 943) < 40, left_in  # what the gains' removal is for
    blocks = row_blocks(torch.from_numpy(bare)[None, None])
    assert not column_pattern(blocks).any() and bool(column_gain(blocks).any())
    assert not detect_plumb(bare[None], camera)[0].found
    wired, _ = column_noise_scene(seed, 0.0, wire=True, gain=0.01)
    found = detect_plumb(wired[None], camera)[0]
    assert found.found and abs(found.x - 1400.0) < 0.25, found


@pytest.mark.parametrize("light, gain", [((0.9, 1.2), 0.03), ((0.8, 1.3), 0.05)])
def test_a_strong_gain_pattern_that_shows_as_offsets_is_taken_off_as_gains(light, gain, monkeypatch):
    # Lit nearly evenly and strong, two channels' gains pass column_pattern's test as well. Taken off
    # as offsets (one value for both halves, the smaller), the brighter half's excess still sums to
    # a line near the principal point; the halves' values agree relative to their levels, so they
    # are taken off as gains.
    bare, camera = column_noise_scene(1, 0.0, wire=False, gain=gain, light=light)
    blocks = row_blocks(torch.from_numpy(bare)[None, None])
    assert bool(column_pattern(blocks).any()) and bool(column_gain(blocks).any())
    assert bool(_gains_fit_better(blocks, torch.tensor([True]))[0])
    assert not detect_plumb(bare[None], camera)[0].found
    wired, _ = column_noise_scene(1, 0.0, wire=True, gain=gain, light=light)
    found = detect_plumb(wired[None], camera)[0]
    assert found.found and abs(found.x - 1400.0) < 0.25, found
    monkeypatch.setattr(plumb_detector, "_gains_fit_better", lambda means, frames: torch.zeros_like(frames))
    as_offsets = detect_plumb(bare[None], camera)[0]
    assert as_offsets.found and abs(as_offsets.x - 943) < 40, as_offsets  # what the choice is for


def test_a_plumb_wire_on_the_principal_point_is_kept_beside_column_gains():
    # The wire on a pixel column at the principal point stands far beyond the gains' pattern
    # (8 grey levels against about half a level), so the limit leaves its columns as they are.
    camera = view_camera("LtoL", scale=0.5)
    cx = float(camera.for_image(*camera.size).K[0][2])
    image, _ = column_noise_scene(0, 0.0, wire=True, x_wire=cx + 0.3, tilt=0.0, contrast=8.0, gain=0.01)
    assert bool(column_gain(row_blocks(torch.from_numpy(image)[None, None])).any())
    found = detect_plumb(image[None], camera)[0]
    assert found.found and abs(found.x - (cx + 0.3)) < 0.5, found


@settings(max_examples=examples(8), deadline=None)
@given(sd=st.floats(0.005, 0.03), noise=st.floats(0.5, 4.0), width=st.integers(200, 1200),
       blocks=st.integers(40, 200), odd_even=st.booleans(), seed=st.integers(0, 2 ** 16))
def test_column_gain_recovers_a_columns_gains(sd, noise, width, blocks, odd_even, seed):
    # Row blocks of a wall lit 4 times as brightly at the bottom as at the top, every column scaled
    # by 1 + g (odd and even columns -+ sd, or g from N(0, sd)), g at least five times the noise of a
    # half's mean relative to its level: found, and the fine-scale part of the gains is taken off
    # each half to a tenth.
    rng = np.random.default_rng(seed)
    level = 40.0  # the darkest row's wall
    sd = max(sd, 5 * noise / (level * math.sqrt(blocks // 2)))
    gains = sd * (-1.0) ** np.arange(width) if odd_even else rng.normal(0, sd, width)
    x = np.arange(width)
    light = np.linspace(1.0, 4.0, blocks)[:, None]
    wall = level * light * (1 + 0.2 * np.sin(x / 97.0)[None, :])
    means = wall * (1 + gains) + rng.normal(0, noise, (blocks, width))
    found = column_gain(torch.tensor(means, dtype=torch.float32)[None, None])
    assert found.shape == (1, blocks, width) and bool(found.any())
    corrected = means / (1 + found[0].double().numpy())

    def fine(profile):  # the Laplacian across x, away from the ends
        return profile[2:-2] - 0.5 * (profile[1:-3] + profile[3:-1])

    for rows in (slice(0, blocks // 2), slice(blocks // 2, blocks)):
        left = fine(corrected[rows].mean(axis=0) / wall[rows].mean(axis=0))
        bound = 0.1 * np.std(fine(gains)) + 3 * noise / (level * math.sqrt(blocks // 2))
        assert np.std(left) < bound, (np.std(left), sd, rows)


def test_column_pattern_options_are_checked():
    for bad in (0, 41, True, 2.5):
        with pytest.raises(ValueError, match="column_pattern_stripes"):
            PlumbParams(column_pattern_stripes=bad)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="column_pattern_z"):
            PlumbParams(column_pattern_z=bad)
    blocks = (100 + torch.rand(2, 1, 40, 300)) * (1 + 0.05 * (-1) ** torch.arange(300))
    assert bool(column_gain(blocks).any())
    assert not column_pattern(blocks, params=NO_COLUMN_PATTERN).any()
    assert not column_gain(blocks, params=NO_COLUMN_PATTERN).any()
    for function in (column_pattern, column_gain):
        with pytest.raises(ValueError, match="means"):
            function(torch.rand(40, 300))


@pytest.mark.parametrize("pattern", ["offsets", "gains"])
def test_gradient_of_x_reaches_the_image_through_a_column_pattern(pattern):
    # Where a pattern is taken off, it is a constant to the gradient (offsets subtracted, gains
    # divided out): x still moves with the pixels. The line is tilted 0.01, so that it crosses the
    # columns (a line that stays on one pixel column over the whole height, in such a frame, is
    # taken off with the pattern: see column_pattern).
    rng = np.random.default_rng(3)
    height, width = 600, 800
    path = 500 + 0.01 * (np.arange(height) - (height - 1) / 2)
    line = 12 * np.exp(-0.5 * ((np.arange(width)[None, :] - path[:, None]) / 0.6) ** 2)
    if pattern == "offsets":
        pixels = 100 + rng.normal(0, 1, (height, width)) + rng.normal(0, 0.5, width) + line
    else:  # two readout channels' gains on a wall lit from below
        light = np.linspace(40, 160, height)[:, None]
        pixels = (light + line) * (1 + 0.01 * (-1.0) ** np.arange(width)) + rng.normal(0, 1, (height, width))
    image = torch.tensor(pixels, dtype=torch.float32)[None, None].requires_grad_(True)
    blocks = row_blocks(image.detach())
    assert bool(column_pattern(blocks).any()) == (pattern == "offsets")
    assert pattern == "offsets" or bool(column_gain(blocks).any())  # found, and without offsets divided out
    out = plumb_line(image, None)
    assert bool(out["found"][0]) and abs(float(out["x"][0].detach()) - 500) < 0.25, out
    out["x"].sum().backward()
    grad = image.grad[0, 0]
    assert torch.isfinite(grad).all()
    middle = height // 2  # brightening the pixels right of the line there pulls it right
    assert float(grad[middle - 20:middle + 20, 501:503].sum()) > 0 > float(grad[middle - 20:middle + 20, 498:500].sum())
