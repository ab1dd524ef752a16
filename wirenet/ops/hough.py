"""The standard Hough transform as a batched tensor accumulator, on OpenCV's grid.

:func:`hough_accumulator` votes edge pixels into ``(B, Θ, R)``; :func:`hough_peaks` picks lines
with OpenCV's rules; :func:`hough_lines` is both, equal to ``cv2.HoughLinesWithAccumulator``.
Weighted votes (the edge map's values instead of 0/1) and soft ρ votes (split between the two
nearest bins) make the accumulator differentiable with respect to the edge map, so a loss on a
line's sub-bin position reaches the pixels that voted for it.

Notes:
    OpenCV's grid (``modules/imgproc/src/hough.cpp``, ``HoughLinesStandard``):

    - ``numangle = floor((max_theta - min_theta) / theta) + 1``, less one when the last angle
      would be (within half a step) ``min_theta + pi``, so a line is not found twice;
      ``numrho = round((2 (W + H) + 1) / rho)``.
    - The angle of row ``n`` is accumulated in float32 (``ang += (float) theta``), and the tables
      are ``float(cos(ang) / rho)``, ``float(sin(ang) / rho)`` with ``1 / rho`` taken in float32.
    - A pixel ``(x, y)`` votes in row ``n`` for ``r = round(x cos_n + y sin_n) + (numrho - 1) // 2``,
      the products and the sum in float32 and the rounding half to even; the torch code performs
      the same float32 operations in the same order, which is what makes the counts equal.
    - Peaks: ``votes > threshold``, ``> left``, ``>= right`` along ρ, ``> previous``,
      ``>= next`` along θ (the zero border around the accumulator included), sorted by votes
      descending and then by position (θ row major, ρ minor), ascending.
    - Bin ``r`` is reported as ``(r - (numrho - 1) // 2) * rho`` from OpenCV 4.13 on and as
      ``(r - (numrho - 1) * 0.5) * rho`` before; :meth:`HoughGrid.rho_of_bin` follows the installed cv2.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import nn

from wirenet.ops._checks import check_image_batch
from wirenet.ops._opencv_version import hough_reports_half_bins
from wirenet.ops.filter2d import CompiledKernel, use_compiled

__all__ = ["HoughGrid", "hough_grid", "hough_accumulator", "hough_peaks", "hough_lines", "HoughAccumulator"]

# Votes are computed for this many (point, angle) pairs at a time: bounds memory on 12-Mpx batches.
_VOTES_PER_CHUNK = 1 << 23


class HoughGrid(NamedTuple):
    """The accumulator's axes: the angle of each row, OpenCV's trig tables, and the ρ bins."""

    thetas: torch.Tensor  # (Θ,) float32, the angles as OpenCV reports them: min_theta + n * theta
    tab_cos: torch.Tensor  # (Θ,) float32, cos(theta) / rho
    tab_sin: torch.Tensor  # (Θ,) float32, sin(theta) / rho
    num_rho: int
    rho: float

    @property
    def rho_offset(self) -> int:
        """The bin index of ρ = 0."""
        return (self.num_rho - 1) // 2

    def rho_of_bin(self, index: torch.Tensor) -> torch.Tensor:
        """ρ in pixels of bin ``index``, float32, as the installed OpenCV reports it: ``(r - (numrho - 1) // 2)
        * rho`` from 4.13 on, ``(r - (numrho - 1) * 0.5) * rho`` before (half a step apart where ``numrho``
        is even; :mod:`wirenet.ops._opencv_version`)."""
        if self.num_rho % 2 == 0 and hough_reports_half_bins():
            return (index.to(torch.float32) - (self.num_rho - 1) * 0.5) * self.rho
        return ((index - self.rho_offset).to(torch.float32) * self.rho)


def _num_angles(min_theta: float, max_theta: float, theta: float) -> int:
    count = math.floor((max_theta - min_theta) / theta) + 1
    if count > 1 and abs(math.pi - (count - 1) * theta) < theta / 2:
        count -= 1
    return count


def hough_grid(height: int, width: int, *, rho: float = 1.0, theta: float = math.pi / 180,
               min_theta: float = 0.0, max_theta: float = math.pi, thetas: torch.Tensor | None = None,
               device: torch.device | str | None = None) -> HoughGrid:
    """OpenCV's accumulator grid for an image of ``height x width``.

    Args:
        rho: ρ resolution in pixels (> 0).
        theta: θ resolution in radians (> 0).
        min_theta, max_theta: the angle range, ``0 <= min_theta <= max_theta <= pi`` as in cv2.
        thetas: explicit angles instead of the range (e.g. a band around 0 for near-vertical
            lines, negative angles allowed); then ``theta``, ``min_theta``, ``max_theta`` are unused.
    """
    if not rho > 0:
        raise ValueError(f"rho must be > 0, got {rho}")
    num_rho = round((2 * (width + height) + 1) / rho)
    inv_rho = float(torch.tensor(1.0, dtype=torch.float32) / torch.tensor(rho, dtype=torch.float32))
    if thetas is None:
        if not theta > 0:
            raise ValueError(f"theta must be > 0, got {theta}")
        if not (0 <= min_theta <= max_theta <= math.pi + 1e-12):
            raise ValueError(f"need 0 <= min_theta <= max_theta <= pi, got min_theta={min_theta}, max_theta={max_theta}")
        count = _num_angles(min_theta, max_theta, theta)
        # OpenCV builds its tables from an angle accumulated in float32 (ang += theta) but reports
        # min_theta + n * theta, also in float32: the two differ in the last bits.
        voting = torch.empty(count, dtype=torch.float32)
        step = torch.tensor(theta, dtype=torch.float32)
        ang = torch.tensor(min_theta, dtype=torch.float32)
        for n in range(count):
            voting[n] = ang
            ang = ang + step
        angles = torch.tensor(min_theta, dtype=torch.float32) + torch.arange(count, dtype=torch.float32) * step
        angles64 = voting.double()
    else:
        angles = torch.as_tensor(thetas, dtype=torch.float32).flatten().cpu()
        if angles.numel() == 0:
            raise ValueError("thetas is empty")
        angles64 = angles.double()
    tab_cos = (torch.cos(angles64) * inv_rho).float()
    tab_sin = (torch.sin(angles64) * inv_rho).float()
    return HoughGrid(angles.to(device), tab_cos.to(device), tab_sin.to(device), num_rho, float(rho))


def hough_accumulator(edges: torch.Tensor, *, rho: float = 1.0, theta: float = math.pi / 180,
                      min_theta: float = 0.0, max_theta: float = math.pi, thetas: torch.Tensor | None = None,
                      weighted: bool = False, soft_rho: bool = False) -> torch.Tensor:
    """Vote the non-zero pixels of a batch of edge maps into ``(B, Θ, R)`` accumulators.

    Args:
        edges: ``(B, 1, H, W)`` edge or ridge map (0/255 from Canny, or any non-negative weights).
        rho, theta, min_theta, max_theta, thetas: the grid, as in :func:`hough_grid`.
        weighted: vote with the pixel's value instead of 1 (differentiable in ``edges``: the
            gradient reaches every pixel, zeros included, as the votes are linear in them).
        soft_rho: split each vote (1, or the pixel's value when ``weighted``) between the two
            nearest ρ bins by distance instead of rounding, so the votes move smoothly with a
            line's sub-bin position.

    Returns:
        ``(B, Θ, R)`` float32 votes. With ``weighted=False, soft_rho=False`` these are the integer
        counts of ``cv2.HoughLinesWithAccumulator``'s accumulator (without its zero border).

    Example:
        >>> edges = torch.zeros(1, 1, 20, 30)
        >>> edges[0, 0, :, 7] = 255
        >>> acc = hough_accumulator(edges)
        >>> grid = hough_grid(20, 30)
        >>> acc.shape == (1, grid.thetas.numel(), grid.num_rho)
        True
        >>> int(acc[0, 0].argmax()) - grid.rho_offset, float(acc.max())
        (7, 20.0)
    """
    check_image_batch(edges, "edges")
    batch, _, height, width = edges.shape
    grid = hough_grid(height, width, rho=rho, theta=theta, min_theta=min_theta, max_theta=max_theta,
                      thetas=thetas, device=edges.device)
    num_theta, num_rho = grid.thetas.numel(), grid.num_rho
    weights_map = edges[:, 0]
    dtype = torch.float32 if not edges.is_floating_point() or edges.dtype != torch.float64 else torch.float64
    if weighted and torch.is_grad_enabled() and edges.requires_grad:
        return _WeightedVotes.apply(weights_map, grid, dtype, soft_rho)
    b, y, x = torch.nonzero(weights_map, as_tuple=True)
    if b.numel() == 0:
        out = torch.zeros(batch, num_theta, num_rho, dtype=dtype, device=edges.device)
        return out + 0 * weights_map.sum() if edges.requires_grad else out  # keep the graph connected
    values = weights_map[b, y, x].to(dtype) if weighted else None
    return _accumulate(b, y, x, values, batch, grid, dtype=dtype, soft_rho=soft_rho)


class _WeightedVotes(torch.autograd.Function):
    """Weighted votes with the gradient of the linear map they are: for every pixel, zeros included.

    The forward pass visits the non-zero pixels only (a zero weight adds nothing), but the votes
    are linear in every pixel's weight, so the backward pass is the dense transpose: each pixel
    gets the sum, over the angles, of the upstream gradient at the bins it would vote into. A
    sparse backward would give a pixel that is 0 now (e.g. a Canny candidate below the threshold)
    no gradient, and a threshold could never learn to reveal a line it does not yet see.
    """

    @staticmethod
    def forward(ctx, weights_map, grid, dtype, soft_rho):
        ctx.grid, ctx.soft_rho, ctx.shape, ctx.map_dtype = grid, soft_rho, weights_map.shape, weights_map.dtype
        b, y, x = torch.nonzero(weights_map, as_tuple=True)
        if b.numel() == 0:
            return torch.zeros(weights_map.shape[0], grid.thetas.numel(), grid.num_rho, dtype=dtype,
                               device=weights_map.device)
        return _accumulate(b, y, x, weights_map[b, y, x].to(dtype), weights_map.shape[0], grid, dtype=dtype,
                           soft_rho=soft_rho)

    @staticmethod
    def backward(ctx, grad_acc):
        grid = ctx.grid
        _, height, width = ctx.shape
        device = grad_acc.device
        yf = torch.arange(height, device=device, dtype=torch.float32)[:, None]
        xf = torch.arange(width, device=device, dtype=torch.float32)[None, :]
        args = (grad_acc, grid.tab_sin, grid.tab_cos, yf, xf, grid.rho_offset, grid.thetas.numel(), ctx.soft_rho)
        grad_map = None
        image_like = grad_acc.new_zeros(()).expand(height, width)  # the map's size and device, no memory
        if grid.thetas.numel() <= _COMPILED_MAX_ANGLES and use_compiled(image_like):
            grad_map = _VOTES_TRANSPOSE_COMPILED(*args)
        if grad_map is None:
            grad_map = _votes_transpose(*args)
        return grad_map.to(ctx.map_dtype), None, None, None


def _votes_transpose(grad_acc: torch.Tensor, tab_sin: torch.Tensor, tab_cos: torch.Tensor, yf: torch.Tensor,
                     xf: torch.Tensor, rho_offset: int, num_theta: int, soft_rho: bool) -> torch.Tensor:
    """The votes' transpose: ``(B, H, W)``, each pixel's sum over the angles of ``grad_acc`` at the bins it votes into.

    ``yf`` is ``(H, 1)`` and ``xf`` ``(1, W)`` float32. The forward pass's float32 operations (two
    rounded products, one rounded sum; a product rounds the same in a row vector as in the full
    grid), so each pixel reads the bins it voted into. One angle at a time bounds the eager
    path's memory at a few ``(B, H, W)``; compiled, the loop is one pass over the image.
    """
    out = None
    for t in range(num_theta):
        r_float = yf * tab_sin[t] + xf * tab_cos[t]
        row = grad_acc[:, t]
        if soft_rho:
            low = torch.floor(r_float)
            frac = (r_float - low).to(grad_acc.dtype)
            idx = low.long() + rho_offset
            below, above = row[:, idx], row[:, idx + 1]
            term = below + (above - below) * frac
        else:
            term = row[:, torch.round(r_float).long() + rho_offset]
        out = term if out is None else out + term
    return out


#: The compiled transpose unrolls its loop over the angles: for near-vertical bands (tens of
#: angles), not for the full half-turn.
_COMPILED_MAX_ANGLES = 32
#: One pass instead of about ten per angle: the weighted votes' backward at 2000 x 1500, 21
#: angles, batch 2, took 2.7 s eager and 0.6 s compiled, with the same values (inductor keeps the
#: products and sums separately rounded; tests/test_hough.py compares both paths).
_VOTES_TRANSPOSE_COMPILED = CompiledKernel(_votes_transpose)


def _accumulate(b: torch.Tensor, y: torch.Tensor, x: torch.Tensor, values: torch.Tensor | None, batch: int,
                grid: HoughGrid, *, dtype: torch.dtype = torch.float32, soft_rho: bool = False) -> torch.Tensor:
    """:func:`hough_accumulator` from the pixels' image, row and column indices (and their
    weights, ``None`` for one vote each): ``(B, Θ, R)`` votes."""
    num_theta, num_rho = grid.thetas.numel(), grid.num_rho
    acc = torch.zeros(batch * num_theta * num_rho, dtype=dtype, device=b.device)
    xf, yf = x.to(torch.float32), y.to(torch.float32)
    rows = torch.arange(num_theta, device=b.device)
    chunk = max(1, _VOTES_PER_CHUNK // num_theta)
    parts = []
    for start in range(0, b.numel(), chunk):
        sl = slice(start, start + chunk)
        # the same float32 operations as OpenCV: two rounded products, one rounded sum
        r_float = xf[sl, None] * grid.tab_cos[None, :] + yf[sl, None] * grid.tab_sin[None, :]
        base = (b[sl, None] * num_theta + rows[None, :]) * num_rho + grid.rho_offset
        w = values[sl, None] if values is not None else None
        if soft_rho:
            low = torch.floor(r_float)
            frac = (r_float - low).to(dtype)
            low_idx = (base + low.long()).flatten()
            w_high = frac if w is None else frac * w
            w_low = (1 - frac) if w is None else (1 - frac) * w
            parts.append((low_idx, w_low.flatten()))
            parts.append((low_idx + 1, w_high.flatten()))
        else:
            idx = (base + torch.round(r_float).long()).flatten()
            parts.append((idx, None if w is None else w.expand(-1, num_theta).flatten()))
    for idx, w in parts:
        if w is None:
            acc += torch.bincount(idx, minlength=acc.numel()).to(dtype)
        else:
            acc = acc.index_add(0, idx, w)
    return acc.view(batch, num_theta, num_rho)


def hough_peaks(accumulator: torch.Tensor, threshold: float, *, lines_max: int | None = None) -> list[torch.Tensor]:
    """OpenCV's peak picking on ``(B, Θ, R)`` accumulators.

    Returns:
        Per image a ``(N, 3)`` long tensor of ``(theta_index, rho_index, votes)`` sorted by votes
        descending, ties by flat position ascending; votes are rounded to integers when the
        accumulator holds integer counts (kept as the float value's floor otherwise: use the
        accumulator itself for float votes).
    """
    if accumulator.dim() != 3:
        raise ValueError(f"accumulator must have shape (B, Θ, R), got {tuple(accumulator.shape)}")
    acc = accumulator.detach()
    padded = torch.nn.functional.pad(acc, (1, 1, 1, 1))
    centre = padded[:, 1:-1, 1:-1]
    keep = ((centre > threshold)
            & (centre > padded[:, 1:-1, :-2]) & (centre >= padded[:, 1:-1, 2:])
            & (centre > padded[:, :-2, 1:-1]) & (centre >= padded[:, 2:, 1:-1]))
    out = []
    num_rho = acc.shape[2]
    for image in range(acc.shape[0]):
        flat = torch.nonzero(keep[image].flatten(), as_tuple=True)[0]
        votes = acc[image].flatten()[flat]
        # stable sort on -votes keeps ascending flat order among equal votes (OpenCV's tie rule)
        order = torch.sort(-votes, stable=True).indices
        flat, votes = flat[order], votes[order]
        if lines_max is not None:
            flat, votes = flat[:lines_max], votes[:lines_max]
        out.append(torch.stack([flat // num_rho, flat % num_rho, votes.round().long()], dim=1))
    return out


def hough_lines(edges: torch.Tensor, rho: float, theta: float, threshold: float, *, min_theta: float = 0.0,
                max_theta: float = math.pi, use_edgeval: bool = False,
                lines_max: int | None = None) -> list[torch.Tensor]:
    """``cv2.HoughLinesWithAccumulator`` on a batch: per image ``(N, 3)`` float32 ``(rho, theta, votes)``.

    Args:
        edges: ``(B, 1, H, W)``; non-zero pixels vote.
        rho, theta, threshold, min_theta, max_theta, use_edgeval: as in cv2 (``use_edgeval``
            votes with the pixel's value: the weighted transform).

    Example:
        >>> edges = torch.zeros(1, 1, 20, 30)
        >>> edges[0, 0, :, 7] = 255
        >>> hough_lines(edges, 1, math.pi / 180, 15)[0][0].tolist()
        [7.0, 0.0, 20.0]
    """
    acc = hough_accumulator(edges, rho=rho, theta=theta, min_theta=min_theta, max_theta=max_theta,
                            weighted=use_edgeval)
    grid = hough_grid(edges.shape[2], edges.shape[3], rho=rho, theta=theta, min_theta=min_theta,
                      max_theta=max_theta, device=edges.device)
    out = []
    for peaks in hough_peaks(acc, threshold, lines_max=lines_max):
        out.append(torch.stack([grid.rho_of_bin(peaks[:, 1]), grid.thetas[peaks[:, 0]],
                                peaks[:, 2].to(torch.float32)], dim=1))
    return out


class HoughAccumulator(nn.Module):
    """Module form of :func:`hough_accumulator` (no learnable parameters; holds the grid options).

    Example:
        >>> module = HoughAccumulator(thetas=torch.linspace(-0.05, 0.05, 11), weighted=True, soft_rho=True)
        >>> module(torch.rand(2, 1, 16, 16)).shape
        torch.Size([2, 11, 65])
    """

    def __init__(self, *, rho: float = 1.0, theta: float = math.pi / 180, min_theta: float = 0.0,
                 max_theta: float = math.pi, thetas: torch.Tensor | None = None, weighted: bool = False,
                 soft_rho: bool = False) -> None:
        super().__init__()
        self.options = dict(rho=rho, theta=theta, min_theta=min_theta, max_theta=max_theta, weighted=weighted,
                            soft_rho=soft_rho)
        self.register_buffer("thetas", None if thetas is None else torch.as_tensor(thetas, dtype=torch.float32))

    def forward(self, edges: torch.Tensor) -> torch.Tensor:
        return hough_accumulator(edges, thetas=self.thetas, **self.options)
