"""The detector's first stage: rows averaged in blocks, a sensor's hot and dead pixels filled in
first, and the thin-ridge response of the blocks with the detector's guard and isolation."""

from __future__ import annotations

import numpy as np
import torch

from wirenet.ops._checks import check_image_batch
from wirenet.ops.impulse_pixels import _fill_values, _find
from wirenet.ops.thin_ridge import thin_ridge
from wirenet.plumb.params import PlumbParams

#: :func:`row_blocks` looks for hot and dead pixels in every ``_IMPULSE_SAMPLE_STEP``-th row from
#: ``_IMPULSE_SAMPLE_FIRST`` first and repairs the frames where it finds ``_IMPULSE_SAMPLE_MIN`` or more.
_IMPULSE_SAMPLE_FIRST, _IMPULSE_SAMPLE_STEP, _IMPULSE_SAMPLE_MIN = 8, 16, 2
#: :func:`row_blocks` takes a spot for a stuck site of a colour camera's mosaic where its centre stands
#: out by this many times the range of the ring two pixels out (``PlumbParams.hot_spot_min``).
_HOT_SPOT_SPREAD = 3.0


def _row_median(x: torch.Tensor) -> torch.Tensor:
    """``x.median(dim=1).values`` of a ``(B, N)`` tensor (the lower median).

    On the CPU, for float32 and float64 without gradients and NaNs, it is NumPy's selection
    instead: the same element, about five times faster than ``torch.median`` on the detector's
    750 k values per image.
    """
    if (x.device.type != "cpu" or x.dtype not in (torch.float32, torch.float64) or x.requires_grad
            or x.shape[1] == 0 or bool(torch.isnan(x).any())):
        return x.median(dim=1).values
    k = (x.shape[1] - 1) // 2
    return torch.from_numpy(np.partition(x.numpy(), k, axis=1)[:, k].copy())


def _block_size(width: int, params: PlumbParams) -> int:
    return max(1, round(params.block_rows * width / 4000))


def _isolation(width: int, params: PlumbParams) -> int:
    return max(params.guard + 1, round(params.isolation * width / 4000)) if params.isolation else 0


def _ridge_response(means: torch.Tensor, params: PlumbParams, *, tolerance=0.0, signed: bool = False,
                    kernel: str = "laplace") -> torch.Tensor:
    """:func:`~wirenet.ops.thin_ridge.thin_ridge` of row blocks with the detector's guard and isolation."""
    isolation = _isolation(means.shape[-1], params)
    # one quiet side only where the surround is 3 px or more: narrower, it adds clutter and no wires
    sides = params.isolated_sides if isolation - params.guard >= 3 else 2
    return thin_ridge(means, guard=params.guard, isolation=isolation, isolated_sides=sides,
                      halo=params.halo if sides == 1 else 0.0, tolerance=tolerance, signed=signed, kernel=kernel)


def row_blocks(images: torch.Tensor, *, params: PlumbParams = PlumbParams()) -> torch.Tensor:
    """The detector's first stage: rows averaged in blocks of ``params.block_rows`` (scaled to the width).

    The wire is plumb, so averaging along the rows leaves it untouched and lowers the noise by the
    square root of the block height; the data shrinks by the same factor, which is why a batch
    run does this where the image is decoded (see :mod:`wirenet.detect`).

    Args:
        images: ``(B, 1, H, W)``, uint8 or floating.

    Hot and dead pixels and spots are filled in first, in the frames that show them
    (``params.hot_pixel_min``, ``params.hot_spot_min``).

    Returns:
        ``(B, 1, H // block, W)`` float32 (floating input keeps its dtype and its gradients); the
        rows below the last whole block are dropped. For uint8 input the sums are exact integers,
        so the result equals ``images.float()`` averaged the same way, bit for bit.

    Example:
        >>> row_blocks(torch.full((1, 1, 3000, 4000), 7, dtype=torch.uint8)).shape
        torch.Size([1, 1, 187, 4000])
    """
    check_image_batch(images, "images")
    batch, _, height, width = images.shape
    block = _block_size(width, params)
    blocks = height // block
    if blocks < 2 or width <= 2 * params.guard + 2:
        raise ValueError(f"images of {width} x {height} are too small for the plumb-line detector")
    rows = images[:, :, :blocks * block].reshape(batch, 1, blocks, block, width)
    if images.is_floating_point():
        means = rows.mean(dim=3)
    elif images.dtype != torch.uint8:
        means = rows.float().mean(dim=3)
    else:
        # integer sums row by row instead of a float copy of the whole image: 4x less memory traffic
        total = rows[:, :, :, 0].to(torch.int16 if block <= 128 else torch.int32)
        for r in range(1, block):
            total += rows[:, :, :, r]
        means = total.float() / block
    if params.hot_pixel_min is None and params.hot_spot_min is None:
        return means
    # spots centred up to row blocks * block change the last block's rows: their test reads 2 rows below
    frames, change = _impulse_changes(images[:, :, :min(height, blocks * block + 3)], means.dtype, block, blocks,
                                      params)
    if frames.numel() == 0:
        return means
    # the sums with the changes added, then divided: the blocks of the repaired image to the bit
    sums = total[frames].to(means.dtype) if images.dtype == torch.uint8 else rows[frames].to(means.dtype).sum(dim=3)
    return means.index_copy(0, frames, (sums + change) / block)


def _impulse_changes(images: torch.Tensor, dtype: torch.dtype, block: int, blocks: int,
                     params: PlumbParams) -> tuple[torch.Tensor, torch.Tensor]:
    """The frames that show hot or dead pixels or spots, and what filling them changes their blocks' sums by.

    ``images`` holds the rows the ``blocks`` blocks average and the rows below them that the tests
    read. Returns ``(F,)`` frame indices and ``(F, 1, blocks, W)`` changes
    (:func:`~wirenet.ops.impulse_pixels.fill_impulse_pixels`'s fills).
    """
    batch, _, height, width = images.shape
    tests = dict(single_min=params.hot_pixel_min, spot_min=params.hot_spot_min, spread=_HOT_SPOT_SPREAD)
    sampled = torch.arange(_IMPULSE_SAMPLE_FIRST, height - 1, _IMPULSE_SAMPLE_STEP, device=images.device)
    positions, _ = _find(images.detach(), sampled, **tests)
    shown = torch.bincount(positions // (height * width), minlength=batch) >= _IMPULSE_SAMPLE_MIN
    frames = shown.nonzero()[:, 0]
    change = torch.zeros((frames.numel(), 1, blocks, width), dtype=dtype, device=images.device)
    if frames.numel() == 0:
        return frames, change
    chosen = images if frames.numel() == batch else images[frames]
    positions, codes = _find(chosen.detach(), torch.arange(1, height - 1, device=images.device), **tests)
    ids, values = _fill_values(chosen, positions, codes, dtype)
    row = ids // width % height
    inside = row < blocks * block
    ids, values, row = ids[inside], values[inside], row[inside]
    frame = ids // (height * width)
    change.index_put_((frame, torch.zeros_like(frame), row // block, ids % width),
                      values - chosen.reshape(-1)[ids].to(dtype), accumulate=True)
    return frames, change
