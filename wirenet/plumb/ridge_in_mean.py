"""Whether a line of the second look is a ridge in the block means averaged along it: a peak within
a pixel of the line above both sides, not a corner of a rope's or a cable's border and not the
crown of a mound (``docs/detector.md``, "A ridge in the mean")."""

from __future__ import annotations

import torch

#: A ridge in the mean stands above both its sides 2 px out, each by this share of its contrast at
#: least: a wire on a wall that slopes by a third of its contrast per pixel keeps a third; the
#: corner where a rope's or a cable's border meets the wall stands above one side only.
_BOTH_SIDES_SHARE = 0.1


def _ridge_in_mean(y: torch.Tensor, grid: torch.Tensor, b: torch.Tensor, at: torch.Tensor, sign: torch.Tensor,
                   flank_ratio: float, shoulder_ratio: float | None) -> torch.Tensor:
    """Whether each line ``n`` is a thin ridge of ``sign[n]`` in the mean of the block means ``y``
    ``(B, 1, Hb, W)`` along it (``at`` ``(N, R)``: its x in each row of the rectified block image
    that ``grid`` maps, of image ``b[n]``): ``(N,)`` bool.

    The mean across the line ``P(d)`` (``d`` pixels beside it) must have a peak in the line's
    sign at an offset ``k`` of -1, 0 or 1 (``P(k)`` beyond both neighbours; of several, the one
    that stands out most from its nearer neighbour). There the line's contrast,
    ``c = sign (P(k) - (P(k-2) + P(k+2)) / 2)``, must be at least the flanks' difference
    ``|P(k-3) - P(k+3)|`` over ``flank_ratio``; and where the mean keeps falling away from the
    line from 2 to 4 px out on both sides (the crown of a wider mound or trough), the smaller fall,
    ``sign min(P(k-2) - P(k-4), P(k+2) - P(k+4))``, at most ``shoulder_ratio c``.
    """
    reach = 5
    profile = _mean_profile(y, grid, b, at, reach) * sign[:, None].to(y.dtype)  # (N, 11)

    def at_k(offset: int) -> torch.Tensor:
        return profile.gather(1, k + offset)[:, 0]

    centre = torch.arange(reach - 1, reach + 2, device=y.device)  # k = -1, 0, 1
    margin = torch.minimum(profile[:, centre] - profile[:, centre - 1], profile[:, centre] - profile[:, centre + 1])
    best, index = margin.max(dim=1)
    k = centre[index][:, None]
    left, right = at_k(0) - at_k(-2), at_k(0) - at_k(2)
    contrast = 0.5 * (left + right)
    thin = ((best > 0) & (torch.minimum(left, right) >= _BOTH_SIDES_SHARE * contrast)
            & ((at_k(-3) - at_k(3)).abs() <= flank_ratio * contrast))
    if shoulder_ratio is not None:
        shoulders = torch.minimum(at_k(-2) - at_k(-4), at_k(2) - at_k(4))
        thin &= shoulders <= shoulder_ratio * contrast
    return thin


def _mean_profile(y: torch.Tensor, grid: torch.Tensor, b: torch.Tensor, at: torch.Tensor, reach: int) -> torch.Tensor:
    """``(N, 2 reach + 1)``: the mean along each line ``n`` of the rectified block means (``y``
    ``(B, 1, Hb, W)`` through ``grid``, of image ``b[n]``) ``d`` = -reach ... reach pixels beside
    it (``at`` ``(N, R)``: its x in each rectified row), read between columns by linear
    interpolation, rows outside the raw image weighing nothing.

    Only the strip of columns each line reads is rectified (``grid_sample`` at those grid points
    alone gives the same values, to the bit, as rectifying the whole block image, which added a
    fifth to a frame's time where the second look runs).
    """
    rows, width = grid.shape[1], grid.shape[2]
    span = 2 * reach + 4  # floor(at + d) lies within floor(at) -/+ (reach + 1), and each read takes two columns
    start = torch.floor(at).long() - reach - 1  # (N, R)
    cols = start[:, :, None] + torch.arange(span, device=at.device)  # (N, R, S)
    inside = (cols >= 0) & (cols < width)
    points = grid[0][torch.arange(rows, device=at.device)[None, :, None], cols.clamp(0, width - 1)]  # (N, R, S, 2)
    means = torch.empty(cols.shape, dtype=y.dtype, device=y.device)
    cover = torch.empty_like(means)
    ones = y.new_ones((1, 1) + tuple(y.shape[-2:]))
    for image in torch.unique(b).tolist():
        lines = b == image
        where = points[lines].reshape(1, -1, span, 2)
        for out, source in ((means, y[image:image + 1]), (cover, ones)):
            out[lines] = torch.nn.functional.grid_sample(source, where, mode="bilinear", padding_mode="zeros",
                                                         align_corners=True)[0, 0].reshape(-1, rows, span)
    # Read as _sum_along reads the whole rectified image, every offset at once: (N, 2 reach + 1, R).
    shifted = at[:, None, :] + torch.arange(-reach, reach + 1, device=at.device, dtype=at.dtype)[None, :, None]
    low = torch.floor(shifted)
    frac = (shifted - low).to(y.dtype)
    index = low.long() - start[:, None, :]

    def along(strip: torch.Tensor) -> torch.Tensor:
        strip = (strip * inside).transpose(1, 2)  # (N, S, R)
        return (strip.gather(1, index) * (1 - frac) + strip.gather(1, index + 1) * frac).sum(dim=2)

    return along(means) / along(cover).clamp_min(1e-6)
