"""hough_lines_probabilistic against the installed cv2.HoughLinesP: the same segments, in the same
order, on random maps, drawn lines, photographs' edges and the twin's edge maps."""

import math

import cv2
import numpy as np
import pytest
import skimage.data
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from budget import examples
from wirenet import paper, reference, synth
from wirenet.ops import filter2d as filter2d_module
from wirenet.ops import hough_probabilistic as hp_module
from wirenet.ops.filter2d import CompiledKernel
from wirenet.ops.hough_probabilistic import HoughLinesProbabilistic, hough_lines_probabilistic, opencv_visit_order

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
#: the implementations compared with cv2 on each device: on a CPU the C++ loop and the tensor replay
METHODS = {"cpu": ["loop", "chunks"], "cuda": ["chunks"]}


def _reference_opencv_hough_lines_p(edges_u8: np.ndarray, *, rho=1.0, theta=math.pi / 180, threshold,
                                    min_line_length=0, max_line_gap=0) -> np.ndarray:
    """What the installed OpenCV says, as (N, 4) int32 (4.x returns (N, 1, 4) or None, 5.x (N, 4))."""
    lines = cv2.HoughLinesP(edges_u8, rho, theta, threshold, minLineLength=min_line_length, maxLineGap=max_line_gap)
    return np.zeros((0, 4), np.int32) if lines is None else lines.reshape(-1, 4).astype(np.int32)


def _assert_equal_to_opencv(edges_u8: np.ndarray, device: str = "cpu", as_float: bool = False, **options) -> int:
    """Each method's function and module on a (B, H, W) uint8 batch, each image against cv2, rows
    in order. Returns the number of segments compared (per method)."""
    batch = torch.from_numpy(edges_u8)[:, None].to(device)
    if as_float:
        batch = batch.float()
    expected = [_reference_opencv_hough_lines_p(edges, **options) for edges in edges_u8]
    for method in METHODS[device]:
        got = hough_lines_probabilistic(batch, method=method, **options)
        from_module = HoughLinesProbabilistic(method=method, **options)(batch)
        assert len(got) == len(from_module) == edges_u8.shape[0]
        for a, b, want in zip(got, from_module, expected):
            assert a.dtype == torch.int32 and a.dim() == 2 and a.shape[1] == 4 and a.device.type == batch.device.type
            assert torch.equal(a, b)
            np.testing.assert_array_equal(a.cpu().numpy(), want, err_msg=f"method={method}")
    return sum(len(want) for want in expected)


@st.composite
def _edge_maps(draw):
    """One to three maps: random sparse or dense pixels, plus lines at any angle (cv2.line),
    sometimes with holes; rho and theta off OpenCV's usual 1 px and 1 degree too."""
    count, height, width = draw(st.integers(1, 3)), draw(st.integers(1, 80)), draw(st.integers(1, 80))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    maps = (rng.random((count, height, width)) < draw(st.sampled_from([0.0, 0.01, 0.05, 0.2, 0.5]))) * 255
    maps = maps.astype(np.uint8)
    for edges in maps:
        for _ in range(draw(st.integers(0, 4))):
            p, q = rng.integers(0, [width, height], 2), rng.integers(0, [width, height], 2)
            cv2.line(edges, (int(p[0]), int(p[1])), (int(q[0]), int(q[1])), 255)
        if draw(st.booleans()):
            edges[rng.random(edges.shape) < 0.1] = 0
    options = dict(rho=draw(st.sampled_from([1.0, 1.0, 0.5, 1.5, 2.0])),
                   theta=draw(st.sampled_from([math.pi / 180, math.pi / 180, math.pi / 90, 0.01, 0.003])),
                   threshold=draw(st.integers(0, 30)), min_line_length=draw(st.integers(0, 30)),
                   max_line_gap=draw(st.integers(0, 6)))
    return maps, options


@settings(max_examples=examples(40), deadline=None)
@given(case=_edge_maps(), as_float=st.booleans())
def test_equals_opencv_on_random_maps(case, as_float):
    maps, options = case
    _assert_equal_to_opencv(maps, as_float=as_float, **options)


def _opencv_visiting_order(count: int, seed: int) -> list[int]:
    """cv2's visiting order of ``count`` points: isolated points in distinct columns at threshold 1
    make cv2 emit one point segment per visit, so its output order is its visiting order."""
    rng = np.random.default_rng(seed)
    width = 4 * count
    columns = rng.permutation(width // 2)[:count] * 2
    rows = rng.integers(0, 40, count)
    edges = np.zeros((40, width), np.uint8)
    edges[rows, columns] = 255
    listed = np.flatnonzero(edges.ravel())  # row-major, as OpenCV lists them
    visited = _reference_opencv_hough_lines_p(edges, threshold=1)
    assert len(visited) == count and (visited[:, 0] == visited[:, 2]).all() and (visited[:, 1] == visited[:, 3]).all()
    position = {int(p): k for k, p in enumerate(listed)}
    return [position[int(y) * width + int(x)] for x, y in visited[:, :2]]


def _reference_sequential_moves(drawn: list[int]) -> list[int]:
    """OpenCV's loop as written: take the drawn point, move the last remaining one into its place."""
    remaining, order, n = list(range(len(drawn))), [], len(drawn)
    for k, index in enumerate(drawn):
        order.append(remaining[index])
        remaining[index] = remaining[n - 1 - k]
    return order


@settings(max_examples=examples(60), deadline=None)
@given(data=st.data(), n=st.integers(0, 200), kind=st.sampled_from(["random", "zeros", "chain", "last"]))
def test_drawn_order_equals_the_sequential_moves(data, n, kind):
    """The pointer-jumping form against the loop, on random draws and on the draws that make the
    longest chains (each step reads the position the next one moves from) or none."""
    if kind == "random":
        drawn = [data.draw(st.integers(0, n - 1 - k)) for k in range(n)]
    else:
        drawn = [{"zeros": 0, "chain": max(n - 2 - k, 0), "last": n - 1 - k}[kind] for k in range(n)]
    assert hp_module._drawn_order(torch.tensor(drawn, dtype=torch.long)).tolist() == _reference_sequential_moves(drawn)


def test_visiting_order_is_opencvs():
    # in an order that makes the cached generator outputs grow, then serve a shorter count
    for count, seed in ((300, 3), (2500, 4), (7, 5), (1, 6)):
        expected = _opencv_visiting_order(count, seed)
        assert sorted(expected) == list(range(count))
        assert opencv_visit_order(count).tolist() == expected
    assert opencv_visit_order(0).tolist() == []


@pytest.mark.parametrize("name", ["camera", "coins", "text", "astronaut", "page"])
def test_equals_opencv_on_photographs(name):
    image = getattr(skimage.data, name)()
    image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    edges = cv2.Canny(np.ascontiguousarray(image), 50, 150)
    compared = _assert_equal_to_opencv(edges[None], threshold=30, min_line_length=20, max_line_gap=3)
    assert compared > 20  # the photographs hold many segments: the comparison is not vacuous


@pytest.mark.parametrize("preset", paper.METHODS)
def test_equals_opencv_on_the_twins_edge_maps(preset):
    """The paper's HoughLinesP parameters on the edges the reference pipeline feeds it, 800 x 600."""
    maps, compared = [], 0
    for view in paper.VIEWS:
        image = synth.render_frame(view, 1 + paper.VIEWS.index(view), 40, scale=0.2, seed=77)[0]
        params = reference.paper_params(preset, view).for_width(image.shape[1])
        edges = cv2.Canny(reference.preprocess(image, params), params.canny_low, params.canny_high)
        compared += _assert_equal_to_opencv(edges[None], rho=params.hough_rho, theta=params.hough_theta,
                                            threshold=params.hough_threshold, min_line_length=params.min_line_length,
                                            max_line_gap=params.max_line_gap)
        maps.append(edges)
    assert compared > 0


@pytest.mark.slow
@pytest.mark.parametrize("view", paper.VIEWS)
def test_equals_opencv_on_full_resolution_twin_frames(view):
    image = synth.render_frame(view, 3, 211, scale=1.0, seed=78)[0]
    for preset in ("gch", "gsch", "gech"):
        params = reference.paper_params(preset, view).for_width(image.shape[1])
        edges = cv2.Canny(reference.preprocess(image, params), params.canny_low, params.canny_high)
        _assert_equal_to_opencv(edges[None], rho=params.hough_rho, theta=params.hough_theta,
                                threshold=params.hough_threshold, min_line_length=params.min_line_length,
                                max_line_gap=params.max_line_gap)


@pytest.mark.slow
def test_compiled_votes_equal_opencv(monkeypatch):
    """The compiled vote kernel (used from 256 k pixels on the CPU), forced on the twin's 800 x 600
    edge maps and compared with cv2; and its votes equal the eager ones on 2.9 M (point, angle)
    pairs, so no product or sum was contracted into an FMA (compiling takes 5-20 s, hence slow)."""
    monkeypatch.setattr(hp_module, "_CELLS_COMPILED", CompiledKernel(hp_module._cells, dynamic=True))
    monkeypatch.setattr(filter2d_module, "COMPILE_MIN_PIXELS", 0)
    compared = 0
    for view in paper.VIEWS:
        image = synth.render_frame(view, 3, 211, scale=0.2, seed=79)[0]
        params = reference.paper_params("gsch", view).for_width(image.shape[1])
        edges = cv2.Canny(reference.preprocess(image, params), params.canny_low, params.canny_high)
        compared += _assert_equal_to_opencv(edges[None], rho=params.hough_rho, theta=params.hough_theta,
                                            threshold=params.hough_threshold, min_line_length=params.min_line_length,
                                            max_line_gap=params.max_line_gap)
    assert hp_module._CELLS_COMPILED.compiled is not None and not hp_module._CELLS_COMPILED.failed
    assert compared > 0
    grid = hp_module._grid(3000, 4000, 1.0, math.pi / 180, torch.device("cpu"))
    generator = torch.Generator().manual_seed(5)
    x = torch.randint(0, 4000, (16_000,), generator=generator).float()
    y = torch.randint(0, 3000, (16_000,), generator=generator).float()
    base = torch.arange(grid.num_angle, dtype=torch.int32) * grid.num_rho
    eager = hp_module._cells(x, y, grid.tab_cos, grid.tab_sin, base)
    assert torch.equal(hp_module._CELLS_COMPILED(x, y, grid.tab_cos, grid.tab_sin, base), eager)


@pytest.mark.parametrize("device,method", [(d, m) for d in DEVICES for m in METHODS[d]])
@pytest.mark.parametrize("group_votes", [None, 1])
@pytest.mark.parametrize("threads", [1, 2])
def test_batches_are_independent(device, method, group_votes, threads, monkeypatch):
    """Images replayed together (the default) or one at a time (a vote budget of 1), and the
    loop's images shared out between threads, give what each gives alone, an empty map included."""
    if group_votes is not None:
        monkeypatch.setattr(hp_module, "_PAIRS_PER_GROUP", group_votes)
    monkeypatch.setattr(torch, "get_num_threads", lambda: threads)
    rng = np.random.default_rng(5)
    maps = ((rng.random((5, 50, 70)) < 0.08) * 255).astype(np.uint8)
    cv2.line(maps[1], (3, 2), (60, 45), 255)
    maps[2] = 0
    options = dict(threshold=6, min_line_length=8, max_line_gap=2, method=method)
    together = hough_lines_probabilistic(torch.from_numpy(maps)[:, None].to(device), **options)
    for edges, segments in zip(maps, together):
        alone = hough_lines_probabilistic(torch.from_numpy(edges)[None, None].to(device), **options)[0]
        assert torch.equal(segments, alone)
    assert together[2].shape == (0, 4)
    assert sum(len(s) for s in together) > 2


def test_auto_takes_the_loop_on_a_cpu_and_the_chunks_without_it(monkeypatch):
    """``method="auto"`` runs the C++ loop for CPU tensors, and the tensor replay where the loop
    is turned off (``WIRENET_NATIVE=0``), with the same segments; ``"loop"`` then says why not."""
    replays = []
    replay = hp_module._replay
    monkeypatch.setattr(hp_module, "_replay", lambda *args: replays.append(1) or replay(*args))
    edges = np.zeros((1, 60, 80), np.uint8)
    cv2.line(edges[0], (5, 55), (70, 3), 255)
    cv2.line(edges[0], (40, 0), (41, 59), 255)
    batch, options = torch.from_numpy(edges)[:, None], dict(threshold=15, min_line_length=10, max_line_gap=1)
    with_loop = hough_lines_probabilistic(batch, **options)[0]
    assert replays == [] and len(with_loop) >= 2
    monkeypatch.setenv("WIRENET_NATIVE", "0")
    assert torch.equal(hough_lines_probabilistic(batch, **options)[0], with_loop) and replays == [1]
    with pytest.raises(RuntimeError, match="WIRENET_NATIVE"):
        hough_lines_probabilistic(batch, method="loop", **options)


def test_a_loop_that_cannot_be_built_warns_once_and_names_the_reason(monkeypatch, tmp_path):
    from wirenet.ops import _native

    monkeypatch.setattr(_native, "_SOURCES", tmp_path)  # no such source there
    monkeypatch.setattr(_native, "_BUILT", {})
    monkeypatch.setattr(_native, "_FAILED", {})
    with pytest.warns(RuntimeWarning, match="could not build its C[+][+] loop 'hough_lines_p'"):
        assert not _native.native_available("hough_lines_p")
    with pytest.raises(RuntimeError, match="could not be built"):
        _native.native_module("hough_lines_p")  # the same failure, without building again or a warning


def test_the_loop_names_bad_buffers():
    from wirenet.ops._native import native_module

    loop = native_module("hough_lines_p")
    tables = np.ones(2, np.float32), np.ones(2, np.float32)
    with pytest.raises(ValueError, match="edges must be a 3-d buffer of format 'B'"):
        loop.hough_lines_p(np.zeros((1, 4, 4), np.float64), *tables, 9, 1, 0, 0, 1)
    with pytest.raises(ValueError, match="C-contiguous"):
        loop.hough_lines_p(np.zeros((1, 4, 8), np.uint8)[:, :, ::2], *tables, 9, 1, 0, 0, 1)
    with pytest.raises(ValueError, match="fewer than 2[*][*]31 cells"):
        loop.hough_lines_p(np.zeros((1, 4, 4), np.uint8), *tables, 2**30 + 1, 1, 0, 0, 1)


def test_long_walks_equal_opencv():
    """Walks that go on past each round of steps (32, 128, 512, then across the image), at
    several angles and with gaps, in one batch with a map that has nothing to walk."""
    maps = np.zeros((3, 120, 1300), np.uint8)
    rng = np.random.default_rng(11)
    for length, row in ((100, 10), (400, 30), (1000, 50), (1290, 70)):
        maps[0, row, 5:5 + length] = 255
    for (x1, y1), (x2, y2) in (((0, 0), (1299, 119)), ((20, 119), (900, 3)), ((600, 0), (640, 119))):
        cv2.line(maps[1], (x1, y1), (x2, y2), 255)
    maps[:2][rng.random((2, 120, 1300)) < 0.05] = 0  # gaps shorter and longer than max_line_gap
    maps[:2][rng.random((2, 120, 1300)) < 0.002] = 255
    compared = _assert_equal_to_opencv(maps, threshold=20, min_line_length=30, max_line_gap=2)
    assert compared >= 6


def test_counts_beyond_16_bits_equal_opencv():
    """A cell past int16's range: the loop's 16-bit accumulator, which it takes where no cell can
    leave that range, must give way to 32 bits. A 40,000-pixel row reaches 35,000 votes in one
    cell before any walk starts."""
    row = np.full((1, 1, 40_000), 255, np.uint8)
    row[0, 0, 20_000:20_004] = 0  # a gap the walk must bridge
    assert _assert_equal_to_opencv(row, threshold=35_000, max_line_gap=5) == 1


@pytest.mark.parametrize("kwargs,match", [
    ({"rho": 0.0}, "rho"), ({"rho": float("nan")}, "rho"), ({"theta": -1.0}, "theta"), ({"theta": 7.0}, "theta"),
    ({"threshold": 2.5}, "threshold"), ({"threshold": True}, "threshold"), ({"threshold": -1}, "threshold"),
    ({"min_line_length": -1}, "min_line_length"), ({"max_line_gap": 1.5}, "max_line_gap"),
])
def test_bad_arguments_are_named(kwargs, match):
    options = {"threshold": 5} | kwargs
    with pytest.raises(ValueError, match=match):
        hough_lines_probabilistic(torch.zeros(1, 1, 8, 8), **options)


def test_bad_methods_are_named():
    with pytest.raises(ValueError, match="method must be"):
        hough_lines_probabilistic(torch.zeros(1, 1, 8, 8), threshold=5, method="fast")


def test_bad_edge_maps_are_named():
    with pytest.raises(ValueError, match="edges"):
        hough_lines_probabilistic(torch.zeros(8, 8), threshold=5)
    with pytest.raises(ValueError, match="edges"):
        hough_lines_probabilistic(torch.full((1, 1, 4, 4), float("nan")), threshold=5)
    with pytest.raises(ValueError, match="count"):
        opencv_visit_order(-1)
