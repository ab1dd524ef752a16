"""The second look's sums along lines: the block image rectified by the camera model, every
candidate line summed over the whole height and in bands of it (a two-stage Radon transform, in
C++ where it is built), and each line's own noise predicted from the geometry."""

from __future__ import annotations

import dataclasses
import math
import sys
from functools import lru_cache
from typing import NamedTuple

import numpy as np
import torch

import wirenet.camera as camera_module
import wirenet.ops.thin_ridge as thin_ridge_module
from wirenet.cache import stored
from wirenet.camera import CameraModel
from wirenet.ops._native import native_available, native_module
from wirenet.ops.thin_ridge import KERNEL_TAPS
from wirenet.plumb.blocks import _row_median


@lru_cache(maxsize=16)
def _rectified_sources(camera: CameraModel | None, height: int, width: int,
                       block: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each block row and column of the undistorted frame lies in the raw block image:
    its column ``u`` and block row, ``(Hb, W)`` float64 each; and the rows' undistorted v ``(Hb,)``."""
    blocks = height // block
    rows = (np.arange(blocks) + 0.5) * block - 0.5
    uu, vv = np.meshgrid(np.arange(width, dtype=np.float64), rows)
    if camera is not None:
        uu, vv = camera.distort_pixels(uu, vv)
    return uu, (vv + 0.5) / block - 0.5, rows


@lru_cache(maxsize=16)
def _rectifying_grid(camera: CameraModel | None, height: int, width: int,
                     block: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_rectified_sources` as ``grid_sample`` coordinates ``(1, Hb, W, 2)`` in [-1, 1]; and the rows' v."""
    uu, block_row, rows = _rectified_sources(camera, height, width, block)
    blocks = block_row.shape[0]
    grid = np.stack([uu / max(width - 1, 1) * 2 - 1, block_row / max(blocks - 1, 1) * 2 - 1], axis=-1)
    return grid[None].astype(np.float32), rows.astype(np.float32)


def _shift_rows(a: torch.Tensor, shift: torch.Tensor, *, padded: torch.Tensor | None = None,
                before: int = 0) -> torch.Tensor:
    """``a`` ``(..., R, W)`` with row ``r`` read at ``x + shift[r]`` (linear interpolation; 0 where
    either neighbour lies outside the row). ``padded``: ``a`` already padded with ``before``
    columns on the left and enough on the right, for repeated calls.

    The shifts are a few pixels at most, so the rows are grouped by their whole-pixel shift and
    each group is read as two shifted slices: contiguous reads, about twice as fast as a gather.
    """
    width = a.shape[-1]
    low = torch.floor(shift)
    frac = (shift - low).to(a.dtype)
    low = low.long()
    first_shift, last_shift = int(low.min()), int(low.max())
    if padded is None or before < -first_shift or padded.shape[-1] - before - width < last_shift + 1:
        before = max(0, -first_shift)
        padded = torch.nn.functional.pad(a, (before, max(0, last_shift + 1)))
    out = torch.empty_like(a)
    for whole in range(first_shift, last_shift + 1):
        rows = torch.nonzero(low == whole, as_tuple=True)[0]
        if rows.numel() == 0:
            continue
        f = frac[rows][:, None]
        group = padded.index_select(-2, rows)
        start = before + whole
        part = group[..., start:start + width] * (1 - f) + group[..., start + 1:start + 1 + width] * f
        part[..., :max(0, -whole)] = 0  # x + whole < 0
        part[..., max(0, min(width, width - 1 - whole)):] = 0  # x + whole + 1 > width - 1
        out.index_copy_(-2, rows, part)
    return out


class _LineGeometry(NamedTuple):
    """How :func:`_line_sums` composes lines from band sums (see there)."""
    band: torch.Tensor  # (R,): each row's band of band_rows rows
    centre: torch.Tensor  # (nbands,): the bands' mean v
    band_taus: list[float]  # the band tilts, spaced so that a row moves by at most half a pixel within its band
    reach: int  # how far a band tilt moves a row, in whole pixels, plus a margin
    tilts: torch.Tensor  # (T,)
    pad: int  # columns padded on each side of the band sums
    band_tilt: torch.Tensor  # (T,): per tilt, its band tilt k
    offsets: torch.Tensor  # (T, nbands): per tilt and band, the slice start in the padded band sums
    phase: torch.Tensor  # (T, nbands): per tilt and band, 0 (on the band sum) or 1 (half a pixel on)


def _line_geometry(rows_v: torch.Tensor, *, y_mid: float, max_tilt: float, band_rows: int = 8) -> _LineGeometry:
    """The bands, band tilts, line tilts and each line's part in each band, for rows at ``rows_v``."""
    rows = rows_v.shape[0]
    device, dtype = rows_v.device, rows_v.dtype
    nbands = math.ceil(rows / band_rows)
    band = torch.arange(rows, device=device) // band_rows
    count = torch.bincount(band, minlength=nbands).to(dtype)
    centre = torch.zeros(nbands, device=device, dtype=dtype).index_add_(0, band, rows_v) / count
    spread = (rows_v - centre[band]).abs().max().item()
    step = 0.5 / (spread + 1e-6)
    k_max = math.ceil(max_tilt / step)
    reach = math.ceil(k_max * step * spread) + 2
    band_taus = (torch.arange(-k_max, k_max + 1, device=device) * step).tolist()
    half_height = max((rows_v.max() - y_mid).item(), (y_mid - rows_v.min()).item(), 1.0)
    n_tilts = max(1, math.ceil(max_tilt * half_height))
    tilts = torch.linspace(-max_tilt, max_tilt, 2 * n_tilts + 1, device=device)
    pad = math.ceil(max_tilt * (centre - y_mid).abs().max().item()) + 2
    band_tilt = torch.round(tilts / step + k_max).long().clamp(0, 2 * k_max)
    half_pixels = torch.round(2 * tilts[:, None] * (centre[None, :] - y_mid)).long()  # (T, nbands)
    offsets = torch.div(half_pixels, 2, rounding_mode="floor") + pad
    return _LineGeometry(band, centre, band_taus, reach, tilts, pad, band_tilt, offsets, half_pixels % 2)


def _sum_along_lines(phases: torch.Tensor, geometry: _LineGeometry, groups: int, width: int) -> torch.Tensor:
    """``(..., T, G, W)``: each line's band parts from ``phases`` ``(..., K, 2, nbands, W + 2 pad)``,
    added up in ``groups`` stretches of the height (the bands of each in ascending order).

    For float32 CPU tensors without autograd, wirenet's C++ loop (``csrc/line_sums.cpp``, built on
    first use) makes the same additions in the same order; elsewhere, or where it cannot be
    built, :func:`_sum_along_lines_tensor` does: the sums are equal to the bit either way.
    """
    nbands = phases.shape[-2]
    n_groups = min(groups, nbands)
    if (phases.device.type == "cpu" and phases.dtype == torch.float32
            and not (phases.requires_grad and torch.is_grad_enabled()) and native_available("line_sums")):
        flat = phases.detach().contiguous().reshape(-1, *phases.shape[-4:])
        sums = torch.zeros(flat.shape[0], geometry.tilts.numel(), n_groups, width)
        group_of = torch.tensor([g for g in range(n_groups)
                                 for _ in range(math.ceil(g * nbands / n_groups), math.ceil((g + 1) * nbands / n_groups))])
        native_module("line_sums").sum_along_lines(
            flat.numpy(), geometry.band_tilt.contiguous().numpy(), geometry.offsets.contiguous().numpy(),
            geometry.phase.contiguous().numpy(), group_of.numpy(), sums.numpy())
        return sums.reshape(*phases.shape[:-4], *sums.shape[1:])
    return _sum_along_lines_tensor(phases, geometry, groups, width)


def _sum_along_lines_tensor(phases: torch.Tensor, geometry: _LineGeometry, groups: int, width: int) -> torch.Tensor:
    """:func:`_sum_along_lines` in tensor operations: one slice added per line and band (any device)."""
    nbands = phases.shape[-2]
    n_groups = min(groups, nbands)
    sums = phases.new_zeros(*phases.shape[:-4], geometry.tilts.numel(), n_groups, width)
    for i, (k, offset_i, phase_i) in enumerate(zip(geometry.band_tilt.tolist(), geometry.offsets.tolist(),
                                                  geometry.phase.tolist())):
        for g in range(n_groups):
            total = sums[..., i, g, :]  # a view, added to in place
            for j in range(math.ceil(g * nbands / n_groups), math.ceil((g + 1) * nbands / n_groups)):
                total += phases[..., k, phase_i[j], j, offset_i[j]:offset_i[j] + width]
    return sums


class _LineSums(NamedTuple):
    sums: torch.Tensor  # (B, T, G, W): the response summed along each line x0 + t (v - y_mid), per group of bands
    tilts: torch.Tensor  # (T,)
    phases: torch.Tensor  # (B, K, 2, nbands, W + 2 pad): band sums per band tilt, at 0 and 0.5 px
    band_tilt: torch.Tensor  # (T,): per tilt, its band tilt k
    offsets: torch.Tensor  # (T, nbands): per tilt and band, the slice start in phases (pad included)
    phase: torch.Tensor  # (T, nbands): per tilt and band, 0 or 1


def _line_sums(response: torch.Tensor, rows_v: torch.Tensor, *, y_mid: float, max_tilt: float,
               band_rows: int = 8, groups: int = 8, phases: torch.Tensor | None = None) -> _LineSums:
    """Sums of ``response`` ``(B, R, W)`` along the lines ``x = x0 + t (v - y_mid)`` for every ``x0``
    and tilts up to ``max_tilt`` (spaced so that a line moves by at most a pixel at the top and
    bottom rows), in ``groups`` stretches of the height; ``rows_v`` ``(R,)`` holds the rows' ``v``
    (the response is rectified: straight lines of the frame are straight in it). The band sums
    it keeps give any line's part in each band (:func:`_band_parts`).

    Two stages, a coarse-to-fine Radon transform: each band of ``band_rows`` rows is summed for a
    few tilts (spaced so that a row moves by at most half a pixel within the band, with linear
    interpolation along x), then a line's part in a band is that band's sum, shifted by the line's
    offset at the band's centre rounded to half a pixel (the band sums hold both phases). That is
    ``O(B R W)`` work per band tilt plus ``O(B T nbands W)`` reads, instead of ``O(B T R W)``
    interpolations.

    ``phases``: the band sums of an earlier call on the same response and rows (its
    ``_LineSums.phases``), which depend on neither ``groups`` nor the lines: only the lines are summed.
    """
    batch, rows, width = response.shape
    geometry = _line_geometry(rows_v, y_mid=y_mid, max_tilt=max_tilt, band_rows=band_rows)
    if phases is None:
        band_sums = _band_sums(response, rows_v, geometry)  # (B, K, nbands, W)
        halves = torch.zeros_like(band_sums)
        halves[..., :-1] = 0.5 * (band_sums[..., :-1] + band_sums[..., 1:])
        phases = torch.nn.functional.pad(torch.stack([band_sums, halves], dim=2), (geometry.pad, geometry.pad))
    sums = _sum_along_lines(phases, geometry, groups, width)
    return _LineSums(sums, geometry.tilts, phases, geometry.band_tilt, geometry.offsets, geometry.phase)


def _band_sums(response: torch.Tensor, rows_v: torch.Tensor, geometry: _LineGeometry) -> torch.Tensor:
    """``(B, K, nbands, W)``: ``response`` ``(B, R, W)``'s rows summed by bands of
    ``geometry``, each row read shifted by each band tilt's offset at its distance from the band's
    centre (:func:`_shift_rows`), the rows of a band added in ascending order.

    For float32 CPU tensors without autograd, wirenet's C++ loop (``csrc/line_sums.cpp``) makes
    the same products and additions in the same order: the sums are equal to the bit.
    """
    batch, _, width = response.shape
    band, centre = geometry.band, geometry.centre
    if (response.device.type == "cpu" and response.dtype == torch.float32 and rows_v.dtype == torch.float32
            and not (response.requires_grad and torch.is_grad_enabled()) and native_available("line_sums")):
        shift = torch.stack([tau * (rows_v - centre[band]) for tau in geometry.band_taus])  # as _shift_rows takes them
        nbands = centre.shape[0]
        low = torch.floor(shift)
        frac = shift - low
        sums = torch.zeros(batch, shift.shape[0], nbands, width)
        native_module("line_sums").band_sums(response.detach().contiguous().numpy(), low.long().numpy(), frac.numpy(),
                                             (1 - frac).numpy(), band.contiguous().numpy(), sums.numpy())
        return sums
    return _band_sums_tensor(response, rows_v, geometry)


def _band_sums_tensor(response: torch.Tensor, rows_v: torch.Tensor, geometry: _LineGeometry) -> torch.Tensor:
    """:func:`_band_sums` in tensor operations (any device)."""
    batch, _, width = response.shape
    band, centre, reach = geometry.band, geometry.centre, geometry.reach
    padded = torch.nn.functional.pad(response, (reach, reach))  # once for every band tilt
    return torch.stack([
        torch.zeros(batch, centre.shape[0], width, device=response.device, dtype=response.dtype).index_add_(
            1, band, _shift_rows(response, tau * (rows_v - centre[band]), padded=padded, before=reach))
        for tau in geometry.band_taus], dim=1)


@lru_cache(maxsize=16)
def _line_noise(camera: CameraModel | None, height: int, width: int, block: int, max_tilt: float,
                kernel: str = "laplace") -> torch.Tensor:
    """``(T, W)`` float32: the standard deviation of each line's sum in :func:`_line_sum_look`
    when its response is a wall's noise, in units of the response's own (see
    :func:`_computed_line_noise`), kept in this process and in the folder of
    :func:`wirenet.cache.stored`, which a later process reads instead of computing it again."""
    numbers = None if camera is None else {field.name: repr(getattr(camera, field.name))
                                           for field in dataclasses.fields(camera) if field.name != "name"}
    key = {"camera": numbers, "height": height, "width": width, "block": block, "max_tilt": repr(max_tilt),
           "taps": sorted((offset, repr(weight)) for offset, weight in KERNEL_TAPS[kernel].items())}
    return stored("line-noise", key, lambda: _computed_line_noise(camera, height, width, block, max_tilt, kernel),
                  sources=(sys.modules[__name__], camera_module, thin_ridge_module))


def _computed_line_noise(camera: CameraModel | None, height: int, width: int, block: int, max_tilt: float,
                         kernel: str) -> torch.Tensor:
    """``(T, W)`` float32: the standard deviation of each line's sum in :func:`_line_sum_look`
    when its response is a wall's noise, in units of the response's own.

    Each line reads the response between columns three times (the rectifying ``grid_sample``, the
    band tilts' shifts, the half-pixel phase), and interpolating averages neighbours whose noise
    is anticorrelated: a row read half a pixel between columns keeps 1/6 of the variance of one
    read on a column. So lines differ in noise by up to ~2.4x, and with one yardstick for all the lines of a frame, noise lines that
    run along pixel columns (plumb ones near the principal point, where undistortion barely moves
    a column) stand out: they were 82 % of the strongest lines on frames of white noise.

    On a wall's noise the look's tolerance forgives the flanks, which leaves the response the
    discrete Laplacian ``y[x] - (y[x - 1] + y[x + 1]) / 2`` of independent block means (measured
    on white noise: correlations -0.666 and 0.166 at lags 1 and 2 columns, below 0.002 beyond).

    Computed (2-3 s per kernel at 4000 x 3000 on two cores, 0.2 s at 1000 x 750; :func:`_line_noise`
    keeps the result) from the same geometry as the sums: each row's weights over raw columns, composed from the
    three interpolations, and the variance of that weighted sum of Laplacian noise (``|L * w|^2``);
    neighbouring rows that the rectification reads from one raw block row add their covariance.
    Per band tilt and phase, these add up along the lines like the sums. Rows count as equally
    noisy. ``tests/test_plumb_line_sums.py`` measures the prediction against 200 frames of noise.
    """
    centre_taps = KERNEL_TAPS[kernel]
    margin = max(centre_taps)  # columns of margin each side of a row's weights: the response's reach
    uu, block_row, rows = _rectified_sources(camera, height, width, block)
    blocks = block_row.shape[0]
    u, b_row = torch.from_numpy(uu), torch.from_numpy(block_row)  # float64: exact floors
    raw_col = torch.floor(u).long()
    raw_frac = (u - raw_col).float()
    top = torch.floor(b_row).long()
    g = (b_row - top).float()
    rows_v = torch.from_numpy(rows).float()
    geometry = _line_geometry(rows_v, y_mid=(height - 1) / 2, max_tilt=max_tilt)
    band, centre = geometry.band, geometry.centre
    nbands = centre.shape[0]
    x = torch.arange(width)
    row_index = torch.arange(blocks)[:, None]
    # raw columns one row's weights span: 3 rectified columns, 2 raw ones each
    taps = int((raw_col[:, 2:] - raw_col[:, :-2]).max()) + 2 if width > 2 else 2
    band_var = torch.zeros(len(geometry.band_taus), 2, nbands, width)
    for k, tau in enumerate(geometry.band_taus):
        shift = tau * (rows_v - centre[band])
        low = torch.floor(shift)
        f2 = (shift - low)[:, None]
        base = x[None, :] + low.long()[:, None]  # (R, W): the rectified column each band-sum column reads first
        at = base.clamp(0, width - 1)
        anchor = raw_col[row_index, at]
        # grid_sample's two raw block rows under each sample, and their weights (0 outside the image)
        t0, gv = top[row_index, at], g[row_index, at]
        vertical = ((t0, (1 - gv) * ((t0 >= 0) & (t0 < blocks))), (t0 + 1, gv * ((t0 + 1 >= 0) & (t0 + 1 < blocks))))
        vertical_var = sum(w * w for _, w in vertical)  # a sample's variance over its raw rows
        shared = sum(wa[:-1] * wb[1:] * (ra[:-1] == rb[1:]) for ra, wa in vertical for rb, wb in vertical)
        # Rows of one band are read at its band-sum column x and move by a pixel or two from row to
        # row; the last row of a band and the first of the next are read at the line's offsets in
        # each, which the band sums do not know: that pair takes the covariance of the pair above.
        within = band[1:] == band[:-1]
        border = torch.nonzero(~within[1:] & within[:-1], as_tuple=True)[0] + 1
        lone = ~within & ~torch.nn.functional.pad(within[:-1], (1, 0))  # a band of one row
        step = torch.where(within[:, None], anchor[1:] - anchor[:-1], torch.zeros_like(anchor[1:]))
        slots = torch.arange(taps + 2 * margin)[None, None, :] - step[..., None]  # row i's slots in row i + 1's kernel
        aligned = (slots >= 0) & (slots <= taps + 2 * margin - 1)
        slots = slots.clamp(0, taps + 2 * margin - 1)
        # the raw columns under the three rectified columns a row may read, and their shares
        reads = []
        for a in range(3):
            column = base + a
            valid = (column >= 0) & (column <= width - 1)
            column = column.clamp(0, width - 1)
            col0, frac = raw_col[row_index, column], raw_frac[row_index, column]
            for e, share in ((0, 1 - frac), (1, frac)):
                raw = col0 + e
                ok = valid & (raw >= 0) & (raw <= width - 1)
                reads.append((a, ((raw - anchor).clamp(0, taps - 1) + margin)[..., None], (share * ok)[..., None]))
        for phase, weights in enumerate(((1 - f2, f2, torch.zeros_like(f2)), (0.5 * (1 - f2), torch.full_like(f2, 0.5), 0.5 * f2))):
            weights_w = torch.zeros(blocks, width, taps + 2 * margin)
            for a, slot, share in reads:
                weights_w.scatter_add_(2, slot, weights[a][..., None] * share)
            lap = torch.zeros_like(weights_w)  # the weights as seen by the response's noise: L * w
            for offset, weight in centre_taps.items():
                if offset >= 0:
                    lap[..., offset:] += weight * weights_w[..., :weights_w.shape[-1] - offset]
                else:
                    lap[..., :offset] += weight * weights_w[..., -offset:]
            variance = (lap * lap).sum(-1) * vertical_var
            # a raw row read by two neighbouring rows of the frame: their covariance, kernels aligned on raw columns
            inner = (lap[:-1] * lap[1:].gather(2, slots) * aligned).sum(-1)
            inner[border] = inner[border - 1]
            inner[lone] = 0
            variance[:-1] += 2 * shared * inner
            variance /= sum(w * w for w in centre_taps.values())  # in units of the response's own variance
            band_var[k, phase] = torch.zeros(nbands, width).index_add_(0, band, variance)
    phases = torch.nn.functional.pad(band_var, (geometry.pad, geometry.pad))
    line_var = _sum_along_lines(phases, geometry, 1, width)[:, 0]  # (T, W)
    return line_var.clamp_min(1e-12).sqrt()


def _sum_along(image: torch.Tensor, b: torch.Tensor, at: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``(N,)``: the sums over rows of ``image[b[n], r, at[n, r]]`` ``(B, R, W)``, read between columns by
    linear interpolation (0 outside), times ``weight`` ``(N, R)``."""
    width = image.shape[-1]
    low = torch.floor(at)
    frac = (at - low).to(image.dtype)
    low = low.long()
    rows = torch.arange(at.shape[1], device=at.device)[None, :]

    def read(col: torch.Tensor) -> torch.Tensor:
        inside = (col >= 0) & (col < width)
        return image[b[:, None], rows, col.clamp(0, width - 1)] * inside

    return ((read(low) * (1 - frac) + read(low + 1) * frac) * weight).sum(dim=1)


def _band_parts(lines: _LineSums, tilt_index: torch.Tensor, shift: int = 0) -> torch.Tensor:
    """``(B, nbands, W)``: each band's part of the line through every ``x0 + shift`` at tilt
    ``tilt_index[b, x0]`` (``x0 + shift`` kept within the frame)."""
    batch, _, _, nbands, padded = lines.phases.shape
    width = tilt_index.shape[1]
    device = tilt_index.device
    band = torch.arange(nbands, device=device)[None, :]
    # (T, nbands): where each line's slice of each band starts in the flattened phases (per tilt:
    # a small table, indexed once per x0 rather than computed for every x0 and band)
    start = ((lines.band_tilt[:, None] * 2 + lines.phase) * nbands + band) * padded + lines.offsets
    x0 = (torch.arange(width, device=device) + shift).clamp(0, width - 1)
    flat = start[tilt_index].transpose(1, 2) + x0  # (B, nbands, W)
    return lines.phases.reshape(batch, -1).gather(1, flat.reshape(batch, -1)).reshape(batch, nbands, width)


def _split_scores(parts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A line's scores from its parts down the height ``(..., G, W)``: ``|sum|``, and the best
    ``|sum above| + |sum below|`` over the parts' borders (the line's sign may change once).
    ``(..., W)`` each."""
    prefix = parts.cumsum(dim=-2)
    total = prefix[..., -1:, :]
    # amax, not max: the border is not wanted here, and finding it costs max five times the sums
    return total[..., 0, :].abs(), (prefix.abs() + (total - prefix).abs()).amax(dim=-2)


def _split_border(parts: torch.Tensor) -> torch.Tensor:
    """``(..., W)``: after which of its parts ``(..., G, W)`` a line's sign changes for
    :func:`_split_scores`'s best score (the first such border; ``G - 1``: it does not change)."""
    prefix = parts.cumsum(dim=-2)
    total = prefix[..., -1:, :]
    return (prefix.abs() + (total - prefix).abs()).max(dim=-2).indices


#: The second look measures a line against at least this many lines with some response.
_MIN_PROFILE_LINES = 32


def _line_profile_scale(strength: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Median and robust spread (1.4826 MAD) of each row of line strengths ``(N, W)``, over the
    lines with any response at all.

    A line through a stretch of the frame that is exactly flat (clipped to black or white, or
    featureless) sums to exactly 0 and says nothing about the noise of a line's sum: where such
    lines are over half the frame, a median over all of them is 0 with no spread, and any line
    elsewhere, noise included, would stand out without bound. Rows with fewer than
    ``_MIN_PROFILE_LINES`` such lines get an infinite spread (no line stands out).
    """
    informative = strength != 0
    values = torch.where(informative, strength, torch.full_like(strength, float("nan")))
    if bool(informative.all()):
        median = _row_median(strength)
        spread = 1.4826 * _row_median((strength - median[:, None]).abs())
    else:
        median = values.nanmedian(dim=1).values
        spread = 1.4826 * (values - median[:, None]).abs().nanmedian(dim=1).values
    enough = informative.sum(dim=1) >= _MIN_PROFILE_LINES
    median = torch.where(enough, median, torch.zeros_like(median))
    spread = torch.where(enough, spread.clamp_min(1e-6), torch.full_like(spread, math.inf))
    return median, spread
