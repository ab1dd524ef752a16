"""The plumb-line detector on twin frames: found where the wire is, silent where it is not."""


import dataclasses
import functools
import math

import cv2
import numpy as np
import pytest
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st

from wirenet import paper
from wirenet.plumb import (PlumbLineDetector, PlumbParams, column_gain, column_pattern, detect_plumb, line_sum_look,
                           plumb_line, plumb_line_from_blocks, row_blocks)
from wirenet.plumb import detector as plumb_detector
from wirenet.plumb.blocks import _block_size, _ridge_response
from wirenet.plumb.column_noise import _gains_fit_better
from wirenet.plumb.line_sums import _line_noise, _line_sums, _rectifying_grid, _split_border, _split_scores, _sum_along
from wirenet.plumb.ridge_in_mean import _mean_profile, _ridge_in_mean
from wirenet.plumb.second_look import _line_sum_look
from wirenet.camera import CameraModel
from wirenet.ops.impulse_pixels import fill_impulse_pixels, impulse_pixels, impulse_spots
from wirenet.synth import add_wire, render_frame, view_camera
from budget import examples

SCALE = 0.5


@pytest.fixture(scope="module")
def frames():
    """One frame per view of session 1, with its wire and without, at a small scale.

    Frame 41, not 40: at half scale frame 40's LtoR wire shows over under a third of the height
    (42 of its 46 ridge points in one quarter), which is what the rope-gap rule
    (``support_quarter_share``) rejects; the parabola estimator let it pass with 5 noise points."""
    out = []
    for view in paper.VIEWS:
        with_wire, truth = render_frame(view, 1, 41, scale=SCALE, seed=3)
        without, _ = render_frame(view, 1, 41, scale=SCALE, seed=3, with_wire=False)
        out.append((view, with_wire, without, truth))
    return out


def test_finds_the_wire_and_only_where_it_is(frames):
    for view, with_wire, without, truth in frames:
        camera = view_camera(view, scale=SCALE)
        found, silent = detect_plumb(np.stack([with_wire, without]), camera)
        assert found.found, (view, found)
        assert abs(found.x - truth["x"]) <= 0.25 * with_wire.shape[1] / 1000, (view, found.x, truth["x"])
        assert not silent.found, (view, silent)


def test_batch_invariance_and_module(frames):
    view, with_wire, without, _ = frames[0]
    camera = view_camera(view, scale=SCALE)
    batch = torch.from_numpy(np.stack([with_wire, without, with_wire]))[:, None]
    together = PlumbLineDetector(camera)(batch)
    alone = plumb_line(batch[:1], camera)
    assert torch.equal(together["x"][:1], alone["x"]) and torch.equal(together["z"][:1], alone["z"])


def test_subpixel_position_on_a_controlled_line():
    """A straight line of known sub-pixel x, no distortion: the estimate follows it to a few hundredths."""
    rng = np.random.default_rng(0)
    height, width = 600, 800
    errors = []
    for true_x in (300.0, 300.25, 300.5, 300.75, 511.4):
        xs = np.arange(width)[None, :]
        line = 10.0 * np.exp(-0.5 * ((xs - true_x) / 0.8) ** 2)  # a PSF-blurred thin line
        image = 110 + line + rng.normal(0, 1.0, (height, width))
        out = plumb_line(torch.from_numpy(image).float()[None, None], None)
        assert bool(out["found"][0])
        errors.append(abs(float(out["x"][0]) - true_x))
    assert max(errors) < 0.1, errors


@pytest.mark.parametrize("subpixel, bound", [("gaussian", (0.0, 0.04)), ("parabola", (0.12, 0.2))])
def test_a_wire_plumb_in_the_raw_image_is_not_pulled_to_pixel_centres(subpixel, bound):
    """The twin's wire (0.46 px, lens blur 0.5 px, area-integrated) drawn straight down the raw
    image at eight sub-pixel phases: every row puts it at the same phase, so a per-point bias does
    not average out. The Gaussian estimator stays within 0.04 px; the parabola through the
    Laplacian is 0.12-0.2 px off at its worst (which shows the test sees the bias)."""
    height, width = 600, 800
    pinhole = CameraModel(fx=width, fy=width, cx=(width - 1) / 2, cy=(height - 1) / 2, width=width, height=height)
    rng = np.random.default_rng(0)
    params = PlumbParams(subpixel=subpixel)
    errors = []
    for phase in np.arange(8) / 8:
        x = width / 2 + 0.3 + phase
        image = add_wire(np.full((height, width), 100, np.float32), pinhole, x, contrast=30.0)
        image = image + rng.normal(0, 1.0, image.shape).astype(np.float32)
        out = plumb_line(torch.from_numpy(image)[None, None], None, params=params)
        assert bool(out["found"][0]), phase
        errors.append(abs(float(out["x"][0]) - x))
    assert bound[0] <= max(errors) <= bound[1], errors


def test_subpixel_and_halo_are_checked():
    with pytest.raises(ValueError, match="subpixel"):
        PlumbParams(subpixel="centroid")
    with pytest.raises(ValueError, match="halo"):
        PlumbParams(halo=-0.1)


def test_gradient_of_x_reaches_the_image():
    rng = np.random.default_rng(1)
    image = torch.tensor(120 + rng.normal(0, 1, (300, 400)), dtype=torch.float32)
    image[:, 200] += 12
    image = image[None, None].requires_grad_(True)
    out = plumb_line(image, None)
    out["x"].sum().backward()
    grad = image.grad[0, 0]
    assert torch.isfinite(grad).all() and grad.abs().sum() > 0
    # brightening the column to the right of the line pulls the estimate right
    assert float(grad[:, 201].sum()) > 0 > float(grad[:, 199].sum())


def test_flat_noise_is_not_a_wire():
    rng = np.random.default_rng(2)
    images = torch.tensor(100 + rng.normal(0, 2, (3, 1, 300, 400)), dtype=torch.float32)
    out = plumb_line(images, None)
    assert not out["found"].any() and torch.isnan(out["x"]).all()


def test_bad_input():
    with pytest.raises(ValueError, match="too small"):
        plumb_line(torch.zeros(1, 1, 8, 8), None)
    with pytest.raises(ValueError, match="shape"):
        plumb_line(torch.zeros(8, 8), None)


@pytest.mark.slow
def test_full_resolution_twin_accuracy():
    """Full size, every view x session, a fresh seed: the figures the README reports, in miniature."""
    rng = np.random.default_rng(20261213)
    errors, right, total = [], 0, 0
    for view in paper.VIEWS:
        camera = view_camera(view)
        for session in paper.SESSIONS:
            for index in rng.integers(0, 800, 2):
                for with_wire in (True, False):
                    image, truth = render_frame(view, session, int(index), seed=777, with_wire=with_wire)
                    det, = detect_plumb(image[None], camera)
                    total += 1
                    if truth["x"] is None:
                        right += not det.found
                    elif det.found:
                        errors.append(abs(det.x - truth["x"]))
                        right += errors[-1] <= 3
    assert right / total >= 0.9
    assert np.median(errors) <= 0.25


def _faint_line(amplitude: float, seed: int, x: float = 400.3, width: int = 800, height: int = 600) -> torch.Tensor:
    """Noise of 3 grey levels with a PSF-blurred line of ``amplitude`` grey levels times pixels."""
    rng = np.random.default_rng(seed)
    columns = np.arange(width)
    line = np.exp(-0.5 * ((columns - x) / 0.6) ** 2)
    image = 100 + rng.normal(0, 3, (height, width)) + amplitude * line / line.sum()
    return torch.from_numpy(np.clip(np.rint(image), 0, 255).astype(np.uint8))[None, None]


VOTES_ONLY = PlumbParams(line_z_min=None)


def test_a_window_lowers_the_bar_only_where_it_looks():
    image = _faint_line(7.0, seed=0)  # votes z 7.7: below z_min = 8 for the whole frame, above window_z_min = 5
    blocks = row_blocks(image)
    alone = plumb_line_from_blocks(blocks, height=600, params=VOTES_ONLY)
    assert not bool(alone["found"][0]) and 5 < float(alone["z"][0]) < 8
    near = plumb_line_from_blocks(blocks, height=600, window=torch.tensor([[397.0, 404.0]]), params=VOTES_ONLY)
    assert bool(near["found"][0]) and abs(float(near["x"][0]) - 400.3) < 0.5
    assert torch.isnan(near["line_z"]).all()  # a windowed look has no second look
    elsewhere = plumb_line_from_blocks(blocks, height=600, window=torch.tensor([[600.0, 607.0]]), params=VOTES_ONLY)
    assert not bool(elsewhere["found"][0])
    no_window = plumb_line_from_blocks(blocks, height=600, window=torch.tensor([[float("nan")] * 2]),
                                       params=VOTES_ONLY)
    assert not bool(no_window["found"][0]) and float(no_window["z"][0]) == float(alone["z"][0])
    flat = plumb_line_from_blocks(row_blocks(_faint_line(0.0, seed=1)), height=600,
                                  window=torch.tensor([[397.0, 404.0]]))
    assert not bool(flat["found"][0])
    with pytest.raises(ValueError, match="window must have shape"):
        plumb_line_from_blocks(blocks, height=600, window=torch.zeros(2))


def _partial_line(amplitude: float, seed: int, rows: int, x: float = 400.3, first: int = 0) -> torch.Tensor:
    """_faint_line's noise with the line over ``rows`` rows from ``first`` only (a crack, a cable's end)."""
    rng = np.random.default_rng(seed)
    line = np.exp(-0.5 * ((np.arange(800) - x) / 0.6) ** 2)
    image = 100 + rng.normal(0, 3, (600, 800))
    image[first:first + rows] += amplitude * line / line.sum()
    return torch.from_numpy(np.clip(np.rint(image), 0, 255).astype(np.uint8))[None, None]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_line_sum_look_finds_a_faint_wire_the_votes_miss(seed):
    """4 grey levels x pixels in noise of 3: no ridge point stands out (votes z about 3), but summed
    over the whole height the ridge stands 21-25 robust deviations above the rest."""
    blocks = row_blocks(_faint_line(4.0, seed=seed))
    votes = plumb_line_from_blocks(blocks, height=600, params=VOTES_ONLY)
    assert not bool(votes["found"][0]) and float(votes["z"][0]) < 5
    both = plumb_line_from_blocks(blocks, height=600)
    assert bool(both["found"][0]) and float(both["line_z"][0]) >= PlumbParams().line_z_min
    assert abs(float(both["x"][0]) - 400.3) < 0.3 and float(both["z"][0]) == float(both["line_z"][0])


def test_the_line_sum_look_does_not_run_where_the_votes_found_the_wire():
    blocks = row_blocks(_faint_line(60.0, seed=4))
    both, votes = plumb_line_from_blocks(blocks, height=600), plumb_line_from_blocks(blocks, height=600,
                                                                                      params=VOTES_ONLY)
    assert bool(votes["found"][0]) and torch.isnan(both["line_z"]).all()
    assert all(torch.equal(both[k], votes[k]) for k in ("x", "tilt", "z", "support", "found"))


def test_the_line_sum_look_wants_the_whole_height_or_a_wire_that_fades_from_an_end():
    """A line over the top 30 % of the frame sums well above line_z_min (z 22-27), but one quarter of
    the height holds most of it: with the stricter rules alone (``line_side_lobe=None``) not a wire.
    Thin, straight and strongest at the top of the frame, it is what a wire lit from above that
    fades out there looks like, and by default it is taken (0.12-0.16 px from its x). The same
    line between the ends (rows 90-230, across the border of two quarters), strongest in the
    middle and fading both ways, is not. Noise alone gives nothing either."""
    strict = PlumbParams(line_side_lobe=None)
    for seed in range(3):
        top = row_blocks(_partial_line(12.0, seed, rows=180))
        look = line_sum_look(top, height=600, params=strict)
        assert float(look["strongest_z"][0]) >= PlumbParams().line_z_min and not bool(look["found"][0])
        fading = line_sum_look(top, height=600)
        assert bool(fading["found"][0]) and abs(float(fading["x"][0]) - 400.3) < 0.2
        between = row_blocks(_partial_line(14.0, seed, rows=140, first=90))
        look = line_sum_look(between, height=600)
        assert float(look["strongest_z"][0]) >= PlumbParams().line_z_min and not bool(look["found"][0])
        assert not bool(plumb_line_from_blocks(between, height=600)["found"][0])
    for seed in range(10):
        out = plumb_line_from_blocks(row_blocks(_faint_line(0.0, seed=100 + seed)), height=600)
        assert not bool(out["found"][0]) and float(out["line_z"][0]) < PlumbParams().line_z_min


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_stronger_short_streak_does_not_hide_a_faint_wire(seed):
    """A bright streak over the top quarter at x = 200 sums far higher than a faint full-height wire
    at x = 400 (z 120-130 against about 30), and fails the along-the-height rules: the second look
    takes the strongest line that passes them, the wire. Taking the strongest line and then
    checking it, as before, reports nothing."""
    rng = np.random.default_rng(seed)
    image = 100 + 3 * rng.standard_normal((600, 800))
    image[:, 400] -= 2.0
    image[:150, 200] += 30.0
    blocks = row_blocks(torch.from_numpy(image).float()[None, None])
    look = line_sum_look(blocks, height=600)
    assert float(look["strongest_z"][0]) > 3 * float(look["z"][0]) >= 3 * PlumbParams().line_z_min
    assert bool(look["found"][0]) and abs(float(look["x"][0]) - 400) < 0.3
    out = plumb_line_from_blocks(blocks, height=600)
    assert bool(out["found"][0]) and abs(float(out["x"][0]) - 400) < 0.3
    # without the streak the same wire gives the same answer
    image[:150, 200] -= 30.0
    plain = line_sum_look(row_blocks(torch.from_numpy(image).float()[None, None]), height=600)
    assert bool(plain["found"][0]) and abs(float(plain["x"][0]) - float(look["x"][0])) < 1e-3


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


TURNING = PlumbParams(line_sign_changes=1)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_wire_that_turns_from_bright_to_dark_is_found(seed):
    """A specular wire is brighter than the wall where it catches the light and darker lower down:
    +3 grey levels x pixels over the top 55 % of the height, -3 below. Its signed sum nearly
    cancels: with one sign all the way down (the default) and the Laplacian, under half the z it
    reaches with one change of sign allowed (measured 0.28-0.41); with it, the wire stands out as
    clearly as a wire of one sign. The blurred kernel's one-sign line reaches 0.41-0.53 of it,
    tilted through the wire above and through its side lobe two pixels out below, and is placed
    on the wire as turned (:func:`~wirenet.plumb._placed_as_turned`)."""
    rng = np.random.default_rng(seed)
    image = 100 + 3 * rng.standard_normal((600, 800))
    image[:330, 400] += 3.0
    image[330:, 400] -= 3.0
    blocks = row_blocks(torch.from_numpy(image).float()[None, None])
    laplace = PlumbParams(line_kernel="laplace")
    one_sign = line_sum_look(blocks, height=600, params=laplace)
    look = line_sum_look(blocks, height=600, params=dataclasses.replace(laplace, line_sign_changes=1))
    assert bool(look["found"][0]) and bool(look["sign_changed"][0]) and abs(float(look["x"][0]) - 400) < 0.3
    assert float(one_sign["z"][0]) < 0.5 * float(look["z"][0])
    assert float(look["z"][0]) >= 1.5 * TURNING.line_changed_z_min
    look = line_sum_look(blocks, height=600, params=TURNING)
    assert bool(look["found"][0]) and bool(look["sign_changed"][0]) and abs(float(look["x"][0]) - 400) < 0.3
    assert float(look["z"][0]) >= 1.5 * TURNING.line_changed_z_min
    default = line_sum_look(blocks, height=600)
    assert bool(default["found"][0]) and abs(float(default["x"][0]) - 400) < 0.3
    # the same wire of one sign: the change of sign costs it nothing
    image[330:, 400] += 6.0
    plain = line_sum_look(row_blocks(torch.from_numpy(image).float()[None, None]), height=600, params=TURNING)
    plain_one_sign = line_sum_look(row_blocks(torch.from_numpy(image).float()[None, None]), height=600)
    assert bool(plain["found"][0]) and abs(float(plain["x"][0]) - 400) < 0.3
    assert abs(float(plain["x"][0]) - float(plain_one_sign["x"][0])) < 1e-3


@pytest.mark.parametrize("kernel", ["laplace", "blurred"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_wire_bright_above_and_dark_below_is_placed_on_the_wire(seed, kernel):
    """+4 grey levels x pixels over the top 60 % of the height, -4 below: one sign all the way down
    still finds the line, but places it a pixel off (tilted through the dark part's side lobe);
    the line with one change of sign places it, and the decision stays one sign's."""
    from wirenet.plumb.blocks import _block_size
    from wirenet.plumb.second_look import _line_sum_look

    params = PlumbParams(line_kernel=kernel)

    rng = np.random.default_rng(seed)
    image = 100 + 3 * rng.standard_normal((600, 800))
    image[:360, 400] += 4.0
    image[360:, 400] -= 4.0
    blocks = row_blocks(torch.from_numpy(image).float()[None, None])
    one_sign = _line_sum_look(blocks, 600, None, params, _block_size(800, params))
    look = line_sum_look(blocks, height=600, params=params)
    assert bool(one_sign["found"][0]) and abs(float(one_sign["x"][0]) - 400) > 0.8
    assert bool(look["found"][0]) and abs(float(look["x"][0]) - 400) < 0.1
    assert float(look["z"][0]) == float(one_sign["z"][0]) and not bool(look["sign_changed"][0])
    # through the whole detector too (its votes turned off), and a wire of one sign is not moved
    whole = plumb_line(torch.from_numpy(image).float()[None, None], None,
                       params=dataclasses.replace(params, z_min=math.inf))
    assert bool(whole["found"][0]) and abs(float(whole["x"][0]) - 400) < 0.1
    image[360:, 400] += 8.0
    blocks = row_blocks(torch.from_numpy(image).float()[None, None])
    plain = _line_sum_look(blocks, 600, None, params, _block_size(800, params))
    assert float(line_sum_look(blocks, height=600, params=params)["x"][0]) == float(plain["x"][0])


@pytest.mark.parametrize("kernel", ["laplace", "blurred"])
def test_a_later_look_reuses_an_earlier_looks_response_exactly(frames, kernel):
    """The turned look (one change of sign) of some images takes the one-sign look's rectified
    response and band sums instead of computing them again: every output the same to the bit,
    on a twin batch with and without wires and a mixed subset of it."""
    from wirenet.plumb.second_look import _look_lines, _state_rows

    view = frames[1][0]
    camera = view_camera(view, scale=SCALE)
    images = torch.from_numpy(np.stack([f for _, w, wo, _ in frames for f in (w, wo)]))[:, None]
    blocks = row_blocks(images).float()
    height, width = images.shape[-2:]
    block = _block_size(width, PlumbParams())
    camera = camera.for_image(width, height)
    one_sign = PlumbParams(line_kernel=kernel)
    turned = dataclasses.replace(one_sign, line_sign_changes=1)
    laplace_state = _look_lines(blocks, height, camera, dataclasses.replace(one_sign, line_kernel="laplace"), block)
    state = _look_lines(blocks, height, camera, one_sign, block, laplace=laplace_state if kernel != "laplace" else None)
    subset = torch.tensor([5, 0, 2])
    fresh = _look_lines(blocks[subset], height, camera, turned, block)
    reused = _look_lines(blocks[subset], height, camera, turned, block, like=_state_rows(state, subset),
                         laplace=_state_rows(laplace_state, subset))
    for key, value in fresh.items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(value, reused[key]), key
    assert torch.equal(fresh["lines"].sums, reused["lines"].sums)
    with pytest.raises(ValueError, match="like holds the"):
        other = "blurred" if kernel == "laplace" else "laplace"
        _look_lines(blocks[subset], height, camera, dataclasses.replace(turned, line_kernel=other), block,
                    like=_state_rows(state, subset))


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


@settings(max_examples=examples(10), deadline=None)
@example(batch=2, segments=8, width=60, height=400, points=40, max_tilt=0.035, seed=1)
@example(batch=1, segments=1, width=3, height=32, points=5, max_tilt=0.0, seed=2)
@example(batch=3, segments=4, width=50, height=160, points=0, max_tilt=0.02, seed=3)
@given(batch=st.integers(0, 3), segments=st.integers(1, 8), width=st.integers(3, 80),
       height=st.integers(32, 600), points=st.integers(0, 120), max_tilt=st.floats(0.0, 0.05),
       seed=st.integers(0, 2 ** 16))
def test_the_vote_loop_equals_the_tensor_operations(batch, segments, width, height, points, max_tilt, seed):
    """The votes' C++ loop (float32 CPU tensors) and the dense grid it stands in for give the
    same scores to the bit: points on whole pixels and in piles (cells whose vote is zero or
    shared), lines that leave the grid, empty bands and frames, any tilt range; with autograd,
    or with points out of their (image, band) order, the tensor path is taken."""
    from wirenet.ops._native import native_available
    from wirenet.plumb.detector import _vote_scores, _vote_scores_tensor

    assert native_available("votes")  # this machine builds it; CI too
    generator = torch.Generator().manual_seed(seed)
    n = batch * points
    steps = max(1, math.ceil(max_tilt * (height / 2) / 0.5))
    tilts = torch.linspace(-max_tilt, max_tilt, 2 * steps + 1)
    pad = math.ceil(max_tilt * height) + 2
    bins = width + 2 * pad
    u = torch.rand(n, generator=generator) * (width + 2 * pad) - 1.5 * pad  # some lines leave the grid
    u[::4] = u[::4].round()  # on a pixel: a vote of zero for the next bin at tilt 0
    u[1::5] = u[:1]  # a pile of points in the same cells
    v = torch.rand(n, generator=generator) * (height - 1)
    weight = torch.rand(n, generator=generator).clamp_min(1e-3)
    b = torch.arange(batch).repeat_interleave(points)
    segment = torch.randint(0, segments, (n,), generator=generator)
    order = torch.argsort(b * segments + segment, stable=True)  # torch.nonzero's order
    b, segment, u, v, weight = b[order], segment[order], u[order], v[order], weight[order]
    options = dict(batch=batch, segments=segments, bins=bins, pad=pad, y_mid=(height - 1) / 2,
                   saturation=0.05 * 23 / segments)
    native = _vote_scores(b, segment, u, v, weight, tilts, **options)
    tensor = _vote_scores_tensor(b, segment, u, v, weight, tilts, **options)
    assert native.shape == tensor.shape == (batch, tilts.numel(), bins)
    assert torch.equal(native.view(torch.int32), tensor.view(torch.int32))
    if n > 1:  # out of order: the tensor path, whose sums then come in another order
        shuffled = [x[torch.randperm(n, generator=generator)] for x in (b, segment, u, v, weight)]
        assert torch.equal(_vote_scores(*shuffled, tilts, **options), _vote_scores_tensor(*shuffled, tilts, **options))
    learnable = weight.clone().requires_grad_()
    scores = _vote_scores(b, segment, u, v, learnable, tilts, **options)
    scores.sum().backward()
    assert scores.grad_fn is not None and torch.equal(scores.detach(), tensor)
    assert torch.isfinite(learnable.grad).all()


def test_the_sums_along_lines_without_the_loop(monkeypatch, frames):
    """``WIRENET_NATIVE=0``: the detector sums its lines by tensor operations, with the same answers."""
    from wirenet.ops import _native

    view, with_wire, without, _ = frames[2]
    camera = view_camera(view, scale=SCALE)
    images = torch.from_numpy(np.stack([with_wire, without]))[:, None]
    params = PlumbParams(z_min=math.inf)  # every frame to the second look
    with_loop = plumb_line(images, camera, params=params)
    monkeypatch.setenv("WIRENET_NATIVE", "0")
    assert not _native.native_available("line_sums")
    without_loop = plumb_line(images, camera, params=params)
    for key, value in with_loop.items():
        assert torch.equal(value.nan_to_num(-1.0), without_loop[key].nan_to_num(-1.0)), key
    assert bool(with_loop["found"][0]) and not bool(with_loop["found"][1])


def _rope_scene(*, wire: bool, seed: int = 0) -> torch.Tensor:
    """4000 x 800 wall (100, noise 2) with a dark rope (40) whose right border is at x = 396;
    ``wire``: a thin bright line at x = 401.3, 5.3 px from that border (inside the isolation
    distance, past the guard)."""
    rng = np.random.default_rng(seed)
    height, width = 800, 4000
    image = 100 + rng.normal(0, 2, (height, width))
    image[:, 376:396] = 40
    if wire:
        columns = np.arange(width)
        line = np.exp(-0.5 * ((columns - 401.3) / 0.6) ** 2)
        image += 25 * line / line.sum()
    return torch.from_numpy(np.clip(np.rint(image), 0, 255).astype(np.uint8))[None, None]


def test_a_wire_beside_a_rope_border_needs_one_quiet_side():
    image = _rope_scene(wire=True)
    both = plumb_line(image, params=PlumbParams(isolated_sides=2, line_z_min=None))
    one = plumb_line(image, params=PlumbParams(line_z_min=None))
    assert not bool(both["found"][0])
    assert bool(one["found"][0]) and abs(float(one["x"][0]) - 401.3) < 0.25
    assert not bool(plumb_line(_rope_scene(wire=False))["found"][0])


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


@pytest.mark.parametrize("index", [107, 693])
def test_twin_wires_running_beside_a_rope_are_found(index):
    # LtoR of twin seed 5150, session 2: the wire runs 3-6 px from a rope's border over most
    # of the height; with both sides required to be quiet, neither the votes nor the second look find it
    image, truth = render_frame("LtoR", 2, index, seed=5150)
    camera = view_camera("LtoR")
    tensor = torch.from_numpy(image)[None, None]
    assert not bool(plumb_line(tensor, camera, params=PlumbParams(isolated_sides=2))["found"][0])
    out = plumb_line(tensor, camera)
    assert bool(out["found"][0]) and abs(float(out["x"][0]) - truth["x"]) < 0.25


@pytest.mark.parametrize("seed", [106, 117])
def test_the_gap_where_two_ropes_nearly_touch_is_not_a_wire(seed):
    # LtoR without a wire: two ropes converge, and the thin bright gap between them is a ridge
    # over one quarter of the height, which the votes take for a wire without the quarter rule
    # (and without the confirmation of faint votes, which rejects seed 117's too, and the check of
    # sparse votes, which rejects both: their sums sit in one quarter of the bands as well)
    image, truth = render_frame("LtoR", 2, 200, seed=seed, with_wire=False)
    camera = view_camera("LtoR")
    tensor = torch.from_numpy(image)[None, None]
    loose = PlumbParams(support_quarter_share=1.0, votes_confirm_z_max=None, votes_span_support_max=None)
    assert bool(plumb_line(tensor, camera, params=loose)["found"][0])
    assert not bool(plumb_line(tensor, camera)["found"][0])
    span_only = dataclasses.replace(loose, votes_span_support_max=PlumbParams().votes_span_support_max)
    assert not bool(plumb_line(tensor, camera, params=span_only)["found"][0])


@pytest.mark.parametrize("width, sides", [(4000, 1), (3000, 1), (2000, 2), (1000, 2)])
def test_one_quiet_side_only_where_the_surround_reaches_past_the_guard(width, sides):
    from wirenet.ops.thin_ridge import thin_ridge
    from wirenet.plumb.blocks import _isolation, _ridge_response

    means = torch.rand(1, 1, 4, width, generator=torch.Generator().manual_seed(width)) * 100
    params = PlumbParams()
    isolation = _isolation(width, params)
    expected = thin_ridge(means, guard=params.guard, isolation=isolation, isolated_sides=sides,
                          halo=params.halo if sides == 1 else 0.0)
    assert torch.equal(_ridge_response(means, params), expected)
    # the halo is asked where one quiet side is: a ripple of 2 levels 5 px beside a step of 100
    means = torch.full((1, 1, 4, width), 20.0)
    means[..., width // 2 - 5:] = 120.0
    means[..., width // 2] += 2.0
    expected = thin_ridge(means, guard=params.guard, isolation=isolation, isolated_sides=sides,
                          halo=params.halo if sides == 1 else 0.0)
    assert torch.equal(_ridge_response(means, params), expected)
    without_halo = thin_ridge(means, guard=params.guard, isolation=isolation, isolated_sides=sides)
    assert torch.equal(_ridge_response(means, dataclasses.replace(params, halo=0.0)), without_halo)
    assert torch.equal(expected, without_halo) == (sides == 2)


@pytest.mark.parametrize("seed, view, session", [(143, "RtoL", 2), (137, "LtoL", 4)])
def test_a_line_of_scattered_points_just_over_z_min_is_not_a_wire(seed, view, session):
    # twin frames without a wire whose best line reaches z 8-10 with ridge points in 7 of 187 blocks
    # (every wire the votes found on the twins measured had 13 or more); the confirmation of faint
    # votes rejects seed 137's line as well, so it is off in the loose settings
    image, _ = render_frame(view, session, 200, seed=seed, with_wire=False)
    tensor = torch.from_numpy(image)[None, None]
    camera = view_camera(view)
    loose = plumb_line(tensor, camera, params=PlumbParams(support_min=0.03, votes_confirm_z_max=None))
    assert bool(loose["found"][0]) and float(loose["support"][0]) < 0.05
    assert not bool(plumb_line(tensor, camera)["found"][0])


def _column_noise_scene(seed: int, sd: float, *, wire: bool, x_wire: float = 1400.0, tilt: float = 0.003,
                        contrast: float = 12.0, gain: float = 0.0,
                        light: tuple[float, float] = (0.4, 1.8)) -> tuple[np.ndarray, CameraModel]:
    """A shaded wall at 2000 x 1500 (LtoL's camera, principal point x 943.6), noise of 2 grey levels,
    every raw pixel column offset by N(0, ``sd``) before a JPEG of quality 92, and with ``wire`` a
    wire of ``contrast`` grey levels at ``x_wire``, tilted ``tilt``. With ``gain``, the wall is lit
    from below (``light``: from the top row to the bottom one, 0.4 to 1.8 times as bright by
    default) and the even and odd columns scaled by ``1 + gain`` and ``1 - gain`` (two readout
    channels' gains)."""
    camera = view_camera("LtoL", scale=0.5)
    width, height = camera.size
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[:height, :width]
    wall = (50 + 15 * np.sin(x / 230.0 + seed) * np.cos(y / 190.0)).astype(np.float32)
    if gain:
        wall = (wall * np.linspace(*light, height)[:, None]).astype(np.float32)
    if wire:
        wall = add_wire(wall, camera, x_wire, contrast=contrast, tilt=tilt, width_px=0.23, psf_sigma=0.3)
    if gain:
        wall = wall * (1 + gain * (-1.0) ** np.arange(width))
    noisy = wall + rng.normal(0, 2.0, wall.shape) + rng.normal(0, sd, width)
    image = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return cv2.imdecode(cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 92])[1], cv2.IMREAD_GRAYSCALE), camera


NO_COLUMN_PATTERN = PlumbParams(column_pattern_stripes=None)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_sensors_column_noise_is_not_a_wire(seed):
    # 0.35 grey levels of column noise: summed down a pixel column near the principal point, where
    # undistortion leaves it straight, it is a plumb line of z 16-33, taken for the wire with the
    # pattern left in, in the frame without a wire and (seed 0) in the one with it.
    bare, camera = _column_noise_scene(seed, 0.35, wire=False)
    left_in = detect_plumb(bare[None], camera, NO_COLUMN_PATTERN)[0]
    assert left_in.found and abs(left_in.x - 943) < 40, left_in  # what the pattern's removal is for
    blocks = row_blocks(torch.from_numpy(bare)[None, None])
    assert bool(column_pattern(blocks).any())
    assert not bool(_gains_fit_better(blocks, torch.tensor([True]))[0])  # offsets, whatever the gains' check says
    assert not detect_plumb(bare[None], camera)[0].found
    wired, _ = _column_noise_scene(seed, 0.35, wire=True)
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
        image, _ = _column_noise_scene(0, sd, wire=True, x_wire=cx + 0.3, tilt=tilt, contrast=8.0)
        found = detect_plumb(image[None], camera)[0]
        assert found.found and abs(found.x - (cx + 0.3)) < bound, (sd, found)


def test_without_column_noise_nothing_is_taken_off(frames):
    # The twin's frames, and the same wall as above without the sensor's pattern: no pattern is
    # found, so the detector answers as it does without the check, bit for bit.
    images = [image for _, with_wire, without, _ in frames for image in (with_wire, without)]
    images += [_column_noise_scene(seed, 0.0, wire=wire)[0] for seed in (0, 1) for wire in (False, True)]
    for image in images:
        blocks = row_blocks(torch.from_numpy(image)[None, None])
        assert not column_pattern(blocks).any() and not column_gain(blocks).any()
    view, with_wire, without, _ = frames[1]
    camera = view_camera(view, scale=SCALE)
    batch = torch.from_numpy(np.stack([with_wire, without]))[:, None]
    checked, unchecked = plumb_line(batch, camera), plumb_line(batch, camera, params=NO_COLUMN_PATTERN)
    for key in checked:
        assert torch.equal(checked[key], unchecked[key]) or (checked[key].isnan() == unchecked[key].isnan()).all(), key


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
    bare, camera = _column_noise_scene(seed, 0.0, wire=False, gain=0.01)
    left_in = detect_plumb(bare[None], camera, NO_COLUMN_PATTERN)[0]
    assert left_in.found and abs(left_in.x - 943) < 40, left_in  # what the gains' removal is for
    blocks = row_blocks(torch.from_numpy(bare)[None, None])
    assert not column_pattern(blocks).any() and bool(column_gain(blocks).any())
    assert not detect_plumb(bare[None], camera)[0].found
    wired, _ = _column_noise_scene(seed, 0.0, wire=True, gain=0.01)
    found = detect_plumb(wired[None], camera)[0]
    assert found.found and abs(found.x - 1400.0) < 0.25, found


@pytest.mark.parametrize("light, gain", [((0.9, 1.2), 0.03), ((0.8, 1.3), 0.05)])
def test_a_strong_gain_pattern_that_shows_as_offsets_is_taken_off_as_gains(light, gain, monkeypatch):
    # Lit nearly evenly and strong, two channels' gains pass column_pattern's test as well. Taken off
    # as offsets (one value for both halves, the smaller), the brighter half's excess still sums to
    # a line near the principal point; the halves' values agree relative to their levels, so they
    # are taken off as gains.
    bare, camera = _column_noise_scene(1, 0.0, wire=False, gain=gain, light=light)
    blocks = row_blocks(torch.from_numpy(bare)[None, None])
    assert bool(column_pattern(blocks).any()) and bool(column_gain(blocks).any())
    assert bool(_gains_fit_better(blocks, torch.tensor([True]))[0])
    assert not detect_plumb(bare[None], camera)[0].found
    wired, _ = _column_noise_scene(1, 0.0, wire=True, gain=gain, light=light)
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
    image, _ = _column_noise_scene(0, 0.0, wire=True, x_wire=cx + 0.3, tilt=0.0, contrast=8.0, gain=0.01)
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
    image = _with_hot_pixels(_faint_line(4.0, seed=seed), 0.002, seed + 50)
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


def _gravel_with_a_crack(seed: int, *, wire: bool) -> tuple[np.ndarray, object]:
    """A photographed gravel wall at 2000 x 1500, a thin dark crack that wanders about x = 700
    over the middle half of the height, and, with ``wire``, a straight wire at x = 1300."""
    import cv2
    import skimage.data

    from wirenet.synth import add_wire

    camera = view_camera("RtoR", scale=0.5)
    width, height = camera.size
    rng = np.random.default_rng(seed)
    wall = cv2.resize(skimage.data.gravel().astype(np.float32), (width, height), interpolation=cv2.INTER_CUBIC)
    wall = 0.5 * wall + 60
    path = 700 + np.cumsum(rng.normal(0, 0.3, height))  # 0.3 px per row: locally straight, not over its length
    crack = -20 * np.exp(-((np.arange(width)[None, :] - path[:, None]) / 0.6) ** 2)
    crack[: height // 4] = 0
    crack[3 * height // 4:] = 0
    wall += crack
    if wire:
        wall = add_wire(wall, camera, 1300.0, contrast=40.0, width_px=0.23, psf_sigma=0.3)
    image = np.clip(np.rint(wall + rng.normal(0, 2, wall.shape)), 0, 255).astype(np.uint8)
    return image, camera


@pytest.mark.parametrize("seed", [0, 3])
def test_a_crack_that_wanders_about_a_line_is_not_a_wire(seed):
    # Its ridge points line up over half the height, enough for the votes (z 17-21), but they fill
    # the +-1 px band evenly; a wire's crowd within 0.5 px of its line.
    bare, camera = _gravel_with_a_crack(seed, wire=False)
    lenient = detect_plumb(bare[None], camera, PlumbParams(point_concentration=0.0))[0]
    assert lenient.found and abs(lenient.x - 700) < 40, lenient  # what the rule is there for
    assert not detect_plumb(bare[None], camera)[0].found
    wired, _ = _gravel_with_a_crack(seed, wire=True)
    found = detect_plumb(wired[None], camera)[0]
    assert found.found and abs(found.x - 1300.0) < 0.25, found


@pytest.mark.parametrize("background", ["brick", "grass", "camera", "moon", "coffee"])
def test_a_twin_bright_wire_on_photographed_walls(background):
    # Walls the detector was not developed on (scikit-image photographs, their grain kept at its own
    # scale by stretching a quarter of the picture), the twin's physical wire at the contrast of its
    # bright sessions (60 grey levels where it covers a pixel), noise and a JPEG: found within 0.25 px,
    # and nothing on the same wall without it.
    import cv2
    import skimage.data

    from wirenet.synth import add_wire

    camera = view_camera("LtoL", scale=0.5)
    width, height = camera.size
    photo = getattr(skimage.data, background)()
    if photo.ndim == 3:
        photo = cv2.cvtColor(photo, cv2.COLOR_RGB2GRAY)
    h, w = photo.shape
    wall = cv2.resize(photo[: h // 2, : w // 2].astype(np.float32), (width, height), interpolation=cv2.INTER_CUBIC)
    wall = 0.6 * wall + 40
    rng = np.random.default_rng(7)
    noise = rng.normal(0, 2.0, wall.shape)
    frames = []
    for image in (add_wire(wall, camera, 1234.5, contrast=60.0, tilt=0.002, width_px=0.23, psf_sigma=0.3), wall):
        pixels = np.clip(np.rint(image + noise), 0, 255).astype(np.uint8)
        frames.append(cv2.imdecode(cv2.imencode(".jpg", pixels, [cv2.IMWRITE_JPEG_QUALITY, 90])[1], cv2.IMREAD_GRAYSCALE))
    found, silent = detect_plumb(np.stack(frames), camera)
    assert found.found and abs(found.x - 1234.5) < 0.25, (background, found)
    assert not silent.found, (background, silent)


@settings(max_examples=examples(6), deadline=None)
@given(view=st.sampled_from(paper.VIEWS), x_frac=st.floats(0.1, 0.9), tilt=st.floats(-0.008, 0.008),
       contrast=st.floats(40.0, 120.0), sign=st.sampled_from([-1.0, 1.0]), noise=st.floats(0.5, 4.0),
       seed=st.integers(0, 2 ** 16))
def test_the_straightness_rule_keeps_every_straight_wire(view, x_frac, tilt, contrast, sign, noise, seed):
    # A straight wire of the twin's bright-session contrast, any polarity, position and tilt, in
    # noise on a smooth wall: found by the votes within 0.25 px, and the rule on the points'
    # concentration changes nothing (the same answer with it turned off).
    from wirenet.synth import add_wire

    camera = view_camera(view, scale=0.5)
    width, height = camera.size
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[:height, :width]
    wall = (90 + 30 * np.sin(x / 310.0 + seed) * np.cos(y / 270.0)).astype(np.float32)
    drawn = add_wire(wall, camera, x_frac * width, contrast=sign * contrast, tilt=tilt, width_px=0.23,
                     psf_sigma=0.3)
    image = np.clip(np.rint(drawn + rng.normal(0, noise, wall.shape)), 0, 255).astype(np.uint8)[None]
    votes_only = PlumbParams(line_z_min=None)
    strict = detect_plumb(image, camera, votes_only)[0]
    lenient = detect_plumb(image, camera, dataclasses.replace(votes_only, point_concentration=0.0))[0]
    assert strict.found and abs(strict.x - x_frac * width) < 0.25, (strict, x_frac * width)
    assert strict == lenient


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


@pytest.mark.parametrize("bad", [2, -1, True, 0.5])
def test_line_sign_changes_must_be_zero_or_one(bad):
    with pytest.raises(ValueError, match="line_sign_changes must be 0 or 1"):
        PlumbParams(line_sign_changes=bad)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_both_kernels_take_the_line_that_clears_its_bar_by_most(seed):
    """Without the agreement rule the second look is each kernel's look, and per image the found
    line with the larger margin over its bar: on the band-and-wire scene below, the blurred kernel
    takes the wire and the Laplacian, in seed 2, the band's border, which wins (as the releases
    before did). With the rule (the default) the Laplacian's wire line has the blurred kernel's
    agreement and the lower bar, the border has not, so every seed gives the wire. A frame with
    nothing found reports the Laplacian's line."""
    rng = np.random.default_rng(seed)
    image = 100 + 3 * rng.standard_normal((600, 800))
    image[:, 299:302] += 4.0
    image[:, 520] += 2.0
    blank = 100 + 3 * rng.standard_normal((600, 800))
    blocks = row_blocks(torch.from_numpy(np.stack([image, blank])).float()[:, None])
    alone = PlumbParams(line_agreed_z_min=None)
    looks = {k: line_sum_look(blocks, height=600, params=dataclasses.replace(alone, line_kernel=k))
             for k in ("laplace", "blurred")}
    both = line_sum_look(blocks, height=600, params=alone)
    bar = alone.line_z_min
    margin = {k: float(look["z"][0]) - bar if bool(look["found"][0]) else -math.inf for k, look in looks.items()}
    best = looks[max(margin, key=margin.get)]
    assert bool(both["found"][0]) and float(both["x"][0]) == float(best["x"][0])
    assert float(both["z"][0]) == float(best["z"][0])
    assert not bool(both["found"][1]) and float(both["z"][1]) == float(looks["laplace"]["z"][1])
    assert (abs(float(both["x"][0]) - 520) < 0.1) == (seed != 2)
    agreed = line_sum_look(blocks, height=600)
    assert bool(agreed["found"][0]) and abs(float(agreed["x"][0]) - 520) < 0.1
    assert not bool(agreed["found"][1]) and float(agreed["z"][1]) == float(looks["laplace"]["z"][1])


def test_bad_line_kernel_and_narrowness():
    with pytest.raises(ValueError, match="line_kernel must be one of 'laplace', 'blurred', 'both', got 'gauss'"):
        PlumbParams(line_kernel="gauss")
    with pytest.raises(ValueError, match="line_narrowness must be a share between 0 and 1, got 1.5"):
        PlumbParams(line_narrowness=1.5)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_band_three_pixels_wide_is_not_a_wire(seed):
    """A faint band three pixels wide (4 grey levels) gives the blurred kernel its whole height
    and the Laplacian nothing at its centre: with ``line_narrowness`` it is passed over for the
    fainter wire beside it (z 21-24); without, it is taken (z 45-50), with the ridge in the mean
    off too: a flat top 3 px wide passes that or not as the noise falls across its top (not in
    seed 1). (The Laplacian answers at the band's border where its step is within the
    noise tolerance: at z 39 in seed 2, over the wire, as the releases before the blurred kernel
    did.)"""
    rng = np.random.default_rng(seed)
    image = 100 + 3 * rng.standard_normal((600, 800))
    image[:, 299:302] += 4.0
    image[:, 520] += 2.0
    blocks = row_blocks(torch.from_numpy(image).float()[None, None])
    blurred = PlumbParams(line_kernel="blurred")
    look = line_sum_look(blocks, height=600, params=blurred)
    assert bool(look["found"][0]) and abs(float(look["x"][0]) - 520) < 0.3
    wide = line_sum_look(blocks, height=600,
                         params=dataclasses.replace(blurred, line_narrowness=0.0, line_flank_ratio=None))
    assert bool(wide["found"][0]) and abs(float(wide["x"][0]) - 300) < 0.3
    assert float(wide["z"][0]) > 1.5 * float(look["z"][0])


def _fading_line(amplitude: float, seed: int, *, fade: float, x: float = 400.3) -> torch.Tensor:
    """_faint_line's noise at 800 x 1200 with a line whose amplitude falls as ``exp(-y / (fade H))``
    down the frame: a wire lit from above."""
    rng = np.random.default_rng(seed)
    height, width = 1200, 800
    line = np.exp(-0.5 * ((np.arange(width) - x) / 0.6) ** 2)
    light = np.exp(-np.arange(height) / (fade * height))[:, None]
    image = 100 + rng.normal(0, 3, (height, width)) + amplitude * light * line / line.sum()
    return torch.from_numpy(np.clip(np.rint(image), 0, 255).astype(np.uint8))[None, None]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_wire_that_fades_down_the_frame_is_found_where_it_is_thin_and_straight(seed):
    """A wire of 30 grey levels x pixels at the top, fading to a fifth of that at a quarter of the
    height and to nothing below: 0.81-0.85 of its sum in the top quarter and 0.77-0.79 in its
    strongest quarter of bands, over the stricter rules' 0.8 and 0.7 (measured, blurred kernel).
    Its side lobes are -0.40 to -0.51 of its sum: thin and straight, so it may fade (z 44-47).
    Placed 0.05-0.14 px from the truth, its x at the middle row extrapolated from the top."""
    blocks = row_blocks(_fading_line(30.0, seed, fade=0.15))
    assert not bool(plumb_line_from_blocks(blocks, height=1200, params=VOTES_ONLY)["found"][0])
    found = plumb_line_from_blocks(blocks, height=1200)
    assert bool(found["found"][0]) and abs(float(found["x"][0]) - 400.3) < 0.3
    assert float(found["line_z"][0]) >= PlumbParams().line_z_min
    strict = plumb_line_from_blocks(blocks, height=1200, params=PlumbParams(line_side_lobe=None))
    assert not bool(strict["found"][0])


def _twin_blocks(view: str, session: int, index: int, seed: int, *, wire: bool = True):
    image, truth = render_frame(view, session, index, seed=seed, with_wire=wire)
    ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 92])  # as the twin writes it
    return row_blocks(torch.from_numpy(cv2.imdecode(encoded, cv2.IMREAD_GRAYSCALE))[None, None]), truth


@pytest.mark.parametrize("view, index, seed, z", [("LtoL", 689, 12, 40.0), ("RtoL", 804, 11, 25.9)])
def test_twin_wires_that_fade_are_found(view, index, seed, z):
    """Two session-3 wires of the development twin that fade down the frame: found at z 40.0 and
    25.9, 0.12 and 0.05 px from the truth; with the stricter along-the-height rules alone, not
    found (the votes' z 7.1 and 3.2)."""
    blocks, truth = _twin_blocks(view, 3, index, seed)
    camera = view_camera(view)
    found = plumb_line_from_blocks(blocks, height=3000, camera=camera)
    assert bool(found["found"][0]) and abs(float(found["x"][0]) - truth["x"]) < 0.25
    assert abs(float(found["line_z"][0]) - z) < 0.5
    strict = plumb_line_from_blocks(blocks, height=3000, camera=camera, params=PlumbParams(line_side_lobe=None))
    assert not bool(strict["found"][0])


def test_a_line_may_fade_only_where_it_is_as_thin_and_straight_as_a_wire():
    """Twin seed 133, LtoR session 3, frame 200 has no wire. Among its ropes a line at x 592 sums
    to z 26.1 in the blurred kernel, with 0.74 of its sum in its strongest quarter of bands: the
    looser rules for a fading wire would take it. Its answer 2 px to a side is +0.42 of its sum
    (a wire's is negative): not a thin straight line, so it may not fade, and no wire is found.
    (Nor is it a ridge in the mean across it, which has no peak within a pixel: that rule is off
    here too.)"""
    blocks, truth = _twin_blocks("LtoR", 3, 200, 133, wire=False)
    assert not truth["has_wire"]
    camera = view_camera("LtoR")
    assert not bool(plumb_line_from_blocks(blocks, height=3000, camera=camera)["found"][0])
    every_line_may_fade = PlumbParams(line_side_lobe=1.0, line_flank_ratio=None)
    taken = plumb_line_from_blocks(blocks, height=3000, camera=camera, params=every_line_may_fade)
    assert bool(taken["found"][0]) and abs(float(taken["x"][0]) - 592) < 2 and float(taken["line_z"][0]) > 20


@pytest.mark.parametrize("field, bad", [("line_side_lobe", 1.5), ("line_side_lobe", -2.0),
                                        ("line_fading_top_share", 0.0), ("line_fading_quarter_share", 1.2)])
def test_bad_side_lobe_and_fading_shares(field, bad):
    with pytest.raises(ValueError, match=field):
        PlumbParams(**{field: bad})


@pytest.mark.parametrize("seed", [1, 2])
def test_a_wire_below_the_bar_is_taken_where_both_kernels_find_it(seed):
    """2.2 grey levels x pixels in noise of 3: the blurred kernel's line reaches z 10.4-13.1, under
    line_z_min, and the Laplacian's 9.0-12.0 at the same x. Each passes the along-the-height rules
    in its kernel, which is what a wire does and a distractor of one kernel does not, so the lower
    bar of ``line_agreed_z_min`` applies and the wire is found 0.1-0.3 px from its x."""
    blocks = row_blocks(_faint_line(2.2, seed=seed))
    alone = plumb_line_from_blocks(blocks, height=600, params=PlumbParams(line_agreed_z_min=None))
    assert not bool(alone["found"][0]) and float(alone["line_z"][0]) < PlumbParams().line_z_min
    agreed = plumb_line_from_blocks(blocks, height=600)
    assert bool(agreed["found"][0]) and abs(float(agreed["x"][0]) - 400.3) < 0.3
    assert PlumbParams().line_agreed_z_min <= float(agreed["line_z"][0]) < PlumbParams().line_z_min


def test_a_line_both_kernels_find_has_the_lower_noise_bar():
    """2.2 grey levels x pixels at x = 400.5 in noise of 3 (seed 3): the line both kernels find
    reaches z 10.6 and, measured in units of its own noise, stands out by 7.7 (measured): under
    ``line_noise_z_min``, over ``line_agreed_noise_z_min``. With the other kernel's agreement it
    is taken, 0.2 px from the wire; with one noise bar for every line it is not."""
    blocks = row_blocks(_faint_line(2.2, seed=3, x=400.5))
    params = PlumbParams()
    agreed = line_sum_look(blocks, height=600)
    assert bool(agreed["found"][0]) and abs(float(agreed["x"][0]) - 400.5) < 0.3
    assert params.line_agreed_noise_z_min <= float(agreed["noise_z"][0]) < params.line_noise_z_min
    one_bar = line_sum_look(blocks, height=600, params=dataclasses.replace(params, line_agreed_noise_z_min=None))
    assert not bool(one_bar["found"][0])


def test_noise_alone_gives_no_line_that_both_kernels_agree_on():
    """20 frames of white noise (600 x 800, sigma 3), with the lowest bars the agreement allows:
    no line is taken."""
    for seed in range(20):
        out = plumb_line_from_blocks(row_blocks(_faint_line(0.0, seed=200 + seed)), height=600)
        assert not bool(out["found"][0]), seed


def test_a_line_only_one_kernel_takes_needs_the_full_bar():
    """Twin seed 137, LtoR session 3, frame 200 has no wire. A line among its ropes reaches z 11.4
    in the blurred kernel and passes its rules there; in the Laplacian it reaches 4.1 and fails
    them (measured). With a bar of 9 for every line it would be taken; it has no agreement, so it
    needs line_z_min and is not. (The mean across it falls away on both sides 2-4 px out, by 1.37
    of its contrast: the crown of a strand, which the ridge in the mean rejects too, off here.)"""
    blocks, truth = _twin_blocks("LtoR", 3, 200, 137, wire=False)
    assert not truth["has_wire"]
    camera = view_camera("LtoR")
    assert not bool(plumb_line_from_blocks(blocks, height=3000, camera=camera)["found"][0])
    low_bar = PlumbParams(line_z_min=9.0, line_agreed_z_min=None, line_flank_ratio=None)
    taken = plumb_line_from_blocks(blocks, height=3000, camera=camera, params=low_bar)
    assert bool(taken["found"][0]) and 9.0 <= float(taken["line_z"][0]) < PlumbParams().line_z_min


UNCONFIRMED_VOTES = PlumbParams(votes_confirm_z_max=None, votes_span_support_max=None)  # the releases before


@pytest.mark.parametrize("session, index, seed", [(2, 700, 335), (4, 800, 364), (1, 750, 402)])
def test_a_faint_line_of_votes_must_be_confirmed_by_the_second_look(session, index, seed):
    """Three LtoR twin frames without a wire whose votes find a line at z 9.6, 9.2 and 10.8. The
    second look's lines there fail the rules in both kernels (measured: in seed 335, z 113 and
    231, with 0.95 of the Laplacian's sum in its strongest quarter of bands; in seed 364,
    0.99-1.0; in seed 402, z 72 and 109, 1.0 in both). Seed 335's blurred line has positive side
    lobes (+0.11), as beside a rope's edge, and so has seed 402's; seed 364's has negative ones
    (-0.04) but a stronger line beside it within the guard. None is strong and seen along the
    height in both kernels. By default (``votes_confirm_z_max=14``) none is taken, with the second
    look on or off; without the confirmation (and the check of sparse votes) all three are."""
    blocks, truth = _twin_blocks("LtoR", session, index, seed, wire=False)
    assert not truth["has_wire"]
    camera = view_camera("LtoR")
    unconfirmed = plumb_line_from_blocks(blocks, height=3000, camera=camera, params=UNCONFIRMED_VOTES)
    assert bool(unconfirmed["found"][0]) and float(unconfirmed["z"][0]) < PlumbParams().votes_confirm_z_max
    assert not bool(plumb_line_from_blocks(blocks, height=3000, camera=camera)["found"][0])
    # also with the second look off, as wirenet detect's first pass over a sequence runs
    no_look = plumb_line_from_blocks(blocks, height=3000, camera=camera, params=PlumbParams(line_z_min=None))
    assert not bool(no_look["found"][0]) and math.isnan(float(no_look["line_z"][0]))


def test_a_faint_wire_of_votes_is_confirmed_by_its_thin_line():
    """Twin seed 27182, RtoR session 2, frame 0: the votes find the wire at z 9.0. Its line fails
    the along-the-height rules in both kernels (0.77 of its sum in its strongest quarter of bands,
    measured), but in the blurred kernel its side lobes are negative (-0.35), as a wire's are: it
    stays found where the votes put it, as without the confirmation."""
    blocks, truth = _twin_blocks("RtoR", 2, 0, 27182)
    camera = view_camera("RtoR")
    found = plumb_line_from_blocks(blocks, height=3000, camera=camera)
    unconfirmed = plumb_line_from_blocks(blocks, height=3000, camera=camera, params=UNCONFIRMED_VOTES)
    assert bool(found["found"][0]) and float(found["z"][0]) < PlumbParams().votes_confirm_z_max
    assert float(found["x"][0]) == float(unconfirmed["x"][0]) and abs(float(found["x"][0]) - truth["x"]) < 0.1
    assert math.isnan(float(found["line_z"][0]))  # the second look did not run


def test_the_confirmation_of_faint_votes_keeps_a_bright_wire_seen_along_the_height():
    """Twin seed 16180, RtoL session 4, frame 116: a bright wire (32 grey levels) whose votes reach
    only z 11.7. Its second-look lines reach z 78 and 92 but fail the rules in both kernels, with
    0.73-0.74 of their sums in the strongest quarter of bands and the blurred kernel's side lobes
    positive (+0.05), as the lines the confirmation is meant to reject. They are strong and seen
    along the height in both kernels, which confirms the votes; without that clause
    (``votes_confirm_strong_z=inf``) the wire is lost (the second look then finds nothing)."""
    blocks, truth = _twin_blocks("RtoL", 4, 116, 16180)
    camera = view_camera("RtoL")
    found = plumb_line_from_blocks(blocks, height=3000, camera=camera)
    assert bool(found["found"][0]) and abs(float(found["x"][0]) - truth["x"]) < 0.1
    assert float(found["z"][0]) < PlumbParams().votes_confirm_z_max
    unconfirmed = plumb_line_from_blocks(blocks, height=3000, camera=camera, params=UNCONFIRMED_VOTES)
    assert float(unconfirmed["x"][0]) == float(found["x"][0])
    no_strong_clause = PlumbParams(votes_confirm_strong_z=math.inf)
    assert not bool(plumb_line_from_blocks(blocks, height=3000, camera=camera, params=no_strong_clause)["found"][0])


def test_the_strong_clause_asks_for_a_line_clearly_there_not_a_bright_one():
    """Twin seed 57721, LtoR session 1, frame 27 (a frame of a fresh sequence): the votes find the
    wire at z 11.8; its second-look lines reach z 40 and 47.5 with 0.78-0.85 of their sums in the
    strongest quarter of bands. With the strong clause's bar at 30 it is confirmed where the votes
    put it; with the first bar, 50, it was lost."""
    blocks, truth = _twin_blocks("LtoR", 1, 27, 57721)
    camera = view_camera("LtoR")
    found = plumb_line_from_blocks(blocks, height=3000, camera=camera)
    assert bool(found["found"][0]) and abs(float(found["x"][0]) - truth["x"]) < 0.1
    assert float(found["z"][0]) < PlumbParams().votes_confirm_z_max
    first_bar = PlumbParams(votes_confirm_strong_z=50.0)
    assert not bool(plumb_line_from_blocks(blocks, height=3000, camera=camera, params=first_bar)["found"][0])


def test_a_sparse_line_of_votes_held_in_one_quarter_goes_to_the_second_look():
    """Twin seed 622, LtoR session 2, frame 780, rendered without a wire (a fresh no-wire set): the
    votes take the thin gap where two ropes nearly touch at z 19.5 from 17 % of the blocks, and its
    sum along the height sits wholly in its strongest quarter of bands. The check sends it to the
    second look, which finds no line; without the check it is a false detection."""
    blocks, _ = _twin_blocks("LtoR", 2, 780, 622, wire=False)
    camera = view_camera("LtoR")
    found = plumb_line_from_blocks(blocks, height=3000, camera=camera)
    assert not bool(found["found"][0])
    unchecked = plumb_line_from_blocks(blocks, height=3000, camera=camera,
                                       params=PlumbParams(votes_span_support_max=None))
    assert bool(unchecked["found"][0]) and abs(float(unchecked["x"][0]) - 1440.7) < 0.5
    assert float(unchecked["z"][0]) >= PlumbParams().votes_confirm_z_max
    assert float(unchecked["support"][0]) < PlumbParams().votes_span_support_max


def test_a_sparse_line_of_votes_that_spans_the_height_is_kept():
    """Twin seed 31415, RtoR session 4, frame 0: the votes find the wire at z 16 from only 10 % of
    the blocks, the sparsest wire of the cached sets; summed along the height it spreads, so the
    check keeps it where the votes put it."""
    blocks, truth = _twin_blocks("RtoR", 4, 0, 31415)
    found = plumb_line_from_blocks(blocks, height=3000, camera=view_camera("RtoR"))
    assert bool(found["found"][0]) and abs(float(found["x"][0]) - truth["x"]) < 0.1
    assert float(found["support"][0]) < PlumbParams().votes_span_support_max
    assert float(found["z"][0]) >= PlumbParams().votes_confirm_z_max and math.isnan(float(found["line_z"][0]))


@pytest.mark.parametrize("field, bad", [("line_agreed_z_min", math.inf), ("line_agreed_z_min", math.nan),
                                        ("line_agreed_other_z_min", -math.inf),
                                        ("line_agreed_noise_z_min", math.nan),
                                        ("votes_confirm_z_max", math.inf),
                                        ("votes_confirm_strong_z", math.nan),
                                        ("votes_confirm_strong_top_share", 0.0),
                                        ("votes_confirm_strong_top_share", 1.5),
                                        ("votes_span_support_max", 0.0), ("votes_span_support_max", math.nan),
                                        ("votes_span_top_share", 1.5)])
def test_bad_agreed_bars(field, bad):
    with pytest.raises(ValueError, match=field):
        PlumbParams(**{field: bad})


@pytest.mark.parametrize("turns", [False, True])
def test_gradient_of_the_line_sum_look_x_reaches_the_image(turns):
    """The second look's x (sign changes allowed) is differentiable in the image: brightening the
    column beside a bright line pulls x towards it (beside a dark one, away)."""
    rng = np.random.default_rng(3)
    image = torch.tensor(100 + 3 * rng.normal(size=(600, 800)), dtype=torch.float32)
    image[:, 400] += 3.0
    if turns:
        image[330:, 400] -= 6.0
    image = image[None, None].requires_grad_(True)
    look = line_sum_look(row_blocks(image), height=600, params=TURNING)
    assert bool(look["found"][0]) and abs(float(look["x"][0].detach()) - 400) < 0.3
    look["x"].sum().backward()
    grad = image.grad[0, 0]
    assert torch.isfinite(grad).all() and grad.abs().sum() > 0
    top, bottom = grad[:320], grad[340:]
    assert float(top[:, 401].sum()) > 0 > float(top[:, 399].sum())
    if turns:
        assert float(bottom[:, 401].sum()) < 0 < float(bottom[:, 399].sum())
    else:
        assert float(bottom[:, 401].sum()) > 0 > float(bottom[:, 399].sum())


def _clipped_scene(seed: int, *, wire_x: float | None = None, amplitude: float = 0.0) -> torch.Tensor:
    """_faint_line's noise over the left 40 % of the frame; the rest clipped to black (a dark opening)."""
    rng = np.random.default_rng(seed)
    columns = np.arange(800)
    image = 100 + rng.normal(0, 3, (600, 800))
    image[:, 320:] = 0
    if wire_x is not None:
        line = np.exp(-0.5 * ((columns - wire_x) / 0.6) ** 2)
        image += amplitude * line / line.sum()
    return torch.from_numpy(np.clip(np.rint(image), 0, 255).astype(np.uint8))[None, None]


@pytest.mark.parametrize("seed", [0, 1])
def test_a_frame_mostly_clipped_to_black_measures_lines_against_the_rest(seed):
    """Lines through a black (clipped) stretch sum to exactly 0; over half the frame, they used to
    make the second look's scale 0, and the best line of the noise beside them z 10**9."""
    blocks = row_blocks(_clipped_scene(seed))
    look = line_sum_look(blocks, height=600)
    assert not bool(look["found"][0]) and float(look["z"][0]) < 8
    assert not bool(plumb_line_from_blocks(blocks, height=600)["found"][0])
    # a faint wire beside the black (line z 21-29: against 320 columns of noise, not 800) and a lit
    # one against it
    faint = plumb_line_from_blocks(row_blocks(_clipped_scene(seed, wire_x=200.3, amplitude=6.0)), height=600)
    assert bool(faint["found"][0]) and abs(float(faint["x"][0]) - 200.3) < 0.3
    lit = plumb_line_from_blocks(row_blocks(_clipped_scene(seed, wire_x=600.3, amplitude=40.0)), height=600)
    assert bool(lit["found"][0]) and abs(float(lit["x"][0]) - 600.3) < 0.5
    lit_look = line_sum_look(row_blocks(_clipped_scene(seed, wire_x=600.3, amplitude=40.0)), height=600)
    # its mean response along the line, in grey levels: a lit wire's several, the noise's best line's a fraction
    assert float(lit_look["amplitude"][0]) > 5 and 0 < float(look["amplitude"][0]) < 0.5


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


def test_a_noise_line_along_pixel_columns_is_not_a_wire():
    """Twin seed 2024, LtoL session 3, frame 51 has no wire. Its noise happens to make a ridge of
    0.36 grey levels down pixel column 1933, 46 px from the principal point, where undistortion
    barely moves a column: against the frame's other lines, which all read between pixel columns
    somewhere, that line stands out by z 14.9 in the Laplacian, over the bar of 14. Each line in
    units of its own noise, it stands out by 3.7: below ``line_noise_z_min``, so no wire. The
    blurred kernel's lines differ less in noise (1.46x, not 2.3x): there it does not stand out."""
    image, truth = render_frame("LtoL", 3, 51, seed=2024)
    assert not truth["has_wire"]
    ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 92])  # as the twin writes it
    blocks = row_blocks(torch.from_numpy(cv2.imdecode(encoded, cv2.IMREAD_GRAYSCALE))[None, None])
    camera = view_camera("LtoL")
    laplace = PlumbParams(line_kernel="laplace")
    look = line_sum_look(blocks, height=3000, camera=camera, params=laplace)
    assert float(look["z"][0]) >= laplace.line_z_min and abs(float(look["x"][0]) - 1933) < 1
    assert float(look["noise_z"][0]) < 5 and not bool(look["found"][0])
    assert not bool(plumb_line_from_blocks(blocks, height=3000, camera=camera, params=laplace)["found"][0])
    unchecked = line_sum_look(blocks, height=3000, camera=camera,
                              params=dataclasses.replace(laplace, line_noise_z_min=None))
    assert bool(unchecked["found"][0]) and torch.isnan(unchecked["noise_z"]).all()
    blurred = line_sum_look(blocks, height=3000, camera=camera, params=PlumbParams(line_kernel="blurred"))
    assert float(blurred["z"][0]) < PlumbParams().line_z_min and not bool(blurred["found"][0])
    assert not bool(line_sum_look(blocks, height=3000, camera=camera)["found"][0])  # both kernels
    assert not bool(plumb_line_from_blocks(blocks, height=3000, camera=camera)["found"][0])


@pytest.mark.parametrize("kernel", ["laplace", "blurred"])
@pytest.mark.parametrize("seed", [0, 1])
def test_a_faint_wire_stands_out_against_its_own_noise_too(seed, kernel):
    """The faint wire of the second look's tests clears both bars; asked for an impossible
    ``line_noise_z_min``, the look reports it as not found, with the same line and z."""
    blocks = row_blocks(_faint_line(4.0, seed=seed))
    params = PlumbParams(line_kernel=kernel)
    look = line_sum_look(blocks, height=600, params=params)
    assert bool(look["found"][0]) and float(look["noise_z"][0]) >= PlumbParams().line_noise_z_min
    strict = line_sum_look(blocks, height=600, params=dataclasses.replace(params, line_noise_z_min=1e9))
    assert not bool(strict["found"][0]) and bool(strict["stands_out"][0])
    assert all(torch.equal(look[k], strict[k]) for k in ("x", "z"))


def test_the_noise_check_is_the_reported_lines():
    """Twin seed 4242, LtoR session 3, frame 402: a wire of 0.2 grey levels on average, bright above
    and dark below. In the Laplacian, its one-sign line (z 18.0) is plumb, 1 px off, and just fails
    the noise check (7.98); the line placed as turned, 0.03 px off, stands out in its own noise by
    18.6: found there. A rope runs beside it, so in the blurred kernel its line is less narrow
    than a wire's (0.24, ``line_narrowness`` asks 0.3): that look alone reports no line rather
    than a wrong one (0.2 would take it, 0.04 px off); the default, both looks, takes the Laplacian's."""
    image, truth = render_frame("LtoR", 3, 402, seed=4242)
    ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 92])
    blocks = row_blocks(torch.from_numpy(cv2.imdecode(encoded, cv2.IMREAD_GRAYSCALE))[None, None])
    camera = view_camera("LtoR")
    laplace = PlumbParams(line_kernel="laplace")
    blurred = PlumbParams(line_kernel="blurred")
    for params in (laplace, dataclasses.replace(blurred, line_narrowness=0.2), PlumbParams()):
        look = line_sum_look(blocks, height=3000, camera=camera, params=params)
        assert bool(look["found"][0]) and abs(float(look["x"][0]) - truth["x"]) < 0.1
        assert float(look["noise_z"][0]) >= params.line_noise_z_min
    assert not bool(line_sum_look(blocks, height=3000, camera=camera, params=blurred)["found"][0])
    raw = _line_sum_look(blocks.float(), 3000, camera.for_image(4000, 3000), laplace, 16)
    assert bool(raw["stands_out"][0]) and not bool(raw["found"][0]) and abs(float(raw["x"][0]) - truth["x"]) > 0.8
