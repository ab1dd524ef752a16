"""The default detector's votes and decision, and its entry points: :func:`plumb_line` on images,
:func:`plumb_line_from_blocks` on row blocks, :class:`PlumbLineDetector` and :func:`detect_plumb`."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import torch
from torch import nn

from wirenet.camera import CameraModel
from wirenet.detection import Detection
from wirenet.ops._checks import check_image_batch
from wirenet.ops._native import native_available, native_module
from wirenet.plumb.blocks import _block_size, _ridge_response, _row_median, row_blocks
from wirenet.plumb.column_noise import _gains_fit_better, column_gain, column_pattern
from wirenet.plumb.params import PlumbParams
from wirenet.plumb.placement import _gaussian_offset, _refine
from wirenet.plumb.second_look import _both_looks, _confirmed_by_looks, _second_look_reusing, _short_along_height


@lru_cache(maxsize=16)
def _block_coordinates(camera: CameraModel | None, height: int, width: int, block: int) -> tuple[np.ndarray, ...]:
    """Undistorted (u, v) of each block centre at integer columns, and their x-derivatives.

    The exact inverse is evaluated every 4th column and interpolated linearly in between: at
    most 0.002 px from the exact map over the whole 4000 x 3000 frame of C1 (the strongest
    distortion of Table II), and the first frame of a camera 4x cheaper.
    """
    rows = (np.arange(height // block) + 0.5) * block - 0.5
    columns = np.arange(width, dtype=np.float64)
    if camera is None:
        uu, vv = np.meshgrid(columns, rows)
    else:
        coarse = np.unique(np.append(np.arange(0, width, 4), width - 1)).astype(np.float64)
        cv, cu = np.meshgrid(rows, coarse, indexing="ij")
        cuu, cvv = camera.undistort_pixels(cu, cv)
        uu = np.stack([np.interp(columns, coarse, r) for r in cuu])
        vv = np.stack([np.interp(columns, coarse, r) for r in cvv])
    duu = np.gradient(uu, axis=1) if width > 1 else np.ones_like(uu)
    dvv = np.gradient(vv, axis=1) if width > 1 else np.zeros_like(vv)
    return uu, vv, duu, dvv


def plumb_line(images: torch.Tensor, camera: CameraModel | None = None, *,
               params: PlumbParams = PlumbParams()) -> dict[str, torch.Tensor]:
    """Find one thin, near-vertical straight line per image.

    Args:
        images: ``(B, 1, H, W)`` raw (distorted) images on the 0-255 scale, uint8 or floating.
        camera: the images' camera (matched to their size with :meth:`CameraModel.for_image`);
            ``None`` for images without distortion.
        params: see :class:`PlumbParams`.

    Returns:
        A dict of ``(B,)`` tensors: ``x`` (at the middle row of the undistorted frame; NaN where
        nothing was found), ``tilt`` (dx/dy), ``z`` (the line's votes in standard deviations of
        the profile), ``support`` (fraction of blocks with a ridge point on the line) and
        ``found`` (bool), and ``line_z``, the second look's z (NaN where it did not run: the votes
        found the wire, a window was given, or ``params.line_z_min`` is ``None``); where the second
        look found the wire, ``z`` is its z. ``x`` carries gradients to floating ``images``.

    Notes:
        Votes go to lines ``x = x0 + t (v - (H - 1) / 2)`` in the undistorted frame, on a grid of
        1-px ``x0`` bins (each vote split between the two nearest) and tilts ``t`` spaced so that
        a line moves by at most half a pixel at the top and bottom rows.

    Example:
        >>> image = torch.full((1, 1, 300, 400), 120.0) + torch.randn(1, 1, 300, 400)
        >>> image[..., 211] += 12.0
        >>> out = plumb_line(image)
        >>> bool(out["found"][0]), round(float(out["x"][0]))
        (True, 211)
    """
    check_image_batch(images, "images")
    return plumb_line_from_blocks(row_blocks(images, params=params), height=images.shape[-2], camera=camera,
                                  params=params)


def plumb_line_from_blocks(means: torch.Tensor, *, height: int, camera: CameraModel | None = None,
                           params: PlumbParams = PlumbParams(),
                           window: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """:func:`plumb_line` after :func:`row_blocks`: ``means`` is its ``(B, 1, Hb, W)`` output for images ``height`` rows high.

    ``window``: an optional ``(B, 2)`` tensor of ``[low, high]`` x ranges (middle row of the
    undistorted frame; NaN for none): the line is then looked for only there, and, being told where
    to look, it needs only ``params.window_z_min`` standard deviations (the chance that noise
    reaches a level within a few pixels is that much smaller than anywhere in the frame).
    """
    check_image_batch(means, "means")
    batch, _, blocks, width = means.shape
    if window is not None:
        window = torch.as_tensor(window, dtype=torch.float32)
        if window.shape != (batch, 2):
            raise ValueError(f"window must have shape ({batch}, 2), got {tuple(window.shape)}")
    block = _block_size(width, params)
    if height // block != blocks:
        raise ValueError(f"means holds {blocks} rows of blocks, but images {height} rows high give "
                         f"{height // block} blocks of {block} rows")
    if camera is not None:
        camera = camera.for_image(width, height)
    device = means.device
    y = means if means.is_floating_point() else means.float()
    offsets = column_pattern(y, params=params)  # a sensor's column noise, where a frame shows it
    # or its column gains, which column_pattern misses where the halves are lit unevenly
    gains = column_gain(y, params=params)
    if bool(gains.any()):
        both = offsets.any(dim=1) & gains.flatten(1).any(dim=1)
        if bool(both.any()):  # a strong gain pattern shows as offsets too: taken as what fits it
            offsets[both & _gains_fit_better(y, both)] = 0
        gains = torch.where(offsets.any(dim=1)[:, None, None], torch.zeros_like(gains), gains)
        y = y / (1 + gains[:, None])
    if bool(offsets.any()):
        y = y - offsets[:, None, None, :]

    response = _ridge_response(y, params)[:, 0]  # (B, Hb, W)
    laplace = torch.zeros_like(y[:, 0])
    laplace[..., 1:-1] = y[:, 0, :, 1:-1] - 0.5 * (y[:, 0, :, :-2] + y[:, 0, :, 2:])
    # the frame's noise in L: a robust scale over all of it (the wire is a negligible share)
    noise = 1.4826 * _row_median(laplace[..., 1:-1].abs().flatten(1)).clamp_min(1e-3)  # (B,)

    # one point per ridge across x: the local maximum of the response, above the noise
    left = torch.nn.functional.pad(response, (1, 0))[..., :-1]
    right = torch.nn.functional.pad(response, (0, 1))[..., 1:]
    keep = (response > left) & (response >= right) & (response > params.point_snr * noise[:, None, None])
    b, row, col = torch.nonzero(keep, as_tuple=True)

    # sub-pixel x of each point, in the polarity of its centre
    sign = torch.sign(laplace[b, row, col])
    if params.subpixel == "gaussian":
        delta = _gaussian_offset(y[:, 0], b, row, col, sign, params.guard)
    else:  # a parabola through L
        lm, lc, lp = (laplace[b, row, (col + k).clamp(0, width - 1)] * sign for k in (-1, 0, 1))
        curvature = lm - 2 * lc + lp
        delta = torch.where(curvature < 0, 0.5 * (lm - lp) / curvature.clamp_max(-1e-6), torch.zeros_like(lc))
    delta = delta.clamp(-0.5, 0.5)
    weight = torch.tanh(response[b, row, col] / (params.saturation_snr * noise[b]))

    uu, vv, duu, dvv = (torch.as_tensor(a, dtype=torch.float32, device=device)
                        for a in _block_coordinates(camera, height, width, block))
    u = uu[row, col] + delta * duu[row, col]
    v = vv[row, col] + delta * dvv[row, col]
    y_mid = (height - 1) / 2

    # votes on (tilt, x0): tilt steps move a line by half a pixel at the frame's top and bottom
    steps = max(1, math.ceil(params.max_tilt * (height / 2) / 0.5))
    tilts = torch.linspace(-params.max_tilt, params.max_tilt, 2 * steps + 1, device=device)
    pad = math.ceil(params.max_tilt * height) + 2
    bins = width + 2 * pad
    segments = max(1, min(params.segments, blocks))
    segment = row * segments // blocks
    saturation = params.segment_saturation * blocks / segments
    scores = _vote_scores(b, segment, u, v, weight, tilts, batch=batch, segments=segments, bins=bins, pad=pad,
                          y_mid=y_mid, saturation=saturation)

    profile, best_tilt = scores.max(dim=1)  # (B, bins)
    profile[:, :pad] = 0  # the wire crosses the middle row inside the frame
    profile[:, pad + width:] = 0
    z_min = torch.full((batch,), params.z_min, device=device)
    support_min = torch.full((batch,), params.support_min, device=device)
    search = profile
    if window is not None:
        window = window.to(device)
        bounded = ~torch.isnan(window).any(dim=1)
        offsets = torch.arange(bins, device=device)[None, :] - pad
        outside = (offsets < window[:, :1].floor()) | (offsets > window[:, 1:].ceil())
        search = torch.where(bounded[:, None] & outside, torch.full_like(profile, -1.0), profile)
        z_min = torch.where(bounded, torch.full_like(z_min, params.window_z_min), z_min)
        support_min = torch.where(bounded, torch.full_like(support_min, params.window_support_min), support_min)
    peak_value, peak_bin = search.max(dim=1)
    offsets = torch.arange(bins, device=device)[None, :]
    away = (offsets - peak_bin[:, None]).abs() > 10  # the rest of the profile, the line's surroundings excluded
    rest_mean = (profile * away).sum(1) / away.sum(1).clamp_min(1)
    rest_var = (((profile - rest_mean[:, None]) ** 2) * away).sum(1) / away.sum(1).clamp_min(1)
    z = (peak_value - rest_mean) / rest_var.sqrt().clamp_min(1e-6)

    tilt0 = tilts[best_tilt.gather(1, peak_bin[:, None])[:, 0]]
    x_line = peak_bin.to(torch.float32) - pad
    # centroid of the peak's three bins: the sub-bin start of the refinement
    near = torch.stack([profile.gather(1, (peak_bin + k).clamp(0, bins - 1)[:, None])[:, 0] for k in (-1, 0, 1)], 1)
    x_line = x_line + (near[:, 2] - near[:, 0]) / near.sum(1).clamp_min(1e-6)

    xs, ts, support, share, concentration = [], [], [], [], []
    for image in range(batch):
        mine = b == image
        xi, ti, si, qi, ci = _refine(u[mine], v[mine] - y_mid, weight[mine], row[mine], x_line[image],
                                     tilt0[image], params.refine_halfwidth, blocks)
        xs.append(xi)
        ts.append(ti)
        support.append(si)
        share.append(qi)
        concentration.append(ci)
    x_mid = torch.stack(xs)
    tilt = torch.stack(ts)
    support_t = torch.stack(support)
    straight = torch.stack(concentration) >= params.point_concentration
    if window is not None:
        straight |= bounded  # told where to look: a faint wire's few points there scatter more
    found = ((z >= z_min) & (support_t >= support_min) & (torch.stack(share) <= params.support_quarter_share)
             & straight & torch.isfinite(x_mid))
    looked: list[tuple[torch.Tensor, list[dict]]] = []  # the frames the checks below look at, and their looks
    if params.votes_confirm_z_max is not None:
        # A faint line of votes is near what a rope's edge or a stretch of grain gives; the wire's
        # line there is what the second look takes for one (docs/detector.md, "Faint lines of votes").
        faint = found & (z < params.votes_confirm_z_max)
        if window is not None:
            faint &= ~bounded  # told where to look
        if bool(faint.any()):
            found = found.clone()
            states = _both_looks(y[faint], height, camera, params, block)
            found[faint] = _confirmed_by_looks(states, params, x_mid[faint])
            looked.append((torch.nonzero(faint, as_tuple=True)[0], states))
    if params.votes_span_support_max is not None:
        # A strong line of votes from few blocks may be a short structure whose points line up
        # (the gap where two ropes nearly touch): its sum along the height then sits in a quarter
        # of the bands, where a wire's spreads (docs/detector.md, "Sparse lines of votes").
        sparse = found & (support_t < params.votes_span_support_max)
        if params.votes_confirm_z_max is not None:
            sparse &= z >= params.votes_confirm_z_max  # the fainter ones were confirmed above
        if window is not None:
            sparse &= ~bounded  # told where to look
        if bool(sparse.any()):
            found = found.clone()
            states = _both_looks(y[sparse], height, camera, params, block)
            found[sparse] = ~_short_along_height(states, params, x_mid[sparse])
            looked.append((torch.nonzero(sparse, as_tuple=True)[0], states))
    again = ~found
    if window is not None:
        again &= ~bounded  # a windowed look has its own, lower threshold
    line_z = torch.full_like(z, float("nan"))
    if params.line_z_min is not None and bool(again.any()):
        index = torch.nonzero(again, as_tuple=True)[0]
        look = _second_look_reusing(y, index, looked, height, camera, params, block)
        hit = look["found"]
        x_mid, tilt, z = x_mid.clone(), tilt.clone(), z.clone()
        x_mid[index] = torch.where(hit, look["x"], x_mid[index])
        tilt[index] = torch.where(hit, look["tilt"], tilt[index])
        z[index] = torch.where(hit, look["z"], z[index])
        line_z[index] = look["z"].to(line_z.dtype)
        found = found.clone()
        found[index] = hit
    return {"x": torch.where(found, x_mid, torch.full_like(x_mid, float("nan"))), "tilt": tilt, "z": z,
            "support": support_t, "found": found, "line_z": line_z}


def _vote_scores(b: torch.Tensor, segment: torch.Tensor, u: torch.Tensor, v: torch.Tensor, weight: torch.Tensor,
                 tilts: torch.Tensor, *, batch: int, segments: int, bins: int, pad: int, y_mid: float,
                 saturation: float) -> torch.Tensor:
    """``(B, T, bins)``: the votes of the points ``(N,)`` (image ``b``, height band ``segment``,
    undistorted ``u``, ``v``, ``weight``; in ``torch.nonzero``'s order) for the lines ``x0 + t (v -
    y_mid)`` at ``tilts`` ``(T,)`` and ``x0`` bins offset by ``pad``, each point's vote split
    between the two nearest bins, saturated per band (``tanh(votes / saturation)``) and summed
    over the ``segments`` bands.

    For float32 CPU tensors without autograd, wirenet's C++ loop (``csrc/votes.cpp``, built on
    first use) votes one band and tilt at a time and saturates only the cells that got a vote; elsewhere,
    or where it cannot be built, :func:`_vote_scores_tensor` fills the whole grid. The scores are
    equal to the bit either way.
    """
    points = (u, v, weight)
    if (u.device.type == "cpu" and all(p.dtype == torch.float32 for p in points)
            and not (torch.is_grad_enabled() and any(p.requires_grad for p in points))
            and bool(torch.isfinite(torch.stack(points)).all()) and native_available("votes")
            and bool(((b * segments + segment).diff() >= 0).all())):  # the loop reads each band's points at once
        n_tilts = tilts.numel()
        counts = torch.bincount(b * segments + segment, minlength=batch * segments)
        starts = torch.cat([counts.new_zeros(1), counts.cumsum(0)])
        # each band's distinct cells: at most two per point and tilt, and at most the band's grid
        cap = int(torch.clamp(2 * counts * n_tilts, max=n_tilts * bins).sum())
        cap_padded = -(-cap // 64) * 64  # tanh_ below takes only whole vectors (bits as on the grid)
        positions = torch.empty(cap_padded, dtype=torch.int32)
        values = torch.empty(cap_padded)
        scratch = torch.zeros(bins)
        votes = native_module("votes")
        written = votes.collect_votes(u.detach().contiguous().numpy(), v.detach().contiguous().numpy(),
                                      weight.detach().contiguous().numpy(), starts.numpy(),
                                      tilts.contiguous().numpy(), float(y_mid), int(pad), int(bins), int(segments),
                                      float(saturation), scratch.numpy(), positions.numpy(), values.numpy())
        whole = -(-written // 64) * 64
        values[written:whole] = 0
        values[:whole].tanh_()
        scores = torch.zeros(batch * n_tilts * bins)
        votes.add_saturated(positions[:written].numpy(), values[:written].numpy(), scores.numpy())
        return scores.view(batch, n_tilts, bins)
    return _vote_scores_tensor(b, segment, u, v, weight, tilts, batch=batch, segments=segments, bins=bins,
                               pad=pad, y_mid=y_mid, saturation=saturation)


def _vote_scores_tensor(b: torch.Tensor, segment: torch.Tensor, u: torch.Tensor, v: torch.Tensor,
                        weight: torch.Tensor, tilts: torch.Tensor, *, batch: int, segments: int, bins: int,
                        pad: int, y_mid: float, saturation: float) -> torch.Tensor:
    """:func:`_vote_scores` in tensor operations, on the whole ``(B, segments, T, bins)`` grid (any device)."""
    x0 = u[:, None] - tilts[None, :] * (v[:, None] - y_mid) + pad  # (N, T)
    low = torch.floor(x0)
    frac = x0 - low
    inside = (low >= 0) & (low <= bins - 2)  # lines through the point that leave the grid get no vote
    low = low.long().clamp(0, bins - 2)
    frac = frac * inside
    base = ((b * segments + segment)[:, None] * tilts.numel()
            + torch.arange(tilts.numel(), device=u.device)[None, :]) * bins
    votes = torch.zeros(batch * segments * tilts.numel() * bins, device=u.device, dtype=weight.dtype)
    votes.index_add_(0, (base + low).flatten(), (weight[:, None] * (inside.float() - frac)).flatten())
    votes.index_add_(0, (base + low + 1).flatten(), (weight[:, None] * frac).flatten())
    saturated = votes.view(batch, segments, tilts.numel(), bins).div_(saturation).tanh_()  # in place: the grid is large
    # the bands added in ascending order (Tensor.sum's order depends on the shape and the threads)
    scores = saturated[:, 0].clone()
    for band in range(1, segments):
        scores += saturated[:, band]
    return scores


class PlumbLineDetector(nn.Module):
    """Module form of :func:`plumb_line` for one camera.

    Example:
        >>> detector = PlumbLineDetector(None)
        >>> image = torch.full((2, 1, 200, 300), 90.0) + torch.randn(2, 1, 200, 300)
        >>> image[1, ..., 150] -= 10.0
        >>> detector(image)["found"].tolist()
        [False, True]
    """

    def __init__(self, camera: CameraModel | None, params: PlumbParams = PlumbParams()) -> None:
        super().__init__()
        self.camera, self.params = camera, params

    def forward(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        return plumb_line(images, self.camera, params=self.params)


def detect_plumb(images, camera: CameraModel | None, params: PlumbParams = PlumbParams()) -> list[Detection]:
    """:func:`plumb_line` as :class:`Detection` objects; ``images`` is ``(B, H, W)`` or ``(B, 1, H, W)`` uint8."""
    tensor = torch.as_tensor(np.asarray(images)) if not isinstance(images, torch.Tensor) else images
    if tensor.dim() == 3:
        tensor = tensor[:, None]
    with torch.no_grad():
        out = plumb_line(tensor, camera, params=params)
    return [Detection(bool(f), float(x) if f else None, float(z))
            for f, x, z in zip(out["found"].tolist(), out["x"].tolist(), out["z"].tolist())]
