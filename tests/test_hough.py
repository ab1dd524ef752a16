import math

import cv2
import numpy as np
import pytest
import skimage.data
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from wirenet.ops.hough import HoughAccumulator, hough_accumulator, hough_grid, hough_lines, hough_peaks
from budget import examples


_OPENCV_HAS_EDGEVAL = "use_edgeval" in (cv2.HoughLinesWithAccumulator.__doc__ or "")


def _reference_opencv_hough_lines(edges_u8, rho, theta, threshold, min_theta, max_theta, use_edgeval=False):
    options = {"min_theta": min_theta, "max_theta": max_theta}
    if use_edgeval:
        if not _OPENCV_HAS_EDGEVAL:
            pytest.skip(f"OpenCV {cv2.__version__} has no use_edgeval to compare with (4.13 and 5.1 have)")
        options["use_edgeval"] = True
    lines = cv2.HoughLinesWithAccumulator(edges_u8, rho, theta, threshold, **options)
    return np.zeros((0, 3), np.float32) if lines is None else lines.reshape(-1, 3)  # (N,1,3) in 4.x, (N,3) in 5.x


def _assert_lines_equal(edges_u8, rho, theta, threshold, min_theta=0.0, max_theta=math.pi, use_edgeval=False):
    expected = _reference_opencv_hough_lines(edges_u8, rho, theta, threshold, min_theta, max_theta, use_edgeval)
    batch = torch.from_numpy(edges_u8)[None, None]
    got = hough_lines(batch, rho, theta, threshold, min_theta=min_theta, max_theta=max_theta,
                      use_edgeval=use_edgeval)[0]
    np.testing.assert_array_equal(got.numpy(), expected)
    # the module's accumulator gives the same peaks
    module = HoughAccumulator(rho=rho, theta=theta, min_theta=min_theta, max_theta=max_theta, weighted=use_edgeval)
    peaks = hough_peaks(module(batch.float()), threshold)[0]
    assert peaks.shape[0] == expected.shape[0]
    np.testing.assert_array_equal(peaks[:, 2].numpy(), expected[:, 2].astype(np.int64))


@settings(max_examples=examples(60), deadline=None)
@given(h=st.integers(1, 48), w=st.integers(1, 48), density=st.floats(0, 0.4), seed=st.integers(0, 2**31),
       rho=st.sampled_from([0.5, 1.0, 1.5, 2.0, 3.7]),
       theta=st.sampled_from([math.pi / 180, math.pi / 90, 0.013, math.pi / 7, 0.5]),
       threshold=st.integers(0, 12), min_theta=st.sampled_from([0.0, 0.1, 0.5]),
       max_theta=st.sampled_from([math.pi, 2.0, 1.0, math.pi - 0.01]),
       use_edgeval=st.booleans() if _OPENCV_HAS_EDGEVAL else st.just(False))
def test_parity_random_edges(h, w, density, seed, rho, theta, threshold, min_theta, max_theta, use_edgeval):
    rng = np.random.default_rng(seed)
    edges = (rng.random((h, w)) < density).astype(np.uint8)
    edges *= rng.integers(1, 256, (h, w), dtype=np.uint8) if use_edgeval else np.uint8(255)
    min_theta, max_theta = min(min_theta, max_theta), max(min_theta, max_theta)
    _assert_lines_equal(edges, rho, theta, threshold * (40 if use_edgeval else 1), min_theta, max_theta, use_edgeval)


@pytest.mark.parametrize("name", ["camera", "coins", "page"])
def test_parity_real_edge_maps(name):
    image = getattr(skimage.data, name)()
    image = image[:160, :200] if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)[:160, :200]
    edges = cv2.Canny(np.ascontiguousarray(image), 50, 150)
    _assert_lines_equal(edges, 1, math.pi / 180, 30)
    _assert_lines_equal(edges, 2, math.pi / 360, 20, 0.2, 2.5)


def test_votes_equal_opencv_accumulator_counts_on_a_line():
    edges = np.zeros((50, 60), np.uint8)
    cv2.line(edges, (5, 3), (40, 45), 255, 1)
    _assert_lines_equal(edges, 1, math.pi / 180, 10)
    acc = hough_accumulator(torch.from_numpy(edges)[None, None])
    assert float(acc.sum()) == (edges > 0).sum() * acc.shape[1]  # every pixel votes once per angle


def test_batch_invariance():
    rng = np.random.default_rng(0)
    maps = [(rng.random((30, 40)) < p).astype(np.uint8) * 255 for p in (0.0, 0.05, 0.3)]
    batch = torch.from_numpy(np.stack(maps))[:, None]
    together = hough_accumulator(batch)
    for i, single in enumerate(maps):
        alone = hough_accumulator(torch.from_numpy(single)[None, None])
        assert torch.equal(together[i : i + 1], alone)


def test_soft_rho_splits_votes_and_tracks_subpixel_position():
    thetas = torch.zeros(1)
    edges = torch.zeros(1, 1, 10, 20)
    edges[0, 0, :, 7] = 1.0
    acc = hough_accumulator(edges, thetas=thetas, soft_rho=True, weighted=True)[0, 0]
    offset = hough_grid(10, 20, thetas=thetas).rho_offset
    assert acc[offset + 7] == pytest.approx(10.0) and float(acc.sum()) == pytest.approx(10.0)
    # a tilted band of angles: the soft accumulator's centre of mass follows a line moved by half a pixel
    thetas = torch.linspace(-0.02, 0.02, 5)
    blend = torch.zeros(1, 1, 10, 20)
    blend[0, 0, :, 7] = 0.5
    blend[0, 0, :, 8] = 0.5
    soft = hough_accumulator(blend, thetas=thetas, soft_rho=True, weighted=True)[0, 2]
    bins = torch.arange(soft.numel(), dtype=torch.float32) - offset
    assert float((soft * bins).sum() / soft.sum()) == pytest.approx(7.5, abs=1e-5)


def test_gradient_reaches_edge_map_and_points_the_right_way():
    torch.manual_seed(0)
    edges = torch.rand(1, 1, 12, 16, dtype=torch.float64) * 0.1
    edges[0, 0, :, 5] = 1.0
    edges.requires_grad_(True)
    thetas = torch.linspace(-0.05, 0.05, 3)
    offset = hough_grid(12, 16, thetas=thetas).rho_offset
    acc = hough_accumulator(edges, thetas=thetas, soft_rho=True, weighted=True)
    acc[0, 1, offset + 5].backward()  # the votes of the vertical line at x = 5
    grad = edges.grad[0, 0]
    assert torch.isfinite(grad).all()
    assert grad[:, 5].min() > 0 and float(grad[:, 10].abs().max()) == 0.0
    for soft_rho in (True, False):
        check = edges.detach().clone().requires_grad_(True)
        torch.autograd.gradcheck(lambda e: hough_accumulator(e, thetas=thetas, soft_rho=soft_rho, weighted=True),
                                 (check,), eps=1e-6, atol=1e-6)


def test_gradient_reaches_the_pixels_that_are_zero():
    # the votes are linear in every pixel, so a pixel at 0 (e.g. an edge below Canny's threshold)
    # must learn how much it would add: gradcheck perturbs it off 0, where it votes
    thetas = torch.linspace(-0.05, 0.05, 3)
    edges = torch.zeros(1, 1, 10, 12, dtype=torch.float64)
    edges[0, 0, :, 3] = 1.0
    for soft_rho in (True, False):
        for start in (edges, torch.zeros_like(edges)):
            check = start.clone().requires_grad_(True)
            torch.autograd.gradcheck(lambda e: hough_accumulator(e, thetas=thetas, soft_rho=soft_rho, weighted=True),
                                     (check,), eps=1e-6, atol=1e-6)
    check = torch.zeros_like(edges).requires_grad_(True)
    offset = hough_grid(10, 12, thetas=thetas).rho_offset
    hough_accumulator(check, thetas=thetas, weighted=True)[0, 1, offset + 8].backward()
    assert float(check.grad[0, 0, :, 8].min()) == 1.0 and float(check.grad[0, 0, :, 3].abs().max()) == 0.0


@pytest.mark.slow
def test_compiled_backward_equals_eager(monkeypatch):
    """The weighted votes' compiled backward (used from 256 k pixels on the CPU), forced on a
    300 x 400 map, gives the eager transpose's values exactly, rounded and soft ρ, so the bins a
    pixel reads are the ones it voted into (compiling takes 10-30 s, hence slow)."""
    import wirenet.ops.filter2d as filter2d_module
    import wirenet.ops.hough as hough_module
    from wirenet.ops.filter2d import CompiledKernel
    from wirenet.ops.segments import vertical_band

    monkeypatch.setattr(filter2d_module, "COMPILE_MIN_PIXELS", 0)
    thetas = vertical_band(10.0)
    generator = torch.Generator().manual_seed(3)
    edges = torch.rand(2, 1, 300, 400, generator=generator) * (torch.rand(2, 1, 300, 400, generator=generator) < 0.1)
    upstream = torch.randn(2, thetas.numel(), hough_grid(300, 400, thetas=thetas).num_rho, generator=generator)
    for soft_rho in (True, False):
        grads = []
        for kernel in (CompiledKernel(hough_module._votes_transpose), None):
            monkeypatch.setattr(hough_module, "_VOTES_TRANSPOSE_COMPILED", kernel or (lambda *args: None))
            check = edges.clone().requires_grad_(True)
            (hough_accumulator(check, thetas=thetas, soft_rho=soft_rho, weighted=True) * upstream).sum().backward()
            grads.append(check.grad)
            if kernel is not None:
                assert kernel.compiled is not None and not kernel.failed
        assert torch.equal(grads[0], grads[1])
        assert float(grads[1].abs().max()) > 0


def test_bad_input():
    with pytest.raises(ValueError, match="edges must have shape"):
        hough_accumulator(torch.zeros(5, 5))
    with pytest.raises(ValueError, match="rho must be > 0"):
        hough_accumulator(torch.zeros(1, 1, 5, 5), rho=0)
    with pytest.raises(ValueError, match="min_theta <= max_theta"):
        hough_accumulator(torch.zeros(1, 1, 5, 5), min_theta=2.0, max_theta=1.0)
    with pytest.raises(ValueError, match="empty"):
        hough_accumulator(torch.zeros(0, 1, 5, 5))
