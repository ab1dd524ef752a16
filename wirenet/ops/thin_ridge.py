"""A response to lines thinner than about two pixels, blind to edges and to wide lines.

The 0.2 mm wire is about half a pixel wide: after the optics it is a ridge one to two pixels
across, bright or dark. Canny sees it as two weak edges; a second derivative sees it directly but
also answers at every step edge (a rope's border, a bar) and inside wide dark cables. This op
keeps the second derivative's answer only where the flanks of the pixel are flat and agree.
"""

from __future__ import annotations

import torch
from torch import nn

from wirenet.ops._checks import check_image_batch

__all__ = ["KERNEL_TAPS", "thin_ridge", "ThinRidge"]

#: The centre term ``L`` of :func:`thin_ridge` as taps ``{offset: weight}`` along x, per ``kernel``.
KERNEL_TAPS: dict[str, dict[int, float]] = {
    "laplace": {-1: -0.5, 0: 1.0, 1: -0.5},
    "blurred": {-4: 0.125, -2: -0.5, 0: 0.75, 2: -0.5, 4: 0.125},
}


def thin_ridge(image: torch.Tensor, *, guard: int = 3, isolation: int = 0, isolated_sides: int = 2,
               halo: float = 0.0, tolerance: float | torch.Tensor = 0.0, signed: bool = False,
               kernel: str = "laplace") -> torch.Tensor:
    r"""Thin-line response along x (for near-vertical lines) of each image.

    .. math::

        L(x) = I(x) - \tfrac12 (I(x-1) + I(x+1)), \qquad
        g(x) = \max(|I(x-g) - I(x+g)|,\ |I(x-g+1) - I(x-g)|,\ |I(x+g-1) - I(x+g)|),

    and the response is ``relu(|L| - relu(max(g, q) - tolerance))``: a ridge of either polarity whose two flanks,
    ``guard`` pixels away, are flat and at the same level, in quiet surroundings: ``q`` is the
    largest step ``|I(x+k) - I(x+k-1)|`` for ``guard < |k| <= isolation`` (0 when ``isolation
    <= guard``), so that the thin bright gap between two dark ropes, or a line along a cable, does
    not pass for a free-hanging wire. With ``isolated_sides=1``, ``q`` is the smaller of the two
    sides' largest steps: one quiet side is enough, so a wire passing a few pixels from one rope's
    border still answers, while a gap between two ropes (steps on both sides) still does not.
    Then ``q`` is at least ``halo`` times the larger side's step as well: the ripple that JPEG or
    a camera's sharpening leaves a few pixels beside a sharp step is a few per cent of it.
    A step edge makes the flanks differ by its
    height; a line wider than about ``2 guard - 3`` pixels makes a flank non-flat or ``L`` zero;
    smooth shading makes ``L`` near zero. The two neighbours of a line answer with half its
    response (they look like ridges of the other polarity): take the maximum along x.

    ``kernel="blurred"`` takes for ``L`` the Laplacian two pixels out less a quarter of the one four
    pixels out, ``(3 I(x) - 2 (I(x-2) + I(x+2)) + (I(x-4) + I(x+4)) / 2) / 4``. A half-pixel
    line through a lens whose blur has a sigma of 0.5-0.8 px, or one that falls between two
    columns, puts a third to a half of its height on the pixels beside its centre, which the
    Laplacian one pixel out subtracts; two pixels out it keeps all but a few per cent. A
    Laplacian two pixels out would also answer four times as strongly to the curvature of
    smooth shading (the crown of a rope, a cable's roundness), which is why the quarter of the
    one four pixels out is taken off: that ``L`` is zero on any quadratic profile. For
    independent pixels its noise is 1.09 times the image's variance (the Laplacian's: 1.5).
    Lines three or more pixels wide answer to it and not to the Laplacian: compare the two
    (:func:`wirenet.plumb.line_sum_look` does, along whole lines).

    Args:
        image: ``(B, 1, H, W)`` floating images (any scale).
        guard: distance of the flanks in pixels (>= 2).
        isolation: how far out (pixels) the surroundings must be free of steps larger than the ridge.
        isolated_sides: on how many sides (2: both, 1: at least one) the surroundings must be.
        halo: with one quiet side, the share of the loud side's largest step that the ridge
            must also exceed (0: none).
        tolerance: flank differences and steps up to this size are taken for noise and not held
            against the ridge: a number, or one per image as a ``(B,)`` tensor. Without it, the
            largest of a dozen noisy differences would swallow a faint ridge in a noisy image.
        signed: return ``sign(L) * response`` instead (bright ridges positive).
        kernel: ``"laplace"`` or ``"blurred"`` (see above; taps in :data:`KERNEL_TAPS`).

    Returns:
        ``(B, 1, H, W)``: the response, zero in the ``max(guard, isolation)`` columns at each side
        (4 at least with ``kernel="blurred"``).
        Differentiable almost everywhere in ``image``.

    Example:
        >>> image = torch.full((1, 1, 3, 12), 100.0)
        >>> image[..., 5] = 130.0   # a thin bright line
        >>> image[..., 9:] = 160.0  # a step edge
        >>> thin_ridge(image)[0, 0, 0].tolist()  # the edge gives nothing; the line's neighbours half
        [0.0, 0.0, 0.0, 0.0, 15.0, 30.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    """
    check_image_batch(image, "image")
    if not image.is_floating_point():
        raise TypeError(f"image must be floating, got {image.dtype}")
    if int(guard) != guard or guard < 2:
        raise ValueError(f"guard must be an integer >= 2, got {guard}")
    if isolated_sides not in (1, 2) or isinstance(isolated_sides, bool):
        raise ValueError(f"isolated_sides must be 1 or 2, got {isolated_sides!r}")
    if kernel not in KERNEL_TAPS:
        raise ValueError(f"kernel must be one of {', '.join(map(repr, KERNEL_TAPS))}, got {kernel!r}")
    if not 0 <= halo <= 1:
        raise ValueError(f"halo must be a share between 0 and 1, got {halo}")
    width = image.shape[-1]
    out = torch.zeros_like(image)
    g = guard
    taps = KERNEL_TAPS[kernel]
    reach = max(g, int(isolation), max(taps))
    if width <= 2 * reach:
        return out
    n = width - 2 * reach

    def at(offset: int) -> torch.Tensor:  # I(x + offset) over the interior columns
        return image[..., reach + offset:reach + offset + n]

    if kernel == "laplace":
        laplace = at(0) - 0.5 * (at(-1) + at(1))
    else:
        laplace = 0.75 * at(0) - 0.5 * (at(-2) + at(2)) + 0.125 * (at(-4) + at(4))
    # Every flank and surround term is a step |I(j + 1) - I(j)|: the flank steps at j = x - g and
    # x + g - 1, the surround on the left at j = x - reach .. x - g - 1 and on the right at
    # j = x + g .. x + reach - 1. Each surround is a window of one running maximum over the
    # steps, computed once (the same values as taking each step separately).
    steps = (image[..., 1:] - image[..., :-1]).abs()

    def step_at(offset: int) -> torch.Tensor:  # |I(j + 1) - I(j)| at j = x + offset
        return steps[..., reach + offset:reach + offset + n]

    flanks = torch.maximum((at(-g) - at(g)).abs(), torch.maximum(step_at(-g), step_at(g - 1)))
    span = reach - g
    if span > 0:
        surround = torch.nn.functional.max_pool1d(steps.reshape(-1, 1, width - 1), span, stride=1).view(
            *image.shape[:-1], width - span)
        left, right = surround[..., :n], surround[..., reach + g:reach + g + n]
        if isolated_sides == 2:
            quiet = torch.maximum(left, right)
        else:
            quiet = torch.minimum(left, right)
            if halo > 0:
                quiet = torch.maximum(quiet, halo * torch.maximum(left, right))
        flanks = torch.maximum(flanks, quiet)
    tolerance = torch.as_tensor(tolerance, dtype=image.dtype, device=image.device)
    if tolerance.dim() == 1:
        tolerance = tolerance.view(-1, 1, 1, 1)
    response = torch.relu(laplace.abs() - torch.relu(flanks - tolerance))
    out[..., reach:width - reach] = response * torch.sign(laplace) if signed else response
    return out


class ThinRidge(nn.Module):
    """Module form of :func:`thin_ridge` (no learnable parameters).

    Example:
        >>> ThinRidge()(torch.rand(2, 1, 8, 16)).shape
        torch.Size([2, 1, 8, 16])
    """

    def __init__(self, *, guard: int = 3, isolation: int = 0, isolated_sides: int = 2, halo: float = 0.0,
                 tolerance: float = 0.0, signed: bool = False, kernel: str = "laplace") -> None:
        super().__init__()
        self.guard, self.isolation, self.isolated_sides, self.halo = guard, isolation, isolated_sides, halo
        self.tolerance, self.signed, self.kernel = tolerance, signed, kernel

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return thin_ridge(image, guard=self.guard, isolation=self.isolation, isolated_sides=self.isolated_sides,
                          halo=self.halo, tolerance=self.tolerance, signed=self.signed, kernel=self.kernel)
