"""The second look: where the votes find nothing, the signed thin-ridge response summed along every
line with two kernels, and the rules a line must pass to be reported (along the height, the
noise, the two kernels' agreement, the ridge in the mean)."""

from __future__ import annotations

import dataclasses
import math

import torch

from wirenet.camera import CameraModel
from wirenet.ops._checks import check_image_batch
from wirenet.ops.thin_ridge import KERNEL_TAPS
from wirenet.plumb.blocks import _block_size, _isolation, _ridge_response, _row_median
from wirenet.plumb.line_sums import (
    _band_parts,
    _line_geometry,
    _line_noise,
    _line_profile_scale,
    _line_sums,
    _rectifying_grid,
    _split_border,
    _split_scores,
    _sum_along,
)
from wirenet.plumb.params import PlumbParams
from wirenet.plumb.ridge_in_mean import _ridge_in_mean


def _second_look_reusing(y: torch.Tensor, index: torch.Tensor, looked: list[tuple[torch.Tensor, list[dict]]],
                         height: int, camera: CameraModel | None, params: PlumbParams,
                         block: int) -> dict[str, torch.Tensor]:
    """:func:`_second_look` of the images ``index`` ``(N,)`` of ``y``, in that order, where the
    votes' checks already looked at some of them (``looked``: their image indices and
    :func:`_both_looks`' states of them): those looks are taken again, not computed again."""
    parts, order = [], []
    rest = torch.ones(index.numel(), dtype=torch.bool, device=index.device)
    for images, states in looked:
        position = torch.nonzero(images[:, None] == index[None, :], as_tuple=True)  # (in images, in index)
        if position[0].numel() == 0:
            continue
        parts.append(_second_look(y[index[position[1]]], height, camera, params, block,
                                  looked=[_state_rows(state, position[0]) for state in states]))
        order.append(position[1])
        rest[position[1]] = False
    if bool(rest.any()):
        parts.append(_second_look(y[index[rest]], height, camera, params, block))
        order.append(torch.nonzero(rest, as_tuple=True)[0])
    if len(parts) == 1:
        return parts[0]
    where = torch.cat(order).argsort()
    return {key: torch.cat([part[key] for part in parts])[where] for key in parts[0]}


def _second_look(y: torch.Tensor, height: int, camera: CameraModel | None, params: PlumbParams,
                 block: int, *, looked: list[dict] | None = None) -> dict[str, torch.Tensor]:
    """:func:`_line_sum_look` with each kernel of ``params.line_kernel``, and where a look finds a
    line with one sign all the way down (the default), that line placed by :func:`_placed_as_turned`;
    with both kernels, per image the found line that clears ``line_z_min`` (or
    ``line_changed_z_min``) by most. ``looked``: :func:`_both_looks`' states of these images,
    taken instead of computing a kernel's look again where it holds the same lines and rules
    (:func:`_as_second_look`).

    With ``line_sign_changes=1`` the look with one change of sign is a fallback: it looks again,
    allowing the change, only at the images where the one-sign look finds no line, so the option
    keeps every line the default finds, placed as the default places it."""
    if params.line_sign_changes:
        return _second_look_then_turned(y, height, camera, params, block, looked=looked)
    return _kernels_look(y, height, camera, params, block, looked=looked)[0]


def _kernels_look(y: torch.Tensor, height: int, camera: CameraModel | None, params: PlumbParams,
                  block: int, *, looked: list[dict] | None = None,
                  like: list[dict] | None = None) -> tuple[dict[str, torch.Tensor], list[dict]]:
    """:func:`_second_look` with ``params`` as they are: each kernel's look, and between them the
    line that clears its bar by most; with its kernels' :func:`_look_lines` states. With
    ``line_sign_changes=1`` each x0's line is the likelier of its two hypotheses. ``like``: states
    of the same images and kernels whose rectified responses these looks take again."""
    # Both kernels: the blurred one sees a wire spread over two pixels, the Laplacian a sharp one on
    # a wall whose grain is a few pixels across (docs/detector.md, "The second look's kernel").
    kernels = ("laplace", "blurred") if params.line_kernel == "both" else (params.line_kernel,)
    each = [dataclasses.replace(params, line_kernel=kernel) for kernel in kernels]
    agreeing = len(kernels) == 2 and params.line_agreed_z_min is not None
    narrow_from = min(params.line_agreed_z_min, params.line_agreed_other_z_min) if agreeing else None
    states = []
    for p in each:  # the Laplacian's first: the blurred look measures narrowness in its response
        laplace = states[0] if states and kernels[0] == "laplace" else None
        earlier = None if looked is None else _as_second_look(looked, p, narrow_from)
        states.append(earlier if earlier is not None else
                      _look_lines(y, height, camera, p, block, narrow_from=narrow_from, laplace=laplace,
                                  like=None if like is None else like[len(states)]))
    agreed = _agreement(states, params) if agreeing else [None] * len(states)
    looks = []
    for state, p, agreed_lines in zip(states, each, agreed):
        look = _chosen_line(state, p, agreed_lines)
        if params.line_sign_changes == 0 and bool(look["stands_out"].any()):
            laplace = states[0] if kernels[0] == "laplace" and state is not states[0] else None
            look = _placed_as_turned(look, state, p, laplace=laplace)
        looks.append(look)
    if len(looks) == 1:
        return looks[0], states
    # Between the kernels, by the margin over the bar each line has without the other kernel's
    # agreement: a line found in both keeps the kernel it had before that rule.
    margins = torch.stack([torch.where(look["found"], look["z"] - torch.where(
        look["sign_changed"], params.line_changed_z_min, params.line_z_min), torch.full_like(look["z"], -math.inf))
        for look in looks])
    take = margins.argmax(dim=0)  # the Laplacian's where neither finds a line
    return {key: torch.where(take.bool(), looks[1][key], looks[0][key]) for key in looks[0]}, states


def _second_look_then_turned(y: torch.Tensor, height: int, camera: CameraModel | None, params: PlumbParams,
                             block: int, *, looked: list[dict] | None) -> dict[str, torch.Tensor]:
    """:func:`_second_look` with one sign all the way down, then, where it finds no line, the look
    whose lines may also change their sign once (``params.line_sign_changes=1``), whose lines with
    a change of sign are taken there.

    Both hypotheses in one look made each x0's line the likelier of the two, judged by that one's
    bar and rules: a wire whose one-sign line passes at z 14-18 was lost where its turned line
    stood out more but under its bar of 18 (twin seed 26457, LtoR session 3, frame 459).
    The turned look takes the one-sign look's rectified responses again.
    """
    look, states = _kernels_look(y, height, camera, dataclasses.replace(params, line_sign_changes=0), block,
                                 looked=looked)
    miss = torch.nonzero(~look["found"], as_tuple=True)[0]
    if miss.numel() == 0:
        return look
    turned, _ = _kernels_look(y[miss], height, camera, params, block,
                              like=[_state_rows(state, miss) for state in states])
    take = turned["found"] & turned["sign_changed"]
    if not bool(take.any()):
        return look
    at = miss[take]
    out = {key: value.clone() for key, value in look.items()}
    for key, value in turned.items():
        out[key][at] = value[take].to(out[key].dtype)
    return out


#: A line of the second look counts as there for the votes' checks from this z on (the blurred
#: kernel's narrowness is measured from here too).
_LOOKS_FROM_Z = 5.0


def _both_looks(y: torch.Tensor, height: int, camera: CameraModel | None, params: PlumbParams,
                block: int) -> list[dict]:
    """Both kernels' lines of the second look (:func:`_look_lines`), the Laplacian's first, each
    passing its rules from z ``_LOOKS_FROM_Z`` on: only which lines pass is asked, not their bars
    (``line_z_min`` may be None: the look is off). With one sign all the way down, whatever
    ``line_sign_changes`` says: the votes' checks were measured on those lines, and the second
    look reuses these states for its one-sign look."""
    states: list[dict] = []
    for kernel in ("laplace", "blurred"):
        p = dataclasses.replace(params, line_kernel=kernel, line_z_min=_LOOKS_FROM_Z, line_sign_changes=0)
        states.append(_look_lines(y, height, camera, p, block, narrow_from=_LOOKS_FROM_Z,
                                  laplace=states[0] if states else None))
    return states


def _as_second_look(looked: list[dict], params: PlumbParams, narrow_from: float | None) -> dict | None:
    """The look of ``looked`` (:func:`_both_looks`) with ``params.line_kernel``, as the second
    look's own of the same images with ``params`` and ``narrow_from`` would be: the same sums and
    rules, its bars this look's. None where this look would measure the narrowness from another z
    (then its lines may pass differently)."""
    state = next(s for s in looked if s["kernel"] == params.line_kernel)
    if params.line_kernel != "laplace" and params.line_narrowness > 0:
        def reach(z_min: float) -> float:
            return z_min if narrow_from is None else min(z_min, narrow_from)
        if (reach(params.line_z_min), reach(params.line_changed_z_min)) != (
                _LOOKS_FROM_Z, min(params.line_changed_z_min, _LOOKS_FROM_Z)):
            return None
    bar = torch.where(state["changed"].bool(), params.line_changed_z_min, params.line_z_min).to(state["z_all"].dtype)
    return dict(state, bar=bar)


def _state_rows(state: dict, index: torch.Tensor) -> dict:
    """A look's ``state`` (:func:`_look_lines`) of the images ``index`` only."""
    if index.numel() == state["z_all"].shape[0] and bool(
            (index == torch.arange(index.numel(), device=index.device)).all()):
        return state  # all of them, in order
    out = dict(state)
    for key, value in state.items():
        if key in ("scores", "strength"):  # (changes, B, ...)
            out[key] = value[:, index]
        elif key == "lines":
            out[key] = value._replace(sums=value.sums[index], phases=value.phases[index])
        elif isinstance(value, torch.Tensor):
            out[key] = value[index]
    return out


def _strongest_near(state: dict, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The x0s within 2 px of each image's ``x`` ``(B,)``, ``(B, 5)``, and the strongest of them ``(B, 1)``."""
    width = state["z_all"].shape[1]
    near = (torch.round(x).long()[:, None] + torch.arange(-2, 3, device=x.device)[None, :]).clamp(0, width - 1)
    return near, near.gather(1, state["z_all"].gather(1, near).argmax(dim=1, keepdim=True))


def _confirmed_by_looks(states: list[dict], params: PlumbParams, x: torch.Tensor) -> torch.Tensor:
    """Whether the second look (``states``: :func:`_both_looks` of the images) confirms each
    image's line of votes at ``x`` ``(B,)``: within 2 px
    of it a line passes the rules of either kernel (:func:`_look_lines`; in the blurred kernel from
    z 5 on), or the blurred kernel's strongest line there is thin, its side lobes negative, and
    the strongest within the guard, or the strongest lines there are strong in one kernel
    (``votes_confirm_strong_z``) and, in both kernels, seen along the height (at most
    ``votes_confirm_strong_top_share`` of the sum in the strongest quarter of bands) and the
    strongest within the guard."""
    confirmed = torch.zeros(x.shape[0], dtype=torch.bool, device=x.device)
    both_span = torch.ones_like(confirmed)
    strong_z: list[torch.Tensor] = []
    for state in states:
        near, strongest = _strongest_near(state, x)
        confirmed |= state["passing"].gather(1, near).any(dim=1)
        if state["side_lobe"] is not None:
            thin = (state["side_lobe"] < 0) & state["peak"]
            confirmed |= thin.gather(1, strongest)[:, 0]
        spanning = state["peak"] & (state["top_share"] <= params.votes_confirm_strong_top_share)
        strong_z.append(state["z_all"].gather(1, strongest)[:, 0])
        both_span &= spanning.gather(1, strongest)[:, 0]
    # A bright wire whose light varies along it can fail every rule but this: strong, and seen
    # along the height in both kernels (0.73-0.85 of its sum in its strongest quarter of bands),
    # where a rope gap is a short stretch in at least one of them (0.95-1.0).
    confirmed |= both_span & (torch.stack(strong_z).amax(dim=0) >= params.votes_confirm_strong_z)
    return confirmed


def _short_along_height(states: list[dict], params: PlumbParams, x: torch.Tensor) -> torch.Tensor:
    """Whether, in either kernel of the second look (``states``: :func:`_both_looks` of the
    images), the strongest line within 2 px of each image's ``x`` ``(B,)`` holds more than
    ``votes_span_top_share`` of its sum in its strongest quarter of bands: a short structure whose
    ridge points line up, not a wire that spans the frame."""
    short = torch.zeros(x.shape[0], dtype=torch.bool, device=x.device)
    for state in states:
        _, strongest = _strongest_near(state, x)
        short |= state["top_share"].gather(1, strongest)[:, 0] > params.votes_span_top_share
    return short


def _agreement(states: list[dict], params: PlumbParams) -> list[torch.Tensor]:
    """Which of both kernels' lines (:func:`_look_lines`) the other kernel agrees with ``(B, W)``:
    a line with one sign all the way down that passes its own rules, where the other kernel also
    has a passing line within 1 px that reaches ``line_agreed_other_z_min``. Such a line needs
    ``line_agreed_z_min`` instead of its bar, and ``line_agreed_noise_z_min`` in the noise check.

    The two kernels read the same wire differently (the Laplacian its centre, the blurred kernel
    its two-pixel spread and the negative lobes beside it), and a wire passes the along-the-height
    rules in both; a crack, a rope's strand or a stretch of grain that one kernel takes for a line
    fails them in the other (docs/detector.md, "Both kernels at once").
    """
    seconds = [torch.nn.functional.max_pool1d(
        (state["passing"] & (state["z_all"] >= params.line_agreed_other_z_min)).to(state["z_all"].dtype)[:, None],
        3, 1, 1)[:, 0] > 0 for state in states]
    return [state["passing"] & seconds[1 - i] & ~state["changed"].bool() for i, state in enumerate(states)]


def _placed_as_turned(look: dict[str, torch.Tensor], state: dict, params: PlumbParams, *,
                      laplace: dict | None = None) -> dict[str, torch.Tensor]:
    """``look``'s lines (found with one sign all the way down) with the x and tilt of the line whose
    sign changes once, where that hypothesis finds a line within 2 px that stands out more.

    A specular wire bright at the top and dark lower down still sums to a line with one sign
    when one part outweighs the other, but the sum is largest on a line tilted through the wire
    where it is bright and through its side lobe (the other sign, a pixel beside it) where it is
    dark: 1 px off at the middle row. The hypothesis with one change of sign takes both parts in
    their own sign. Only the place moves: whether the line stands out, and its z, stay one sign's
    (a change of sign is one of 8 tried per line, so noise reaches higher with it: docs/detector.md, "A wire
    whose sign changes"); the noise check (``line_noise_z_min``) is the reported line's, so a
    one-sign line that stands out but fails it is found where its turned line passes it (twin
    seed 4242, LtoR session 3, frame 402: one sign plumb at noise z 7.98 and 1.0 px off, turned
    18.6 and 0.03 px off). Measured: on twin-1-256, 6 of the second
    look's lines moved, all closer to the wire (mean error 0.86 -> 0.15 px); on seed 4242, 2 (1.02 and
    1.58 -> 0.03 and 0.19 px); on seed 2027, none.

    ``state`` is the look's :func:`_look_lines` state, whose response and band sums the turned
    look reuses, and ``laplace`` the Laplacian look's state of the same images, for the
    narrowness (computed again where not given).
    """
    hit = torch.nonzero(look["stands_out"], as_tuple=True)[0]
    turned_params = dataclasses.replace(params, line_sign_changes=1)
    turned = _chosen_line(_look_lines(state["y"][hit], state["height"], state["camera"], turned_params, state["block"],
                                      laplace=None if laplace is None else _state_rows(laplace, hit),
                                      like=_state_rows(state, hit)), turned_params)
    better = (turned["found"] & turned["sign_changed"] & ((turned["x"] - look["x"][hit]).abs() <= 2)
              & (turned["z"] > look["z"][hit]))
    out = dict(look)
    # The noise check (line_noise_z_min) is the reported line's: the turned one where it is taken.
    out["found"] = look["found"].clone()
    out["found"][hit] |= better
    out["noise_z"] = look["noise_z"].clone()
    out["noise_z"][hit] = torch.where(better, turned["noise_z"].to(look["noise_z"].dtype), look["noise_z"][hit])
    for key in ("x", "tilt"):
        out[key] = look[key].clone()
        out[key][hit] = torch.where(better, turned[key].to(look[key].dtype), look[key][hit])
    return out


def line_sum_look(means: torch.Tensor, *, height: int, camera: CameraModel | None = None,
                  params: PlumbParams = PlumbParams()) -> dict[str, torch.Tensor]:
    """The detector's second look on its own: :func:`row_blocks` output ``(B, 1, Hb, W)`` of images
    ``height`` rows high -> ``(B,)`` tensors ``x``, ``tilt``, ``z`` (of the line sum) and ``found``.

    The line is the strongest one that answers along the height (see :class:`PlumbParams`,
    ``line_quarter_share`` and ``line_top_share``), so that a crack, a rope gap or a glare streak
    with a larger sum does not hide a wire elsewhere; where no line does, the strongest line
    (not found). With both kernels (``line_kernel="both"``, the default), a line that the other
    kernel's look also passes needs only ``line_agreed_z_min``. ``strongest_z`` is the z of the
    strongest line of all, whether or not it answers along the height; ``sign_changed`` says whether the line taken changes its sign once down the
    height (see :class:`PlumbParams`, ``line_sign_changes``); ``amplitude`` is the line's mean
    response along it, in grey levels of the block means; ``noise_z`` its z with each line in
    units of its own noise (``line_noise_z_min``; NaN where the check is off, or where no line of
    the batch stood out: the lines' noise is then not predicted for nothing).

    :func:`plumb_line_from_blocks` runs it on the frames its votes miss (see
    :class:`PlumbParams`, ``line_z_min``); this is for callers that order the looks themselves
    (:class:`wirenet.detect.PlumbEngine` looks near the previous frame's wire first).

    Example:
        >>> from wirenet.plumb import row_blocks
        >>> image = torch.full((1, 1, 600, 800), 100.0) + 3 * torch.randn(1, 1, 600, 800)
        >>> image[..., 400] -= 2.0  # far below what a ridge point needs, summed over 600 rows
        >>> look = line_sum_look(row_blocks(image), height=600)
        >>> bool(look["found"][0]), round(float(look["x"][0]))
        (True, 400)
    """
    check_image_batch(means, "means")
    if params.line_z_min is None:
        raise ValueError("params.line_z_min is None: the second look is turned off")
    width = means.shape[-1]
    block = _block_size(width, params)
    if height // block != means.shape[2]:
        raise ValueError(f"means holds {means.shape[2]} rows of blocks, but images {height} rows high give "
                         f"{height // block} blocks of {block} rows")
    if camera is not None:
        camera = camera.for_image(width, height)
    return _second_look(means if means.is_floating_point() else means.float(), height, camera, params, block)


def _line_sum_look(y: torch.Tensor, height: int, camera: CameraModel | None, params: PlumbParams,
                   block: int) -> dict[str, torch.Tensor]:
    """The second look with one kernel: the signed thin-ridge response, rectified, summed along every line."""
    return _chosen_line(_look_lines(y, height, camera, params, block), params)


def _look_lines(y: torch.Tensor, height: int, camera: CameraModel | None, params: PlumbParams, block: int, *,
                narrow_from: float | None = None, laplace: dict | None = None, like: dict | None = None) -> dict:
    """Every x0's line of the second look with one kernel, for :func:`_chosen_line` to pick from.

    Its z ``(B, W)`` (``z_all``), whether it may be the wire (``passing``: it answers along the
    height, is the strongest within the response's guard and, in the blurred kernel, is thin,
    straight and narrow), and the bar it must reach (``bar``). The narrowness is measured for the
    passing lines that reach their bar, or ``narrow_from`` where that is lower, in the Laplacian's
    response: ``laplace``'s (the Laplacian look's state of the same images) where given.
    ``like``: an earlier look's state of these images with this kernel (:func:`_state_rows`),
    whose response and band sums are taken instead of computed again (they are the same: only
    the sums along the lines depend on ``line_sign_changes``).
    """
    if params.line_kernel not in KERNEL_TAPS:
        raise ValueError(f"one look takes one kernel, got line_kernel={params.line_kernel!r}")
    if like is not None and like["kernel"] != params.line_kernel:
        raise ValueError(f"like holds the {like['kernel']!r} look, not the {params.line_kernel!r} one")
    batch, _, blocks, width = y.shape
    device = y.device
    isolation = _isolation(width, params)
    grid, rows_v = (torch.as_tensor(a, device=device) for a in _rectifying_grid(camera, height, width, block))

    def rectified_response(kernel: str, clipped: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """The signed response in units of the frame's noise in the kernel's centre term ``L``,
        rectified (``clipped``: at ``params.line_clip`` of that noise); and that noise."""
        steps = (y[..., 1:] - y[..., :-1]).abs().flatten(1)
        step_noise = 1.4826 * _row_median(steps)
        response = _ridge_response(y, params, tolerance=params.line_tolerance * step_noise, signed=True,
                                   kernel=kernel)
        taps = KERNEL_TAPS[kernel]
        reach = max(taps)
        centre = sum(w * y[:, 0, :, reach + o:y.shape[-1] - reach + o] for o, w in taps.items())
        noise = 1.4826 * _row_median(centre.abs().flatten(1)).clamp_min(1e-3)
        if clipped:  # a robust sum along each line: a few blocks of strong grain cannot make or hide one
            bound = (params.line_clip * noise).view(-1, 1, 1, 1)
            response = torch.clamp(response, min=-bound, max=bound)
        rectified = torch.nn.functional.grid_sample(response / noise[:, None, None, None],
                                                    grid.expand(batch, -1, -1, -1), mode="bilinear",
                                                    padding_mode="zeros", align_corners=True)[:, 0]
        return rectified, noise

    # The Laplacian's sums along the lines clipped (docs/detector.md, "Clipping the second look's
    # response"); the blurred kernel's rules (side lobes, narrowness) were measured on plain sums.
    clipped = params.line_clip is not None and params.line_kernel == "laplace"
    rectified, noise = ((like["rectified"], like["noise"]) if like is not None
                        else rectified_response(params.line_kernel, clipped))
    y_mid = (height - 1) / 2
    # the sign may change at a border between eighths of the height: sums by eighth where it may
    lines = _line_sums(rectified, rows_v, y_mid=y_mid, max_tilt=params.max_tilt,
                       groups=8 if params.line_sign_changes else 1, phases=None if like is None else like["lines"].phases)
    tilts = lines.tilts
    n_tilts = tilts.numel()
    changes = params.line_sign_changes + 1
    scores = torch.empty(changes, batch, n_tilts, width, device=device, dtype=rectified.dtype)
    chunk = max(1, 2 ** 20 // (batch * lines.sums.shape[2] * width))  # tilts at a time: 4 MB of group sums
    for first in range(0, n_tilts, chunk):
        groups = lines.sums[:, first:first + chunk]
        if changes == 1:
            scores[0, :, first:first + chunk] = groups.sum(dim=2).abs()
        else:
            scores[:, :, first:first + chunk] = torch.stack(_split_scores(groups))
    # Each hypothesis (one sign all the way down; one change of sign) in standard deviations of
    # its own profile over the frame; a line takes the likelier.
    strength, tilt_of = scores.detach().max(dim=2)  # (changes, B, W)
    edge = max(params.guard, isolation) + 2
    median, spread = _line_profile_scale(strength[..., edge:width - edge].flatten(0, 1))
    z_of = (strength - median.view(changes, batch, 1)) / spread.view(changes, batch, 1)
    z_all, changed = z_of.max(dim=0)  # (B, W)
    best_tilt = tilt_of.gather(0, changed[None])[0]
    z_all[:, :edge] = -math.inf
    z_all[:, width - edge:] = -math.inf
    # Along the height, for every x0's line: the bands' parts of its sum, each in the sign of its
    # side of the line's sign change. The quarter of the bands with the largest parts must not
    # hold most of it, wherever they are (a crack spans a few); no quarter of the height may hold
    # most of it, and at most one quarter be against it.
    part = _band_parts(lines, best_tilt).detach()  # (B, nbands, W)
    nbands, n_groups = part.shape[1], lines.sums.shape[2]
    group = torch.arange(nbands, device=device) * n_groups // nbands
    grouped = torch.zeros(batch, n_groups, width, device=device, dtype=part.dtype).index_add_(1, group, part)
    split = torch.where(changed.bool(), _split_border(grouped), torch.full_like(changed, n_groups - 1))
    prefix = grouped.cumsum(dim=1)
    above = prefix.gather(1, split[:, None])  # (B, 1, W)
    below = prefix[:, -1:] - above
    band_index = group[None, :, None]
    signs = torch.where(band_index <= split[:, None], torch.sign(above), torch.sign(below))  # (B, nbands, W)
    part = part * signs
    positive = part.clamp_min(0).sum(dim=1).clamp_min(1e-9)
    top_share = part.topk(max(1, nbands // 4), dim=1).values.sum(dim=1) / positive
    quarter = torch.arange(nbands, device=device) * 4 // nbands
    quarters = torch.zeros(batch, 4, width, device=device, dtype=part.dtype).index_add_(1, quarter, part)
    quarter_share = quarters.max(dim=1).values / quarters.clamp_min(0).sum(dim=1).clamp_min(1e-9)
    along_all = ((top_share <= params.line_top_share) & (quarter_share <= params.line_quarter_share)
                 & ((quarters <= 0).sum(dim=1) <= 1))
    side_lobe = None
    if params.line_kernel != "laplace" and params.line_side_lobe is not None:
        # Across the line: the blurred kernel answers a line as thin as a wire with negative lobes
        # 2 px to either side (its taps there are -1/2), and summed along a straight line's whole
        # length they stay negative; a line whose answer spreads 2 px or more to a side fills them.
        # Such a thin straight line may fade toward one end of the frame (lit from beyond the
        # other), so it is strongest at the other end: its largest eighth of the height is the
        # first or the last. One strongest in between, that fades both ways, is what a crack or
        # a stretch of cable does.
        on = part.sum(dim=1)
        side = torch.stack([(_band_parts(lines, best_tilt, shift).detach() * signs).sum(dim=1)
                            for shift in (-2, 2)]).amax(dim=0)
        thin_straight = side <= params.line_side_lobe * on
        side_lobe = side / on
        eighth = torch.arange(nbands, device=device) * 8 // nbands
        largest = torch.zeros(batch, 8, width, device=device, dtype=part.dtype).index_add_(1, eighth, part).argmax(dim=1)
        fading = ((top_share <= params.line_fading_top_share) & (quarter_share <= params.line_fading_quarter_share)
                  & ((quarters <= 0).sum(dim=1) <= 2) & ((largest == 0) | (largest == 7)))
        along_all = (along_all | fading) & thin_straight
    # The strongest line that answers along the height: a rope gap or a crack that outscores the
    # wire must not hide it. Where no line does, the strongest line (reported as not found). Only
    # lines stronger than their neighbours within the response's guard compete: beside a strong
    # streak, a line at another tilt that crosses it takes part of its sum without being a line.
    peak = z_all >= torch.nn.functional.max_pool1d(z_all[:, None], 2 * params.guard + 1, 1, params.guard)[:, 0]
    # A line with its sign changed is one of several tried per x0, so noise reaches higher on it:
    # it has its own bar, and the line taken is the one that clears its bar by most.
    bar = torch.where(changed.bool(), params.line_changed_z_min, params.line_z_min).to(z_all.dtype)
    if params.line_kernel != "laplace" and params.line_narrowness > 0:
        # As narrow as a wire: the same line in the Laplacian keeps a share of its sum that a line
        # three or more pixels wide (a rope's strand, the gap between two) does not. Asked of the
        # lines that reach the bar (a few per frame), each summed along its rows directly.
        reaching = along_all & peak & (z_all >= (bar if narrow_from is None else bar.clamp_max(narrow_from)))
        if bool(reaching.any()):
            narrow, narrow_noise = ((laplace["rectified"], laplace["noise"])
                                    if laplace is not None and not laplace["clipped"] else rectified_response("laplace"))
            b, x0 = torch.nonzero(reaching, as_tuple=True)
            row_band = _line_geometry(rows_v, y_mid=y_mid, max_tilt=params.max_tilt).band
            row_sign = signs[b[:, None], row_band[None, :], x0[:, None]]  # (N, R): each band in the line's sign
            at = x0[:, None] + tilts[best_tilt[b, x0]][:, None] * (rows_v[None, :] - y_mid)  # (N, R)
            ratio = (_sum_along(narrow.detach(), b, at, row_sign) * narrow_noise[b]
                     / (_sum_along(rectified.detach(), b, at, row_sign) * noise[b]).clamp_min(1e-9))
            along_all = along_all.clone()
            along_all[b, x0] = ratio >= params.line_narrowness
    in_mean = torch.ones_like(along_all)
    if params.line_flank_ratio is not None:
        # A ridge in the mean: the block means averaged along the line must show it as a ridge
        # on a wall whose two sides, 3 px out, are at one level. The response forgives flank
        # differences of a few noise units in every block, and along a rope's or a cable's border
        # or a round cable's middle those add up over the height to a line (docs/detector.md,
        # "A ridge in the mean").
        reaching = (along_all & peak & ~changed.bool()
                    & (z_all >= (bar if narrow_from is None else bar.clamp_max(narrow_from))))
        if bool(reaching.any()):
            b, x0 = torch.nonzero(reaching, as_tuple=True)
            at = x0[:, None] + tilts[best_tilt[b, x0]][:, None] * (rows_v[None, :] - y_mid)  # (N, R)
            in_mean = in_mean.clone()
            in_mean[b, x0] = _ridge_in_mean(y, grid, b, at, signs[b, 0, x0], params.line_flank_ratio,
                                           params.line_shoulder_ratio)
    return {"y": y, "height": height, "camera": camera, "block": block, "kernel": params.line_kernel, "z_all": z_all,
            "passing": along_all & peak, "peak": peak, "bar": bar, "best_tilt": best_tilt, "changed": changed, "signs": signs, "lines": lines, "scores": scores,
            "strength": strength, "noise": noise, "rectified": rectified, "clipped": clipped, "edge": edge, "side_lobe": side_lobe,
            "top_share": top_share, "in_mean": in_mean}


def _chosen_line(state: dict, params: PlumbParams, agreed: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """The line of :func:`_look_lines`'s ``state`` that the second look takes, placed between
    pixels and checked against its own noise; ``agreed`` ``(B, W)``: the lines the other kernel
    agrees with (:func:`_agreement`), which have the agreed bars."""
    y, height, camera, block = state["y"], state["height"], state["camera"], state["block"]
    z_all, best_tilt, changed, signs, lines = (state[key] for key in ("z_all", "best_tilt", "changed", "signs", "lines"))
    scores, strength, noise, edge = state["scores"], state["strength"], state["noise"], state["edge"]
    bar = state["bar"] if agreed is None else torch.where(agreed, state["bar"].clamp_max(params.line_agreed_z_min),
                                                          state["bar"])
    batch, width = z_all.shape
    device = z_all.device
    tilts = lines.tilts
    changes = scores.shape[0]
    margin = torch.where(state["passing"] & state["in_mean"], z_all - bar, torch.full_like(z_all, -math.inf))
    along = torch.isfinite(margin).any(dim=1)
    strongest_z = z_all.max(dim=1).values
    best_margin, x0 = torch.where(along[:, None], margin, z_all).max(dim=1)
    z = z_all.gather(1, x0[:, None])[:, 0]
    tilt_index = best_tilt.gather(1, x0[:, None])[:, 0]
    # Sub-pixel: the lines beside it at its tilt, each band in the sign the line gave it (linear in
    # the response, so the parabola is not pulled by each neighbour's own choice of sign change).
    beside = _band_parts(lines, tilt_index[:, None].expand(batch, width))  # (B, nbands, W)
    line_signs = signs.gather(2, x0[:, None, None].expand(batch, signs.shape[1], 1))  # (B, nbands, 1)
    line = (beside * line_signs).sum(dim=1)  # (B, W)
    near = torch.stack([line.gather(1, (x0 + k).clamp(0, width - 1)[:, None])[:, 0] for k in (-1, 0, 1)], dim=1)
    curvature = near[:, 0] - 2 * near[:, 1] + near[:, 2]
    delta = torch.where(curvature.abs() > 1e-9, 0.5 * (near[:, 0] - near[:, 2]) / curvature,
                        torch.zeros_like(curvature))
    x = x0.to(y.dtype) + delta.clamp(-0.5, 0.5)
    sign_changed = changed.gather(1, x0[:, None])[:, 0].bool()
    found = (best_margin >= 0) & along & torch.isfinite(x)
    stands_out = found.clone()  # before the noise check: the line that _placed_as_turned may move
    noise_z = torch.full_like(z, float("nan"))
    if params.line_noise_z_min is not None and bool(found.any()):
        # The same line against the frame's lines each in units of its own noise (lines differ
        # in noise by up to ~2.4x, see _line_noise): a noise line along pixel columns must not
        # pass for a wire by standing out against lines that read between them.
        scale = _line_noise(camera, height, width, block, params.max_tilt,
                            params.line_kernel).to(device=device, dtype=scores.dtype)
        own = scores.detach() / scale
        own_median, own_spread = _line_profile_scale(own.amax(dim=2)[..., edge:width - edge].flatten(0, 1))
        own_median, own_spread = own_median.view(changes, batch), own_spread.view(changes, batch)
        at_x0 = changed.gather(1, x0[:, None])[:, 0]
        images = torch.arange(batch, device=device)
        noise_z = (own[at_x0, images, tilt_index, x0] - own_median[at_x0, images]) / own_spread[at_x0, images]
        noise_bar = torch.full_like(noise_z, params.line_noise_z_min)
        if agreed is not None and params.line_agreed_noise_z_min is not None:
            noise_bar = torch.where(agreed.gather(1, x0[:, None])[:, 0], params.line_agreed_noise_z_min, noise_bar)
        found &= noise_z >= noise_bar
    # the line's mean response along it, in grey levels (noise cancels: the sums are of response / noise)
    amplitude = strength.gather(0, changed[None])[0].gather(1, x0[:, None])[:, 0] * noise / state["rectified"].shape[1]
    return {"x": x, "tilt": tilts[tilt_index], "z": z, "found": found, "strongest_z": strongest_z,
            "sign_changed": sign_changed, "amplitude": amplitude, "noise_z": noise_z, "stands_out": stands_out}
