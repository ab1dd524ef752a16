"""The plumb-line detector on twin frames: found where the wire is, silent where it is not."""


import dataclasses
import math

import cv2
import numpy as np
import pytest
import skimage.data
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st

from wirenet import paper
from wirenet.plumb import (PlumbLineDetector, PlumbParams, column_gain, column_pattern, detect_plumb, line_sum_look,
                           plumb_line, plumb_line_from_blocks, row_blocks)
from wirenet.plumb.blocks import _block_size
from wirenet.plumb.second_look import _line_sum_look
from wirenet.camera import CameraModel
from wirenet.synth import add_wire, render_frame, view_camera
from budget import examples
from plumb_scenes import column_noise_scene, faint_line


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




VOTES_ONLY = PlumbParams(line_z_min=None)


def test_a_window_lowers_the_bar_only_where_it_looks():
    image = faint_line(7.0, seed=0)  # votes z 7.7: below z_min = 8 for the whole frame, above window_z_min = 5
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
    flat = plumb_line_from_blocks(row_blocks(faint_line(0.0, seed=1)), height=600,
                                  window=torch.tensor([[397.0, 404.0]]))
    assert not bool(flat["found"][0])
    with pytest.raises(ValueError, match="window must have shape"):
        plumb_line_from_blocks(blocks, height=600, window=torch.zeros(2))


def _partial_line(amplitude: float, seed: int, rows: int, x: float = 400.3, first: int = 0) -> torch.Tensor:
    """faint_line's noise with the line over ``rows`` rows from ``first`` only (a crack, a cable's end)."""
    rng = np.random.default_rng(seed)
    line = np.exp(-0.5 * ((np.arange(800) - x) / 0.6) ** 2)
    image = 100 + rng.normal(0, 3, (600, 800))
    image[first:first + rows] += amplitude * line / line.sum()
    return torch.from_numpy(np.clip(np.rint(image), 0, 255).astype(np.uint8))[None, None]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_line_sum_look_finds_a_faint_wire_the_votes_miss(seed):
    """4 grey levels x pixels in noise of 3: no ridge point stands out (votes z about 3), but summed
    over the whole height the ridge stands 21-25 robust deviations above the rest."""
    blocks = row_blocks(faint_line(4.0, seed=seed))
    votes = plumb_line_from_blocks(blocks, height=600, params=VOTES_ONLY)
    assert not bool(votes["found"][0]) and float(votes["z"][0]) < 5
    both = plumb_line_from_blocks(blocks, height=600)
    assert bool(both["found"][0]) and float(both["line_z"][0]) >= PlumbParams().line_z_min
    assert abs(float(both["x"][0]) - 400.3) < 0.3 and float(both["z"][0]) == float(both["line_z"][0])


def test_the_line_sum_look_does_not_run_where_the_votes_found_the_wire():
    blocks = row_blocks(faint_line(60.0, seed=4))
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
        out = plumb_line_from_blocks(row_blocks(faint_line(0.0, seed=100 + seed)), height=600)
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


LAPLACE_LOOK = PlumbParams(line_kernel="laplace")
CLIPPED_LOOK = PlumbParams(line_kernel="laplace", line_clip=1.5)


def _photograph_grain_wall(seed: int, amplitude: float, x: float) -> torch.Tensor:
    """The cameraman photograph's grain (the picture less its structure coarser than 4 px) at half
    its contrast as a 512 x 512 wall around 100, 2 grey levels of noise, and a wire of
    ``amplitude`` grey levels x pixels at ``x`` (``amplitude`` 0: none)."""
    photo = skimage.data.camera().astype(np.float64)
    grain = photo - cv2.GaussianBlur(photo, (0, 0), 4)
    line = np.exp(-0.5 * ((np.arange(512) - x) / 0.6) ** 2)
    image = 100 + 0.5 * grain + np.random.default_rng(seed).normal(0, 2, (512, 512)) + amplitude * line / line.sum()
    return torch.from_numpy(np.clip(np.rint(image), 0, 255).astype(np.uint8))[None, None]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_clipped_line_sum_finds_a_wire_in_a_photographs_grain(seed):
    """The grain's second differences are heavy-tailed: a few strong ones along a line swing its
    plain sum, and the look's spread with them. Clipped at 1.5 robust deviations, the sum of the
    Laplacian's response is a robust estimate of the line's mean: the wire (8 grey levels x pixels)
    stands at z 17-24 where the plain sum reads 7-12 (measured), and without the wire the clipped
    look takes no line (its best z 3-12)."""
    x = 200.3 + 60 * seed
    blocks = row_blocks(_photograph_grain_wall(seed, 8.0, x))
    plain = line_sum_look(blocks, height=512, params=LAPLACE_LOOK)
    clipped = line_sum_look(blocks, height=512, params=CLIPPED_LOOK)
    assert not bool(plain["found"][0])
    assert bool(clipped["found"][0]) and abs(float(clipped["x"][0]) - x) < 0.3
    assert float(clipped["z"][0]) > 1.5 * float(plain["z"][0])
    bare = line_sum_look(row_blocks(_photograph_grain_wall(seed, 0.0, x)), height=512, params=CLIPPED_LOOK)
    assert not bool(bare["found"][0]) and float(bare["z"][0]) < PlumbParams().line_z_min


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_clipping_costs_a_wire_in_white_noise_little(seed):
    """In Gaussian noise the clipped sum loses a few per cent of the z (measured: 0.97-0.98 of
    the plain sum's) and places the line where the plain sum does."""
    blocks = row_blocks(faint_line(4.0, seed=seed))
    plain = line_sum_look(blocks, height=600, params=LAPLACE_LOOK)
    clipped = line_sum_look(blocks, height=600, params=CLIPPED_LOOK)
    assert bool(plain["found"][0]) and bool(clipped["found"][0])
    assert 0.9 < float(clipped["z"][0]) / float(plain["z"][0]) < 1.0
    assert abs(float(clipped["x"][0]) - float(plain["x"][0])) < 0.02


def test_line_clip_is_checked():
    for bad in (0, -1.5, float("nan"), float("inf"), True, "1.5"):
        with pytest.raises(ValueError, match="line_clip"):
            PlumbParams(line_clip=bad)
    assert PlumbParams(line_clip=None).line_clip is None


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
    from wirenet.plumb.blocks import _block_size
    from wirenet.plumb.second_look import _kernels_look

    laplace = PlumbParams(line_kernel="laplace")
    laplace_turning = dataclasses.replace(laplace, line_sign_changes=1)
    one_sign = line_sum_look(blocks, height=600, params=laplace)
    turned, _ = _kernels_look(blocks, 600, None, laplace_turning, _block_size(800, laplace))  # both hypotheses
    assert bool(turned["found"][0]) and bool(turned["sign_changed"][0]) and abs(float(turned["x"][0]) - 400) < 0.3
    assert float(one_sign["z"][0]) < 0.5 * float(turned["z"][0])
    assert float(turned["z"][0]) >= 1.5 * TURNING.line_changed_z_min
    # The option turns the line only where one sign finds none (seeds 0 and 2: z 10.8 and 12.3);
    # seed 1's one-sign line, z 14.5 and 0.007 px off, stands as it is.
    look = line_sum_look(blocks, height=600, params=laplace_turning)
    assert bool(look["found"][0]) and abs(float(look["x"][0]) - 400) < 0.3
    if bool(one_sign["found"][0]):
        assert all(torch.equal(look[key], one_sign[key]) for key in one_sign)
    else:
        assert all(torch.equal(look[key], turned[key]) for key in ("found", "x", "z", "sign_changed"))
    # With both kernels the default's blurred look already finds it (placed as turned), and the
    # option, which tries a change of sign only where one sign finds nothing, gives that answer.
    default = line_sum_look(blocks, height=600)
    assert bool(default["found"][0]) and abs(float(default["x"][0]) - 400) < 0.3
    look = line_sum_look(blocks, height=600, params=TURNING)
    assert all(torch.equal(look[key], default[key]) for key in ("found", "x", "tilt", "z", "sign_changed"))
    # the same wire of one sign: the change of sign costs it nothing
    image[330:, 400] += 6.0
    plain = line_sum_look(row_blocks(torch.from_numpy(image).float()[None, None]), height=600, params=TURNING)
    plain_one_sign = line_sum_look(row_blocks(torch.from_numpy(image).float()[None, None]), height=600)
    assert bool(plain["found"][0]) and abs(float(plain["x"][0]) - 400) < 0.3
    assert abs(float(plain["x"][0]) - float(plain_one_sign["x"][0])) < 1e-3


@pytest.mark.parametrize("bright, dark, share, seed", [(1.5, 1.0, 0.7, 0), (2.0, 0.5, 0.5, 2)])
def test_a_change_of_sign_is_tried_only_where_one_sign_finds_nothing(bright, dark, share, seed):
    """A faint wire, +``bright`` grey levels x pixels over the top ``share`` of the height and
    -``dark`` below, that one sign finds (z 9.2-9.3, both kernels agreeing; within 1 px). Looked at
    with both hypotheses at once, its line is the likelier one, the turned one (z 13.6-14.8), judged by the
    turned bar of 18: lost, as twin seed 26457's LtoR session 3 frame 459 was. The option looks
    with a change of sign only where one sign finds nothing, so it keeps the default's answer."""
    from wirenet.plumb.blocks import _block_size
    from wirenet.plumb.second_look import _kernels_look

    rng = np.random.default_rng(seed)
    image = 100 + 3 * rng.standard_normal((600, 800))
    rows = int(600 * share)
    image[:rows, 400] += bright
    image[rows:, 400] -= dark
    blocks = row_blocks(torch.from_numpy(image).float()[None, None])
    default = line_sum_look(blocks, height=600)
    assert bool(default["found"][0]) and abs(float(default["x"][0]) - 400) < 1
    both_at_once, _ = _kernels_look(blocks, 600, None, TURNING, _block_size(800, TURNING))
    assert not bool(both_at_once["found"][0]) and bool(both_at_once["sign_changed"][0])
    assert float(both_at_once["z"][0]) < TURNING.line_changed_z_min
    look = line_sum_look(blocks, height=600, params=TURNING)
    assert all(torch.equal(look[key], default[key]) for key in default)
    # through the whole detector too
    frame = torch.from_numpy(image).float()[None, None]
    whole, whole_turning = plumb_line(frame, None), plumb_line(frame, None, params=TURNING)
    assert bool(whole["found"][0]) and all(torch.equal(whole[key], whole_turning[key]) for key in ("found", "x", "z"))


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


@pytest.mark.parametrize("seed, view, session, index", [(849, "LtoR", 1, 800), (714, "RtoR", 2, 760)])
def test_a_sparse_line_of_votes_must_be_found_by_the_second_look_alone(seed, view, session, index):
    # twin frames without a wire whose best line of votes (z 8.4-8.5, ridge points in 5.3-5.9 % of
    # the blocks) the second look confirmed, but does not find on its own; the wires the votes find
    # on the sixteen fresh twin seeds have 7.5 % or more
    image, _ = render_frame(view, session, index, seed=seed, with_wire=False)
    _, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 92])
    tensor = torch.from_numpy(cv2.imdecode(encoded, cv2.IMREAD_GRAYSCALE))[None, None]
    camera = view_camera(view)
    before = plumb_line(tensor, camera, params=PlumbParams(support_min=0.05))
    assert bool(before["found"][0]) and 0.05 <= float(before["support"][0]) < PlumbParams().support_min
    assert math.isnan(float(before["line_z"][0]))  # the votes' line, confirmed
    now = plumb_line(tensor, camera)
    assert not bool(now["found"][0]) and float(now["line_z"][0]) < PlumbParams().line_z_min


def test_without_column_noise_nothing_is_taken_off(frames):
    # The twin's frames, and the same wall as above without the sensor's pattern: no pattern is
    # found, so the detector answers as it does without the check, bit for bit.
    images = [image for _, with_wire, without, _ in frames for image in (with_wire, without)]
    images += [column_noise_scene(seed, 0.0, wire=wire)[0] for seed in (0, 1) for wire in (False, True)]
    for image in images:
        blocks = row_blocks(torch.from_numpy(image)[None, None])
        assert not column_pattern(blocks).any() and not column_gain(blocks).any()
    view, with_wire, without, _ = frames[1]
    camera = view_camera(view, scale=SCALE)
    batch = torch.from_numpy(np.stack([with_wire, without]))[:, None]
    unchecked_params = PlumbParams(column_pattern_stripes=None)
    checked, unchecked = plumb_line(batch, camera), plumb_line(batch, camera, params=unchecked_params)
    for key in checked:
        assert torch.equal(checked[key], unchecked[key]) or (checked[key].isnan() == unchecked[key].isnan()).all(), key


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
    """faint_line's noise at 800 x 1200 with a line whose amplitude falls as ``exp(-y / (fade H))``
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
    blocks = row_blocks(faint_line(2.2, seed=seed))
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
    blocks = row_blocks(faint_line(2.2, seed=3, x=400.5))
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
        out = plumb_line_from_blocks(row_blocks(faint_line(0.0, seed=200 + seed)), height=600)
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


UNCONFIRMED_VOTES = PlumbParams(votes_confirm_z_max=None, votes_span_support_max=None,
                               support_min=0.05)  # the releases before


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
    """faint_line's noise over the left 40 % of the frame; the rest clipped to black (a dark opening)."""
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
    blocks = row_blocks(faint_line(4.0, seed=seed))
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
