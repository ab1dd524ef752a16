"""A sensor's hot and dead (stuck) pixels: single pixels, and spots up to 3 px across.

A hot pixel reads bright whatever the light, a dead one dark; long exposures in a dark shaft make
more of them. In a grey camera each is one pixel far above (or below) all eight of its
neighbours, which a wire never is (its pixels lie on a line of like pixels) and a scene rarely is
(through the optics, its detail covers more than one pixel). A JPEG of quality 92 keeps such a
pixel a single pixel: its neighbours move by a grey level or less. In a colour camera a stuck
site of the Bayer mosaic is spread over its 3 x 3 neighbours by demosaicing before the frame is
taken to grey: a spot, brightest in its middle, with nothing two pixels out.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from wirenet.ops._checks import check_image_batch
from wirenet.ops._native import native_available, native_module

__all__ = ["impulse_pixels", "impulse_spots", "fill_impulse_pixels", "FillImpulsePixels"]

#: The codes of what :func:`_find` reports: a hot or dead pixel, a hot or dead spot's centre.
HOT_PIXEL, DEAD_PIXEL, HOT_SPOT, DEAD_SPOT = 1, 2, 3, 4


def _extremes(rows: torch.Tensor, reach: int, high: bool) -> torch.Tensor:
    """The maximum (``high``) or minimum of ``rows[..., x - reach : x + reach + 1]`` for x in [reach, W - reach)."""
    pick = torch.maximum if high else torch.minimum
    width = rows.shape[-1]
    out = rows[..., :width - 2 * reach]
    for k in range(1, 2 * reach + 1):
        out = pick(out, rows[..., k:width - 2 * reach + k])
    return out


def _codes_tensor(images: torch.Tensor, rows: torch.Tensor, single_min: float, spot_min: float,
                  spread: float) -> torch.Tensor:
    """:func:`_find`'s codes as a ``(B, R, W)`` uint8 tensor, with element-wise tensor operations."""
    batch, _, height, width = images.shape
    work = images[:, 0].detach()
    work = work if work.is_floating_point() else work.to(torch.int32)
    codes = torch.zeros((batch, rows.numel(), width), dtype=torch.uint8, device=images.device)
    if width < 3 or rows.numel() == 0:
        return codes

    def at(offset: int) -> torch.Tensor:
        return work[:, (rows + offset).clamp(0, height - 1)]

    up, mid, down = at(-1), at(0), at(1)
    centre = mid[..., 1:-1]
    near_high = torch.maximum(torch.maximum(_extremes(up, 1, True), _extremes(down, 1, True)),
                              torch.maximum(mid[..., :-2], mid[..., 2:]))
    near_low = torch.minimum(torch.minimum(_extremes(up, 1, False), _extremes(down, 1, False)),
                             torch.minimum(mid[..., :-2], mid[..., 2:]))
    inner = codes[..., 1:-1]
    if single_min > 0:
        inner[centre - near_high >= single_min] = HOT_PIXEL
        inner[near_low - centre >= single_min] = DEAD_PIXEL
    if spot_min <= 0 or width < 5:
        return codes
    up2, down2 = at(-2), at(2)
    far_high = torch.maximum(torch.maximum(_extremes(up2, 2, True), _extremes(down2, 2, True)), torch.maximum(
        torch.maximum(torch.maximum(up[..., :-4], up[..., 4:]), torch.maximum(mid[..., :-4], mid[..., 4:])),
        torch.maximum(down[..., :-4], down[..., 4:])))
    far_low = torch.minimum(torch.minimum(_extremes(up2, 2, False), _extremes(down2, 2, False)), torch.minimum(
        torch.minimum(torch.minimum(up[..., :-4], up[..., 4:]), torch.minimum(mid[..., :-4], mid[..., 4:])),
        torch.minimum(down[..., :-4], down[..., 4:])))
    p = mid[..., 2:-2]
    spread_range = spread * (far_high - far_low)
    above, below = p - far_high, far_low - p
    valid = ((rows >= 2) & (rows <= height - 3))[None, :, None]
    hot = valid & (p >= near_high[..., 1:-1]) & (above >= spot_min) & (above >= spread_range)
    dead = valid & (p <= near_low[..., 1:-1]) & (below >= spot_min) & (below >= spread_range)
    spots = codes[..., 2:-2]
    spots[hot] = HOT_SPOT
    spots[dead & ~hot] = DEAD_SPOT
    return codes


def _find(images: torch.Tensor, rows: torch.Tensor, *, single_min: float | None,
          spot_min: float | None, spread: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Hot and dead pixels and spot centres on ``rows`` (ascending, in [1, H - 2]) of ``(B, 1, H, W)`` images.

    Returns ``positions``, flat indices into ``images`` (frame by frame, then row, then x), and
    their ``codes`` (:data:`HOT_PIXEL` ... :data:`DEAD_SPOT`; a spot's centre that is also a
    single hot or dead pixel is reported as the spot). ``None`` turns a test off. Integer images
    compare their integer differences with the thresholds rounded up, as equivalent.
    """
    integer = not images.is_floating_point()
    single = 0 if single_min is None else (math.ceil(single_min) if integer else single_min)
    spot = 0 if spot_min is None else (math.ceil(spot_min) if integer else spot_min)
    if (images.dtype == torch.uint8 and images.device.type == "cpu" and float(spread).is_integer()
            and native_available("impulses")):
        # one pass over each row in the cache (csrc/impulses.cpp): the same codes
        pixels = images[:, 0].contiguous()
        chosen = rows.to(torch.int64).contiguous()
        capacity = 1 << 16
        while True:
            positions = torch.empty(capacity, dtype=torch.int64)
            codes = torch.empty(capacity, dtype=torch.uint8)
            found = native_module("impulses").find_impulses(
                # past 255 a bar is never met: capped, the loop's integer products cannot overflow
                pixels.numpy(), chosen.numpy(), min(int(single), 256), min(int(spot), 256), min(int(spread), 256),
                positions.numpy(), codes.numpy())
            if found <= capacity:
                return positions[:found], codes[:found]
            capacity = found
    codes = _codes_tensor(images, rows.to(images.device), single, spot, spread)
    frame, row, column = codes.nonzero(as_tuple=True)
    height, width = images.shape[-2:]
    return (frame * height + rows.to(images.device)[row]) * width + column, codes[frame, row, column]


def _all_rows(images: torch.Tensor) -> torch.Tensor:
    return torch.arange(1, max(1, images.shape[-2] - 1), device=images.device)


def _mask(images: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
    mask = torch.zeros(images.shape, dtype=torch.bool, device=images.device)
    mask.view(-1)[positions] = True
    return mask


def _check_threshold(threshold: float, name: str = "threshold") -> None:
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) or not (
            math.isfinite(threshold) and threshold > 0):
        raise ValueError(f"{name} must be a finite number of grey levels > 0, got {threshold!r}")


def impulse_pixels(image: torch.Tensor, *, threshold: float = 60.0) -> torch.Tensor:
    """Pixels at least ``threshold`` above all eight neighbours (hot) or below all eight (dead).

    Args:
        image: ``(B, 1, H, W)`` on the 0-255 scale, any real dtype.
        threshold: grey levels, > 0. The twin's frames reach 38 (1,024 measured; in session 3's
            glare, at 3.5 times the sensor gain); a pixel stuck at 255 clears 60 on backgrounds
            up to 195, one stuck at 0 on backgrounds from 60.

    Returns:
        ``(B, 1, H, W)`` bool; the border pixels, which lack neighbours, are never impulses.

    Notes:
        Two hot pixels side by side are not impulses (each has a bright neighbour); nor is a hot
        pixel that a colour camera's demosaicing has spread over its neighbours (see
        :func:`impulse_spots`).

    Example:
        >>> image = torch.full((1, 1, 5, 5), 60, dtype=torch.uint8)
        >>> image[0, 0, 2, 3] = 255
        >>> impulse_pixels(image).nonzero().tolist()
        [[0, 0, 2, 3]]
    """
    check_image_batch(image, "image")
    _check_threshold(threshold)
    positions, _ = _find(image, _all_rows(image), single_min=threshold, spot_min=None, spread=0.0)
    return _mask(image, positions)


def impulse_spots(image: torch.Tensor, *, threshold: float = 30.0, spread: float = 3.0) -> torch.Tensor:
    """The centres of bright (hot) or dark (dead) spots up to 3 px across.

    A centre is at least as bright as its eight neighbours and at least ``threshold`` above every
    pixel of the ring two pixels out, and at least ``spread`` times that ring's range (its
    maximum less its minimum); a dead spot's centre likewise, dark.

    Args:
        image: ``(B, 1, H, W)`` on the 0-255 scale, any real dtype.
        threshold: grey levels, > 0.
        spread: how many times the ring's range the centre must stand out by, >= 0. A spot on a
            plain wall stands out by many times its noise; a speck of texture or a noise peak in
            glare (the twin's: up to 38 grey levels above its eight neighbours), by a few times
            its ring's range at most.

    Returns:
        ``(B, 1, H, W)`` bool; pixels within 2 px of the border are never centres.

    Notes:
        Measured (docs/detector.md, "Hot and dead pixels"): on a wall of 100, a Bayer site stuck
        at 255 raises the grey frame's centre by 91, 46 and 18 (green, red, blue sites; bilinear
        demosaicing) and its nearest neighbours by up to a quarter of that; nothing two pixels
        out. At the defaults no pixel of the 1,024 twin frames measured is a centre.

    Example:
        >>> image = torch.full((1, 1, 7, 7), 100, dtype=torch.uint8)
        >>> image[0, 0, 2:5, 2:5] = 123
        >>> image[0, 0, 3, 3] = 146
        >>> impulse_spots(image).nonzero().tolist()
        [[0, 0, 3, 3]]
    """
    check_image_batch(image, "image")
    _check_threshold(threshold)
    _check_spread(spread)
    positions, _ = _find(image, _all_rows(image), single_min=None, spot_min=threshold, spread=spread)
    return _mask(image, positions)


def _check_spread(spread: float) -> None:
    if isinstance(spread, bool) or not isinstance(spread, (int, float)) or not (
            math.isfinite(spread) and spread >= 0):
        raise ValueError(f"spread must be a finite number >= 0, got {spread!r}")


def _fill_values(images: torch.Tensor, positions: torch.Tensor, codes: torch.Tensor,
                 dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """The pixels to replace (flat indices into ``images``) and their new values, each pixel once.

    A spot's 3 x 3 is filled column by column along the line from the pixel two rows above to the
    one two rows below; a single pixel takes the mean of the pixels above and below. Values are
    read from ``images`` as it is. A pixel that several fills cover takes the first: spots before
    single pixels, each in the order found.
    """
    width = images.shape[-1]
    flat = images.reshape(-1)
    spot = codes >= HOT_SPOT
    dy = torch.tensor([-1, -1, -1, 0, 0, 0, 1, 1, 1], device=positions.device)
    dx = torch.tensor([-1, 0, 1, -1, 0, 1, -1, 0, 1], device=positions.device)
    columns = positions[spot][:, None] + dx  # (N, 9): each spot's 3 x 3, spot by spot
    above, below = flat[columns - 2 * width].to(dtype), flat[columns + 2 * width].to(dtype)
    singles = positions[~spot]
    ids = torch.cat([(columns + dy * width).reshape(-1), singles])
    values = torch.cat([((above * (2 - dy) + below * (2 + dy)) / 4).reshape(-1),
                        (flat[singles - width].to(dtype) + flat[singles + width].to(dtype)) / 2])
    if ids.numel():
        # keep each pixel's first fill: spots (in the order found, each row of its 3 x 3 in turn) first
        order = torch.arange(ids.numel(), device=ids.device)
        _, inverse = torch.unique(ids, return_inverse=True)
        first = torch.full((int(inverse.max()) + 1,), ids.numel(), device=ids.device).scatter_reduce(
            0, inverse, order, reduce="amin")
        keep = first[inverse] == order
        ids, values = ids[keep], values[keep]
    return ids, values


def fill_impulse_pixels(image: torch.Tensor, *, threshold: float | None = 60.0, spot_threshold: float | None = 30.0,
                        spread: float = 3.0) -> torch.Tensor:
    """``image`` with its :func:`impulse_pixels` and :func:`impulse_spots` filled from the pixels above and below.

    A single pixel takes the mean of the pixels above and below it; a spot's 3 x 3, in each of its
    columns, the straight line between the pixels two rows above and two rows below. The pixels
    above and below, not all neighbours: a near-vertical line through an impulse runs through them
    too, so it is kept, where the neighbours' median would cut it. Where fills overlap, a pixel
    takes the first (spots before single pixels, in raster order of their centres), and every fill
    reads the image as it was.

    Args:
        image: ``(B, 1, H, W)`` on the 0-255 scale.
        threshold: see :func:`impulse_pixels`; ``None``: no single pixels.
        spot_threshold, spread: see :func:`impulse_spots`; ``spot_threshold=None``: no spots.

    Returns:
        ``(B, 1, H, W)``, floating (float32 for integer input); gradients flow to the pixels kept
        and, for the filled ones, to the pixels they were filled from.

    Example:
        >>> image = torch.full((1, 1, 5, 5), 60.0)
        >>> image[0, 0, 2, 3] = 255.0
        >>> float(fill_impulse_pixels(image).max())
        60.0
    """
    check_image_batch(image, "image")
    for name, value in (("threshold", threshold), ("spot_threshold", spot_threshold)):
        if value is not None:
            _check_threshold(value, name)
    _check_spread(spread)
    out = image.clone(memory_format=torch.contiguous_format) if image.is_floating_point() else image.float()
    positions, codes = _find(image, _all_rows(image), single_min=threshold, spot_min=spot_threshold, spread=spread)
    ids, values = _fill_values(image, positions, codes, out.dtype)
    return out.view(-1).index_put((ids,), values).view(out.shape)


class FillImpulsePixels(nn.Module):
    """Module form of :func:`fill_impulse_pixels` (no learnable parameters).

    Example:
        >>> FillImpulsePixels()(torch.rand(2, 1, 8, 16)).shape
        torch.Size([2, 1, 8, 16])
    """

    def __init__(self, *, threshold: float | None = 60.0, spot_threshold: float | None = 30.0,
                 spread: float = 3.0) -> None:
        super().__init__()
        for name, value in (("threshold", threshold), ("spot_threshold", spot_threshold)):
            if value is not None:
                _check_threshold(value, name)
        _check_spread(spread)
        self.threshold, self.spot_threshold, self.spread = threshold, spot_threshold, spread

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return fill_impulse_pixels(image, threshold=self.threshold, spot_threshold=self.spot_threshold,
                                   spread=self.spread)
