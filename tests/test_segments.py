"""Segments with HoughLinesP's parameters: equal to cv2 where its answer does not depend on its
random visiting order, as close to cv2 as cv2 is to itself where it does, and batched invariants."""

import math

import cv2
import numpy as np
import pytest
import skimage.data
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from budget import examples
from wirenet.ops.segments import HoughSegments, hough_segments, vertical_band

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def _reference_opencv_hough_lines_p(edges_u8: np.ndarray, *, rho=1.0, theta=math.pi / 180, threshold,
                                    min_line_length=0, max_line_gap=0) -> np.ndarray:
    """What the installed OpenCV says, as (N, 4) int32 (4.x returns (N, 1, 4) or None, 5.x (N, 4))."""
    lines = cv2.HoughLinesP(edges_u8, rho, theta, threshold, minLineLength=min_line_length, maxLineGap=max_line_gap)
    return np.zeros((0, 4), np.int32) if lines is None else lines.reshape(-1, 4).astype(np.int32)


def _segments_both(edges_u8: np.ndarray, device: str = "cpu", **options) -> list[np.ndarray]:
    """hough_segments and HoughSegments on a (B, H, W) uint8 batch; they must agree; (N, 4) arrays."""
    batch = torch.from_numpy(edges_u8)[:, None].to(device)
    got = hough_segments(batch, **options)
    module_options = dict(options)
    thetas = module_options.pop("thetas", None)
    from_module = HoughSegments(thetas=thetas, **module_options).to(device)(batch)
    assert len(got) == len(from_module) == edges_u8.shape[0]
    for a, b in zip(got, from_module):
        assert a.dtype == torch.int32 and a.shape[1] == 4 and a.device.type == torch.device(device).type
        assert torch.equal(a, b)
    return [s.cpu().numpy() for s in got]


def _as_set(segments: np.ndarray) -> set[tuple[int, ...]]:
    """Segments without their direction: each as (first end point, second end point) sorted."""
    return {tuple(sorted([(int(x1), int(y1)), (int(x2), int(y2))])) for x1, y1, x2, y2 in segments}


def _raster(segments: np.ndarray, shape) -> np.ndarray:
    canvas = np.zeros(shape, np.uint8)
    for x1, y1, x2, y2 in segments:
        cv2.line(canvas, (int(x1), int(y1)), (int(x2), int(y2)), 1, 1)
    return canvas


def _coverage(a: np.ndarray, b: np.ndarray, edges: np.ndarray) -> float:
    """Fraction of the edge pixels on segments ``a`` that lie within one pixel of segments ``b``."""
    on_a = _raster(a, edges.shape) & (edges > 0)
    near_b = cv2.dilate(_raster(b, edges.shape) & (edges > 0), np.ones((3, 3), np.uint8))
    return float((on_a & near_b).sum()) / max(1, int(on_a.sum()))


# --------------------------------------------------------------------------------------------- exact cases


@st.composite
def _isolated_vertical_lines(draw):
    """Vertical lines eight or more columns apart, one run each, with holes of at most
    ``max_line_gap`` that the gap rule bridges, and at least ``threshold`` pixels: OpenCV finds
    each whatever its visiting order.

    Outside these cases OpenCV's answer depends on its order: closer short lines share slanted
    cells its partial votes can prefer; a short horizontal line ties with slanted angles below 90
    degrees (ties go to the smallest angle, 0 for a vertical line), which it walks off the row;
    and when it accepts a run it removes the votes of all the run's pixels, also of those not yet
    visited, so a second run on the same line needs more than ``threshold`` pixels of its own.
    """
    height, width = draw(st.integers(20, 90)), draw(st.integers(1, 60))
    gap = draw(st.integers(0, 3))
    threshold = draw(st.integers(5, 12))
    min_length = draw(st.integers(0, 25))
    edges = np.zeros((height, width), np.uint8)
    columns = sorted(draw(st.sets(st.integers(0, width - 1), max_size=4)))
    columns = [c for i, c in enumerate(columns) if i == 0 or c - columns[i - 1] >= 8]
    for c in columns:
        length = draw(st.integers(threshold, height))
        y = draw(st.integers(0, height - length))
        edges[y:y + length, c] = 255
        if gap and length > gap + 2 and draw(st.booleans()):
            hole = draw(st.integers(y + 1, y + length - gap - 1))
            edges[hole:hole + gap, c] = 0
            if (edges[:, c] > 0).sum() < threshold:
                edges[y:y + length, c] = 255
    if not _no_line_joins_two_columns(edges, threshold):
        # keep the first line only: a single run is isolated whatever the image
        edges[:, columns[0] + 1:] = 0
    return edges, dict(threshold=threshold, min_line_length=min_length, max_line_gap=gap)


def _no_line_joins_two_columns(edges: np.ndarray, threshold: int) -> bool:
    """No accumulator bin of OpenCV's grid (1 px, 1 degree) holds ``threshold`` votes from pixels of two columns.

    Columns eight apart are not enough in a short image: a slanted line through two short runs
    (e.g. rows 0-4 of column 8 and rows 14-18 of column 0, at about 30 degrees) collects a few
    pixels of each, and when OpenCV's random visiting reaches it first it answers with single-point
    segments on that line (found by hypothesis: threshold 5, 20 x 9 pixels). A pixel within 1e-6 of
    a rounding tie counts in both bins, so this errs towards calling a case joined.
    """
    ys, xs = np.nonzero(edges)
    if len(set(xs.tolist())) < 2:
        return True
    angles = np.arange(180) * (math.pi / 180)
    rho = xs[None, :] * np.cos(angles)[:, None] + ys[None, :] * np.sin(angles)[:, None]
    low, high = np.floor(rho + 0.5 - 1e-6), np.floor(rho + 0.5 + 1e-6)
    pixel = np.arange(len(xs))
    for n in range(1, 180):  # angle 0 is the columns' own line
        votes: dict[float, set[int]] = {}
        for bins in (low[n], high[n]):
            for value, k in zip(bins.tolist(), pixel.tolist()):
                votes.setdefault(value, set()).add(k)
        for voters in votes.values():
            if len(voters) >= threshold and len({int(xs[k]) for k in voters}) > 1:
                return False
    return True


def test_two_short_runs_that_a_slanted_line_joins_are_not_isolated():
    edges = np.zeros((20, 9), np.uint8)
    edges[0:5, 8] = 255
    edges[14:19, 0] = 255  # OpenCV answered ((8, 0), (8, 4)), ((0, 16), (0, 16)), ((0, 18), (0, 18)) here
    assert not _no_line_joins_two_columns(edges, 5)
    assert _no_line_joins_two_columns(edges, 7)  # no slanted line collects 7 of their 10 pixels
    edges[:, 8] = 0
    assert _no_line_joins_two_columns(edges, 5)


@settings(max_examples=examples(40), deadline=None)
@given(case=_isolated_vertical_lines())
def test_isolated_vertical_lines_equal_opencv(case):
    edges, options = case
    expected = _reference_opencv_hough_lines_p(edges, **options)
    got = _segments_both(edges[None], **options)[0]
    assert _as_set(got) == _as_set(expected)


@pytest.mark.parametrize("device", DEVICES)
def test_diagonal_and_vertical_lines_equal_opencv(device):
    edges = np.zeros((80, 90), np.uint8)
    cv2.line(edges, (5, 5), (45, 45), 255, 1)  # 45 degrees: one accumulator cell
    cv2.line(edges, (50, 75), (85, 40), 255, 1)  # 135 degrees
    edges[5:35, 70] = 255
    edges[20:60, 10] = 255
    options = dict(threshold=20, min_line_length=15, max_line_gap=3)
    expected = _reference_opencv_hough_lines_p(edges, **options)
    got = _segments_both(edges[None], device, **options)[0]
    assert len(expected) == 4
    assert _as_set(got) == _as_set(expected)
    # and with the end points in the order cv2's walk gives them (bottom first below 90 degrees)
    walked = _segments_both(edges[None], device, opencv_end_order=True, **options)[0]
    assert {tuple(s) for s in walked.tolist()} == {tuple(s) for s in expected.tolist()}
    assert {tuple(s) for s in walked.tolist()} != {tuple(s) for s in got.tolist()}


# --------------------------------------------------------------------------------------------- real images


@pytest.mark.parametrize("name", ["camera", "coins", "text"])
def test_photographs_as_close_to_opencv_as_opencv_to_itself(name):
    """On real edge maps OpenCV's segments depend on its random visiting order: one more edge
    pixel in a corner (another point count, hence another order) moves many of them. Measured
    (edge pixels of one set's segments within 1 px of the other's, threshold 30): camera 0.61
    vs OpenCV's own 0.59, coins 0.56 vs 0.62, text 0.84 vs 0.77; this asserts ours stays within
    0.1 of OpenCV's self-agreement, both ways, and within 20 % of its segment count."""
    image = getattr(skimage.data, name)()
    edges = cv2.Canny(image, 50, 150)
    options = dict(threshold=30, min_line_length=20, max_line_gap=3)
    expected = _reference_opencv_hough_lines_p(edges, **options)
    reordered = edges.copy()
    reordered[-1, -1] = 255
    other_order = _reference_opencv_hough_lines_p(reordered, **options)
    got = _segments_both(edges[None], **options)[0]
    for a, b in ((expected, got), (got, expected)):
        assert _coverage(a, b, edges) >= min(_coverage(expected, other_order, edges),
                                             _coverage(other_order, expected, edges)) - 0.1
    assert abs(len(got) - len(expected)) <= 0.2 * len(expected)


@pytest.mark.parametrize("name", ["camera", "astronaut"])
def test_invariants_on_photographs(name):
    """Every segment passes the length rule, its end points are edge pixels, and no pixel is in two
    segments' corridors (each pixel belongs to one line)."""
    image = getattr(skimage.data, name)()
    image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    edges = cv2.Canny(image, 50, 150)
    options = dict(threshold=15, min_line_length=12, max_line_gap=2)
    segs = _segments_both(edges[None], **options)[0]
    assert len(segs) > 50
    x1, y1, x2, y2 = segs.T
    assert np.all(np.maximum(np.abs(x2 - x1), np.abs(y2 - y1)) >= options["min_line_length"])
    assert np.all(edges[y1, x1] > 0) and np.all(edges[y2, x2] > 0)
    # end points are distinct pixels across segments: one owner per pixel
    ends = np.concatenate([segs[:, :2], segs[:, 2:]])
    assert len({tuple(p) for p in ends}) == len(ends) - int((segs[:, :2] == segs[:, 2:]).all(1).sum())


# --------------------------------------------------------------------------------------------- batching


def test_batch_equals_images_alone_and_is_deterministic():
    rng = np.random.default_rng(3)
    maps = []
    for density in (0.0, 0.02, 0.1):
        m = ((rng.random((60, 70)) < density) * 255).astype(np.uint8)
        cv2.line(m, (int(rng.integers(0, 70)), 0), (int(rng.integers(0, 70)), 59), 255, 1)
        maps.append(m)
    maps[0][:] = 0  # an empty image in the batch
    options = dict(threshold=10, min_line_length=15, max_line_gap=2)
    together = _segments_both(np.stack(maps), **options)
    again = _segments_both(np.stack(maps[::-1]), **options)[::-1]
    for i, m in enumerate(maps):
        alone = _segments_both(m[None], **options)[0]
        np.testing.assert_array_equal(together[i], alone)
        np.testing.assert_array_equal(again[i], alone)
    assert len(together[0]) == 0


def test_cells_computed_per_pass_equal_the_cached_ones(monkeypatch):
    """The pixels' cells are kept for all passes when they fit, else computed per chunk and pass:
    the same segments either way (a photograph's edges, full range and a band)."""
    import wirenet.ops.segments as segments

    edges = np.stack([cv2.Canny(skimage.data.camera()[:300, :380], 50, 150), cv2.Canny(skimage.data.coins()[:300, :380], 50, 150)])
    options = [dict(threshold=40, min_line_length=20, max_line_gap=3),
               dict(threshold=20, min_line_length=15, max_line_gap=2, thetas=vertical_band(20.0))]
    cached = [_segments_both(edges, **o) for o in options]
    monkeypatch.setattr(segments, "_CACHED_PAIRS", 0)
    monkeypatch.setattr(segments, "_PAIRS_PER_CHUNK", 1 << 12)
    for o, expected in zip(options, cached):
        for a, b in zip(_segments_both(edges, **o), expected):
            np.testing.assert_array_equal(a, b)
    assert sum(len(s) for s in cached[0]) > 20


@pytest.mark.parametrize("device", DEVICES)
def test_vertical_band_keeps_the_vertical_lines(device):
    edges = np.zeros((1, 120, 100), np.uint8)
    edges[0, 10:110, 30] = 255
    edges[0, 5:100, 60] = 255
    cv2.line(edges[0], (70, 10), (99, 39), 255, 1)  # 45 degrees, and a horizontal line: outside the band
    edges[0, 115, 0:90] = 255
    options = dict(threshold=20, min_line_length=20, max_line_gap=2)
    full = _segments_both(edges, device, **options)[0]
    band = _segments_both(edges, device, thetas=vertical_band(5.0), **options)[0]
    steep = full[np.abs(full[:, 3] - full[:, 1]) > np.abs(full[:, 2] - full[:, 0])]
    assert len(full) == 4 and len(steep) == 2
    assert _as_set(band) == _as_set(steep)


def test_vertical_band_angles():
    degrees = [round(math.degrees(a), 6) for a in vertical_band(5.0).tolist()]
    assert degrees == [0, 1, 2, 3, 4, 5, 175, 176, 177, 178, 179]
    assert vertical_band(0.0).tolist() == [0.0]
    with pytest.raises(ValueError, match="tolerance_deg"):
        vertical_band(90)


def test_bad_input_is_named():
    edges = torch.zeros(1, 1, 8, 8)
    with pytest.raises(ValueError, match="threshold"):
        hough_segments(edges, threshold=0)
    with pytest.raises(ValueError, match="min_line_length"):
        hough_segments(edges, threshold=1, min_line_length=-1)
    with pytest.raises(ValueError, match="max_line_gap"):
        hough_segments(edges, threshold=1, max_line_gap=1.5)
    with pytest.raises(ValueError, match="edges"):
        hough_segments(torch.zeros(8, 8), threshold=1)
    with pytest.raises(ValueError, match="rho"):
        hough_segments(edges, threshold=1, rho=0)
    with pytest.raises(TypeError, match="opencv_end_order"):
        hough_segments(edges, threshold=1, opencv_end_order=1)
