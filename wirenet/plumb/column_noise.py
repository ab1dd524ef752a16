"""A sensor's column fixed-pattern noise, as offsets (:func:`column_pattern`) or as gains of their
own on the odd and even columns (:func:`column_gain`), found in the row blocks and taken off them."""

from __future__ import annotations

import math

import numpy as np
import torch

from wirenet.ops._checks import check_image_batch
from wirenet.plumb.params import _COLUMN_PATTERN_STRIPES, PlumbParams

#: and takes off each column's offset less a Gaussian of this many pixels of the offsets: the
#: detector's kernels read 1-8 px, so the column noise left, smoothed over 3 px, is too smooth for them.
_COLUMN_PATTERN_SMOOTHING = 3.0
#: and leaves a column as it is where the offset found exceeds this many times the median offset of
#: the columns that showed the pattern, and this many robust deviations of all the offsets: a
#: sensor's are alike across the frame, a structure's stand out.
_COLUMN_PATTERN_LIMIT = 4.0
_COLUMN_PATTERN_SPREAD_LIMIT = 4.5
#: :func:`column_gain` leaves out columns darker than this many grey levels (their relative values are noise).
_COLUMN_GAIN_DARK = 2.0
#: and finds a gain pattern in a stripe where the two halves agree in sign on this share of its columns.
_COLUMN_GAIN_AGREEMENT = 0.7
#: A frame in which both find a pattern is taken as gains where its halves' fine-scale values, relative
#: to their columns' levels, disagree by less than this share of their disagreement in grey levels.
_COLUMN_GAIN_FIT = 0.8


def column_pattern(means: torch.Tensor, *, params: PlumbParams = PlumbParams()) -> torch.Tensor:
    """A sensor's column fixed-pattern noise in row blocks: each column's offset, or zeros where a frame shows none.

    Column amplifiers and converters give every pixel column of a sensor its own small offset, the
    same in every row. Summed along a column over the height, as the detector sums a wire's
    contrast, a fraction of a grey level of it stands out like a faint wire, and near the principal
    point, where undistortion leaves a pixel column straight, the column is a plumb line. Scene
    structure does not do that across the frame: a wire, a rope or a step that is plumb in the world
    bends with the distortion, so it stays on one pixel column in a stripe or two near the
    principal point at most.

    Args:
        means: ``(B, 1, Hb, W)`` row blocks (:func:`row_blocks`), two rows of blocks or more.
        params: ``column_pattern_stripes`` and ``column_pattern_z`` (see :class:`PlumbParams`).

    Returns:
        ``(B, W)`` in ``means``' floating dtype, without gradients: the offset to take off each
        column of every block, zeros for a frame in which no pattern is found (and for every frame
        when ``params.column_pattern_stripes`` is ``None``).

    Notes:
        Found: the Laplacian across x (``L = p - (p_left + p_right) / 2``) of the blocks' mean over
        the top half and over the bottom half agree on a column (the same sign, both beyond
        ``column_pattern_z`` times the robust standard deviation of their difference over the
        columns where they are not both 0, divided by the square root of 2) in at least
        ``column_pattern_stripes`` of 40 stripes of the width.

        The offset, from each half of the height: the mean of the middle half of each column's
        blocks there (so a wire that crosses the column over less than a quarter of them does
        not enter it), less a 3-px Gaussian of those means across x (what is left of the pattern
        is too smooth for the detector's kernels, which read 1-8 px); then of the two halves'
        values the one nearer zero where they have the same sign, else zero; and zero where
        that exceeds both four times the median offset of the columns that showed the pattern
        and 4.5 robust standard deviations of all the offsets. A sensor's offset is the
        same in both halves and like the other columns'; the border or the gap of a rope that
        stays near one column (near the principal point) changes along the height or stands
        out, and taking its mean off every block would draw a line of its own there. A wire
        that stays on one pixel column over more than a quarter of the height, in a frame with
        such noise, is taken off with the pattern if it is as faint as the pattern's offsets:
        the frame cannot tell the two apart there.

    Example:
        >>> means = 100 + torch.randn(1, 1, 200, 800) * 0.2
        >>> means += torch.randn(800) * 0.5  # every column offset, the same in every row
        >>> offsets = column_pattern(means)
        >>> bool(offsets.abs().amax() > 0), float((means - offsets[:, None, None]).mean(dim=2).std()) < 0.2
        (True, True)
    """
    check_image_batch(means, "means")
    batch, _, blocks, width = means.shape
    dtype = means.dtype if means.is_floating_point() else torch.float32
    offsets = torch.zeros(batch, width, dtype=dtype, device=means.device)
    if params.column_pattern_stripes is None or blocks < 2 or width < 3:
        return offsets
    with torch.no_grad():
        y = means[:, 0].detach().to(dtype)
        half = blocks // 2
        top, bottom = (_across_laplacian(part.mean(dim=1)) for part in (y[:, :half], y[:, half:2 * half]))
        found, agreed = _pattern_shown(top, bottom, params)
        if bool(found.any()):
            # each half's level of every column (its middle half of blocks), its fine-scale part
            halves = [_middle_mean(part[found]) for part in (y[:, :half], y[:, half:])]
            upper, lower = (level - _gaussian_across(level, _COLUMN_PATTERN_SMOOTHING) for level in halves)
            offsets[found] = _pattern_value(upper, lower, agreed[found])
    return offsets


def column_gain(means: torch.Tensor, *, params: PlumbParams = PlumbParams()) -> torch.Tensor:
    """A sensor's column gain pattern in row blocks: each column's gain less 1, or zeros where a frame shows none.

    Some sensors read their odd and even columns (or every column) through amplifiers of slightly
    different gain: each column is then scaled by its own factor, so its offset from its
    neighbours grows with the light on it. Near the principal point such a column is as much a
    plumb line as an offset one is (:func:`column_pattern`), but where the top of the frame is lit
    and the bottom is not, the two halves' offsets differ and :func:`column_pattern` does not find
    the pattern; relative to each column's level, the halves agree.

    Args:
        means: ``(B, 1, Hb, W)`` row blocks (:func:`row_blocks`), two rows of blocks or more.
        params: ``column_pattern_stripes`` (see :class:`PlumbParams`), as for :func:`column_pattern`.

    Returns:
        ``(B, Hb, W)`` in ``means``' floating dtype, without gradients: ``g``, each block's gain
        less 1 (the blocks divided by ``1 + g`` have none; the top half's blocks share one value per
        column, the bottom half's another), zeros for a frame in which no pattern is found (and
        for every frame when ``params.column_pattern_stripes`` is ``None``; where no frame of the
        batch shows one, a read-only view of one row of zeros).

    Notes:
        Each half's mean profile is divided by its 3-px Gaussian across x (its level; columns
        darker than 2 grey levels there are left out). Found: the Laplacians across x of the two
        halves' relative profiles have the same sign on 70 % or more of the columns of at least
        ``column_pattern_stripes`` of 40 stripes of the width (noise and texture: about half; in
        1,264 twin and wall frames without such a pattern, one stripe at most reached 70 %). A
        share of signs, not a size: a JPEG keeps a pattern on every column unevenly, more in one
        half than in the other, which leaves :func:`column_pattern`'s test (sizes beyond the
        spread of the halves' difference) short of it. Each half's ``g`` per column: the mean of
        its middle half of blocks relative to its 3-px Gaussian, less 1, and zero where that stands
        far beyond the values of the columns that agreed (:func:`column_pattern`'s limit). Each
        half keeps its own: where a JPEG rounded the pattern away over a stretch of one half's
        columns, the smaller of the two halves' values would leave the other's as a line.

        The detector divides the gains out where :func:`column_pattern` finds no offsets, and
        where it finds them too but the two halves' fine-scale values agree better relative to
        their columns' levels than in grey levels (a strong gain pattern in a frame lit evenly
        enough passes the offsets' test as well; an offset stays the same whatever the light).

    Example:
        >>> light = torch.linspace(40, 160, 200)[:, None]  # the top dark, the bottom lit
        >>> odd_even = 1 + 0.01 * (-1) ** torch.arange(800)  # odd and even columns' gains 1 -+ 0.01
        >>> means = (light + torch.randn(1, 1, 200, 800) * 0.2) * odd_even
        >>> gains = column_gain(means)
        >>> gains.shape, float((means[0, 0] / (1 + gains[0])).mean(dim=0).diff().abs().mean()) < 0.05
        (torch.Size([1, 200, 800]), True)
    """
    check_image_batch(means, "means")
    batch, _, blocks, width = means.shape
    dtype = means.dtype if means.is_floating_point() else torch.float32
    # no pattern: zeros as a view of one row, so that the check costs no 3 MB of zeros per frame
    none = torch.zeros(batch, 1, width, dtype=dtype, device=means.device).expand(batch, blocks, width)
    if params.column_pattern_stripes is None or blocks < 2 or width < 3:
        return none
    with torch.no_grad():
        y = means[:, 0].detach().to(dtype)
        half = blocks // 2
        top, bottom = (_across_laplacian(_relative(part.mean(dim=1))) for part in (y[:, :half], y[:, half:2 * half]))
        # the share of each stripe's columns on which the halves agree in sign: a half of them
        # for noise and texture (the two halves are different parts of the wall), nearly all for
        # a pattern on every column, however unevenly a JPEG has kept it in the two halves
        both = (top != 0) & (bottom != 0)
        agreed = (torch.sign(top) == torch.sign(bottom)) & both
        stripes = min(_COLUMN_PATTERN_STRIPES, width)
        step = width // stripes
        share = (agreed[:, :stripes * step].reshape(batch, stripes, step).sum(dim=2)
                 / both[:, :stripes * step].reshape(batch, stripes, step).sum(dim=2).clamp_min(1))
        found = (share >= _COLUMN_GAIN_AGREEMENT).sum(dim=1) >= params.column_pattern_stripes
        if not bool(found.any()):
            return none
        gains = torch.zeros(batch, blocks, width, dtype=dtype, device=means.device)
        # each half its own gains: a JPEG keeps the pattern over a stretch of columns in one half
        # and rounds it away in the other, and the smaller of the two would leave a line there
        upper, lower = (_limited(_relative(_middle_mean(part[found])), agreed[found])
                        for part in (y[:, :half], y[:, half:]))
        gains[found] = torch.cat([upper[:, None].expand(-1, half, -1),
                                  lower[:, None].expand(-1, blocks - half, -1)], dim=1)
    return gains


def _gains_fit_better(means: torch.Tensor, frames: torch.Tensor) -> torch.Tensor:
    """Whether each of ``frames`` (``(B,)`` bool) of ``means`` ``(B, 1, Hb, W)`` holds a column pattern
    that gains tell better than offsets: its two halves' fine-scale column values (the middle half
    of each half's blocks less their 3-px Gaussian across x) agree more closely relative to each
    column's level than in grey levels, by a margin (``_COLUMN_GAIN_FIT``). An offset is the same
    in both halves whatever their light; a gain's grows with it."""
    chosen = torch.zeros_like(frames)
    y = means[frames, 0].detach()
    y = y if y.dtype == torch.float64 else y.float()
    half = y.shape[1] // 2
    fine, relative = [], []
    for part in (y[:, :half], y[:, half:]):
        level = _middle_mean(part)
        smooth = _gaussian_across(level, _COLUMN_PATTERN_SMOOTHING)
        fine.append(level - smooth)
        relative.append((level - smooth) / smooth.clamp_min(_COLUMN_GAIN_DARK))

    def mismatch(upper: torch.Tensor, lower: torch.Tensor) -> torch.Tensor:  # (N,): median |u - v| / (|u| + |v|)
        total = upper.abs() + lower.abs()
        share = torch.where(total > 0, (upper - lower).abs() / torch.where(total > 0, total, 1), torch.nan)
        return share.nanmedian(dim=1).values

    chosen[frames] = mismatch(*relative) < _COLUMN_GAIN_FIT * mismatch(*fine)
    return chosen


def _relative(profile: torch.Tensor) -> torch.Tensor:
    """``(B, W)`` profiles divided by their 3-px Gaussian across x, less 1; 0 where that is under 2 grey levels."""
    level = _gaussian_across(profile, _COLUMN_PATTERN_SMOOTHING)
    lit = level >= _COLUMN_GAIN_DARK
    return torch.where(lit, profile / torch.where(lit, level, torch.ones_like(level)) - 1, torch.zeros_like(level))


def _pattern_shown(top: torch.Tensor, bottom: torch.Tensor, params: PlumbParams) -> tuple[torch.Tensor, torch.Tensor]:
    """Whether the halves' Laplacians ``(B, W)`` agree on a column in enough stripes: ``found (B,)``
    and ``agreed (B, W)``."""
    batch, width = top.shape
    # each half's own noise, over the columns that have any (not a stretch clipped to black)
    difference = torch.where((top != 0) | (bottom != 0), top - bottom, torch.nan)
    deviation = (difference - difference.nanmedian(dim=1, keepdim=True).values).abs()
    spread = 1.4826 * deviation.nanmedian(dim=1).values.nan_to_num(0.0) / math.sqrt(2)
    bar = params.column_pattern_z * spread.clamp_min(torch.finfo(top.dtype).tiny)[:, None]
    agreed = (torch.sign(top) == torch.sign(bottom)) & (top.abs() > bar) & (bottom.abs() > bar)
    stripes = min(_COLUMN_PATTERN_STRIPES, width)
    step = width // stripes
    shown = agreed[:, :stripes * step].reshape(batch, stripes, step).any(dim=2).sum(dim=1)
    return shown >= params.column_pattern_stripes, agreed


def _pattern_value(upper: torch.Tensor, lower: torch.Tensor, agreed: torch.Tensor) -> torch.Tensor:
    """Each column's pattern from the two halves' fine-scale values ``(B, W)``: of the two the one
    nearer zero where they agree in sign (a sensor's pattern is the same in both, a rope's or a
    step's border near the principal point is not), else zero; and zero where that stands far beyond
    the values of the columns that showed the pattern (``agreed``)."""
    agree = torch.sign(upper) == torch.sign(lower)
    value = torch.where(agree, torch.sign(upper) * torch.minimum(upper.abs(), lower.abs()), torch.zeros_like(upper))
    return _limited(value, agreed)


def _limited(value: torch.Tensor, agreed: torch.Tensor) -> torch.Tensor:
    """``value`` ``(B, W)``, zero where it stands far beyond the values of the columns that showed the
    pattern (``agreed``)."""
    # a value far beyond those of the columns that showed the pattern is a structure's (a rope's
    # border or gap that stays on one column near the principal point): left in place (after a
    # JPEG most columns' values are rounded away and those that showed it are the pattern;
    # without one, the pattern is on every column, and its spread tells)
    shown_level = torch.where(agreed, value.abs(), torch.nan).nanmedian(dim=1, keepdim=True).values
    spread_level = 1.4826 * value.abs().median(dim=1, keepdim=True).values
    limit = torch.maximum(_COLUMN_PATTERN_LIMIT * shown_level, _COLUMN_PATTERN_SPREAD_LIMIT * spread_level)
    return torch.where(value.abs() <= limit, value, torch.zeros_like(value))


def _middle_mean(blocks: torch.Tensor) -> torch.Tensor:
    """The mean of the middle half of each column's values, ``(B, N, W) -> (B, W)``: a wire that
    crosses the column over under a quarter of them does not enter it.

    On the CPU it is NumPy's selection (the same values, summed in another order: within float
    round-off of the sort), twice as fast as sorting every column.
    """
    count = blocks.shape[1]
    quarter = count // 4
    columns = blocks.transpose(1, 2)
    if blocks.device.type == "cpu" and not blocks.requires_grad and count > 1:
        chosen = np.partition(columns.contiguous().numpy(), [quarter, count - quarter - 1], axis=-1)
        middle = chosen[..., quarter:count - quarter].mean(axis=-1, dtype=np.float64)
        return torch.from_numpy(middle).to(blocks.dtype)
    return columns.sort(dim=-1).values[..., quarter:count - quarter].mean(dim=-1)


def _across_laplacian(profile: torch.Tensor) -> torch.Tensor:
    """``p - (p_left + p_right) / 2`` of ``(B, W)`` profiles, the ends repeated."""
    padded = torch.nn.functional.pad(profile[:, None], (1, 1), mode="replicate")[:, 0]
    return profile - 0.5 * (padded[:, :-2] + padded[:, 2:])


def _gaussian_across(profile: torch.Tensor, sigma: float) -> torch.Tensor:
    """``(B, W)`` profiles smoothed by a Gaussian of ``sigma`` pixels across x, the ends repeated."""
    reach = math.ceil(4 * sigma)
    taps = torch.arange(-reach, reach + 1, dtype=profile.dtype, device=profile.device)
    kernel = torch.exp(-0.5 * (taps / sigma) ** 2)
    kernel = kernel / kernel.sum()
    padded = torch.nn.functional.pad(profile[:, None], (reach, reach), mode="replicate")
    return torch.nn.functional.conv1d(padded, kernel.view(1, 1, -1))[:, 0]
