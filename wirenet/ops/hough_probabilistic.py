"""``cv2.HoughLinesP`` bit for bit: OpenCV's sequential randomised algorithm, as a loop or in tensor chunks.

:func:`hough_lines_probabilistic` returns the segments ``cv2.HoughLinesP`` returns, in its order,
for every image of a batch. OpenCV's algorithm looks random but is a pure function of the edge
map: each call seeds a fresh multiply-with-carry generator with ``2**64 - 1`` and draws the edge
points from it, so the visiting order depends only on the number of edge points. This module
computes that order, then runs OpenCV's state machine over it (votes, walks, cleared pixels,
removed votes) in one of two ways:

* ``method="loop"``: point by point, as OpenCV does, in wirenet's C++
  (``wirenet/ops/csrc/hough_lines_p.cpp``, built on first use, see :mod:`wirenet.ops._native`),
  for CPU tensors, the images of a batch shared out between the threads;
* ``method="chunks"``: with tensor operations on chunks of points (any device), checking that no
  walk of a chunk could have changed what a later point of it did and going on from the first
  point it could have.

``"auto"`` (the default) takes the loop on a CPU where it can be built. Every call is sequential
where OpenCV's is; the loop pays nothing per step, the chunks some hundred small operations.

For a faster deterministic algorithm with the same parameters (not bit-exact) see
:func:`wirenet.ops.segments.hough_segments`.

Example:
    >>> import cv2, numpy as np
    >>> edges = np.zeros((60, 80), np.uint8)
    >>> edges[5:55, 12] = 255
    >>> _ = cv2.line(edges, (20, 50), (75, 10), 255)
    >>> ours = hough_lines_probabilistic(torch.from_numpy(edges)[None, None], threshold=20,
    ...                                  min_line_length=15, max_line_gap=2)[0]
    >>> theirs = cv2.HoughLinesP(edges, 1, np.pi / 180, 20, minLineLength=15, maxLineGap=2)
    >>> ours.tolist() == theirs.reshape(-1, 4).tolist()  # OpenCV 4.x returns (N, 1, 4), 5 (N, 4)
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
from wirenet.ops._native import native_available, native_module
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
#: votes of the images replayed together at most (6 bytes each; a dense map can have 100 M).
_PAIRS_PER_GROUP = 1 << 25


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
    ends: torch.Tensor  # (E, 2, 2) int64: per walk and direction the end's (x, y), in its image
    walk: torch.Tensor  # (M,) int64: the walk each cleared pixel belongs to
    pixel: torch.Tensor  # (M,) int64: flat index of the pixel in the batch's mask (edge pixels between the two ends)
    unfinished: torch.Tensor | None  # (E,) bool: a direction did not stop within the steps computed


def _walks(mask: torch.Tensor, height: int, width: int, x: torch.Tensor, y: torch.Tensor, base: torch.Tensor,
           tab_a: torch.Tensor, tab_b: torch.Tensor, max_line_gap: int, steps: int) -> _Walks:
    """OpenCV's two walks from points ``(x, y)`` along direction ``(a, b) = (-sin, cos)`` (float32),
    in 16.16 fixed point, over ``mask`` as it is now: where each stops, and the edge pixels it
    clears (those from the point to the last edge pixel before the stop, in both directions).
    ``mask`` holds a group of images one after the other; ``base`` is the offset of each walk's image.

    OpenCV steps one pixel along the major axis and ``minor / 2**16`` along the other, from the
    pixel's centre (``(c << 16) + 2**15``); the minor coordinate after ``t`` steps is therefore
    ``c + ((2**15 + t * minor) >> 16)``, the same offsets for every start, so the walk is
    computed as offsets from the point (in int32 while they fit).
    """
    device = x.device
    index = torch.int32 if steps < (1 << 15) and mask.numel() < (1 << 31) else torch.long
    flat_step = tab_a.abs() > tab_b.abs()  # OpenCV's xflag: one column per step
    major = torch.where(flat_step, tab_a, tab_b)
    # the minor axis' increment, cvRound(b * 2**16 / |a|) in float32 (the other denominator is unused)
    minor = torch.round(torch.where(flat_step, tab_b, tab_a) * float(1 << _SHIFT) / major.abs()).to(index)
    t = torch.arange(steps, device=device, dtype=index)
    signed = torch.stack([t, -t])[None]  # (1, 2, T): both directions
    along = torch.where(major > 0, 1, -1).to(index)[:, None, None] * signed
    across = (minor[:, None, None] * signed + (1 << (_SHIFT - 1))) >> _SHIFT
    fs = flat_step[:, None, None]
    px = torch.where(fs, along, across).add_(x.to(index)[:, None, None])
    py = torch.where(fs, across, along).add_(y.to(index)[:, None, None])
    inside = (px >= 0) & (px < width) & (py >= 0) & (py < height)
    pixel = (py * width).add_(px).add_(base.to(index)[:, None, None]).masked_fill_(~inside, 0)
    edge = mask[pixel] & inside
    # the walk reads step t unless it left the image; it stops there, or after max_line_gap + 1
    # empty steps in a row; its end is the last edge pixel before the stop
    last_edge = torch.cummax(torch.where(edge, t, -1), dim=-1).values
    stop = ~inside | (t - last_edge > max_line_gap)
    stopped = stop.any(dim=-1)
    stop_at = torch.where(stopped, stop.to(torch.int8).argmax(dim=-1), steps - 1)
    end_t = last_edge.gather(-1, stop_at[..., None])  # (E, 2, 1)
    at_end = end_t.clamp(min=0).long()
    ends = torch.cat([px.gather(-1, at_end), py.gather(-1, at_end)], dim=-1).long()  # (E, 2, 2)
    cleared = edge & (t <= end_t)
    cleared[:, 1, 0] = False  # the point itself is walked in both directions
    walk = torch.nonzero(cleared, as_tuple=True)[0]
    return _Walks(ends, walk, pixel[cleared].long(), ~stopped.all(dim=1))


def _walk_on(walks: _Walks, longer: torch.Tensor, walk, steps: int, full_steps: int) -> _Walks:
    """``walks`` with the walks ``longer`` (which went on past ``steps``) walked to their stops:
    ``walk(which, steps)`` walks the walks ``which`` that far. Four times as far each round, up to
    ``full_steps`` (past the image): most go on for a few hundred steps, not across the image."""
    ends, walk_of, pixels = walks.ends.clone(), [walks.walk[~walks.unfinished[walks.walk]]], \
        [walks.pixel[~walks.unfinished[walks.walk]]]
    while longer.numel() > 0:
        steps = min(4 * steps, full_steps)
        more = walk(longer, steps)
        done = ~more.unfinished if steps < full_steps else torch.ones_like(more.unfinished)
        ends[longer[done]] = more.ends[done]
        kept = done[more.walk]
        walk_of.append(longer[more.walk[kept]])
        pixels.append(more.pixel[kept])
        longer = longer[~done]
    return _Walks(ends, torch.cat(walk_of), torch.cat(pixels), None)


def _lower_bound(bound: torch.Tensor, image: torch.Tensor, position: torch.Tensor) -> None:
    """``bound[i] = min(bound[i], position)`` for every chunk ``position`` of image ``i``."""
    if position.numel() > 0:
        bound.scatter_reduce_(0, image[position], position, "amin")


def _interference_bound(walks: _Walks, events: torch.Tensor, pixel: torch.Tensor, valid: torch.Tensor,
                        image: torch.Tensor, bound: torch.Tensor) -> None:
    """Lower each image's ``bound`` to the first chunk position a walk of its chunk would have
    changed: the point of a walk that clears a pixel an earlier walk cleared, or a voting point
    that an earlier point's walk clears. ``image`` is the image of each chunk position; pixels of
    different images differ, so every comparison stays within one image."""
    if walks.pixel.numel() == 0:
        return
    # sorted by pixel, then walk: a pixel's first entry holds the first walk that clears it
    n_walks = events.numel()
    key = torch.sort(walks.pixel * n_walks + walks.walk).values
    by_pixel, walk_of = key // n_walks, key % n_walks
    repeat = torch.nonzero(by_pixel[1:] == by_pixel[:-1], as_tuple=True)[0]
    _lower_bound(bound, image, events[walk_of[repeat + 1]])
    voters = torch.nonzero(valid, as_tuple=True)[0]
    where = torch.searchsorted(by_pixel, pixel[voters]).clamp(max=by_pixel.numel() - 1)
    hit = torch.nonzero(by_pixel[where] == pixel[voters], as_tuple=True)[0]
    cleared_by = walk_of[where[hit]]
    _lower_bound(bound, image, voters[hit][events[cleared_by] < voters[hit]])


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


class _Live(NamedTuple):
    """One image's edge points and the votes of them that can matter (see :func:`_live_pairs`)."""
    points: torch.Tensor  # (N,) int64: every edge pixel, row-major (flat index in the image)
    pixel: torch.Tensor  # (L,) int64: the pixels with a vote that can matter, in visiting order
    first: torch.Tensor  # (L + 1,) int64: where each one's votes start; the last entry the total
    angle: torch.Tensor  # (P,) int16 or int32: each vote's angle
    cell: torch.Tensor  # (P,) int32: each vote's flat cell in the image's (Θ, R) accumulator


def _live_points(edge: torch.Tensor, grid: _Grid, threshold: int) -> _Live | None:
    """The edge points of one ``(H, W)`` map (non-zero = edge) in OpenCV's visiting order, with
    their votes that can matter; ``None`` when no point can start a walk."""
    height, width = edge.shape
    device = edge.device
    points = flat_nonzero(edge.reshape(-1))  # row-major
    count = points.numel()
    if count == 0:
        return None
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

    live, first, angle, cell = _live_pairs(points, order, cells, num_angle, num_angle * num_rho, max(threshold, 1))
    if live.numel() == 0:
        return None
    return _Live(points, order[live], first, angle, cell)


def _ranges(starts: torch.Tensor, lengths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The concatenated ranges ``starts[i] .. starts[i] + lengths[i] - 1``, and which range each
    entry belongs to."""
    which = torch.repeat_interleave(torch.arange(lengths.numel(), device=lengths.device), lengths)
    offsets = torch.cumsum(lengths, 0) - lengths
    return starts[which] + torch.arange(which.numel(), device=lengths.device) - offsets[which], which


def _replay(lives: list[_Live], height: int, width: int, grid: _Grid, threshold: int, min_line_length: int,
            max_line_gap: int) -> list[torch.Tensor]:
    """OpenCV's state machine over the live points of a group of images at once: ``(N, 4)`` int32
    segments per image.

    The images share nothing but the tensors: each one's pixels, cells and points are offset into
    one flat mask, accumulator and point list, and each goes through its own chunks; every step
    of the loop serves all the images that still have points, so the per-step costs (many small
    tensor operations) are paid once per step of the group rather than once per image.
    """
    device = lives[0].pixel.device
    n_images = len(lives)
    num_cells, image_pixels = grid.num_angle * grid.num_rho, height * width
    counts = [live.pixel.numel() for live in lives]
    live_base = [0]
    pair_base = [0]
    for live in lives:
        live_base.append(live_base[-1] + live.pixel.numel())
        pair_base.append(pair_base[-1] + live.cell.numel())
    cell_dtype = torch.int32 if n_images * num_cells <= torch.iinfo(torch.int32).max else torch.long

    def joined(parts: list[torch.Tensor]) -> torch.Tensor:
        # one image's votes are used as they are: a dense map holds hundreds of MB of them
        return parts[0] if len(parts) == 1 else torch.cat(parts)

    live_pixel = joined([live.pixel + g * image_pixels for g, live in enumerate(lives)])
    pair_start_t = joined([live.first[:-1] + pair_base[g] for g, live in enumerate(lives)]
                          + [torch.tensor([pair_base[-1]], device=device)])
    pair_angle = joined([live.angle for live in lives])
    pair_cell = joined([live.cell.to(cell_dtype) + g * num_cells if g else live.cell.to(cell_dtype)
                        for g, live in enumerate(lives)])
    num_live = live_pixel.numel()
    mask = torch.zeros(n_images * image_pixels, dtype=torch.bool, device=device)  # edge points not cleared yet
    for g, live in enumerate(lives):
        mask[live.points + g * image_pixels] = True
    lives.clear()  # the caller hands them over: the joined copies replace them
    live_sorted, live_by_pixel = torch.sort(live_pixel)

    def live_cells_of(flat_pixels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # the votes that can matter of these pixels (an accepted line takes them out), and the
        # index of the pixel each comes from
        where = torch.searchsorted(live_sorted, flat_pixels).clamp(max=num_live - 1)
        is_live = torch.nonzero(live_sorted[where] == flat_pixels, as_tuple=True)[0]
        rank = live_by_pixel[where[is_live]]
        first, length = pair_start_t[rank], pair_start_t[rank + 1] - pair_start_t[rank]
        votes, source = _ranges(first, length)
        return pair_cell[votes].long(), is_live[source]

    acc = torch.zeros(n_images * num_cells, dtype=torch.int32, device=device)
    lines: list[list[list[int]]] = [[] for _ in range(n_images)]
    full_steps = max(height, width) + 1  # a walk leaves the image within this many steps
    short_steps = max(min_line_length + max_line_gap + 2, _FIRST_STEPS)
    position, chunk = [0] * n_images, [_FIRST_CHUNK] * n_images
    while True:
        active = [g for g in range(n_images) if position[g] < counts[g]]
        if not active:
            break
        # this step's chunk of every active image, one after the other: chunk positions
        # cstart[i] .. cstart[i] + n[i] - 1 hold image active[i]'s live points
        starts = [live_base[g] + position[g] for g in active]
        sizes = [min(chunk[g], counts[g] - position[g]) for g in active]
        n_points = sum(sizes)
        size_t = torch.tensor(sizes, device=device)
        point, image = _ranges(torch.tensor(starts, device=device), size_t)  # live index, active index
        cstart = torch.cumsum(size_t, 0) - size_t
        pixel = live_pixel[point]
        valid = mask[pixel]
        # the chunk's votes, and the chunk position of each
        vote_count = pair_start_t[point + 1] - pair_start_t[point]
        votes, local = _ranges(pair_start_t[point], vote_count)
        keep = torch.nonzero(valid[local], as_tuple=True)[0]
        bound = cstart + size_t  # per active image: its chunk holds up to here
        events = None
        if keep.numel() > 0:
            local, votes = local[keep], votes[keep]
            angle, flat = pair_angle[votes].long(), pair_cell[votes].long()
            acc.index_add_(0, flat, torch.ones_like(flat, dtype=torch.int32))  # every vote, for now
            after = acc.take(flat)
            hot = torch.nonzero(after >= threshold, as_tuple=True)[0]
        if keep.numel() > 0 and hot.numel() > 0:
            # A point sees the chunk's earlier votes, not its later ones: in a cell that reaches
            # the threshold, take off the votes of the pairs after it (pairs are in visiting order
            # within an image, and cells of different images differ).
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
                events = None
        if events is not None:
            # OpenCV keeps the first angle with the most votes (pairs are by angle within a point)
            is_best = torch.nonzero((value == best[local]) & (value >= threshold), as_tuple=True)[0]
            first = torch.full((n_points,), flat.numel(), dtype=torch.long, device=device)
            first.scatter_reduce_(0, local[is_best], is_best, "amin")
            walk_angle = angle[first[events]]
            event_image = image[events]
            base = torch.tensor(active, device=device)[event_image] * image_pixels
            start = pixel[events] - base
            # The chunk's speculation holds, in each image, for its points before the first one
            # that a walk of the chunk would have changed: a walk that shares a cleared pixel with
            # an earlier walk (it would have stopped elsewhere), a point cleared by the walk of an
            # earlier point (it would not have voted), a point that walks on a cell whose votes an
            # earlier accepted line took. A walk that goes on for min_line_length + max_line_gap + 2
            # steps is accepted (it has an end that far): walk that far first, then in full the
            # walks that went on, up to the bound.
            walks = _walks(mask, height, width, start % width, start // width, base, -grid.tab_sin[walk_angle],
                           grid.tab_cos[walk_angle], max_line_gap, min(short_steps, full_steps))
            _interference_bound(walks, events, pixel, valid, image, bound)
            longer = torch.nonzero(walks.unfinished & (events < bound[event_image]), as_tuple=True)[0]
            if longer.numel() > 0:
                walks = _walk_on(walks, longer, lambda which, steps: _walks(
                    mask, height, width, start[which] % width, start[which] // width, base[which],
                    -grid.tab_sin[walk_angle[which]], grid.tab_cos[walk_angle[which]], max_line_gap, steps),
                    min(short_steps, full_steps), full_steps)
                _interference_bound(walks, events, pixel, valid, image, bound)
            extent = (walks.ends[:, 1] - walks.ends[:, 0]).abs().amax(dim=1)
            accepted = torch.nonzero((extent >= min_line_length) & (events < bound[event_image]), as_tuple=True)[0]
            removed = None
            if accepted.numel() > 0:
                # the votes the accepted lines take out, and the first event after a line that
                # has a vote within reach of the threshold in one of those cells
                on_line = torch.isin(walks.walk, accepted)
                removed, source = live_cells_of(walks.pixel[on_line])
                line_of = walks.walk[on_line][source]
                n_walks = events.numel()
                key = torch.sort(removed * n_walks + line_of).values
                by_cell, first_line = key // n_walks, key % n_walks
                hot_of_event = hot[torch.isin(local[hot], events)]
                where = torch.searchsorted(by_cell, flat[hot_of_event]).clamp(max=by_cell.numel() - 1)
                hit = torch.nonzero(by_cell[where] == flat[hot_of_event], as_tuple=True)[0]
                point_hit = local[hot_of_event[hit]]
                _lower_bound(bound, image, point_hit[events[first_line[where[hit]]] < point_hit])
                removed = removed[events[line_of] < bound[event_image[line_of]]]
                accepted = accepted[events[accepted] < bound[event_image[accepted]]]
            # commit each image's chunk up to its bound: take back the votes after it, clear the
            # pixels of the walks before it
            undone = flat[local >= bound[image[local]]]
            if undone.numel() > 0:
                acc.index_add_(0, undone, torch.full_like(undone, -1, dtype=torch.int32))
            mask[walks.pixel[events[walks.walk] < bound[event_image[walks.walk]]]] = False
            if removed is not None and removed.numel() > 0:
                acc.index_add_(0, removed, torch.full_like(removed, -1, dtype=torch.int32))
            if accepted.numel() > 0:
                found = torch.cat([event_image[accepted, None], walks.ends[accepted].reshape(-1, 4)], dim=1)
                for i, x1, y1, x2, y2 in found.tolist():
                    lines[active[i]].append([x1, y1, x2, y2])
        done = (bound - cstart).tolist()
        for i, g in enumerate(active):
            # chunks grow while they hold and shrink when they do not
            if done[i] < sizes[i]:
                chunk[g] = min(max(2 * done[i], chunk[g] // 2, _MIN_CHUNK), _MAX_CHUNK)
            else:
                chunk[g] = min(2 * chunk[g], _MAX_CHUNK)
            position[g] += done[i]
    return [torch.tensor(found, dtype=torch.int32, device=device).reshape(-1, 4) for found in lines]


def hough_lines_probabilistic(edges: torch.Tensor, *, rho: float = 1.0, theta: float = math.pi / 180,
                              threshold: int, min_line_length: int = 0, max_line_gap: int = 0,
                              method: str = "auto") -> list[torch.Tensor]:
    """``cv2.HoughLinesP`` on each image of a batch, bit for bit.

    Args:
        edges: ``(B, 1, H, W)`` edge map; non-zero pixels are edge points (any real dtype).
        rho: ρ resolution in pixels (> 0).
        theta: θ resolution in radians (> 0).
        threshold: a point starts a walk once its line has this many votes (an integer >= 0).
        min_line_length: a walked segment is kept when ``|x2 - x1|`` or ``|y2 - y1|`` is at
            least this (an integer >= 0; ``cv2.HoughLinesP`` rounds its ``minLineLength``).
        max_line_gap: a walk goes on over at most this many empty steps (an integer >= 0).
        method: ``"loop"``, the algorithm's sequential loop in C++ (CPU tensors only; built on
            first use, see :mod:`wirenet.ops._native`); ``"chunks"``, the tensor replay described
            below (any device); ``"auto"``, the loop for CPU tensors where it can be built and
            the chunks otherwise. Both give cv2's segments.

    Returns:
        Per image an ``(N, 4)`` int32 tensor ``x1, y1, x2, y2`` on ``edges``' device: the rows of
        ``cv2.HoughLinesP``'s result, in its order.

    Raises:
        TypeError, ValueError: a bad edge map or parameters out of range (named in the message).
        RuntimeError: ``method="loop"`` where the C++ loop cannot be built.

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
        when they do not. A walk is computed as offsets from its point (OpenCV's fixed-point
        steps do not depend on where they start), 4 times further each round while it goes on.

        The images of a batch are replayed together, in lockstep: each goes through its own
        chunks, but one step of the loop serves all of them (their pixels, cells and points
        offset into shared flat tensors), so the loop's many small tensor operations are paid
        once per step rather than once per image. Images join a group while its votes stay
        within ``_PAIRS_PER_GROUP`` (a dense map is replayed alone).

        Cost of the loop on four LtoR 4000 x 3000 edge maps of the twin (0-121 k edge points,
        the paper's parameters, ``python bench/hough_lines_p.py``): 26-40 ms per map one at a
        time and 15-32 ms in batches of 2 or 4 on 2 threads, where ``cv2.HoughLinesP`` took
        24-50 ms. Cost of the chunks, measured on the twin's 4000 x 3000 edge maps with the
        paper's parameters (2 CPU threads; ``cv2.HoughLinesP`` in brackets): RtoR, 4.3 k edge points and 7 segments
        57 ms, 13.7 k points and 11 segments 78 ms (10-17 ms), 36.7 k points and 9 segments
        124 ms (29 ms), one image at a time; LtoR (GCH and GECH), 25-50 k points and 29-85
        segments, 200-245 ms per image one at a time and 150-205 ms in batches of 4 (20-36 ms;
        ``python bench/hough_lines_p.py``); FFT high-pass maps of a cluttered view, 130-200 k
        points of which most start a walk, several seconds (0.2 s). It is sequential where
        OpenCV is: one step of the loop at least per accepted segment and per pair of walks of
        a chunk that cross (on LtoR maps 90 % of the cuts, 100-190 steps per image), each step
        about a hundred small tensor operations. The pruning votes are counted angle by angle over
        row-major points (each angle's accumulator row stays in cache), in one compiled pass on
        large CPU maps, and voted again in visiting order only for the angles with a cell at the
        threshold. The visiting order takes 8 ms for 36.7 k points, 0.4 s for a million (twice as
        fast as the sequential loop).
        On a CPU the sequential loop (``method="loop"``) does OpenCV's work at OpenCV's speed
        instead (docs/speed.md). For speed with the same parameters on any device, see
        :func:`wirenet.ops.segments.hough_segments`.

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
    if method not in ("auto", "loop", "chunks"):
        raise ValueError(f"method must be 'auto', 'loop' or 'chunks', got {method!r}")
    if method == "loop" and edges.device.type != "cpu":
        raise ValueError(f"method='loop' runs on CPU tensors; edges are on {edges.device}")
    _, _, height, width = edges.shape
    grid = _grid(height, width, rho, theta, edges.device)
    if method == "loop" or (method == "auto" and edges.device.type == "cpu" and native_available("hough_lines_p")):
        with torch.no_grad():
            # the loop reads non-zero bytes as edges: an 8-bit map goes in as it is
            maps = edges[:, 0]
            if maps.dtype != torch.uint8:
                maps = (maps if maps.dtype == torch.bool else maps != 0).view(torch.uint8)
            maps = maps.contiguous()
        found = native_module("hough_lines_p").hough_lines_p(
            maps.numpy(), grid.tab_cos.numpy(), grid.tab_sin.numpy(), grid.num_rho, threshold, min_line_length,
            max_line_gap, torch.get_num_threads())
        return [torch.tensor(lines, dtype=torch.int32).reshape(-1, 4) for lines in found]
    found = [torch.zeros(0, 4, dtype=torch.int32, device=edges.device) for _ in range(edges.shape[0])]
    group: list[tuple[int, _Live]] = []

    def replay() -> None:
        if group:
            images, lives = [b for b, _ in group], [live for _, live in group]
            group.clear()
            lines = _replay(lives, height, width, grid, threshold, min_line_length, max_line_gap)
            for b, segments in zip(images, lines):
                found[b] = segments

    with torch.no_grad():
        # images are replayed together, as many as keep the group's votes within a budget
        for b, image in enumerate(edges):
            live = _live_points(image[0], grid, threshold)
            if live is None:
                continue
            if group and sum(g.cell.numel() for _, g in group) + live.cell.numel() > _PAIRS_PER_GROUP:
                replay()
            group.append((b, live))
        replay()
    return found


class HoughLinesProbabilistic(nn.Module):
    """Module form of :func:`hough_lines_probabilistic` (no learnable parameters; holds the options).

    Example:
        >>> layer = HoughLinesProbabilistic(threshold=10, min_line_length=20, max_line_gap=2)
        >>> edges = torch.zeros(1, 1, 40, 40); edges[0, 0, :, 20] = 255
        >>> layer(edges)[0].tolist()
        [[20, 39, 20, 0]]
    """

    def __init__(self, *, threshold: int, min_line_length: int = 0, max_line_gap: int = 0, rho: float = 1.0,
                 theta: float = math.pi / 180, method: str = "auto") -> None:
        super().__init__()
        self.options = dict(threshold=threshold, min_line_length=min_line_length, max_line_gap=max_line_gap,
                            rho=rho, theta=theta, method=method)

    def forward(self, edges: torch.Tensor) -> list[torch.Tensor]:
        return hough_lines_probabilistic(edges, **self.options)

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.options.items())

