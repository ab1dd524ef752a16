"""Sub-pixel placement of ridge points (a Gaussian through each point's three values less the wall
behind them) and the weighted least-squares refinement of a line through them."""

from __future__ import annotations

import torch


def _gaussian_offset(y: torch.Tensor, b: torch.Tensor, row: torch.Tensor, col: torch.Tensor, sign: torch.Tensor,
                     guard: int) -> torch.Tensor:
    """Sub-pixel offset of each ridge point ``(b, row, col)`` of ``y`` ``(B, Hb, W)`` from its column.

    The vertex of the parabola through the logarithms of the three values around the point, each
    less the background (the straight line through the two flanks ``guard`` pixels away) and
    times the point's polarity ``sign``: exact for a Gaussian profile on a sloped wall, which a
    thin wire blurred by the lens and the pixel is close to. Where one of the three is not above
    the background (noise, a faint wire), the parabola through the values themselves.

    Notes:
        The three-point parabola through the discrete Laplacian, used before, pulls a 0.46 px
        wire blurred by a 0.5 px PSF toward pixel centres by up to 0.16 px (in 1-D, without
        noise); the Gaussian three-point estimator by under 0.03 px. The bias matters where
        every row puts the wire at the same phase: a wire that is plumb in the raw image.

    References:
        Fisher, R. B. and Naidu, D. K., "A comparison of algorithms for subpixel peak detection",
        in Image Technology, Springer, 1996.
    """
    width = y.shape[-1]

    def at(k: int) -> torch.Tensor:
        return y[b, row, (col + k).clamp(0, width - 1)]

    left, right = at(-guard), at(guard)
    slope = (right - left) / (2 * guard)
    middle = 0.5 * (left + right)
    vm, vc, vp = ((at(k) - (middle + k * slope)) * sign for k in (-1, 0, 1))
    positive = (vm > 0) & (vc > 0) & (vp > 0)
    gm, gc, gp = (torch.log(v.clamp_min(1e-12)) for v in (vm, vc, vp))
    log_curvature = gm - 2 * gc + gp
    curvature = vm - 2 * vc + vp
    gauss = 0.5 * (gm - gp) / log_curvature.clamp_max(-1e-6)
    parabola = 0.5 * (vm - vp) / curvature.clamp_max(-1e-6)
    return torch.where(positive & (log_curvature < 0), gauss,
                       torch.where(curvature < 0, parabola, torch.zeros_like(vc)))


def _refine(u: torch.Tensor, dv: torch.Tensor, w: torch.Tensor, row: torch.Tensor, x0: torch.Tensor,
            t0: torch.Tensor, halfwidth: float, blocks: int) -> tuple[torch.Tensor, ...]:
    """Weighted least squares of ``u = x0 + t dv`` over the points near the line; the fraction of
    blocks holding a point within 1 px of it, the largest share of those in one quarter of the height,
    and the share of those points' weight within 0.5 px of the line."""
    x, t = x0, t0
    for shrink in (1.0, 0.75):
        near = (u - (x + t * dv)).abs() <= halfwidth * shrink
        wn = w * near
        total = wn.sum()
        if total <= 0:
            zero = torch.zeros((), device=u.device)
            return x, t, zero, zero, zero
        mean_dv = (wn * dv).sum() / total
        mean_u = (wn * u).sum() / total
        var_dv = (wn * (dv - mean_dv) ** 2).sum() / total
        cov = (wn * (dv - mean_dv) * (u - mean_u)).sum() / total
        t = torch.where(var_dv > 1e-6, cov / var_dv.clamp_min(1e-6), t)
        x = mean_u - t * mean_dv
    residual = (u - (x + t * dv)).abs()
    near = residual <= 1.0
    rows_hit = torch.zeros(blocks, device=u.device)
    rows_hit[row[near]] = 1.0
    quarters = torch.stack([part.sum() for part in rows_hit.tensor_split(4)])
    wn = w * near
    concentration = (wn * (residual <= 0.5)).sum() / wn.sum().clamp_min(1e-12)
    return x, t, rows_hit.mean(), quarters.max() / quarters.sum().clamp_min(1.0), concentration
