"""Heads: the paper's averaging equals the reference's on any segments; sub-pixel and soft heads
find sub-pixel lines, say "no wire" below their thresholds, and pass gradients."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from budget import examples
from wirenet import reference
from wirenet.heads import Frame, HoughAverage, PeakSubpixel, SoftArgmax, hough_average, peak_subpixel, soft_argmax
from wirenet.ops.hough import hough_accumulator, hough_grid
from wirenet.ops.segments import vertical_band


def _reference_hough_average(segments: np.ndarray, frame: Frame, params: reference.ReferenceParams):
    """The reference engine's averaging, on segments moved to the uncropped frame."""
    moved = segments + np.array([frame.x0, frame.y0, frame.x0, frame.y0], np.int64)
    return reference.hough_average(moved, image_height=frame.height, image_width=frame.width, params=params)


def _assert_average_matches(segments: list[np.ndarray], frame: Frame, params: reference.ReferenceParams) -> None:
    """hough_average and HoughAverage on the batch equal the reference image by image."""
    window_px = params.for_width(frame.width).window_px  # the reference scales its window to the width
    options = dict(vertical_tolerance_deg=params.vertical_tolerance_deg, segment_x=params.segment_x,
                   window_px=window_px, window_weight=params.window_weight, min_segments=params.min_segments)
    tensors = [torch.from_numpy(s.astype(np.int32)) for s in segments]
    got = hough_average(tensors, frame, **options)
    from_module = HoughAverage(**options)(tensors, frame)
    assert got == from_module
    for segs, detection in zip(segments, got):
        expected = _reference_hough_average(segs, frame, params)
        assert detection.found == expected.found and detection.score == expected.score
        if expected.found:
            assert detection.x == pytest.approx(expected.x, abs=1e-9)  # float64 summation order only


@st.composite
def _segment_batches(draw):
    height, width = draw(st.integers(10, 400)), draw(st.integers(10, 400))
    x0, y0 = draw(st.integers(0, 30)), draw(st.integers(0, 30))
    centre = draw(st.integers(0, width))
    batch = []
    for _ in range(draw(st.integers(1, 3))):
        n = draw(st.integers(0, 25))
        rows = []
        for _ in range(n):
            if draw(st.booleans()):  # near-vertical, clustered around a few x (ties happen)
                x = centre + draw(st.integers(-12, 12))
                y1, y2 = draw(st.integers(0, height)), draw(st.integers(0, height))
                rows.append([x, y1, x + draw(st.integers(-3, 3)), y2])
            else:
                rows.append([draw(st.integers(-5, width)) for _ in range(4)])
        batch.append(np.array(rows, np.int64).reshape(-1, 4))
    params = reference.ReferenceParams(
        vertical_tolerance_deg=draw(st.sampled_from([0.0, 2.0, 5.0, 30.0])),
        segment_x=draw(st.sampled_from(["midpoint", "middle_row"])),
        window_px=draw(st.sampled_from([0.0, 1.0, 2.5, 5.0, 20.0])),
        window_weight=draw(st.sampled_from(["count", "length"])),
        min_segments=draw(st.integers(1, 3)))
    return batch, Frame(height + y0, width + x0, x0, y0), params


@settings(max_examples=examples(60), deadline=None)
@given(case=_segment_batches())
def test_average_equals_reference(case):
    _assert_average_matches(*case)


def test_average_tie_rules():
    params = reference.ReferenceParams(window_px=4.0, segment_x="midpoint", scale_lengths_with_width=False)
    frame = Frame(100, 200)
    # two windows of two segments each: the longer pair wins; equal length: the leftmost
    longer_right = np.array([[10, 0, 10, 20], [12, 0, 12, 20], [50, 0, 50, 90], [53, 0, 53, 90]])
    equal = np.array([[10, 0, 10, 20], [12, 0, 12, 20], [50, 0, 50, 20], [53, 0, 53, 20]])
    _assert_average_matches([longer_right, equal, equal[:0]], frame, params)
    got = hough_average([torch.from_numpy(longer_right), torch.from_numpy(equal)], frame, window_px=4.0)
    assert [d.x for d in got] == [51.5, 11.0]


def test_average_says_no_wire():
    frame = Frame(100, 200)
    horizontal = torch.tensor([[0, 50, 150, 52]])
    got = hough_average([horizontal, horizontal[:0]], frame)
    assert [d.found for d in got] == [False, False]
    lonely = hough_average([torch.tensor([[5, 0, 5, 99]])], frame, min_segments=2)[0]
    assert not lonely.found and lonely.x is None and lonely.score == 1.0


def test_average_bad_input_is_named():
    frame = Frame(10, 10)
    with pytest.raises(ValueError, match="segments"):
        hough_average([torch.zeros(3, 3)], frame)
    with pytest.raises(TypeError, match="sequence"):
        hough_average(torch.zeros(2, 4), frame)
    with pytest.raises(ValueError, match="window_weight"):
        hough_average([], frame, window_weight="votes")
    with pytest.raises(ValueError, match="frame.height"):
        hough_average([], Frame(0, 10))
    with pytest.raises(ValueError, match="min_segments"):
        HoughAverage(min_segments=0)


# --------------------------------------------------------------------------------------------- accumulator heads


def _line_edges(height: int, width: int, x: float, *, tilt: float = 0.0, weight: float = 1.0) -> torch.Tensor:
    """A line of total weight ``weight`` per row at sub-pixel ``x`` (at the middle row), split
    between the two nearest columns by distance."""
    edges = torch.zeros(1, 1, height, width, dtype=torch.float64)
    rows = torch.arange(height, dtype=torch.float64)
    xs = x + tilt * (rows - (height - 1) / 2)
    left = torch.floor(xs).long()
    frac = xs - left
    edges[0, 0, rows.long(), left] = weight * (1 - frac)
    edges[0, 0, rows.long(), left + 1] += weight * frac
    return edges


@pytest.mark.parametrize("x", [20.0, 20.25, 20.5, 31.8])
def test_peak_subpixel_finds_a_subpixel_line(x):
    band = vertical_band(3.0)
    edges = _line_edges(80, 60, x)
    acc = hough_accumulator(edges, thetas=band, weighted=True, soft_rho=True)
    grid = hough_grid(80, 60, thetas=band)
    detection = peak_subpixel(acc, grid, Frame(80, 60), min_votes=40)[0]
    assert detection.found and detection.x == pytest.approx(x, abs=1e-4)
    assert PeakSubpixel(min_votes=40)((acc, grid), Frame(80, 60)) == [detection]
    # a crop offset moves the answer; too few votes say "no wire"
    assert peak_subpixel(acc, grid, Frame(90, 70, 10, 5), min_votes=40)[0].x == pytest.approx(x + 10, abs=1e-4)
    assert not peak_subpixel(acc, grid, Frame(80, 60), min_votes=81)[0].found


def test_soft_argmax_tracks_position_and_passes_gradients():
    """Measured: within 0.020 px of sub-pixel lines tilted up to 0.03 (peak_subpixel: 2e-6 px)."""
    band = vertical_band(3.0)
    grid = hough_grid(80, 60, thetas=band)
    for x, tilt in ((20.0, 0.0), (20.3, 0.01), (41.7, -0.03), (20.5, -0.03)):
        edges = _line_edges(80, 60, x, tilt=tilt).float().requires_grad_()
        acc = hough_accumulator(edges, thetas=band, weighted=True, soft_rho=True)
        out = soft_argmax(acc, grid, Frame(80, 60), min_votes=40)
        assert bool(out.found[0]) and out.x.detach()[0].item() == pytest.approx(x, abs=0.03)
        out.x.sum().backward()
        assert torch.isfinite(edges.grad).all() and edges.grad.abs().sum() > 0
    # a second, stronger line outside the window does not pull x; nothing strong enough: no wire
    edges = _line_edges(80, 60, 20.0) + _line_edges(80, 60, 45.0, weight=2.0)
    acc = hough_accumulator(edges.float(), thetas=band, weighted=True, soft_rho=True)
    out = soft_argmax(acc, grid, Frame(80, 60), min_votes=40, window_px=5.0)
    assert out.x[0].item() == pytest.approx(45.0, abs=0.03)
    assert not bool(soft_argmax(acc, grid, Frame(80, 60), min_votes=1e6).found[0])
    assert soft_argmax(acc, grid, Frame(80, 60), min_votes=1e6).detections()[0].x is None


def test_soft_argmax_module_learns_its_temperature():
    band = vertical_band(3.0)
    grid = hough_grid(80, 60, thetas=band)
    acc = hough_accumulator(_line_edges(80, 60, 20.4).float(), thetas=band, weighted=True, soft_rho=True)
    head = SoftArgmax(min_votes=10.0)
    out = head((acc, grid), Frame(80, 60))
    out.x.sum().backward()
    assert head.log_temperature.grad is not None and torch.isfinite(head.log_temperature.grad)


def test_accumulator_heads_refuse_bad_input():
    grid = hough_grid(10, 10, thetas=vertical_band(2.0))
    with pytest.raises(ValueError, match="accumulator"):
        peak_subpixel(torch.zeros(5, grid.num_rho), grid, Frame(10, 10), min_votes=1)
    with pytest.raises(ValueError, match="grid"):
        soft_argmax(torch.zeros(1, 3, grid.num_rho), grid, Frame(10, 10), min_votes=1)
    horizontal = hough_grid(10, 10, thetas=torch.tensor([math.pi / 2]))
    with pytest.raises(ValueError, match="near-vertical"):
        soft_argmax(torch.zeros(1, 1, horizontal.num_rho), horizontal, Frame(10, 10), min_votes=1)
    with pytest.raises(ValueError, match="temperature"):
        soft_argmax(torch.zeros(1, 5, grid.num_rho), grid, Frame(10, 10), min_votes=1, temperature=0.0)
