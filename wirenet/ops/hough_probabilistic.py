"""``cv2.HoughLinesP`` bit for bit: OpenCV's sequential randomised algorithm, replayed in tensor chunks.

:func:`hough_lines_probabilistic` returns the segments ``cv2.HoughLinesP`` returns, in its order,
for every image of a batch. OpenCV's algorithm looks random but is a pure function of the edge
map: each call seeds a fresh multiply-with-carry generator with ``2**64 - 1`` and draws the edge
points from it, so the visiting order depends only on the number of edge points. This module
computes that order, then runs OpenCV's state machine over it (votes, walks, cleared pixels,
removed votes) with tensor operations on chunks of points, checking that no walk of a chunk could
have changed what a later point of it did and going on from the first point it could have.

For a faster deterministic algorithm with the same parameters (not bit-exact) see
:func:`wirenet.ops.segments.hough_segments`.

Example:
    >>> import cv2, numpy as np
    >>> edges = np.zeros((60, 80), np.uint8)
    >>> edges[5:55, 12] = 255
    >>> _ = cv2.line(edges, (20, 50), (75, 10), 255)
    >>> ours = hough_lines_probabilistic(torch.from_numpy(edges)[None, None], threshold=20,
    ...                                  min_line_length=15, max_line_gap=2)[0]
    >>> ours.tolist() == cv2.HoughLinesP(edges, 1, np.pi / 180, 20, minLineLength=15, maxLineGap=2).tolist()
    True
"""

from __future__ import annotations

import math
import threading
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from wirenet.ops._checks import check_image_batch
from wirenet.ops._sparse import flat_nonzero
from wirenet.ops.filter2d import CompiledKernel, use_compiled

__all__ = ["hough_lines_probabilistic", "HoughLinesProbabilistic", "opencv_visit_order"]

_RNG_MULTIPLIER = 4164903690  # OpenCV's CV_RNG_COEFF
_LOW32 = 0xFFFFFFFF
_SHIFT = 16  # the walk's fixed point: 16.16
#: chunk sizes, in points: a chunk grows while its points do not interact and shrinks when they do.
_FIRST_CHUNK, _MIN_CHUNK, _MAX_CHUNK = 512, 32, 16384
#: steps of a walk computed at first (at least min_line_length + max_line_gap + 2).
_FIRST_STEPS = 32
#: (point, angle) votes computed at a time when finding the cells that can reach the threshold.
_PAIRS_PER_CHUNK = 1 << 22


class _Grid(NamedTuple):
    num_angle: int
    num_rho: int
    tab_cos: torch.Tensor  # (Θ,) float32, cos(n theta) / rho
    tab_sin: torch.Tensor  # (Θ,) float32, sin(n theta) / rho


def _grid(height: int, width: int, rho: float, theta: float, device: torch.device) -> _Grid:
    # HoughLinesProbabilistic takes rho and theta as float, so its arithmetic starts from float32 values.
    rho32, theta32 = np.float32(rho), np.float32(theta)
    irho = np.float32(1) / rho32
    num_angle = round(math.pi / float(theta32))  # cvRound(CV_PI / theta), in double
    num_rho = round(float(np.float32((width + height) * 2 + 1) / rho32))  # int / float: a float32 quotient
    if num_angle < 1:
        raise ValueError(f"theta must be at most about 2 pi (OpenCV's grid needs one angle), got {theta!r}")
    # (float)(cos((double)n * theta) * irho), with the C library's cos, as OpenCV computes it
    cos = [math.cos(n * float(theta32)) * float(irho) for n in range(num_angle)]
    sin = [math.sin(n * float(theta32)) * float(irho) for n in range(num_angle)]
    return _Grid(num_angle, num_rho, torch.tensor(cos, dtype=torch.float32, device=device),
                 torch.tensor(sin, dtype=torch.float32, device=device))


#: The generator's outputs ``next()``, in order: they do not depend on the count, so they are
#: drawn once per process and extended when a larger edge map needs more.
_DRAWS = np.zeros(0, np.uint64)
_STATE = (1 << 64) - 1


_DRAWS_LOCK = threading.Lock()  # the draws and the state they end at change together


def _generator_outputs(count: int) -> np.ndarray:
    global _DRAWS, _STATE
    with _DRAWS_LOCK:
        if _DRAWS.size < count:
            more = [0] * (max(count, 2 * _DRAWS.size) - _DRAWS.size)
            state, multiplier, low32 = _STATE, _RNG_MULTIPLIER, _LOW32
            for k in range(len(more)):
                state = (state & low32) * multiplier + (state >> 32)
                more[k] = state & low32
            _DRAWS, _STATE = np.concatenate([_DRAWS, np.asarray(more, np.uint64)]), state
        return _DRAWS[:count]


def opencv_visit_order(count: int) -> torch.Tensor:
    """The order in which ``cv2.HoughLinesP`` visits ``count`` edge points.

    OpenCV lists the edge points row by row, then draws ``idx = rng.uniform(0, remaining)`` and
    moves the last remaining point into the drawn one's place, with a generator seeded
    ``2**64 - 1``: ``state = (state mod 2**32) * 4164903690 + state div 2**32``, ``next() =
    state mod 2**32``, ``uniform(0, n) = next() mod n``. The order depends on ``count`` alone.

    Returns:
        ``(count,)`` int64: entry ``k`` is the row-major index of the edge point visited ``k``-th.

    Example:
        >>> opencv_visit_order(6).tolist()
        [3, 4, 0, 5, 1, 2]
    """
    if isinstance(count, bool) or not isinstance(count, int) or count < 0:
        raise ValueError(f"count must be an integer >= 0, got {count!r}")
    drawn = (_generator_outputs(count) % np.arange(count, 0, -1, dtype=np.uint64)).astype(np.int64)
    return _drawn_order(torch.from_numpy(drawn))


def _drawn_order(drawn: torch.Tensor) -> torch.Tensor:
    """``order[k] = remaining[d_k]; remaining[d_k] = remaining[n - 1 - k]`` for ``k = 0 .. n - 1``
    (``remaining`` starting as ``0 .. n - 1``), without the sequential loop.

    Step ``t`` reads position ``d_t`` and overwrites it with what position ``m_t = n - 1 - t``
    held then; ``m_t`` is never read again. So the value at position ``p`` before step ``s`` is
    ``p`` if no earlier step wrote ``p``, else the value at ``m_w`` before step ``w``, ``w`` the
    last such writer: a chain through earlier steps, which pointer jumping resolves for all
    steps at once in ``log2`` of its length rounds. (``order`` is the Durstenfeld shuffle of
    ``0 .. n - 1`` by the draws, reversed.)
    """
    n = drawn.numel()
    if n == 0:
        return drawn.long()
    step = torch.arange(n)
    last = n - 1 - step
    writes = torch.sort(drawn * n + step).values  # (position, step) of every write, in order

    def last_writer(position: torch.Tensor) -> torch.Tensor:
        # the last step before ``step`` that wrote ``position``, or -1
        index = torch.searchsorted(writes, position * n + step) - 1
        key = writes[index.clamp(min=0)]
        return torch.where((index >= 0) & (key // n == position), key % n, -1)

    read_from = last_writer(drawn)  # what step k reads came from ...
    parent = last_writer(last)  # ... and what step t moved came from
    parent = torch.where(parent >= 0, parent, step)
    while True:
        grand = parent[parent]
        if torch.equal(grand, parent):
            break
        parent = grand
    moved = last[parent]  # what each step moved into the position it read
    return torch.where(read_from >= 0, moved[read_from.clamp(min=0)], drawn)


class _Walks(NamedTuple):
    ends: torch.Tensor  # (E, 2, 2) int64: per walk and direction the end's (x, y)
    walk: torch.Tensor  # (M,) int64: the walk each cleared pixel belongs to
    pixel: torch.Tensor  # (M,) int64: flat index of the pixel (edge pixels between the two ends)
    unfinished: torch.Tensor | None  # (E,) bool: a direction did not stop within the steps computed


def _walks(mask: torch.Tensor, height: int, width: int, x: torch.Tensor, y: torch.Tensor,
           tab_a: torch.Tensor, tab_b: torch.Tensor, max_line_gap: int, steps: int) -> _Walks:
    """OpenCV's two walks from points ``(x, y)`` along direction ``(a, b) = (-sin, cos)`` (float32),
    in 16.16 fixed point, over ``mask`` as it is now: where each stops, and the edge pixels it
    clears (those from the point to the last edge pixel before the stop, in both directions)."""
    device = x.device
    flat_step = tab_a.abs() > tab_b.abs()  # OpenCV's xflag: one column per step
    one = torch.ones_like(x)
    # the minor axis' increment, cvRound(b * 2**16 / |a|) in float32 (the other denominator is unused)
    minor = torch.where(flat_step, tab_b, tab_a) * float(1 << _SHIFT) / torch.where(flat_step, tab_a, tab_b).abs()
    minor = torch.round(minor).long()
    dx = torch.where(flat_step, torch.where(tab_a > 0, one, -one), minor)
    dy = torch.where(flat_step, minor, torch.where(tab_b > 0, one, -one))
    half = 1 << (_SHIFT - 1)
    x0 = torch.where(flat_step, x, (x << _SHIFT) + half)
    y0 = torch.where(flat_step, (y << _SHIFT) + half, y)
    t = torch.arange(steps, device=device)
    sign = torch.tensor([1, -1], device=device)
    tt = (sign[:, None] * t[None, :])[None]  # (1, 2, T)
    fx = x0[:, None, None] + tt * dx[:, None, None]
    fy = y0[:, None, None] + tt * dy[:, None, None]
    fs = flat_step[:, None, None]
    px = torch.where(fs, fx, fx >> _SHIFT)
    py = torch.where(fs, fy >> _SHIFT, fy)
    inside = (px >= 0) & (px < width) & (py >= 0) & (py < height)
    pixel = torch.where(inside, py * width + px, torch.zeros_like(px))
    edge = mask[pixel] & inside
    # the walk reads step t unless it left the image; it stops there, or after max_line_gap + 1
    # empty steps in a row; its end is the last edge pixel before the stop
    last_edge = torch.cummax(torch.where(edge, t, torch.full_like(t, -1)), dim=-1).values
    stop = ~inside | (t - last_edge > max_line_gap)
    stopped = stop.any(dim=-1)
    stop_at = torch.where(stopped, stop.to(torch.int8).argmax(dim=-1),
                          torch.full_like(stopped, steps - 1, dtype=torch.long))
    end_t = last_edge.gather(-1, stop_at[..., None])[..., 0]  # (E, 2)
    ends = torch.stack([px.gather(-1, end_t.clamp(min=0)[..., None])[..., 0],
                        py.gather(-1, end_t.clamp(min=0)[..., None])[..., 0]], dim=-1)
    cleared = edge & (t <= end_t[..., None])
    cleared[:, 1, 0] = False  # the point itself is walked in both directions
    walk = torch.nonzero(cleared, as_tuple=True)[0]
    return _Walks(ends, walk, pixel[cleared], ~stopped.all(dim=1))


def _interference_bound(walks: _Walks, events: torch.Tensor, pixel: torch.Tensor, valid: torch.Tensor) -> int:
    """The first chunk position a walk of the chunk would have changed: the point of a walk that
    clears a pixel an earlier walk cleared, or a voting point that an earlier point's walk clears
    (``len(pixel)`` when there is none)."""
    bound = pixel.numel()
    if walks.pixel.numel() == 0:
        return bound
    # sorted by pixel, then walk: a pixel's first entry holds the first walk that clears it
    n_walks = events.numel()
    key = torch.sort(walks.pixel * n_walks + walks.walk).values
    by_pixel, walk_of = key // n_walks, key % n_walks
    repeat = torch.nonzero(by_pixel[1:] == by_pixel[:-1], as_tuple=True)[0]
    if repeat.numel() > 0:
        bound = min(bound, int(events[walk_of[repeat + 1].min()]))
    voters = torch.nonzero(valid, as_tuple=True)[0]
    where = torch.searchsorted(by_pixel, pixel[voters]).clamp(max=by_pixel.numel() - 1)
    hit = torch.nonzero(by_pixel[where] == pixel[voters], as_tuple=True)[0]
    cleared_by = walk_of[where[hit]]
    noticed = voters[hit][events[cleared_by] < voters[hit]]
    if noticed.numel() > 0:
        bound = min(bound, int(noticed.min()))
    return bound


def _live_pairs(points: torch.Tensor, order: torch.Tensor, cells, num_angle: int, num_cells: int,
                threshold: int):
    """The (point, angle) votes that can matter, by visiting order and then angle.

    A cell whose votes from all the edge points stay below ``threshold`` never starts a walk (a
    walk needs ``threshold`` votes, and votes are only ever a subset of them less removals), so
    its votes need not be counted. Returns the points with at least one such vote (indices into
    ``order``), where each one's votes start (``(live + 1,)``, the last entry the total), and per
    vote its angle and its flat cell.

    ``points`` are the edge pixels in row-major order, ``order`` the same pixels in visiting
    order; ``cells(pixels, angles)`` gives the ``(len(angles), len(pixels))`` flat cells.

    The votes are held compactly (int32 cell, int16 angle where it fits: 6 bytes a vote instead
    of 24), since a dense map can have a hundred million of them.
    """
    device = order.device
    step = max(1, _PAIRS_PER_CHUNK // num_angle)
    count = order.numel()
    all_angles = torch.arange(num_angle, device=device)
    # The totals do not depend on the order: counted angle by angle over row-major points, each
    # angle's votes stay in its own row of the accumulator, which keeps the counting in cache.
    total = None
    for start in range(0, count, step):
        counted = torch.bincount(cells(points[start:start + step], all_angles).flatten(), minlength=num_cells)
        total = counted if total is None else total.add_(counted)
    hot_angles = torch.nonzero(total.view(num_angle, -1).amax(dim=1) >= threshold, as_tuple=True)[0]
    hot = total >= threshold if hot_angles.numel() else None
    angle_dtype = torch.int16 if num_angle <= torch.iinfo(torch.int16).max else torch.int32
    votes = torch.zeros(count, dtype=torch.long, device=device)  # live votes per point
    angle, cell = [torch.zeros(0, dtype=angle_dtype, device=device)], [torch.zeros(0, dtype=torch.int32, device=device)]
    # Only the angles with a cell that can reach the threshold are voted again, in visiting order.
    step = max(1, _PAIRS_PER_CHUNK // max(hot_angles.numel(), 1))
    for start in range(0, count if hot_angles.numel() else 0, step):
        c = cells(order[start:start + step], hot_angles).t().contiguous()  # (points, hot angles)
        p, n = torch.nonzero(hot.take(c.long()), as_tuple=True)
        votes[start:start + c.shape[0]] = torch.bincount(p, minlength=c.shape[0])
        angle.append(hot_angles[n].to(angle_dtype))
        cell.append(c[p, n])
    live = torch.nonzero(votes, as_tuple=True)[0]
    first = torch.zeros(live.numel() + 1, dtype=torch.long, device=device)
    torch.cumsum(votes[live], 0, out=first[1:])
    return live, first, torch.cat(angle), torch.cat(cell)


def _cells(x: torch.Tensor, y: torch.Tensor, tab_cos: torch.Tensor, tab_sin: torch.Tensor,
           row_base: torch.Tensor) -> torch.Tensor:
    """OpenCV's float32 vote ``cvRound(x * cos_n + y * sin_n)``, two rounded products and a
    rounded sum, plus the flat offset of the angle's row: ``(angles, points)`` int32."""
    position = tab_cos[:, None] * x[None, :] + tab_sin[:, None] * y[None, :]
    return torch.round(position).to(torch.int32) + row_base[:, None]


#: One pass instead of five over the (angles, points) votes on large maps. Inductor keeps the
#: products and the sum separately rounded (no contraction into FMA, which would move votes
#: across a rounding boundary): tests/test_hough_probabilistic.py checks the compiled path
#: against cv2.
_CELLS_COMPILED = CompiledKernel(_cells, dynamic=True)


def _one_image(edge: torch.Tensor, grid: _Grid, threshold: int, min_line_length: int,
               max_line_gap: int) -> torch.Tensor:
    """``cv2.HoughLinesP`` on one ``(H, W)`` edge map (non-zero = edge): ``(N, 4)`` int32."""
    height, width = edge.shape
    device = edge.device
    empty = torch.zeros(0, 4, dtype=torch.int32, device=device)
    points = flat_nonzero(edge.reshape(-1))  # row-major
    count = points.numel()
    if count == 0:
        return empty
    order = points[opencv_visit_order(count).to(device)]
    num_angle, num_rho = grid.num_angle, grid.num_rho
    # flat accumulator index of angle n's row plus the offset of rho = 0
    row_base = (torch.arange(num_angle, device=device) * num_rho + (num_rho - 1) // 2).to(torch.int32)

    compiled = use_compiled(edge[None, None])

    def cells(flat_pixels: torch.Tensor, angles: torch.Tensor) -> torch.Tensor:
        # (angles, pixels) int32 flat cells
        xf, yf = (flat_pixels % width).to(torch.float32), (flat_pixels // width).to(torch.float32)
        tabs = grid.tab_cos[angles], grid.tab_sin[angles], row_base[angles]
        out = _CELLS_COMPILED(xf, yf, *tabs) if compiled and xf.numel() > 0 else None
        return out if out is not None else _cells(xf, yf, *tabs)

    live, pair_start_t, pair_angle, pair_cell = _live_pairs(points, order, cells, num_angle, num_angle * num_rho,
                                                            max(threshold, 1))
    num_live = live.numel()
    if num_live == 0:
        return empty
    mask = torch.zeros(height * width, dtype=torch.bool, device=device)  # edge points not cleared yet
    mask[points] = True
    live_pixel = order[live]
    pair_start = pair_start_t.tolist()
    live_sorted, live_by_pixel = torch.sort(live_pixel)

    def live_cells_of(flat_pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # the votes that can matter of these pixels (an accepted line takes them out), and the
        # index of the pixel each comes from
        where = torch.searchsorted(live_sorted, flat_pixels).clamp(max=num_live - 1)
        is_live = torch.nonzero(live_sorted[where] == flat_pixels, as_tuple=True)[0]
        rank = live_by_pixel[where[is_live]]
        first, length = pair_start_t[rank], pair_start_t[rank + 1] - pair_start_t[rank]
        offsets = torch.cumsum(length, 0) - length
        within = torch.arange(int(length.sum()), device=device) - torch.repeat_interleave(offsets, length)
        return (pair_cell[torch.repeat_interleave(first, length) + within].long(),
                torch.repeat_interleave(is_live, length))

    acc = torch.zeros(num_angle * num_rho, dtype=torch.int32, device=device)
    lines: list[torch.Tensor] = []
    full_steps = max(height, width) + 1  # a walk leaves the image within this many steps
    short_steps = max(min_line_length + max_line_gap + 2, _FIRST_STEPS)
    position, chunk = 0, _FIRST_CHUNK
    while position < num_live:
        stop = min(position + chunk, num_live)
        pixel = live_pixel[position:stop]
        valid = mask[pixel]
        pairs = slice(pair_start[position], pair_start[stop])
        # the pair's point, within the chunk
        local = torch.repeat_interleave(torch.arange(stop - position, device=device),
                                        pair_start_t[position + 1:stop + 1] - pair_start_t[position:stop])
        keep = torch.nonzero(valid[local], as_tuple=True)[0]
        if keep.numel() == 0:
            position = stop
            continue
        local, angle, flat = local[keep], pair_angle[pairs][keep].long(), pair_cell[pairs][keep].long()
        acc.index_add_(0, flat, torch.ones_like(flat, dtype=torch.int32))  # every vote, for now
        after = acc.take(flat)
        hot = torch.nonzero(after >= threshold, as_tuple=True)[0]
        n_points = stop - position
        if hot.numel() == 0:  # no point of the chunk reaches the threshold: it is done
            position = stop
            chunk = min(2 * chunk, _MAX_CHUNK)
            continue
        # A point sees the chunk's earlier votes, not its later ones: in a cell that reaches the
        # threshold, take off the votes of the pairs after it (pairs are in visiting order).
        hot_cells, by_cell = torch.sort(flat[hot], stable=True)
        n_hot = hot.numel()
        index = torch.arange(n_hot, device=device)
        is_last = torch.ones(n_hot, dtype=torch.bool, device=device)
        is_last[:-1] = hot_cells[1:] != hot_cells[:-1]
        group_end = torch.where(is_last, index, torch.full_like(index, n_hot))
        group_end = torch.flip(torch.cummin(torch.flip(group_end, [0]), 0).values, [0])
        later = torch.empty_like(index)
        later[by_cell] = group_end - index
        value = torch.full_like(flat, threshold - 1)
        value[hot] = after[hot].long() - later
        floor = torch.full((n_points,), threshold - 1, dtype=torch.long, device=device)
        best = floor.scatter_reduce(0, local, value, "amax")
        events = torch.nonzero(best >= threshold, as_tuple=True)[0]  # chunk positions, in order
        if events.numel() == 0:
            position = stop
            chunk = min(2 * chunk, _MAX_CHUNK)
            continue
        # OpenCV keeps the first angle with the most votes (pairs are by angle within a point)
        is_best = torch.nonzero((value == best[local]) & (value >= threshold), as_tuple=True)[0]
        first = torch.full((n_points,), flat.numel(), dtype=torch.long, device=device)
        first.scatter_reduce_(0, local[is_best], is_best, "amin")
        walk_angle = angle[first[events]]
        start = pixel[events]
        # The chunk's speculation holds for its points before the first one that a walk of the
        # chunk would have changed: a walk that shares a cleared pixel with an earlier walk (it
        # would have stopped elsewhere), a point cleared by the walk of an earlier point (it would
        # not have voted), a point that walks on a cell whose votes an earlier accepted line took.
        # A walk that goes on for min_line_length + max_line_gap + 2 steps is accepted (it has an
        # end that far): walk that far first, then in full the walks that went on, up to the bound.
        walks = _walks(mask, height, width, start % width, start // width, -grid.tab_sin[walk_angle],
                       grid.tab_cos[walk_angle], max_line_gap, min(short_steps, full_steps))
        bound = _interference_bound(walks, events, pixel, valid)
        longer = torch.nonzero(walks.unfinished & (events < bound), as_tuple=True)[0]
        if longer.numel() > 0:
            full = _walks(mask, height, width, start[longer] % width, start[longer] // width,
                          -grid.tab_sin[walk_angle[longer]], grid.tab_cos[walk_angle[longer]], max_line_gap,
                          full_steps)
            ends = walks.ends.clone()
            ends[longer] = full.ends
            short = ~walks.unfinished[walks.walk]
            walks = _Walks(ends, torch.cat([walks.walk[short], longer[full.walk]]),
                           torch.cat([walks.pixel[short], full.pixel]), None)
            bound = min(bound, _interference_bound(walks, events, pixel, valid))
        extent = (walks.ends[:, 1] - walks.ends[:, 0]).abs().amax(dim=1)
        accepted = torch.nonzero((extent >= min_line_length) & (events < bound), as_tuple=True)[0]
        removed = None
        if accepted.numel() > 0:
            # the votes the accepted lines take out, and the first event after a line that has a
            # vote within reach of the threshold in one of those cells
            on_line = torch.isin(walks.walk, accepted)
            removed, source = live_cells_of(walks.pixel[on_line])
            line_of = walks.walk[on_line][source]
            n_walks = events.numel()
            key = torch.sort(removed * n_walks + line_of).values
            by_cell, first_line = key // n_walks, key % n_walks
            hot_of_event = hot[torch.isin(local[hot], events)]
            where = torch.searchsorted(by_cell, flat[hot_of_event]).clamp(max=by_cell.numel() - 1)
            hit = torch.nonzero(by_cell[where] == flat[hot_of_event], as_tuple=True)[0]
            point = local[hot_of_event[hit]]
            changed = point[events[first_line[where[hit]]] < point]
            if changed.numel() > 0:
                bound = min(bound, int(changed.min()))
                keep_lines = events[line_of] < bound
                removed = removed[keep_lines]
                accepted = accepted[events[accepted] < bound]
        if bound < n_points:
            undone = flat[local >= bound]
            acc.index_add_(0, undone, torch.full_like(undone, -1, dtype=torch.int32))
            mask[walks.pixel[events[walks.walk] < bound]] = False
            chunk = min(max(2 * bound, chunk // 2, _MIN_CHUNK), _MAX_CHUNK)
        else:
            mask[walks.pixel] = False
            chunk = min(2 * chunk, _MAX_CHUNK)
        position += bound
        if removed is not None and removed.numel() > 0:
            acc.index_add_(0, removed, torch.full_like(removed, -1, dtype=torch.int32))
        for line in accepted.tolist():
            end = walks.ends[line]
            lines.append(torch.stack([end[0, 0], end[0, 1], end[1, 0], end[1, 1]]))
    if not lines:
        return empty
    return torch.stack(lines).to(torch.int32)


def hough_lines_probabilistic(edges: torch.Tensor, *, rho: float = 1.0, theta: float = math.pi / 180,
                              threshold: int, min_line_length: int = 0, max_line_gap: int = 0) -> list[torch.Tensor]:
    """``cv2.HoughLinesP`` on each image of a batch, bit for bit.

    Args:
        edges: ``(B, 1, H, W)`` edge map; non-zero pixels are edge points (any real dtype).
        rho: ρ resolution in pixels (> 0).
        theta: θ resolution in radians (> 0).
        threshold: a point starts a walk once its line has this many votes (an integer >= 0).
        min_line_length: a walked segment is kept when ``|x2 - x1|`` or ``|y2 - y1|`` is at
            least this (an integer >= 0; ``cv2.HoughLinesP`` rounds its ``minLineLength``).
        max_line_gap: a walk goes on over at most this many empty steps (an integer >= 0).

    Returns:
        Per image an ``(N, 4)`` int32 tensor ``x1, y1, x2, y2`` on ``edges``' device: the rows of
        ``cv2.HoughLinesP``'s result, in its order.

    Raises:
        TypeError, ValueError: a bad edge map or parameters out of range (named in the message).

    Notes:
        OpenCV's algorithm (``modules/imgproc/src/hough.cpp``, ``HoughLinesProbabilistic``):
        visit the edge points in the order of :func:`opencv_visit_order`; skip a point an earlier
        walk cleared; else vote it into the ``(Θ, R)`` accumulator (``numangle = round(pi /
        theta)``, ``numrho = round((2 (W + H) + 1) / rho)``, tables ``float(cos(n theta) / rho)``)
        and find its first angle with the most votes. At ``threshold`` votes or more, walk from
        the point both ways along that line in 16.16 fixed point, each way until the image border
        or more than ``max_line_gap`` empty steps; clear the edge pixels walked up to each end,
        and if the ends are ``min_line_length`` apart along x or y, emit the segment and take the
        cleared pixels' votes out of the accumulator (also those of pixels not yet visited).

        Only votes that can matter are counted: a cell that all the edge points together bring
        to fewer than ``threshold`` votes never starts a walk, so its votes are skipped (found
        with one vote of every edge point first). Then chunks of points are processed at once:
        all the valid points of a chunk vote, each seeing the votes of the chunk's points before
        it (a sort by cell); the points reaching ``threshold`` walk in parallel over the mask as
        it was at the chunk's start (first as far as an accepted walk must go, then in full where
        a walk went on). That is OpenCV's result for the chunk's points before the first one that
        an earlier walk of the chunk would have changed: a walk clearing a pixel that an earlier
        walk cleared, a voting point cleared by an earlier walk, or a walking point with a vote
        in a cell whose votes an earlier accepted line took out. The chunk is committed up to
        there, and processing goes on from that point. Chunks grow while they hold and shrink
        when they do not.

        Cost, measured on the twin's 4000 x 3000 edge maps with the paper's parameters (2 CPU
        threads, median of 9; ``cv2.HoughLinesP`` in brackets): 4.3 k edge points and 7 segments
        57 ms, 13.7 k points and 11 segments 78 ms (10-17 ms), 36.7 k points and 9 segments
        124 ms (29 ms), 50 k points and 85 segments 267 ms (42 ms); FFT high-pass maps of a
        cluttered view, 130-200 k points of which most start a walk, several seconds (0.2 s).
        It is sequential where OpenCV is: about one chunk per accepted segment, and more where
        rejected walks touch each other. The pruning votes are counted angle by angle over
        row-major points (each angle's accumulator row stays in cache), in one compiled pass on
        large CPU maps, and voted again in visiting order only for the angles with a cell at the
        threshold. The visiting order takes 8 ms for 36.7 k points, 0.4 s for a million (twice as
        fast as the sequential loop).
        For speed with the same parameters, see :func:`wirenet.ops.segments.hough_segments`.

    Example:
        >>> edges = torch.zeros(1, 1, 40, 40)
        >>> edges[0, 0, 2:38, 20] = 255
        >>> hough_lines_probabilistic(edges, threshold=10, min_line_length=20)[0].tolist()
        [[20, 37, 20, 2]]
    """
    check_image_batch(edges, "edges")
    for name, value, minimum in (("threshold", threshold, 0), ("min_line_length", min_line_length, 0),
                                 ("max_line_gap", max_line_gap, 0)):
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    for name, value in (("rho", rho), ("theta", theta)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    _, _, height, width = edges.shape
    grid = _grid(height, width, rho, theta, edges.device)
    with torch.no_grad():
        return [_one_image(image[0], grid, threshold, min_line_length, max_line_gap) for image in edges]


class HoughLinesProbabilistic(nn.Module):
    """Module form of :func:`hough_lines_probabilistic` (no learnable parameters; holds the options).

    Example:
        >>> layer = HoughLinesProbabilistic(threshold=10, min_line_length=20, max_line_gap=2)
        >>> edges = torch.zeros(1, 1, 40, 40); edges[0, 0, :, 20] = 255
        >>> layer(edges)[0].tolist()
        [[20, 39, 20, 0]]
    """

    def __init__(self, *, threshold: int, min_line_length: int = 0, max_line_gap: int = 0, rho: float = 1.0,
                 theta: float = math.pi / 180) -> None:
        super().__init__()
        self.options = dict(threshold=threshold, min_line_length=min_line_length, max_line_gap=max_line_gap,
                            rho=rho, theta=theta)

    def forward(self, edges: torch.Tensor) -> list[torch.Tensor]:
        return hough_lines_probabilistic(edges, **self.options)

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.options.items())

