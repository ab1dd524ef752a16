"""Heads: from line votes to one :class:`~wirenet.detection.Detection` per image.

Three heads, each of which can say "no wire here":

- :func:`hough_average` (:class:`HoughAverage`): the paper's "Hough averaging" of line segments,
  with the rules of :func:`wirenet.reference.hough_average`.
- :func:`peak_subpixel` (:class:`PeakSubpixel`): the strongest near-vertical line, at the
  vote-weighted mean x of its angle's cells near the peak (sub-pixel).
- :func:`soft_argmax` (:class:`SoftArgmax`): a differentiable head, a soft-argmax over the angles
  of the lines near the accumulator's peak; ``x`` is a tensor that carries gradients back to the
  edge map and everything before it.

Every head reports ``x`` at the image's middle row ``(H - 1) / 2`` of the uncropped frame
(contract 3). A :class:`Frame` tells the head where the lines it gets were measured: the full
frame's size and the offset of the crop the lines stage saw.

Example:
    >>> segments = [torch.tensor([[100, 0, 100, 299], [104, 0, 104, 299], [10, 50, 200, 60]], dtype=torch.int32)]
    >>> hough_average(segments, Frame(300, 4000), window_px=20.0)
    [Detection(found=True, x=102.0, score=2.0)]
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import torch
from torch import nn

from wirenet.detection import Detection
from wirenet.ops.hough import HoughGrid

__all__ = ["Frame", "SoftDetections", "hough_average", "middle_row_x", "peak_subpixel", "soft_argmax",
           "HoughAverage", "PeakSubpixel", "SoftArgmax"]

_WINDOW_WEIGHTS = ("count", "length")
_SEGMENT_X = ("middle_row", "midpoint")


class Frame(NamedTuple):
    """Where a head's input lines live: the full (uncropped) frame and the crop the lines came from.

    Attributes:
        height, width: the uncropped frame; x is reported at its middle row ``(height - 1) / 2``.
        x0, y0: the crop's top-left corner in that frame (lines are in crop coordinates).
    """

    height: int
    width: int
    x0: int = 0
    y0: int = 0


class SoftDetections(NamedTuple):
    """A batch of differentiable detections: tensors of shape ``(B,)``.

    Attributes:
        x: the wire's x at the middle row (meaningful where ``found``), with gradients.
        score: the head's confidence (peak votes), with gradients.
        found: bool, whether the head claims a wire.
    """

    x: torch.Tensor
    score: torch.Tensor
    found: torch.Tensor

    def detections(self) -> list[Detection]:
        """As plain :class:`Detection` s (detached)."""
        x, score, found = self.x.detach().cpu().tolist(), self.score.detach().cpu().tolist(), self.found.cpu().tolist()
        return [Detection(bool(f), float(xi) if f else None, float(s)) for xi, s, f in zip(x, score, found)]


def _check_frame(frame: Frame) -> Frame:
    if not isinstance(frame, Frame):
        raise TypeError(f"frame must be a wirenet.heads.Frame, got {type(frame).__name__}")
    for name in ("height", "width"):
        value = getattr(frame, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"frame.{name} must be an integer >= 1, got {value!r}")
    for name in ("x0", "y0"):
        value = getattr(frame, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"frame.{name} must be an integer >= 0, got {value!r}")
    return frame


def _check_number(value, name: str, *, minimum: float = 0.0, strict: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or (value <= minimum if strict else value < minimum):
        bound = f"> {minimum}" if strict else f">= {minimum}"
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")
    return float(value)


def _check_choice(value, choices: tuple[str, ...], name: str) -> str:
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(choices)}; got {value!r}")
    return value


# ----------------------------------------------------------------------------- the paper's averaging


def _average_one(segments: torch.Tensor, frame: Frame, tolerance_deg: float, segment_x: str, window_px: float,
                 window_weight: str, min_segments: int) -> Detection:
    if not isinstance(segments, torch.Tensor) or segments.dim() != 2 or segments.shape[1] != 4:
        shape = tuple(segments.shape) if isinstance(segments, torch.Tensor) else type(segments).__name__
        raise ValueError(f"segments must be (N, 4) tensors of x1, y1, x2, y2, got {shape}")
    segs = segments.detach().to(torch.float64)
    segs = segs + segs.new_tensor([frame.x0, frame.y0, frame.x0, frame.y0])
    x1, y1, x2, y2 = segs.unbind(1)
    dx, dy = x2 - x1, y2 - y1
    vertical = torch.rad2deg(torch.atan2(dx.abs(), dy.abs())) <= tolerance_deg
    if segment_x == "midpoint":
        xs = (x1 + x2) / 2
    else:
        # a vertical segment with dy == 0 is a single point: its x is x1
        slope = torch.where(dy != 0, dx / torch.where(dy != 0, dy, torch.ones_like(dy)), torch.zeros_like(dx))
        xs = x1 + ((frame.height - 1) / 2 - y1) * slope
    xs = xs[vertical]
    if xs.numel() == 0:
        return Detection.none()
    ordered, order = torch.sort(xs, stable=True)
    # a segment's length is its extent along its major axis (an integer: sums and ties are exact)
    lengths = torch.maximum(dx.abs(), dy.abs())[vertical][order]
    # the best window [x_i, x_i + window] starts at a data point
    starts = torch.arange(ordered.numel(), device=ordered.device)
    ends = torch.searchsorted(ordered, ordered + window_px, right=True)
    counts = (ends - starts).to(torch.float64)
    cumulative = torch.cat([lengths.new_zeros(1), torch.cumsum(lengths, 0)])
    totals = cumulative[ends] - cumulative[starts]
    primary, secondary = (counts, totals) if window_weight == "count" else (totals, counts)
    candidates = torch.nonzero(primary == primary.max(), as_tuple=True)[0]
    best = secondary[candidates]
    start = int(candidates[torch.nonzero(best == best.max(), as_tuple=True)[0][0]])  # the leftmost
    members = ordered[start:int(ends[start])]
    score = float(primary[start])
    if members.numel() < min_segments:
        return Detection.none(score=score)
    return Detection(True, float(members.mean()), score)


def hough_average(segments: Sequence[torch.Tensor], frame: Frame, *, vertical_tolerance_deg: float = 5.0,
                  segment_x: str = "middle_row", window_px: float = 20.0, window_weight: str = "count",
                  min_segments: int = 1) -> list[Detection]:
    """The paper's "Hough averaging": the mean x of the vertical segments in the densest window.

    Args:
        segments: per image an ``(N, 4)`` tensor ``x1, y1, x2, y2`` (``cv2.HoughLinesP`` or
            :func:`wirenet.ops.segments.hough_segments`), in the coordinates of the crop
            ``frame`` describes.
        frame: the uncropped frame and the crop's offset (:class:`Frame`).
        vertical_tolerance_deg: a segment is vertical when ``atan2(|dx|, |dy|)`` is at most this.
        segment_x: ``"middle_row"`` (the segment's line at row ``(H - 1) / 2``) or ``"midpoint"``.
        window_px: width of the averaging window, in pixels of this frame.
        window_weight: ``"count"`` (most segments wins, the paper's) or ``"length"`` (most total
            length wins).
        min_segments: fewest segments in the window to report a wire (the paper: 1).

    Returns:
        One :class:`Detection` per image: ``x`` the plain mean of the x inside the window,
        ``score`` their count (``"count"``) or total length (``"length"``).

    Notes:
        The rules of :func:`wirenet.reference.hough_average`, in float64:

        1. Keep the segments with ``atan2(|dx|, |dy|) <= vertical_tolerance_deg`` (degrees).
        2. Each gives one x: its line's x at the middle row (``x1`` when ``dy == 0``), or the
           midpoint's x.
        3. Among the closed windows ``[x_i, x_i + window_px]`` starting at one of those x, take
           the one with the most segments; ties go to the larger total length (a segment's length
           is ``max(|dx|, |dy|)``), then to the leftmost. ``"length"`` swaps the two criteria.
        4. Report the mean of the x in that window when it holds at least ``min_segments``.

        Measured against the reference on the same segments: the same found flag and window,
        the mean equal up to float64 summation order (below 1e-9 px).

    Example:
        >>> segs = torch.tensor([[100, 0, 100, 299], [104, 0, 104, 299], [300, 0, 300, 299]])
        >>> hough_average([segs, segs[:0]], Frame(300, 4000))
        [Detection(found=True, x=102.0, score=2.0), Detection(found=False, x=None, score=0.0)]
    """
    frame = _check_frame(frame)
    if not 0 <= _check_number(vertical_tolerance_deg, "vertical_tolerance_deg") < 90:
        raise ValueError(f"vertical_tolerance_deg must be in [0, 90), got {vertical_tolerance_deg!r}")
    segment_x = _check_choice(segment_x, _SEGMENT_X, "segment_x")
    window_px = _check_number(window_px, "window_px")
    window_weight = _check_choice(window_weight, _WINDOW_WEIGHTS, "window_weight")
    if isinstance(min_segments, bool) or not isinstance(min_segments, int) or min_segments < 1:
        raise ValueError(f"min_segments must be an integer >= 1, got {min_segments!r}")
    if isinstance(segments, torch.Tensor):
        raise TypeError("segments must be a sequence of (N, 4) tensors, one per image (a list), not one tensor")
    return [_average_one(s, frame, vertical_tolerance_deg, segment_x, window_px, window_weight, min_segments)
            for s in segments]


# ----------------------------------------------------------------------------- accumulator heads


def _check_accumulator(accumulator: torch.Tensor, grid: HoughGrid) -> None:
    if not isinstance(accumulator, torch.Tensor) or accumulator.dim() != 3:
        shape = tuple(accumulator.shape) if isinstance(accumulator, torch.Tensor) else type(accumulator).__name__
        raise ValueError(f"accumulator must be a (B, Θ, R) tensor, got {shape}")
    if not isinstance(grid, HoughGrid):
        raise TypeError(f"grid must be a wirenet.ops.hough.HoughGrid, got {type(grid).__name__}")
    if accumulator.shape[1:] != (grid.thetas.numel(), grid.num_rho):
        raise ValueError(f"accumulator has shape {tuple(accumulator.shape)} but the grid is "
                         f"({grid.thetas.numel()}, {grid.num_rho})")
    if bool((grid.thetas.detach().cos().abs() < 0.5).any()):
        raise ValueError("the grid must hold near-vertical angles only (|theta| or |pi - theta| below 60 degrees), "
                         "e.g. wirenet.ops.segments.vertical_band(5.0)")


def middle_row_x(grid: HoughGrid, frame: Frame, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """``(Θ, R)``: the x at the frame's middle row of each accumulator cell's line, in the uncropped frame.

    Example:
        >>> from wirenet.ops.hough import hough_grid
        >>> grid = hough_grid(50, 40, thetas=torch.tensor([0.0]))
        >>> float(middle_row_x(grid, Frame(50, 40, x0=5))[0, grid.rho_offset + 10])
        15.0
    """
    thetas = grid.thetas.to(dtype)
    rho = (torch.arange(grid.num_rho, device=thetas.device, dtype=dtype) - grid.rho_offset) * grid.rho
    row = (frame.height - 1) / 2 - frame.y0  # the middle row in crop coordinates
    return (rho[None, :] - row * torch.sin(thetas)[:, None]) / torch.cos(thetas)[:, None] + frame.x0


def _window_lines(accumulator: torch.Tensor, grid: HoughGrid, frame: Frame, window_px: float):
    """Per angle, the line made of the votes near the accumulator's peak.

    Returns ``(strength, line_x, valid)``, each ``(B, Θ)``: the votes of the angle's cells whose
    line crosses the middle row within ``window_px`` of the centre, their vote-weighted mean x
    (x is linear in ρ at a fixed angle, so this is the x of the votes' centroid in ρ), and whether
    the angle has any votes there. The centre is the peak cell's x, then moved once to the mean x
    of the peak's angle, so that the window sits symmetrically on a pair of edges. Differentiable
    in the votes; the centre is not.
    """
    dtype = accumulator.dtype if accumulator.is_floating_point() else torch.float32
    votes = accumulator.to(dtype)
    num_rho = votes.shape[2]
    cell_x = middle_row_x(grid, frame, dtype)  # (Θ, R)
    peak = votes.detach().flatten(1).argmax(dim=1)
    index = torch.arange(votes.shape[0], device=votes.device)
    centre = cell_x.flatten()[peak]
    for _ in range(2):
        near = (cell_x[None] - centre[:, None, None]).abs() <= window_px  # (B, Θ, R)
        weights = torch.where(near, votes, torch.zeros_like(votes))
        strength = weights.sum(dim=2)
        valid = strength.detach() > 0
        line_x = (weights * cell_x[None]).sum(dim=2) / torch.where(valid, strength, torch.ones_like(strength))
        centre = line_x.detach()[index, peak // num_rho]
    return strength, line_x, valid


def _check_head_options(min_votes, window_px) -> tuple[float, float]:
    return (_check_number(min_votes, "min_votes"),
            _check_number(window_px, "window_px", minimum=0.0, strict=False))


def peak_subpixel(accumulator: torch.Tensor, grid: HoughGrid, frame: Frame, *, min_votes: float,
                  window_px: float = 3.0) -> list[Detection]:
    """The strongest near-vertical line, at sub-pixel x: the centroid of its angle's votes near the peak.

    Args:
        accumulator: ``(B, Θ, R)`` votes (e.g. :func:`wirenet.ops.hough.hough_accumulator` with
            ``thetas=vertical_band(...)``; ``soft_rho=True`` makes the centroid exact).
        grid: its grid (:func:`wirenet.ops.hough.hough_grid` with the same arguments).
        frame: the uncropped frame and the crop's offset.
        min_votes: report a wire only when the line holds at least this many votes.
        window_px: the votes of the peak's angle whose lines cross the middle row within this many
            pixels of the peak's x make the line (both Canny edges of a thin bright or dark wire,
            two or three pixels apart, then count as one line, centred between them).

    Returns:
        One :class:`Detection` per image; ``score`` is the line's votes.

    Notes:
        The peak is the accumulator's first maximum in (θ, ρ) order. At the peak's angle the
        line's x is the vote-weighted mean of the cells' x at the middle row within the window:
        for one line's ``soft_rho`` votes, which split each pixel between its two nearest ρ bins
        by distance, that mean is the line's exact sub-bin position.

    Example:
        >>> from wirenet.ops.hough import hough_accumulator, hough_grid
        >>> edges = torch.zeros(1, 1, 50, 40); edges[0, 0, :, 10] = 1; edges[0, 0, :, 11] = 1
        >>> band = torch.tensor([0.0])
        >>> acc = hough_accumulator(edges, thetas=band, soft_rho=True)
        >>> peak_subpixel(acc, hough_grid(50, 40, thetas=band), Frame(50, 40), min_votes=20)
        [Detection(found=True, x=10.5, score=100.0)]
    """
    _check_accumulator(accumulator, grid)
    frame = _check_frame(frame)
    min_votes, window_px = _check_head_options(min_votes, window_px)
    strength, line_x, _ = _window_lines(accumulator.detach().to(torch.float64), grid, frame, window_px)
    num_rho = accumulator.shape[2]
    row = accumulator.detach().flatten(1).argmax(dim=1) // num_rho
    index = torch.arange(accumulator.shape[0], device=accumulator.device)
    x, votes = line_x[index, row], strength[index, row]
    return [Detection(True, xi, si) if si >= min_votes and si > 0 else Detection.none(score=si)
            for xi, si in zip(x.tolist(), votes.tolist())]


def soft_argmax(accumulator: torch.Tensor, grid: HoughGrid, frame: Frame, *, min_votes: float,
                temperature: float | torch.Tensor = 0.1, window_px: float = 3.0) -> SoftDetections:
    """Differentiable head: a soft-argmax over the angles of the line near the accumulator's peak.

    Args:
        accumulator: ``(B, Θ, R)`` votes that may carry gradients, e.g.
            :func:`wirenet.ops.hough.hough_accumulator` with ``weighted=True, soft_rho=True`` on an
            edge map (divide by 255 for vote counts).
        grid: its grid; near-vertical angles only (e.g. ``vertical_band(5.0)``).
        frame: the uncropped frame and the crop's offset.
        min_votes: ``found`` when the strongest angle's line holds at least this many votes.
        temperature: softmax temperature as a fraction of the strongest line's votes (number or
            tensor; it may require grad): a line with ``1 - temperature`` of the best one's votes
            weighs ``1 / e`` of it, at any image size.
        window_px: votes of lines crossing the middle row within this many pixels of the peak's
            x make the line (see :func:`peak_subpixel`); a second line farther away does not pull x.

    Returns:
        :class:`SoftDetections` with ``x`` and ``score`` of shape ``(B,)`` carrying gradients.

    Notes:
        Each cell ``(θ, ρ)`` stands for a line whose x at the middle row is
        ``(ρ - y_mid sin θ) / cos θ``. Every angle gives one line from its cells within the
        window: its strength ``s`` (their votes) and its x (their vote-weighted mean, see
        :func:`peak_subpixel`). Then ``x = sum_θ w_θ x_θ`` with
        ``w = softmax((s - s*) / (temperature s*))``, and ``score = sum_θ w_θ s_θ``. ``x`` is
        continuous in the votes: gradients move it by reweighting the pixels on either side of
        the line and the lines of neighbouring angles. The peak that places the window is
        piecewise constant and carries no gradient.

    Example:
        >>> from wirenet.ops.hough import hough_accumulator, hough_grid
        >>> edges = torch.zeros(1, 1, 50, 40); edges[0, 0, :, 10] = 0.75; edges[0, 0, :, 11] = 0.25
        >>> edges = edges.requires_grad_()
        >>> band = torch.tensor([0.0])
        >>> acc = hough_accumulator(edges, thetas=band, weighted=True, soft_rho=True)
        >>> out = soft_argmax(acc, hough_grid(50, 40, thetas=band), Frame(50, 40), min_votes=20)
        >>> round(out.x[0].item(), 3), bool(out.found[0])
        (10.25, True)
        >>> out.x.sum().backward()
        >>> edges.grad.shape
        torch.Size([1, 1, 50, 40])
    """
    _check_accumulator(accumulator, grid)
    frame = _check_frame(frame)
    min_votes, window_px = _check_head_options(min_votes, window_px)
    if isinstance(temperature, torch.Tensor):
        if temperature.numel() != 1 or not bool(temperature.detach() > 0):
            raise ValueError("temperature must be a positive number or one-element tensor")
    else:
        temperature = _check_number(temperature, "temperature", minimum=0.0, strict=True)
    strength, line_x, valid = _window_lines(accumulator, grid, frame, window_px)
    best = torch.where(valid, strength.detach(), torch.full_like(strength, -math.inf)).max(dim=1).values
    best = torch.where(torch.isfinite(best), best, torch.zeros_like(best))
    scale = temperature * best.clamp(min=1e-6)[:, None]
    logits = torch.where(valid, (strength - best[:, None]) / scale, torch.full_like(strength, -math.inf))
    logits = torch.where(valid.any(dim=1, keepdim=True), logits, torch.zeros_like(logits))  # no votes at all
    weights = torch.softmax(logits, dim=1)
    x = (weights * torch.where(valid, line_x, torch.zeros_like(line_x))).sum(dim=1)
    score = (weights * torch.where(valid, strength, torch.zeros_like(strength))).sum(dim=1)
    return SoftDetections(x, score, (best >= min_votes) & (best > 0))


# ----------------------------------------------------------------------------- modules


class HoughAverage(nn.Module):
    """Module form of :func:`hough_average`; ``forward(segments, frame)``.

    Example:
        >>> head = HoughAverage(window_px=20.0)
        >>> head([torch.tensor([[5, 0, 5, 99]])], Frame(100, 400))
        [Detection(found=True, x=5.0, score=1.0)]
    """

    def __init__(self, *, vertical_tolerance_deg: float = 5.0, segment_x: str = "middle_row",
                 window_px: float = 20.0, window_weight: str = "count", min_segments: int = 1) -> None:
        super().__init__()
        self.options = dict(vertical_tolerance_deg=vertical_tolerance_deg, segment_x=segment_x,
                            window_px=window_px, window_weight=window_weight, min_segments=min_segments)
        hough_average([], Frame(1, 1), **self.options)  # validate now

    def forward(self, segments: Sequence[torch.Tensor], frame: Frame) -> list[Detection]:
        return hough_average(segments, frame, **self.options)

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v!r}" for k, v in self.options.items())


class PeakSubpixel(nn.Module):
    """Module form of :func:`peak_subpixel`; ``forward((accumulator, grid), frame)``.

    Example:
        >>> PeakSubpixel(min_votes=10.0)
        PeakSubpixel(min_votes=10, window_px=3)
    """

    def __init__(self, *, min_votes: float, window_px: float = 3.0) -> None:
        super().__init__()
        self.min_votes, self.window_px = _check_head_options(min_votes, window_px)

    def forward(self, votes: tuple[torch.Tensor, HoughGrid], frame: Frame) -> list[Detection]:
        accumulator, grid = votes
        return peak_subpixel(accumulator, grid, frame, min_votes=self.min_votes, window_px=self.window_px)

    def extra_repr(self) -> str:
        return f"min_votes={self.min_votes:g}, window_px={self.window_px:g}"


class SoftArgmax(nn.Module):
    """Module form of :func:`soft_argmax` with a learnable temperature (held as its log).

    ``forward((accumulator, grid), frame)`` returns :class:`SoftDetections`.

    Example:
        >>> SoftArgmax(min_votes=10.0)
        SoftArgmax(min_votes=10, temperature=0.1, window_px=3)
    """

    def __init__(self, *, min_votes: float, temperature: float = 0.1, window_px: float = 3.0,
                 learnable: bool = True) -> None:
        super().__init__()
        self.min_votes, self.window_px = _check_head_options(min_votes, window_px)
        log_t = torch.tensor(math.log(_check_number(temperature, "temperature", minimum=0.0, strict=True)),
                             dtype=torch.float64)
        if learnable:
            self.log_temperature = nn.Parameter(log_t)
        else:
            self.register_buffer("log_temperature", log_t)

    def forward(self, votes: tuple[torch.Tensor, HoughGrid], frame: Frame) -> SoftDetections:
        accumulator, grid = votes
        return soft_argmax(accumulator, grid, frame, min_votes=self.min_votes,
                           temperature=self.log_temperature.exp(), window_px=self.window_px)

    def extra_repr(self) -> str:
        return (f"min_votes={self.min_votes:g}, temperature={float(self.log_temperature.detach().exp()):g}, "
                f"window_px={self.window_px:g}")
