"""Line segments with ``cv2.HoughLinesP``'s parameters, as a batched and deterministic tensor algorithm.

:func:`hough_segments` takes the parameters of ``cv2.HoughLinesP`` (``rho``, ``theta``,
``threshold``, ``minLineLength``, ``maxLineGap``) and returns per image an ``(N, 4)`` int32 tensor
of segments ``x1, y1, x2, y2``. ``cv2.HoughLinesP`` is a sequential randomised algorithm: it visits
the edge points in a pseudo-random order, walks a line from each point that completes a peak of
its (partial) accumulator, and clears the pixels it walked. This module gives the same kind of
answer with tensor operations over all pixels and candidate lines of a batch at once: every edge
pixel is given to the strongest candidate line through it, each line's segments are the runs of its
own pixels, cut where more than ``max_line_gap`` consecutive steps are empty and kept when at least
``min_line_length`` long. For ``cv2.HoughLinesP``'s own segments, bit for bit (slower: sequential
where OpenCV is), see :func:`wirenet.ops.hough_probabilistic.hough_lines_probabilistic`.

For the near-vertical lines of a plumb wire, :func:`vertical_band` gives the angles near 0 and
``pi`` to pass as ``thetas``: the fast path.

Example:
    >>> edges = torch.zeros(1, 1, 60, 40)
    >>> edges[0, 0, 5:55, 12] = 255  # a vertical line, 50 px
    >>> edges[0, 0, 30, 20:40] = 255  # a horizontal one, 20 px
    >>> hough_segments(edges, threshold=15, min_line_length=10, max_line_gap=2)[0].tolist()
    [[12, 5, 12, 54], [20, 30, 39, 30]]
"""

from __future__ import annotations

import math

import torch
from torch import nn

from wirenet.ops._checks import check_image_batch
from wirenet.ops.hough import HoughGrid, _accumulate, hough_grid

__all__ = ["hough_segments", "vertical_band", "HoughSegments"]

#: (edge pixel, angle) pairs evaluated at a time: bounds the temporaries on 12-Mpx batches.
_PAIRS_PER_CHUNK = 1 << 22
#: (pixel, angle) cells kept for all the passes at most (4 bytes each): above, computed per pass.
_CACHED_PAIRS = 1 << 25
_NO_RANK = torch.iinfo(torch.int32).max


def vertical_band(tolerance_deg: float, *, theta: float = math.pi / 180) -> torch.Tensor:
    """The angles ``n * theta`` of OpenCV's grid within ``tolerance_deg`` of a vertical line.

    A vertical line has its normal along x, i.e. ``theta`` near 0 or near ``pi``. The band holds
    the grid angles ``n * theta`` (``n = 0, 1, ...``, below ``pi``) with ``theta <= tolerance`` or
    ``pi - theta <= tolerance``, in increasing order (float64); pass it as ``thetas`` to
    :func:`hough_segments` or :func:`wirenet.ops.hough.hough_accumulator`.

    Example:
        >>> [round(math.degrees(a)) for a in vertical_band(2.0).tolist()]
        [0, 1, 2, 178, 179]
    """
    if isinstance(tolerance_deg, bool) or not isinstance(tolerance_deg, (int, float)) \
            or not 0 <= tolerance_deg < 90:
        raise ValueError(f"tolerance_deg must be a number in [0, 90), got {tolerance_deg!r}")
    if isinstance(theta, bool) or not isinstance(theta, (int, float)) or not 0 < theta <= math.pi:
        raise ValueError(f"theta must be a number in (0, pi], got {theta!r}")
    tolerance = math.radians(tolerance_deg) * (1 + 1e-12)  # a grid angle equal to the tolerance is in
    count = math.floor(math.pi / theta) + 1
    if count > 1 and abs(math.pi - (count - 1) * theta) < theta / 2:
        count -= 1  # OpenCV's grid does not repeat theta = pi
    angles = [n * theta for n in range(count)]
    return torch.tensor([a for a in angles if a <= tolerance or math.pi - a <= tolerance], dtype=torch.float64)


def _check_int(value, name: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return value


class _Pixels:
    """The edge pixels of the batch and OpenCV's votes of each (as in :func:`hough_accumulator`)."""

    def __init__(self, edges: torch.Tensor, grid: HoughGrid) -> None:
        self.image, self.y, self.x = torch.nonzero(edges, as_tuple=True)  # row-major: image by image
        self.image_starts = torch.searchsorted(
            self.image, torch.arange(edges.shape[0] + 1, device=edges.device)).tolist()
        self.xf, self.yf = self.x.to(torch.float32), self.y.to(torch.float32)
        self.grid = grid
        self.num_theta = grid.thetas.numel()
        self.chunk = max(1, _PAIRS_PER_CHUNK // self.num_theta)
        num_cells = edges.shape[0] * self.num_theta * grid.num_rho
        self.cell_dtype = torch.int32 if num_cells <= torch.iinfo(torch.int32).max else torch.long
        # Votes, owners and removals all need the pixels' cells (each pass over them costs as much
        # as computing them): computed once, unless they are many (a dense map over many angles).
        self._cells = None
        if len(self) * self.num_theta <= _CACHED_PAIRS:
            self._cells = self._cells_of(slice(None))

    def __len__(self) -> int:
        return self.x.numel()

    def position(self, index: torch.Tensor, row: torch.Tensor) -> torch.Tensor:
        """float32 ``x cos + y sin`` (in ρ units) of pixel ``index[i]`` at angle ``row[i]``, with the
        accumulator's own operations: two rounded products, one rounded sum."""
        return self.xf[index] * self.grid.tab_cos[row] + self.yf[index] * self.grid.tab_sin[row]

    def cells(self, index: slice | torch.Tensor) -> torch.Tensor:
        """``(n, Θ)`` flat accumulator index of the cell each pixel of ``index`` votes for, per angle."""
        if self._cells is not None:
            return self._cells[index]
        return self._cells_of(index)

    def votes(self, batch: int) -> torch.Tensor:
        """The flat ``(B Θ R)`` accumulator of all the pixels (OpenCV's counts, as int64)."""
        if self._cells is not None:
            return torch.bincount(self._cells.flatten(), minlength=batch * self.num_theta * self.grid.num_rho)
        return _accumulate(self.image, self.y, self.x, None, batch, self.grid).flatten().round().to(torch.long)

    def _cells_of(self, index: slice | torch.Tensor) -> torch.Tensor:
        grid = self.grid
        rows = torch.arange(self.num_theta, device=self.x.device, dtype=self.cell_dtype)
        # two rounded products and a rounded sum (no fused multiply-add), as the accumulator votes
        position = self.xf[index, None] * grid.tab_cos[None, :]
        position += self.yf[index, None] * grid.tab_sin[None, :]
        cells = position.round_().to(self.cell_dtype)
        # each image's rows of the accumulator, added in place image by image (pixels are in image order)
        base = (rows[None, :] + self.num_theta * torch.arange(len(self.image_starts) - 1, device=rows.device,
                                                              dtype=self.cell_dtype)[:, None]) * grid.num_rho
        base += grid.rho_offset
        if isinstance(index, slice) and index.step is None:
            first, stop = index.indices(len(self))[:2]
            for b, (start, end) in enumerate(zip(self.image_starts[:-1], self.image_starts[1:])):
                low, high = max(start, first) - first, min(end, stop) - first
                if low < high:
                    cells[low:high] += base[b]
        else:
            cells += base[self.image[index]]
        return cells


def _owners(pixels: _Pixels, rank_of_cell: torch.Tensor) -> torch.Tensor:
    """The best (smallest) rank among the cells each pixel votes for: the line that owns it."""
    owner = torch.full((len(pixels),), _NO_RANK, dtype=torch.int32, device=pixels.x.device)
    for start in range(0, len(pixels), pixels.chunk):
        sl = slice(start, start + pixels.chunk)
        owner[sl] = rank_of_cell[pixels.cells(sl)].amin(dim=1)
    return owner


def _runs(key: torch.Tensor, step: torch.Tensor, max_line_gap: int):
    """Runs along each line, from entries sorted by line ``key`` and then ``step``.

    A run goes on while the next occupied step is at most ``max_line_gap`` empty steps away.
    Returns per entry its run, and per run its key, its extent along the major axis and the
    entry indices of its two end points (the first entry of its first and of its last step).
    """
    count = key.numel()
    device = key.device
    new_line = torch.ones(count, dtype=torch.bool, device=device)
    new_line[1:] = key[1:] != key[:-1]
    new_step = new_line.clone()
    new_step[1:] |= step[1:] != step[:-1]
    starts = new_line.clone()
    starts[1:] |= step[1:] - step[:-1] - 1 > max_line_gap
    run = torch.cumsum(starts.to(torch.long), 0) - 1
    first = torch.nonzero(starts, as_tuple=True)[0]
    position = torch.arange(count, device=device)
    step_start = torch.cummax(torch.where(new_step, position, torch.zeros_like(position)), 0).values
    last = torch.zeros(first.numel(), dtype=torch.long, device=device).scatter_reduce_(
        0, run, step_start, reduce="amax", include_self=False)
    return run, key[first], step[last] - step[first], first, last


def hough_segments(edges: torch.Tensor, *, rho: float = 1.0, theta: float = math.pi / 180, threshold: int,
                   min_line_length: int = 0, max_line_gap: int = 0, min_theta: float = 0.0,
                   max_theta: float = math.pi, thetas: torch.Tensor | None = None,
                   iterations: int = 4, opencv_end_order: bool = False) -> list[torch.Tensor]:
    """Line segments of a batch of edge maps, with ``cv2.HoughLinesP``'s parameters.

    Args:
        edges: ``(B, 1, H, W)`` edge map; non-zero pixels are edge points (any real dtype).
        rho: ρ resolution in pixels (> 0).
        theta: θ resolution in radians (> 0).
        threshold: a line is a candidate while at least this many edge pixels vote for it
            (``cv2.HoughLinesP``'s ``threshold``).
        min_line_length: keep a segment when ``|x2 - x1|`` or ``|y2 - y1|`` is at least this.
        max_line_gap: a segment ends where more than this many consecutive steps are empty.
        min_theta, max_theta: angle range of OpenCV's grid (``cv2.HoughLinesP`` uses 0..pi).
        thetas: explicit angles instead (e.g. :func:`vertical_band`, the fast path for
            near-vertical lines); then ``theta``, ``min_theta``, ``max_theta`` are unused.
        iterations: at most this many rounds of vote updates (step 4 of the Notes); 1 skips them.
        opencv_end_order: give each segment's end points in the order ``cv2.HoughLinesP`` walks
            them: ``(x1, y1)`` is the end in the direction ``(-sin, cos)`` of the line's angle
            (so the bottom end of a steep line at an angle below 90 degrees, the top one
            above, the left end of a flat line); else the first along the major axis.

    Returns:
        Per image an ``(N, 4)`` int32 tensor ``x1, y1, x2, y2`` on ``edges``' device. End points
        are edge pixels, ``(x1, y1)`` the one first along the line's major axis (top for a steep
        line, left for a flat one) unless ``opencv_end_order``; segments are ordered by their
        line's votes, then along it.

    Raises:
        TypeError, ValueError: a bad edge map or parameters out of range (named in the message).

    Notes:
        The algorithm, for all pixels of all images at once:

        1. Vote the edge pixels into OpenCV's ``(Θ, R)`` accumulator
           (:func:`wirenet.ops.hough.hough_accumulator`, OpenCV's float32 arithmetic). Cells with
           at least ``threshold`` votes are the candidate lines, ranked by votes (most first; ties
           by position in the accumulator, angle-major).
        2. Each edge pixel belongs to the best-ranked candidate among the cells it votes for (one
           per angle): a pixel is used by one line only, the strongest through it.
        3. A line's *corridor* is the set of pixels voting into its cell: one or two pixels per
           step along the line's major axis (rows for a steep line, columns for a flat one). The
           steps holding pixels the line owns form runs, cut where more than ``max_line_gap``
           consecutive steps are empty (OpenCV's gap rule); a run is a segment when its extent
           along the major axis is at least ``min_line_length`` (for OpenCV's walk, whose minor
           coordinate moves at most one pixel per step, that is its ``|dx| >= minLineLength or
           |dy| >= minLineLength``). Its end points are the owned pixels nearest the line at the
           run's first and last step.
        4. The pixels of a segment stop voting for the other cells (OpenCV removes an accepted
           line's votes from its accumulator); with the new votes, repeat 1-3 until the votes no
           longer change or ``iterations`` rounds were run.

        How this differs from ``cv2.HoughLinesP``: OpenCV's random visiting order decides which
        line a pixel is walked along and clears it from the others (also when the walk is
        rejected as too short); here every pixel goes to its strongest line, deterministically.
        Where lines share pixels (crossings, staircase edges, dense texture) the split differs;
        an isolated vertical edge gives the same segments (``tests/test_segments.py``). OpenCV's
        own answer moves with its order: one more edge pixel in a corner changes a photograph's
        segments as much as this algorithm does. Measured on the paper's pipeline
        (``tests/test_pipeline.py``, slow; 64 synthetic-twin frames at 2000 x 1500, the four
        methods, the presets' 20-degree band): the averaged x within 1 px of OpenCV's, with the
        same found flag, on 184 of 256 detections, while OpenCV under four other visiting orders
        agrees with itself 71.8 % of the time; on the 146 detections that OpenCV's order does
        not move, 140 agree.

        Memory: ``O(B H W)`` for the edge map and the ``(B, Θ, R)`` accumulator; the pixel-angle
        pairs are evaluated in chunks.

    Example:
        >>> edges = torch.zeros(2, 1, 40, 40)
        >>> edges[1, 0, :, 20] = 255
        >>> [s.tolist() for s in hough_segments(edges, threshold=10, min_line_length=20)]
        [[], [[20, 0, 20, 39]]]
    """
    check_image_batch(edges, "edges")
    threshold = _check_int(threshold, "threshold", 1)
    min_line_length = _check_int(min_line_length, "min_line_length", 0)
    max_line_gap = _check_int(max_line_gap, "max_line_gap", 0)
    iterations = _check_int(iterations, "iterations", 1)
    if not isinstance(opencv_end_order, bool):
        raise TypeError(f"opencv_end_order must be a bool, got {opencv_end_order!r}")
    batch, _, height, width = edges.shape
    device = edges.device
    grid = hough_grid(height, width, rho=rho, theta=theta, min_theta=min_theta, max_theta=max_theta,
                      thetas=thetas, device=device)
    pixels = _Pixels(edges.detach()[:, 0], grid)
    num_theta, num_rho = grid.thetas.numel(), grid.num_rho
    steep_rows = grid.tab_cos.abs() >= grid.tab_sin.abs()
    side = max(height, width) + 1
    empty = torch.zeros(0, 4, dtype=torch.int32, device=device)
    if len(pixels) == 0:
        return [empty for _ in range(batch)]
    # the pixels found once serve both the votes and the walk (a 12-Mpx scan each otherwise)
    votes = base_votes = pixels.votes(batch)
    for _ in range(iterations):
        # 1. candidates, ranked by votes (stable sort: ties by flat position)
        candidates = torch.nonzero(votes >= threshold, as_tuple=True)[0]
        order = torch.sort(-votes[candidates], stable=True).indices
        ranked = candidates[order]  # flat cell of rank k
        rank_of_cell = torch.full((votes.numel(),), _NO_RANK, dtype=torch.int32, device=device)
        rank_of_cell[ranked] = torch.arange(ranked.numel(), device=device, dtype=torch.int32)
        # 2. owners
        owner = _owners(pixels, rank_of_cell)
        owned = torch.nonzero(owner != _NO_RANK, as_tuple=True)[0]
        rank = owner[owned].long()
        cell = ranked[rank]
        row = (cell // num_rho) % num_theta
        # 3. runs along each line, the nearer pixel of a step first
        position = pixels.position(owned, row)
        distance = (position - torch.round(position)).abs()
        steep = steep_rows[row]
        step = torch.where(steep, pixels.y[owned], pixels.x[owned])
        minor = torch.where(steep, pixels.x[owned], pixels.y[owned])
        order = torch.sort(distance, stable=True).indices
        order = order[torch.sort((rank * side + step)[order], stable=True).indices]
        owned, rank, step, minor, steep = owned[order], rank[order], step[order], minor[order], steep[order]
        run, run_rank, extent, first, last = _runs(rank, step, max_line_gap)
        accepted = extent >= min_line_length
        # 4. the pixels of segments stop voting for the other cells
        in_segment = owned[accepted[run]]
        removed = torch.zeros_like(base_votes)
        for start in range(0, in_segment.numel(), pixels.chunk):
            sl = in_segment[start:start + pixels.chunk]
            removed += torch.bincount(pixels.cells(sl).flatten(), minlength=removed.numel())
        removed -= torch.bincount(ranked[owner[in_segment].long()], minlength=removed.numel())
        new_votes = base_votes - removed
        if torch.equal(new_votes, votes):
            break
        votes = new_votes
    first, last = first[accepted], last[accepted]
    image = pixels.image[owned[first]]
    steep = steep[first]
    if opencv_end_order:
        # OpenCV walks a steep line first towards +y when cos(theta) > 0, a flat one towards -x:
        # the bottom end comes first for a steep line with cos > 0, else ours already is first.
        row = (ranked[rank[first]] // num_rho) % num_theta
        swap = steep & (grid.tab_cos[row] > 0)
        first, last = torch.where(swap, last, first), torch.where(swap, first, last)
    coords = torch.where(steep[:, None], torch.stack([minor[first], step[first], minor[last], step[last]], 1),
                         torch.stack([step[first], minor[first], step[last], minor[last]], 1)).to(torch.int32)
    return [coords[image == b] for b in range(batch)]


class HoughSegments(nn.Module):
    """Module form of :func:`hough_segments` (no learnable parameters; holds the options).

    Example:
        >>> layer = HoughSegments(threshold=10, min_line_length=20, max_line_gap=2, thetas=vertical_band(5.0))
        >>> edges = torch.zeros(1, 1, 40, 40); edges[0, 0, :, 20] = 255
        >>> layer(edges)[0].tolist()
        [[20, 0, 20, 39]]
    """

    def __init__(self, *, threshold: int, min_line_length: int = 0, max_line_gap: int = 0, rho: float = 1.0,
                 theta: float = math.pi / 180, min_theta: float = 0.0, max_theta: float = math.pi,
                 thetas: torch.Tensor | None = None, iterations: int = 4, opencv_end_order: bool = False) -> None:
        super().__init__()
        self.options = dict(threshold=_check_int(threshold, "threshold", 1),
                            min_line_length=_check_int(min_line_length, "min_line_length", 0),
                            max_line_gap=_check_int(max_line_gap, "max_line_gap", 0), rho=rho, theta=theta,
                            min_theta=min_theta, max_theta=max_theta,
                            iterations=_check_int(iterations, "iterations", 1),
                            opencv_end_order=bool(opencv_end_order))
        self.register_buffer("thetas", None if thetas is None else torch.as_tensor(thetas, dtype=torch.float64))

    def forward(self, edges: torch.Tensor) -> list[torch.Tensor]:
        return hough_segments(edges, thetas=self.thetas, **self.options)

    def extra_repr(self) -> str:
        text = ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.options.items())
        return text + ("" if self.thetas is None else f", thetas=({self.thetas.numel()} angles)")
