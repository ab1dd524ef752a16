"""Single-pixel impulses: a sensor's hot and dead (stuck) pixels.

A hot pixel reads bright whatever the light, a dead one dark; long exposures in a dark shaft make
more of them. Each is one pixel far above (or below) all eight of its neighbours, which a wire
never is (its pixels lie on a line of like pixels) and a scene rarely is (through the optics, its
detail covers more than one pixel). A JPEG of quality 92 keeps such a pixel a single pixel: its
neighbours move by a grey level or less.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from wirenet.ops._checks import check_image_batch

__all__ = ["impulse_pixels", "fill_impulse_pixels", "FillImpulsePixels"]


def _impulses_flat(up: torch.Tensor, mid: torch.Tensor, down: torch.Tensor, threshold: float, kind: str,
                   out: torch.Tensor | None = None) -> torch.Tensor:
    """Hot (``kind="hot"``) or dead impulses of ``mid[1:-1]``, given the pixels just above (``up``) and below (``down``).

    ``up``, ``mid`` and ``down`` are 1-D views of equal length, rows laid end to end, so that
    every step is one pass over contiguous memory (2-D slices of rows run about ten times slower);
    a row's first and last pixels get the neighbouring rows' pixels beside them, so the caller
    drops them. Computed in the input's dtype, in two buffers reused, so an 8-bit frame is read as
    bytes; a difference is only kept where it cannot have wrapped around. ``out``: a bool buffer
    as long as ``mid[1:-1]`` to write into.
    """
    if not mid.is_floating_point():
        threshold = math.ceil(threshold)  # integer differences: >= t is >= ceil(t)
        if threshold > torch.iinfo(mid.dtype).max:  # a comparison with it would wrap around
            found = torch.zeros(mid[1:-1].shape, dtype=torch.bool, device=mid.device) if out is None else out.zero_()
            return found
    extreme = torch.maximum if kind == "hot" else torch.minimum
    centre = mid[1:-1]
    bound = extreme(up[:-2], up[2:])  # the eight neighbours' maximum (minimum), three rows at a time
    extreme(bound, up[1:-1], out=bound)
    row = extreme(down[:-2], down[2:])
    extreme(row, down[1:-1], out=row)
    extreme(bound, row, out=bound)
    extreme(mid[:-2], mid[2:], out=row)
    extreme(bound, row, out=bound)
    high, low = (centre, bound) if kind == "hot" else (bound, centre)
    found = torch.gt(high, low, out=out) if out is not None else torch.gt(high, low)
    torch.sub(high, low, out=bound)
    found &= bound >= threshold
    return found


def _frame_rows(images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A batch as one tall image, flat: the views of the pixels above, at and below rows 1 to the last but one."""
    width = images.shape[-1]
    flat = images.detach().reshape(-1)
    return flat[:-2 * width], flat[width:-width], flat[2 * width:]


def _nonzero_sparse(mask: torch.Tensor) -> torch.Tensor:
    """``mask.nonzero()[:, 0]`` of a 1-D bool mask that is mostly False, several times faster: eight bytes at a time."""
    whole = mask.numel() - mask.numel() % 8
    words = mask[:whole].view(torch.int64)
    hit = (words != 0).nonzero()[:, 0]
    inner = mask[:whole].view(-1, 8)[hit].nonzero()
    return torch.cat([hit[inner[:, 0]] * 8 + inner[:, 1], mask[whole:].nonzero()[:, 0] + whole])


def _impulse_indices(images: torch.Tensor, threshold: float, kind: str) -> tuple[torch.Tensor, ...]:
    """``(frame, row, column)`` of the ``kind`` impulses of ``(B, 1, H, W)`` ``images`` (at least 3 x 3)."""
    _, _, height, width = images.shape
    found = _impulses_flat(*_frame_rows(images), threshold, kind)
    index = _nonzero_sparse(found) + width + 1
    frame, within = index // (height * width), index % (height * width)
    row, column = within // width, within % width
    keep = (row > 0) & (row < height - 1) & (column > 0) & (column < width - 1)
    return frame[keep], row[keep], column[keep]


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
        pixel that a colour camera's demosaicing has spread over its neighbours.

    Example:
        >>> image = torch.full((1, 1, 5, 5), 60, dtype=torch.uint8)
        >>> image[0, 0, 2, 3] = 255
        >>> impulse_pixels(image).nonzero().tolist()
        [[0, 0, 2, 3]]
    """
    check_image_batch(image, "image")
    _check_threshold(threshold)
    mask = torch.zeros(image.shape, dtype=torch.bool, device=image.device)
    height, width = image.shape[-2:]
    if height >= 3 and width >= 3:
        rows = _frame_rows(image)
        _impulses_flat(*rows, threshold, "hot", out=mask.view(-1)[width + 1:-width - 1])
        mask.view(-1)[width + 1:-width - 1] |= _impulses_flat(*rows, threshold, "dead")
        # a row's ends, and the rows where two frames meet, were compared across the frame's border
        mask[..., 0] = mask[..., -1] = False
        mask[..., 0, :] = mask[..., -1, :] = False
    return mask


def fill_impulse_pixels(image: torch.Tensor, *, threshold: float = 60.0) -> torch.Tensor:
    """``image`` with each of its :func:`impulse_pixels` replaced by the mean of the pixels above and below it.

    The pixels above and below, not all eight neighbours: a near-vertical line through an impulse
    runs through them too, so it is kept, where the eight neighbours' median would cut it.

    Args:
        image: ``(B, 1, H, W)`` on the 0-255 scale.
        threshold: see :func:`impulse_pixels`.

    Returns:
        ``(B, 1, H, W)``, floating (float32 for integer input); gradients flow to the pixels kept
        and, for the filled ones, to the two pixels they were filled from.

    Example:
        >>> image = torch.full((1, 1, 5, 5), 60.0)
        >>> image[0, 0, 2, 3] = 255.0
        >>> float(fill_impulse_pixels(image).max())
        60.0
    """
    mask = impulse_pixels(image, threshold=threshold)
    out = image if image.is_floating_point() else image.float()
    above = torch.roll(out, 1, dims=-2)  # impulses never lie on the border, so the wrap is never read
    below = torch.roll(out, -1, dims=-2)
    return torch.where(mask, (above + below) / 2, out)


def _check_threshold(threshold: float) -> None:
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) or not (
            math.isfinite(threshold) and threshold > 0):
        raise ValueError(f"threshold must be a finite number of grey levels > 0, got {threshold!r}")


class FillImpulsePixels(nn.Module):
    """Module form of :func:`fill_impulse_pixels` (no learnable parameters).

    Example:
        >>> FillImpulsePixels()(torch.rand(2, 1, 8, 16)).shape
        torch.Size([2, 1, 8, 16])
    """

    def __init__(self, *, threshold: float = 60.0) -> None:
        super().__init__()
        _check_threshold(threshold)
        self.threshold = threshold

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return fill_impulse_pixels(image, threshold=self.threshold)
