import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from budget import examples
from wirenet.ops.thin_ridge import KERNEL_TAPS, ThinRidge, thin_ridge


def _row(values):
    return torch.tensor(values, dtype=torch.float64).view(1, 1, 1, -1).repeat(1, 1, 4, 1)


def _both(image, **options):
    out = thin_ridge(image, **options)
    assert torch.equal(ThinRidge(**options)(image), out)
    return out


@pytest.mark.parametrize("polarity", [1.0, -1.0])
def test_thin_line_of_either_polarity(polarity):
    values = [100.0] * 21
    values[10] += 20 * polarity
    out = _both(_row(values))[0, 0, 0]
    assert out.argmax() == 10 and out[10] == pytest.approx(20.0)
    signed = thin_ridge(_row(values), signed=True)[0, 0, 0]
    assert torch.sign(signed[10]) == polarity


def test_line_between_two_pixels_still_answers():
    values = [100.0] * 21
    values[10] = values[11] = 115.0
    assert float(_both(_row(values)).max()) > 0


@pytest.mark.parametrize("values", [
    [100.0] * 10 + [160.0] * 11,              # a step edge
    [100.0] * 6 + [40.0] * 8 + [100.0] * 7,   # a wide dark band (a rope)
    [float(3 * i) for i in range(21)],        # shading
])
def test_no_answer_to_edges_wide_lines_and_ramps(values):
    assert float(_both(_row(values)).abs().max()) == 0.0


def test_isolation_rejects_a_thin_gap_between_dark_bands():
    values = [100.0] * 4 + [20.0] * 6 + [90.0] + [20.0] * 6 + [100.0] * 4
    assert float(_both(_row(values), isolation=0).max()) > 0
    assert float(_both(_row(values), isolation=8).max()) == 0.0


def test_one_quiet_side_keeps_a_line_beside_a_rope_border_and_not_a_gap():
    # a thin bright line 5 px right of a dark rope's border: the left surround holds the border
    beside = [30.0] * 8 + [100.0] * 5 + [125.0] + [100.0] * 9
    assert float(_both(_row(beside), isolation=8).max()) == 0.0
    assert float(_both(_row(beside), isolation=8, isolated_sides=1).max()) == pytest.approx(25.0)
    # a thin gap between two dark bands has a step on both sides: still no answer
    gap = [100.0] * 4 + [20.0] * 6 + [90.0] + [20.0] * 6 + [100.0] * 4
    assert float(_both(_row(gap), isolation=8, isolated_sides=1).max()) == 0.0


def test_a_halo_beside_a_step_is_not_a_line_and_a_wire_beside_it_is():
    # ringing: a ripple of 2 levels 5 px right of a sharp 100-level step, as JPEG leaves it
    ringing = [20.0] * 8 + [120.0] * 5 + [122.0] + [120.0] * 9
    assert float(_both(_row(ringing), isolation=8, isolated_sides=1).max()) == pytest.approx(2.0)
    assert float(_both(_row(ringing), isolation=8, isolated_sides=1, halo=0.05).max()) == 0.0
    # a wire of 25 levels at the same place still answers, less the halo's share of the step
    wire = [20.0] * 8 + [120.0] * 5 + [145.0] + [120.0] * 9
    assert float(_both(_row(wire), isolation=8, isolated_sides=1, halo=0.05).max()) == pytest.approx(20.0)
    # with both sides asked to be quiet, the halo adds nothing
    gap = [100.0] * 4 + [20.0] * 6 + [90.0] + [20.0] * 6 + [100.0] * 4
    np.testing.assert_array_equal(_both(_row(gap), isolation=8, halo=0.5).numpy(),
                                  _both(_row(gap), isolation=8).numpy())


def test_gradient_and_batch_invariance():
    torch.manual_seed(0)
    image = torch.rand(3, 1, 5, 30, dtype=torch.float64, requires_grad=True)
    out = thin_ridge(image, isolation=5)
    out.sum().backward()
    assert torch.isfinite(image.grad).all() and image.grad.abs().sum() > 0
    alone = thin_ridge(image[1:2].detach(), isolation=5)
    assert torch.equal(alone, out[1:2].detach())


def test_bad_input():
    with pytest.raises(TypeError, match="floating"):
        thin_ridge(torch.zeros(1, 1, 4, 4, dtype=torch.uint8))
    with pytest.raises(ValueError, match="guard"):
        thin_ridge(torch.zeros(1, 1, 4, 4), guard=1)
    with pytest.raises(ValueError, match="isolated_sides"):
        thin_ridge(torch.zeros(1, 1, 4, 4), isolated_sides=0)
    with pytest.raises(ValueError, match="halo"):
        thin_ridge(torch.zeros(1, 1, 4, 4), halo=1.5)
    with pytest.raises(ValueError, match="kernel must be one of 'laplace', 'blurred'"):
        thin_ridge(torch.zeros(1, 1, 4, 4), kernel="gauss")
    with pytest.raises(ValueError, match="shape"):
        thin_ridge(torch.zeros(4, 4))


def _reference_thin_ridge(row: np.ndarray, guard: int, isolation: int, tolerance: float,
                          isolated_sides: int = 2, halo: float = 0.0, kernel: str = "laplace") -> np.ndarray:
    """The docstring's formula, one pixel at a time."""
    width, g = row.size, guard
    reach = max(g, isolation, 4 if kernel == "blurred" else 1)
    out = np.zeros(width)
    for x in range(reach, width - reach):
        if kernel == "laplace":
            laplace = row[x] - 0.5 * (row[x - 1] + row[x + 1])
        else:
            laplace = (3 * row[x] - 2 * (row[x - 2] + row[x + 2]) + 0.5 * (row[x - 4] + row[x + 4])) / 4
        flanks = max(abs(row[x - g] - row[x + g]), abs(row[x - g + 1] - row[x - g]), abs(row[x + g - 1] - row[x + g]))
        right = max([abs(row[x + k] - row[x + k - 1]) for k in range(g + 1, reach + 1)], default=0.0)
        left = max([abs(row[x - k] - row[x - k + 1]) for k in range(g + 1, reach + 1)], default=0.0)
        quiet = max(left, right) if isolated_sides == 2 else max(min(left, right), halo * max(left, right))
        flanks = max(flanks, quiet)
        out[x] = max(abs(laplace) - max(flanks - tolerance, 0.0), 0.0)
    return out


@settings(max_examples=examples(25))
@given(width=st.integers(1, 40), guard=st.integers(2, 5), isolation=st.integers(0, 10),
       isolated_sides=st.sampled_from([1, 2]), tolerance=st.sampled_from([0.0, 0.5, 3.0]),
       halo=st.sampled_from([0.0, 0.1, 0.5]), kernel=st.sampled_from(["laplace", "blurred"]),
       seed=st.integers(0, 2**16))
def test_equals_the_formula_pixel_by_pixel(width, guard, isolation, isolated_sides, tolerance, halo, kernel, seed):
    rows = np.random.default_rng(seed).integers(0, 256, (3, width)).astype(np.float64)
    out = _both(torch.from_numpy(rows).view(1, 1, 3, width), guard=guard, isolation=isolation,
                isolated_sides=isolated_sides, halo=halo, tolerance=tolerance, kernel=kernel)
    for r in range(3):
        want = _reference_thin_ridge(rows[r], guard, isolation, tolerance, isolated_sides, halo, kernel)
        if kernel == "laplace":  # the same operations in the same order
            np.testing.assert_array_equal(out[0, 0, r].numpy(), want)
        else:  # the taps summed in another order: float64 rounding of values up to 255
            np.testing.assert_allclose(out[0, 0, r].numpy(), want, rtol=0, atol=1e-12)


@settings(max_examples=examples(25))
@given(a=st.floats(-2.0, 2.0), b=st.floats(-5.0, 5.0), c=st.floats(0.0, 200.0), centre=st.floats(0.0, 30.0))
def test_the_blurred_kernel_ignores_smooth_curvature(a, b, c, centre):
    """On any quadratic profile (the crown of a rope, shading) the blurred kernel's L is 0 and
    so is its response; the Laplacian's L is the curvature itself."""
    x = np.arange(31, dtype=np.float64)
    image = _row(c + b * (x - centre) + a * (x - centre) ** 2)
    blurred = thin_ridge(image, kernel="blurred", tolerance=1e6, signed=True)
    assert float(blurred.abs().max()) < 1e-9
    if abs(a) > 1e-3:
        laplace = thin_ridge(image, tolerance=1e6, signed=True)[0, 0, 0, 5:-5]
        np.testing.assert_allclose(laplace.numpy(), np.full(21, -a), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("sigma, phase, gain", [(0.5, 0.0, 1.0), (0.5, 0.5, 1.7), (0.7, 0.0, 1.3), (0.7, 0.5, 2.0),
                                               (0.9, 0.0, 1.7), (0.9, 0.5, 4.0)])
def test_the_blurred_kernel_keeps_more_of_a_blurred_line(sigma, phase, gain):
    """A line blurred over two pixels (a Gaussian profile of ``sigma``, ``phase`` px off a column):
    the Laplacian one pixel out subtracts much of its height, the blurred kernel keeps it, each in
    units of its own noise for white pixels. Measured: 1.02x for a sharp line on a column, 1.35x
    at sigma 0.7, 1.8-4.3x between two columns."""
    x = np.arange(41, dtype=np.float64)
    image = _row(100 + 10 * np.exp(-((x - 20.0 - phase) ** 2) / (2 * sigma ** 2)))
    gains = {kernel: float(thin_ridge(image, kernel=kernel).max()) / np.sqrt(sum(w * w for w in taps.values()))
             for kernel, taps in KERNEL_TAPS.items()}
    assert gains["blurred"] > gain * gains["laplace"]
