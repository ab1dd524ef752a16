"""Canny edges: bit-exact to ``cv2.Canny`` on 8-bit input, with surrogate and fully soft gradients.

The exact path is integer arithmetic throughout (OpenCV's int16 Sobel values, magnitudes and
the sector test held in int32) followed by hysteresis as a breadth-first flood from the strong
pixels (a parallel connected-component labelling where the flood would take too many steps); the
forward pass equals OpenCV's output bit for bit. On a CPU with the 3 x 3 aperture the same integers
and the same flood run as wirenet's C++ loop (``csrc/canny.cpp``), a few rows at a time. Gradients reach the input and both thresholds
through a smooth surrogate (sigmoid-smoothed thresholds on each pixel's hysteresis component, their
width relative to the high threshold) attached by the straight-through trick, and ``soft=True``
gives the fully smooth relaxation for training.
"""

from __future__ import annotations

import math
import warnings

import torch
import torch.nn.functional as F
from torch import nn

from wirenet.ops._checks import check_8bit_values, check_image_batch, output_dtype
from wirenet.ops._native import native_available, native_module
from wirenet.ops._opencv_version import INT32_MAX, overflow_gives_int_min
from wirenet.ops._sparse import flat_nonzero
from wirenet.ops.filter2d import taps_operand

__all__ = ["sobel", "gradient_magnitude", "mean_gradient", "non_max_suppression", "hysteresis", "canny", "Canny"]

#: tan(22.5 deg) in Q15, as OpenCV rounds it: round(0.41421356 * 2**15).
TG22 = 13573
#: x * (TG22 + 2**16) is OpenCV's tan(67.5 deg) bound ``tg22x + (x << 16)``.
_TG67 = TG22 + (1 << 16)
#: Largest |dx|, |dy| the int32 sector test takes (x * _TG67 must fit in int32).
_MAX_DERIVATIVE = 16383

# OpenCV's Sobel taps (getDerivKernels): smoothing and first-derivative kernels per size.
_SMOOTH_TAPS = {1: (1,), 3: (1, 2, 1), 5: (1, 4, 6, 4, 1), 7: (1, 6, 15, 20, 15, 6, 1)}
_DERIV_TAPS = {1: (-1, 0, 1), 3: (-1, 0, 1), 5: (-1, -2, 0, 2, 1), 7: (-1, -4, -5, 0, 5, 4, 1)}

# Inputs this large go through the compiled dense kernel when ``torch.compile`` works.
_COMPILE_MIN_PIXELS = 1 << 20
_compiled_stages = None
_compile_broken = False


# ----------------------------------------------------------------------------- Sobel


def _pad_replicate(x: torch.Tensor, ry: int, rx: int) -> torch.Tensor:
    """BORDER_REPLICATE padding for any dtype (F.pad's replicate mode refuses integers)."""
    if rx:
        x = torch.cat([x[..., :1].expand(*x.shape[:-1], rx), x, x[..., -1:].expand(*x.shape[:-1], rx)], dim=-1)
    if ry:
        top = x[..., :1, :].expand(*x.shape[:-2], ry, x.shape[-1])
        bottom = x[..., -1:, :].expand(*x.shape[:-2], ry, x.shape[-1])
        x = torch.cat([top, x, bottom], dim=-2)
    return x


def _correlate_1d(x: torch.Tensor, taps: tuple[int, ...], dim: int, size: int) -> torch.Tensor:
    """Valid correlation of ``x`` (padded by ``len(taps) // 2``) with symmetric or antisymmetric
    integer taps along ``dim``, in ``x``'s dtype.

    Mirrored taps are added (subtracted) before the multiply: a k-tap kernel costs about k/2
    multiplies, and unit taps none.
    """
    n, r = len(taps), len(taps) // 2

    def tap(k: int) -> torch.Tensor:
        return x.narrow(dim, k, size)

    out = None
    if taps[r]:
        out = tap(r) if taps[r] == 1 else tap(r) * taps[r]
    for k in range(r):
        outer = taps[n - 1 - k]
        term = tap(n - 1 - k) + tap(k) if taps[k] == outer else tap(n - 1 - k) - tap(k)
        if outer != 1:
            term = term * outer
        out = term if out is None else out + term
    return out


def _sobel_valid(xp: torch.Tensor, ksize: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Sobel ``(dx, dy)`` of a tensor already padded by ``max(1, ksize // 2)`` on every side;
    the result is smaller by that padding (valid correlation, in ``xp``'s dtype)."""
    smooth, deriv = _SMOOTH_TAPS[ksize], _DERIV_TAPS[ksize]
    rs, rd = len(smooth) // 2, len(deriv) // 2
    r = max(rs, rd)
    H, W = xp.shape[-2] - 2 * r, xp.shape[-1] - 2 * r
    # Horizontal passes on all padded rows, then vertical passes.
    hd = _correlate_1d(xp.narrow(-1, r - rd, W + 2 * rd), deriv, -1, W)
    hs = _correlate_1d(xp.narrow(-1, r - rs, W + 2 * rs), smooth, -1, W)
    dx = _correlate_1d(hd.narrow(-2, r - rs, H + 2 * rs), smooth, -2, H)
    dy = _correlate_1d(hs.narrow(-2, r - rd, H + 2 * rd), deriv, -2, H)
    return dx, dy


def _sobel_pair(x: torch.Tensor, ksize: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Separable Sobel on a ``(..., H, W)`` tensor in its own dtype, BORDER_REPLICATE."""
    r = max(1, ksize // 2)
    return _sobel_valid(_pad_replicate(x, r, r), ksize)


def _float_dtype(image: torch.Tensor) -> torch.dtype:
    return image.dtype if image.is_floating_point() else torch.float32


def _check_ksize(ksize, name: str, allowed: tuple[int, ...]) -> int:
    if isinstance(ksize, bool) or not isinstance(ksize, int):
        raise TypeError(f"{name} must be an int, got {type(ksize).__name__}")
    if ksize not in allowed:
        raise ValueError(f"{name} must be one of {allowed} (odd), got {ksize}")
    return ksize


def sobel(image: torch.Tensor, *, ksize: int = 3) -> tuple[torch.Tensor, torch.Tensor]:
    """First derivatives ``(dx, dy)`` with OpenCV's Sobel kernels and BORDER_REPLICATE.

    Equals ``cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=ksize, borderType=cv2.BORDER_REPLICATE)``
    (and ``0, 1`` for ``dy``): correlation, x to the right, y downwards, no scaling, no
    saturation. On 8-bit input every value is an exact integer (at most 163200 in magnitude for
    ``ksize=7``), so the float result is exact. Differentiable in the input.

    Args:
        image: ``(B, 1, H, W)`` image, uint8 or floating, on the 0-255 scale.
        ksize: 1, 3, 5 or 7 (``ksize=1`` is the unsmoothed ``[-1, 0, 1]`` difference).

    Returns:
        ``(dx, dy)``, each ``(B, 1, H, W)``, float32 (or the input's floating dtype).

    Example:
        >>> img = torch.arange(16.0).reshape(1, 1, 4, 4)
        >>> dx, dy = sobel(img)
        >>> dx[0, 0, 1].tolist(), dy[0, 0, 1, 1].item()
        ([4.0, 8.0, 8.0, 4.0], 32.0)
    """
    check_image_batch(image)
    ksize = _check_ksize(ksize, "ksize", (1, 3, 5, 7))
    return _sobel_pair(image.to(_float_dtype(image)), ksize)


def gradient_magnitude(dx: torch.Tensor, dy: torch.Tensor, *, l2_gradient: bool = False) -> torch.Tensor:
    """Canny's gradient magnitude: ``|dx| + |dy|`` (L1, OpenCV's default) or ``dx**2 + dy**2``.

    The L2 form is the *squared* norm, as OpenCV compares it with squared thresholds; integer
    inputs stay integer (int32 for L2, so no int16 overflow), and floating inputs are squared in
    float64: a 5 x 5 Sobel reaches 12,240 on 8-bit images, whose square float32 cannot hold exactly.
    """
    if l2_gradient:
        if not dx.is_floating_point():
            dx, dy = dx.to(torch.int32), dy.to(torch.int32)
        elif dx.dtype != torch.float64:
            dx, dy = dx.double(), dy.double()
        return dx * dx + dy * dy
    return dx.abs() + dy.abs()


def mean_gradient(image: torch.Tensor, *, aperture_size: int = 3) -> torch.Tensor:
    """Per image, the mean over its pixels of Canny's L1 gradient magnitude ``|dx| + |dy|``.

    The scale of the thresholds that :class:`Canny` takes with ``scale=``. Shown ``f`` times
    darker, an image's magnitudes and their mean both shrink about ``f``-fold (8-bit rounding and
    clipping aside), so thresholds ``k * mean_gradient(image)`` keep most of its edges where
    fixed ones lose the faint ones (measured in ``tests/test_canny.py``). ``dx``, ``dy`` are
    OpenCV's Sobel derivatives with BORDER_REPLICATE, unscaled (for ``aperture_size=7`` too:
    the value is in the units of the thresholds, which OpenCV divides by 16 together with the
    derivatives). Exact on 8-bit input: integer sums in int64, one float64 division, so it
    equals ``(abs(dx) + abs(dy)).mean()`` of ``cv2.Sobel(img, cv2.CV_64F, ...)`` bit for bit.
    No gradient: it is a normalising constant (detached).

    Args:
        image: ``(B, 1, H, W)`` 8-bit values, uint8 or floating.
        aperture_size: Sobel size, 3, 5 or 7, as Canny's.

    Returns:
        ``(B,)`` float64.

    Example:
        >>> img = torch.zeros(1, 1, 4, 4, dtype=torch.uint8); img[..., 2:] = 10
        >>> mean_gradient(img).tolist()  # |dx| = 40 on the two middle columns of four
        [20.0]
    """
    check_image_batch(image)
    aperture_size = _check_ksize(aperture_size, "aperture_size", (3, 5, 7))
    check_8bit_values(image)
    with torch.no_grad():
        r = aperture_size // 2
        # a 3 x 3 Sobel of 8-bit values stays within +-1020, |dx| + |dy| within 2040: int16
        # holds them and is 2.5 times faster than int32 here; the larger kernels need int32
        dtype = torch.int16 if aperture_size == 3 else torch.int32
        dx, dy = _sobel_valid(_pad_replicate(image.detach().to(dtype), r, r), aperture_size)
        dx = dx.abs_().add_(dy.abs_())
        total = dx.sum(dim=-1, dtype=torch.int64).sum(dim=(1, 2))
    return total.to(torch.float64) / float(image.shape[-2] * image.shape[-1])


# ----------------------------------------------------------------------------- NMS


# The dense stages work on int32 masks (-1 = true, 0 = false) built with sign shifts rather
# than on bool tensors: inductor's CPU backend vectorises this integer arithmetic about five
# times better than comparisons and bool logic, and eager results are identical.


def _gt(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """int32 mask of ``a > b`` (needs ``b - a`` to fit in int32, true for every value here)."""
    return (b - a) >> 31


def _ge(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """int32 mask of ``a >= b``."""
    return ~((a - b) >> 31)


def _select(mask: torch.Tensor, if_true: torch.Tensor, if_false: torch.Tensor) -> torch.Tensor:
    """Branch-free ``where`` for int32 masks."""
    return (if_true & mask) | (if_false & ~mask)


def _small_to_uint8(code: torch.Tensor) -> torch.Tensor:
    """int32 values in [0, 255] as uint8, through float32 (exact): torch.compile's AVX2 code
    narrows int32 to uint8 element by element but float32 with vector instructions (over
    24 Mpx: 54 ms against 23 ms)."""
    return code.to(torch.float32).to(torch.uint8)


def _sector(dx: torch.Tensor, dy: torch.Tensor) -> torch.Tensor:
    """OpenCV's integer sector test as a uint8 code: bit 0 says "compare along the second
    axis of the pair" (vertical, or up-right/down-left), bit 1 says "diagonal".

    ``x = |dx|``, ``y = |dy| << 15``: horizontal when ``y < x * TG22``, vertical when
    ``y > x * TG22 + (x << 16)``, diagonal otherwise, the diagonal's orientation from the
    signs of ``dx`` and ``dy`` (OpenCV's ``s = (dx ^ dy) < 0 ? -1 : 1``).
    """
    dx, dy = dx.to(torch.int32), dy.to(torch.int32)
    ax, ys = dx.abs(), dy.abs() * 32768  # |dy| << 15
    horizontal = _gt(ax * TG22, ys)
    vertical = _gt(ys, ax * _TG67)
    diagonal = ~(horizontal | vertical)
    opposite = (dx ^ dy) >> 31
    return _small_to_uint8((vertical & 1) | (diagonal & (2 | (opposite & 1))))


def _select_maxima(mp: torch.Tensor, sector: torch.Tensor) -> torch.Tensor:
    """NMS as an int32 mask, given the magnitude ``mp`` with a one-pixel ring around the
    ``sector`` region: OpenCV's asymmetric comparisons ``m > previous and m >= next`` for
    the horizontal and vertical sectors, strict on both sides for the diagonals."""
    H, W = sector.shape[-2:]

    def nb(di: int, dj: int) -> torch.Tensor:
        return mp[..., 1 + di:1 + di + H, 1 + dj:1 + dj + W]

    m = nb(0, 0)
    keep_h = _gt(m, nb(0, -1)) & _ge(m, nb(0, 1))
    keep_v = _gt(m, nb(-1, 0)) & _ge(m, nb(1, 0))
    keep_same = _gt(m, nb(-1, -1)) & _gt(m, nb(1, 1))
    keep_opposite = _gt(m, nb(-1, 1)) & _gt(m, nb(1, -1))
    s = sector.to(torch.int32)
    second, diagonal = -(s & 1), -(s >> 1)
    return _select(diagonal, _select(second, keep_opposite, keep_same), _select(second, keep_v, keep_h))


def _nms_keep(mag: torch.Tensor, dx: torch.Tensor, dy: torch.Tensor) -> torch.Tensor:
    """OpenCV's non-maximum suppression (no threshold) as a bool mask, the magnitude outside
    the image counting as 0."""
    return _select_maxima(F.pad(mag.to(torch.int32), (1, 1, 1, 1)), _sector(dx, dy)) != 0


def non_max_suppression(magnitude: torch.Tensor, dx: torch.Tensor, dy: torch.Tensor) -> torch.Tensor:
    """Pixels that are local maxima of ``magnitude`` across the edge, exactly as OpenCV's Canny.

    The gradient direction is quantised by OpenCV's integer sector test (``TG22 = 13573`` is
    tan 22.5 deg in Q15): with ``x = |dx|`` and ``y = |dy| << 15``,

    - ``y < x * TG22``: horizontal gradient, keep if ``m > left and m >= right``;
    - ``y > x * TG22 + (x << 16)``: vertical gradient, keep if ``m > up and m >= down``;
    - otherwise diagonal: keep if ``m`` is strictly above both neighbours on the diagonal
      (up-left/down-right when ``dx`` and ``dy`` have the same sign, else up-right/down-left).

    The magnitude outside the image counts as 0. No threshold is applied here (Canny keeps a
    survivor only when also ``m > low``).

    Args:
        magnitude: ``(B, 1, H, W)`` Canny magnitude (:func:`gradient_magnitude`).
        dx: ``(B, 1, H, W)`` x derivative with integer values (int or float dtype), at most
            16383 in magnitude (Canny's Sobel values stay below 12241).
        dy: ``(B, 1, H, W)`` y derivative, likewise.

    Returns:
        ``(B, 1, H, W)`` bool mask of survivors.

    Example:
        >>> img = torch.zeros(1, 1, 5, 5); img[..., 3:] = 255
        >>> dx, dy = sobel(img)
        >>> non_max_suppression(gradient_magnitude(dx, dy), dx, dy)[0, 0, 2].tolist()
        [False, False, True, False, False]
    """
    for name, t in (("magnitude", magnitude), ("dx", dx), ("dy", dy)):
        check_image_batch(t, name)
    if not (magnitude.shape == dx.shape == dy.shape):
        raise ValueError(f"magnitude, dx and dy must have one shape, got "
                         f"{tuple(magnitude.shape)}, {tuple(dx.shape)}, {tuple(dy.shape)}")
    for name, t in (("magnitude", magnitude), ("dx", dx), ("dy", dy)):
        if t.is_floating_point() and bool((t != t.round()).any()):
            raise ValueError(f"{name} must hold integer values (OpenCV's integer Canny)")
    if max(dx.abs().max().item(), dy.abs().max().item()) > _MAX_DERIVATIVE:
        raise ValueError(f"dx and dy must be at most {_MAX_DERIVATIVE} in magnitude (int32 sector test); "
                         f"Canny's Sobel values stay below 12241")
    if magnitude.min().item() < 0 or magnitude.max().item() > 2 * _MAX_DERIVATIVE**2:
        raise ValueError("magnitude must be |dx| + |dy| or dx**2 + dy**2 (non-negative, int32)")
    return _nms_keep(magnitude, dx, dy)


# ----------------------------------------------------------------------------- hysteresis


# Bits of the per-pixel link code built by :func:`_link_code`.
_LEFT, _DOWN_LEFT, _DOWN, _DOWN_RIGHT, _CANDIDATE, _STRONG = 1, 2, 4, 8, 32, 64


def _link_code(cand: torch.Tensor, strong: torch.Tensor) -> torch.Tensor:
    """uint8 code per pixel: candidate/strong bits and the 8-neighbour links hysteresis needs.

    Horizontal neighbours are merged as runs (``_LEFT``); of the downward links only those
    not implied by a run are kept: down-left (down-right) is dropped when the pixel's left
    (right) neighbour or the pixel below is a candidate, since the path then exists through
    them. Links never cross image borders (zero padding per image).
    """
    cp = F.pad(cand.to(torch.uint8), (1, 1, 1, 1))
    return _link_code_valid(cp, (strong & cand).to(torch.uint8))


def _link_code_valid(cp: torch.Tensor, strong: torch.Tensor) -> torch.Tensor:
    """:func:`_link_code` from 0/1 candidates ``cp`` with a one-pixel ring of 0 and 0/1
    ``strong`` pixels (already inside the candidates), both uint8 or both int32 (the code in
    the same dtype)."""
    H, W = strong.shape[-2:]

    def nb(di: int, dj: int) -> torch.Tensor:
        return cp[..., 1 + di:1 + di + H, 1 + dj:1 + dj + W]

    cand, left, right, down = nb(0, 0), nb(0, -1), nb(0, 1), nb(1, 0)
    lone_down = cand & (1 - down)
    return (cand * _CANDIDATE + strong * _STRONG + (cand & left) * _LEFT + (cand & down) * _DOWN
            + (lone_down & nb(1, -1) & (1 - left)) * _DOWN_LEFT + (lone_down & nb(1, 1) & (1 - right)) * _DOWN_RIGHT)


def _compress_at(parent: torch.Tensor, idx: torch.Tensor) -> int:
    """Pointer jumping on the nodes ``idx`` (in place) until they point at roots.

    Enough after a hooking step when ``idx`` holds every node that hooked: chains consist of
    such nodes only. Returns the number of jumps (at most ceil(log2 depth) + 1).
    """
    jumps = 0
    while True:
        p = parent.index_select(0, idx)
        pp = parent.index_select(0, p)
        if torch.equal(p, pp):
            return jumps
        parent.index_copy_(0, idx, pp)
        jumps += 1


def _connect(parent: torch.Tensor, eu: torch.Tensor, ev: torch.Tensor) -> dict:
    """Connected components by root hooking; ``parent`` (in place) ends as a forest whose
    roots label the components, with every node that hooked pointing straight at its root.

    ``eu``/``ev`` are the edges' ends, *roots* of a star forest. Each round:

    1. *min hooking*: every root hooks to the smallest root it shares an edge with, when that
       one is smaller (parents strictly decrease: no cycles);
    2. *stagnant hooking*: a root that neither hooked nor was hooked onto (a local minimum
       nobody chose) hooks onto the new root of a neighbour (those all took part in step 1,
       so they stay roots and no cycle can form);
    3. pointer jumping on the hooked roots; edges move to the new roots and edges inside one
       component are dropped.

    After a round every star that still has an edge merged with at least one other star, so
    the number of stars in a component at least halves: a component of n nodes needs at most
    ceil(log2 n) rounds, each with at most ceil(log2 n) jumps.
    """
    rounds = jumps = 0
    active = torch.zeros_like(parent, dtype=torch.bool)
    hooked = []
    while True:
        keep = (eu != ev).nonzero().squeeze(1)
        if keep.numel() == 0:
            break
        eu, ev = eu.index_select(0, keep), ev.index_select(0, keep)
        rounds += 1
        lo, hi = torch.minimum(eu, ev), torch.maximum(eu, ev)
        parent.scatter_reduce_(0, hi, lo, reduce="amin")
        active.index_fill_(0, hi, True)
        hi = active.nonzero().squeeze(1)  # each hooked root once
        active.index_fill_(0, parent.index_select(0, hi), True)
        jumps += _compress_at(parent, hi)
        hooked.append(hi)
        eu, ev = parent.index_select(0, eu), parent.index_select(0, ev)
        cross = eu != ev
        stuck_u = cross & ~active.index_select(0, eu)
        stuck_v = cross & ~active.index_select(0, ev)
        active.zero_()
        if bool(stuck_u.any()) or bool(stuck_v.any()):
            idx = torch.cat([eu[stuck_u], ev[stuck_v]])
            parent.scatter_reduce_(0, idx, torch.cat([ev[stuck_u], eu[stuck_v]]), reduce="amin", include_self=False)
            hooked.append(idx)
            eu, ev = parent.index_select(0, eu), parent.index_select(0, ev)
    if hooked:
        # Roots hooked in later rounds lengthen earlier chains: one more jumping pass.
        jumps += _compress_at(parent, torch.cat(hooked))
    return {"rounds": rounds, "jumps": jumps}


def _component_roots(code: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Link code ``(B, 1, H, W)`` -> the candidates' flat indices ``pix`` (row-major) and the
    root of each one's 8-connected component, with the stats.

    Components holding a strong pixel all hang from the virtual root 0; the others keep a root
    of their own (a node number ``>= 1``). Without strong bits in ``code`` every component has
    its own root: a labelling of the candidates (labels unique across the batch).
    """
    W = code.shape[-1]
    flat = code.reshape(-1)
    pix = torch.nonzero(flat).squeeze(1)  # row-major candidates: node k + 1 is pix[k]
    n = pix.numel()
    stats = {"nodes": n, "edges": 0, "rounds": 0, "jumps": 0}
    if n == 0:
        return pix, pix, stats
    c = flat.index_select(0, pix)
    node = torch.arange(1, n + 1, device=pix.device)
    # Horizontal runs become stars at once: each node hangs from its run's first node, and a
    # run holding a strong pixel hangs from the virtual root 0 (so "is an edge" = "root 0").
    run = torch.cummax(torch.where((c & _LEFT) != 0, 0, node), 0).values
    parent = torch.cat([run.new_zeros(1), run])
    parent.index_fill_(0, run[(c & _STRONG) != 0], 0)
    parent = parent.index_select(0, parent)
    # Downward links between runs, as edges between the runs' roots.
    node_of_pixel = torch.empty(flat.shape, dtype=torch.int32, device=code.device)
    node_of_pixel.index_copy_(0, pix, node.to(torch.int32))
    eu, ev = [], []
    for bit, offset in ((_DOWN_LEFT, W - 1), (_DOWN, W), (_DOWN_RIGHT, W + 1)):
        k = ((c & bit) != 0).nonzero().squeeze(1)
        eu.append(parent.index_select(0, k + 1))
        ev.append(parent.index_select(0, node_of_pixel.index_select(0, pix.index_select(0, k) + offset)))
    eu, ev = torch.cat(eu), torch.cat(ev)
    stats["edges"] = int(eu.numel())
    stats.update(_connect(parent, eu, ev))
    # Every node hangs from its run's first node, which now points at its final root.
    return pix, parent.index_select(0, parent.narrow(0, 1, n)), stats


def _flood(code: torch.Tensor, max_steps: int | None) -> tuple[torch.Tensor | None, dict]:
    """Link code ``(B, 1, H, W)`` -> flat indices (into ``code``) of the edges, by a
    breadth-first flood from the strong pixels; ``None`` when the flood is still going after
    ``max_steps`` steps (``None``: the rule of :data:`_FLOOD_MIN_STEPS`; negative: no limit).

    Each step visits the 8 neighbours of the frontier only, so the work is the number of pixels
    reached (times 8), not the number of candidates: with the paper's ``low = 1`` a third of a
    twin frame's pixels are candidates while about 0.2 % end up as edges. A one-pixel ring of
    non-candidates around each image keeps neighbours inside their image without border tests.
    A pixel reached from several frontier pixels in one step is kept once (``unique`` over the
    step's neighbours, a few hundred), so the frontier never holds duplicates. The strong
    pixels are found a word at a time (:func:`wirenet.ops._sparse.flat_nonzero`), and the flood
    writes nothing full-size beyond one padded copy of the code: on a 12 Mpx map with few
    edges, finding the seeds and the per-pixel state used to cost more than the flood itself.
    """
    batch, _, height, width = code.shape
    row = width + 2
    # The padded copy doubles as the set of candidates not reached yet (only candidates have a
    # non-zero code; reached ones are zeroed), so no other full-size map is written.
    open_ = F.pad(code[:, 0], (1, 1, 1, 1)).reshape(-1)
    frontier = flat_nonzero(open_, bits=_STRONG)
    open_[frontier] = 0
    offsets = torch.tensor([-row - 1, -row, -row + 1, -1, 1, row - 1, row, row + 1], device=code.device)
    reached, steps, limit = [frontier], 0, max_steps if max_steps is not None else _FLOOD_MIN_STEPS
    while frontier.numel():
        if steps == limit and max_steps is None:  # the default limit needs the candidates' count
            limit = max(_FLOOD_MIN_STEPS, (int(torch.count_nonzero(open_)) + sum(int(r.numel()) for r in reached))
                        // _CANDIDATES_PER_FLOOD_STEP)
            max_steps = limit
        if steps == limit:
            return None, {"method": "flood", "steps": steps, "nodes": sum(int(r.numel()) for r in reached)}
        nb = (frontier[:, None] + offsets).reshape(-1)
        # a pixel reached from several frontier pixels is kept once (the frontiers are small)
        frontier = torch.unique(nb[open_[nb] != 0])
        if frontier.numel() == 0:
            break
        open_[frontier] = 0
        reached.append(frontier)
        steps += 1
    padded = torch.cat(reached)
    # padded (b, i + 1, j + 1) -> unpadded (b, i, j)
    image, rest = padded // ((height + 2) * row), padded % ((height + 2) * row)
    index = (image * height + rest // row - 1) * width + rest % row - 1
    return index, {"method": "flood", "steps": steps, "nodes": int(index.numel())}


#: The flood gives way to labelling after ``max(64, candidates // 1024)`` steps: a step costs
#: about as much as labelling a thousand candidates (measured on this project's CPU runs).
_FLOOD_MIN_STEPS, _CANDIDATES_PER_FLOOD_STEP = 64, 1024

_HYSTERESIS_METHODS = ("auto", "flood", "labelling")


def _edge_indices(code: torch.Tensor, method: str = "auto") -> tuple[torch.Tensor, dict]:
    """Link code ``(B, 1, H, W)`` -> flat indices of the candidates connected to a strong pixel."""
    if method != "labelling":
        index, stats = _flood(code, -1 if method == "flood" else None)
        if index is not None:
            return index, stats
    pix, root, labelling = _component_roots(code)
    labelling = {"method": "labelling", **labelling}
    if method == "auto":
        labelling["flood_steps"] = stats["steps"]
    return pix[root == 0], labelling


def _hysteresis_from_code(code: torch.Tensor, method: str = "auto") -> tuple[torch.Tensor, dict]:
    """Link code ``(B, 1, H, W)`` -> bool edges: candidates connected to a strong pixel."""
    index, stats = _edge_indices(code, method)
    out = torch.zeros(code.numel(), dtype=torch.bool, device=code.device)
    out[index] = True
    return out.view(code.shape), stats


def _hysteresis(candidates: torch.Tensor, strong: torch.Tensor, method: str = "auto") -> tuple[torch.Tensor, dict]:
    """Bool ``(B, 1, H, W)`` -> pixels of ``candidates`` 8-connected (through candidates) to ``strong``."""
    return _hysteresis_from_code(_link_code(candidates, strong), method)


def _check_mask(mask: torch.Tensor, name: str) -> None:
    """A ``(B, 1, H, W)`` mask: bool, or numbers that are all 0 or 1."""
    if isinstance(mask, torch.Tensor) and mask.dtype == torch.bool:
        check_image_batch(mask.view(torch.uint8), name)
        return
    check_image_batch(mask, name)
    if bool(((mask != 0) & (mask != 1)).any()):
        raise ValueError(f"{name} must be a bool mask (or hold only 0 and 1)")


def hysteresis(candidates: torch.Tensor, strong: torch.Tensor, *, method: str = "auto", return_stats: bool = False):
    """Hysteresis thresholding: the candidates 8-connected, through candidates, to a strong pixel.

    The same result as OpenCV's stack-based flood fill, computed one of two ways (see Notes):
    a breadth-first flood from the strong pixels, whose work is the number of pixels it
    reaches, or a parallel connected component labelling of all candidates, whose number of
    rounds is logarithmic however winding the paths. Images of a batch never connect.

    Args:
        candidates: ``(B, 1, H, W)`` bool (or 0/1) mask: NMS survivors with ``m > low``.
        strong: ``(B, 1, H, W)`` bool mask: pixels with ``m > high`` (only those inside
            ``candidates`` count).
        method: ``"flood"``, ``"labelling"``, or ``"auto"`` (the default): flood, and label
            instead when the flood is still going after ``max(64, candidates / 1024)`` steps
            (a long winding path seeded at one end). Every method gives the same edges.
        return_stats: also return a dict with ``method`` (the one that gave the result);
            for the flood ``steps`` and ``nodes`` (pixels reached); for the labelling
            ``nodes`` (candidates), ``edges``, ``rounds`` (hooking rounds), ``jumps``
            (pointer-jumping passes), and with ``"auto"`` the ``flood_steps`` it gave up after.

    Returns:
        ``(B, 1, H, W)`` bool edges (and the stats when asked).

    Notes:
        The flood starts from the strong candidates and each step takes the unreached
        candidates among the frontier's 8 neighbours: one step per pixel of the longest
        shortest path from a strong pixel, a few hundred in a camera frame. Measured on
        4000 x 3000 twin frames blurred 5 x 5 with the paper's thresholds (1, 100), where a
        third of the pixels are candidates: 45-60 ms against 550-700 ms for the labelling.

        The labelling: nodes are the candidate pixels; each horizontal run of candidates starts as one star
        (its first pixel is the root), every run holding a strong pixel hangs from a virtual
        root, and edges join runs through the down-left, down and down-right neighbours
        (links already implied by a run are dropped). Each round every root hooks to the
        smallest neighbouring root; a local-minimum root nobody hooked to then hooks onto a
        neighbour's new root; pointer jumping restores stars. Every star with an outside edge
        merges each round, so a component of ``n`` pixels needs at most ``ceil(log2 n)``
        rounds however long or winding it is (a 4000-px spiral: at most 12; measured on
        spirals, serpentines and zigzags of 2,000 to 45,000 px: at most 3), each with at most
        ``ceil(log2 n)`` pointer-jumping passes. Memory is linear in the number of
        candidates (at most 3 edges per candidate).

    Example:
        >>> cand = torch.zeros(1, 1, 3, 5, dtype=torch.bool); cand[0, 0, 1] = True
        >>> strong = torch.zeros_like(cand); strong[0, 0, 1, 0] = True
        >>> hysteresis(cand, strong)[0, 0, 1].tolist()
        [True, True, True, True, True]
    """
    _check_mask(candidates, "candidates")
    _check_mask(strong, "strong")
    if candidates.shape != strong.shape:
        raise ValueError(f"candidates and strong must have one shape, got "
                         f"{tuple(candidates.shape)} and {tuple(strong.shape)}")
    if method not in _HYSTERESIS_METHODS:
        raise ValueError(f"method must be one of {', '.join(_HYSTERESIS_METHODS)}, got {method!r}")
    cand = candidates.to(torch.bool)
    edges, stats = _hysteresis(cand, strong.to(torch.bool) & cand, method)
    return (edges, stats) if return_stats else edges


# ----------------------------------------------------------------------------- Canny


def _gradient_stage(padded: torch.Tensor, ksize: int, l2: bool, rows: torch.Tensor, cols: torch.Tensor):
    """Stage 1: replicate-padded 8-bit image -> (int32 magnitude, uint8 sector).

    ``padded`` has ``ksize // 2 + 2`` pixels of BORDER_REPLICATE on every side. The magnitude
    covers the image plus a 2-pixel ring, zeroed outside the image (OpenCV's rule) with the
    int32 row/column masks ``rows``/``cols`` (-1 inside); the sector covers the same grid (only
    the image plus a 1-pixel ring is used). All arithmetic is int32 (the int16 Sobel values are
    exact in it). ``padded`` may hold its 8-bit values as float32 (:func:`taps_operand`), and
    ``cols`` is held as its bits in float32 (:func:`_float_bits`).
    """
    cols = cols.view(torch.int32)
    dx, dy = _sobel_valid(padded.to(torch.int32), ksize)
    if ksize == 7:
        # OpenCV scales the 7x7 Sobel by 1/16 (rounded half to even into int16) and divides
        # the thresholds by 16, so that the raw derivatives (up to 163200) fit in int16.
        dx, dy = _round_half_even_div16(dx), _round_half_even_div16(dy)
    mag = gradient_magnitude(dx, dy, l2_gradient=l2) & rows & cols  # (H + 4, W + 4)
    # The sector on the same grid as the magnitude (its outer ring unused): sliced here, the
    # compiled kernel indexes the derivatives in a way that does not vectorise, 3x slower.
    return mag, _sector(dx, dy)


def _suppress_stage(mag: torch.Tensor, sector: torch.Tensor, low: torch.Tensor, high: torch.Tensor,
                    rows: torch.Tensor, cols: torch.Tensor) -> torch.Tensor:
    """Stage 2: uint8 NMS survivors with ``m > low`` (bit 0) and of those the strong ones,
    ``m > high`` (bit 1), on the image plus a 1-pixel ring (0 on the ring, from the int32 masks
    ``rows``/``cols``). Deciding "strong" here, where ``m`` is read anyway, spares the next
    stage a second read of the int32 magnitude. ``mag`` and ``cols`` are held as their bits in
    float32 (:func:`_float_bits`)."""
    mag, cols = mag.view(torch.int32), cols.view(torch.int32)
    H, W = mag.shape[-2] - 4, mag.shape[-1] - 4
    m = mag[..., 1:H + 3, 1:W + 3]
    cand = _select_maxima(mag, sector[..., 1:H + 3, 1:W + 3]) & _gt(m, low) & rows & cols & 1
    return _small_to_uint8(cand | ((_gt(m, high) & cand) << 1))


def _code_stage(marked: torch.Tensor) -> torch.Tensor:
    """Stage 3: stage 2's marks with their ring -> uint8 link code on the image. In int32 (the
    compiled kernel vectorises it; uint8 arithmetic it did not), cast once at the end. The marks
    may be held as float32 values (:func:`taps_operand`)."""
    H, W = marked.shape[-2] - 2, marked.shape[-1] - 2
    bits = marked.to(torch.int32)
    strong = (bits[..., 1:H + 1, 1:W + 1] >> 1) & 1
    return _small_to_uint8(_link_code_valid(bits & 1, strong))


def _inside_masks(H: int, W: int, ring: int, device) -> tuple[torch.Tensor, torch.Tensor]:
    """int32 row and column masks (-1 inside the image) for a grid with a ``ring`` around it."""
    def axis(n: int) -> torch.Tensor:
        i = torch.arange(n + 2 * ring, device=device, dtype=torch.int32)
        return -((i >= ring) & (i < n + ring)).to(torch.int32)
    return axis(H).view(-1, 1), axis(W).view(1, -1)


def _dense_stage(image: torch.Tensor, low: torch.Tensor, high: torch.Tensor, ksize: int, l2: bool,
                 stages=None, *, link: bool = True) -> torch.Tensor:
    """8-bit ``(B, 1, H, W)`` image -> uint8 link code (candidates, strong, links).

    Three stages with plain slices only (no masked loads once compiled), each materialising
    its output: (magnitude, sector), candidates marked strong or not, link code. ``low``/``high`` are int32
    ``(B, 1, 1, 1)`` thresholds in the magnitude's domain, clamped to [-1, 2**31 - 1] so the
    sign-shift comparisons cannot overflow; ``stages`` optionally replaces the three stage
    functions (by their compiled versions). ``link=False`` stops after the second stage: its
    marks on the image plus a 1-pixel ring (bit 0: NMS survivor with ``m > low``; bit 1: also
    ``m > high``).
    """
    gradient, suppress, code = stages or (_gradient_stage, _suppress_stage, _code_stage)
    H, W = image.shape[-2:]
    pad = ksize // 2 + 2
    # the compiled stages read their 8-bit operands fastest as float32 on some CPUs (taps_operand)
    widen = taps_operand if stages is not None else (lambda t: t)
    padded = widen(_pad_replicate(image.to(torch.uint8), pad, pad))
    rows, cols = _inside_masks(H, W, 2, image.device)
    mag, sector = gradient(padded, ksize, l2, rows, _float_bits(cols))
    rows, cols = _inside_masks(H, W, 1, image.device)
    marked = suppress(_float_bits(mag), sector, low, high, rows, _float_bits(cols))
    return code(widen(marked)) if link else marked


def _float_bits(t: torch.Tensor) -> torch.Tensor:
    """An int32 tensor's bits as float32, for a compiled stage to read back with
    ``.view(torch.int32)``: torch.compile's AVX2 code loads int32 vectors through a stack copy
    (a 9-tap int32 kernel over 24 Mpx: 93 ms, through this view 12 ms) and float32 directly."""
    return t.view(torch.float32)


def _round_half_even_div16(v: torch.Tensor) -> torch.Tensor:
    """``round(v / 16)`` with ties to even (cvRound/saturate_cast), in integers: the floor
    ``q`` goes up when the remainder is above 8, or exactly 8 with ``q`` odd."""
    q = v >> 4
    return q - _gt((v & 15) + (q & 1), 8)


def _dense(img, low_t, high_t, ksize, l2, use_compile):
    """Threshold values -> link code, through the compiled stages for large inputs."""
    return _dense_integer(img, *_integer_thresholds(low_t, high_t, ksize, l2), ksize, l2, use_compile)


def _dense_integer(img, low_i, high_i, ksize, l2, use_compile, *, link: bool = True):
    """:func:`_dense_stage` with int32 thresholds, through the compiled stages for large inputs."""
    global _compiled_stages, _compile_broken
    if use_compile is None:
        use_compile = img.shape[-1] * img.shape[-2] >= _COMPILE_MIN_PIXELS
    if use_compile and not _compile_broken:
        try:
            if _compiled_stages is None:
                _compiled_stages = tuple(torch.compile(f, dynamic=False)
                                         for f in (_gradient_stage, _suppress_stage, _code_stage))
            return _dense_stage(img, low_i, high_i, ksize, l2, _compiled_stages, link=link)
        except Exception as exc:  # no compiler toolchain, unsupported backend, ...
            _compile_broken = True
            warnings.warn(f"torch.compile failed ({type(exc).__name__}: {exc}); Canny falls back to eager",
                          RuntimeWarning, stacklevel=3)
    return _dense_stage(img, low_i, high_i, ksize, l2, link=link)


def _thresholds(low, high, batch: int, device) -> tuple[torch.Tensor, torch.Tensor]:
    """Both thresholds as float64 ``(B,)`` tensors (detached), validated."""
    out = []
    for name, t in (("low", low), ("high", high)):
        if isinstance(t, torch.Tensor):
            if t.is_complex() or t.dtype == torch.bool:
                raise TypeError(f"{name} must be a real number or tensor, got {t.dtype}")
            if t.dim() > 1 or (t.dim() == 1 and t.numel() not in (1, batch)):
                raise ValueError(f"{name} must be a scalar or have shape ({batch},), got {tuple(t.shape)}")
            v = t.detach().to(device=device, dtype=torch.float64).reshape(-1).expand(batch)
        elif isinstance(t, (int, float)) and not isinstance(t, bool):
            v = torch.full((batch,), float(t), dtype=torch.float64, device=device)
        else:
            raise TypeError(f"{name} must be a number or a tensor, got {type(t).__name__}")
        if bool(torch.isnan(v).any()):
            raise ValueError(f"{name} is NaN")
        out.append(v)
    return out[0], out[1]


def _integer_thresholds(lo: torch.Tensor, hi: torch.Tensor, ksize: int, l2: bool):
    """OpenCV's rule: swap so low <= high, divide by 16 for ksize 7, for L2 clip at 32767 and
    square positive ones, then floor (``cvFloor``) to int32, as int32 ``(B, 1, 1, 1)``."""
    lo, hi = torch.minimum(lo, hi), torch.maximum(lo, hi)
    if ksize == 7:
        lo, hi = lo / 16.0, hi / 16.0
    if l2:
        lo, hi = lo.clamp(max=32767.0), hi.clamp(max=32767.0)
        lo, hi = torch.where(lo > 0, lo * lo, lo), torch.where(hi > 0, hi * hi, hi)
    return _floor_to_int32(lo).view(-1, 1, 1, 1), _floor_to_int32(hi).view(-1, 1, 1, 1)


def _floor_to_int32(t: torch.Tensor) -> torch.Tensor:
    """``cvFloor`` as the magnitude comparisons see it. Every value below 0 acts as -1 (``m >= 0``),
    so the result is clamped to ``[-1, 2**31 - 1]``; a floor beyond int32 saturates in OpenCV 5
    and is ``INT_MIN`` in 4.x (:mod:`wirenet.ops._opencv_version`), which acts as -1 here too."""
    t = t.floor()
    beyond = t > INT32_MAX
    if bool(beyond.any()) and overflow_gives_int_min():
        t = torch.where(beyond, torch.full_like(t, -1.0), t)
    return t.clamp(-1.0, float(INT32_MAX)).to(torch.int32)


def _canny_exact(image, lo, hi, ksize, l2, use_compile, dtype):
    """Exact OpenCV forward: the ``dtype`` edge map, 0 or 255."""
    if use_compile is None and ksize == 3 and image.device.type == "cpu" and native_available("canny"):
        # one pass over the rows (three rows of magnitude in the cache) and a flood, where the
        # tensor stages write the magnitude, sector, marks and link code in full
        low_i, high_i = (t.reshape(-1).contiguous() for t in _integer_thresholds(lo, hi, ksize, l2))
        pixels = image[:, 0].to(torch.uint8).contiguous()
        out = torch.empty(pixels.shape, dtype=torch.uint8)
        native_module("canny").canny_edges(pixels.numpy(), low_i.numpy(), high_i.numpy(), bool(l2), out.numpy(),
                                           torch.get_num_threads())
        out = out.unsqueeze(1)
        return out if dtype == torch.uint8 else out.to(dtype)
    index, _ = _edge_indices(_dense(image, lo, hi, ksize, l2, use_compile))
    out = torch.zeros(image.shape, dtype=dtype, device=image.device)
    out.view(-1)[index] = 255
    return out


def _threshold_view(t, batch: int, like: torch.Tensor) -> torch.Tensor:
    """A threshold as a differentiable ``(B, 1, 1, 1)`` tensor of ``like``'s dtype."""
    if isinstance(t, torch.Tensor):
        return t.to(device=like.device, dtype=like.dtype).reshape(-1, 1, 1, 1).expand(batch, 1, 1, 1)
    return torch.full((batch, 1, 1, 1), float(t), dtype=like.dtype, device=like.device)


def _smooth_norm(dx: torch.Tensor, dy: torch.Tensor, l2: bool, eps: float) -> torch.Tensor:
    """Gradient norm in threshold units (L1 or L2, not squared), smoothed at 0 by ``eps``."""
    if l2:
        return torch.sqrt(dx * dx + dy * dy + eps)
    return torch.sqrt(dx * dx + eps) + torch.sqrt(dy * dy + eps)


def _soft_shift(x: torch.Tensor, di: int, dj: int) -> torch.Tensor:
    """``x`` moved so that output (i, j) holds x(i + di, j + dj), zeros outside."""
    H, W = x.shape[-2:]
    xp = F.pad(x, (1, 1, 1, 1))
    return xp[..., 1 + di:1 + di + H, 1 + dj:1 + dj + W]


_NEIGHBOURS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


def _canny_soft(x, low_t, high_t, ksize, l2, temperature, soft_iterations, eps):
    """The fully smooth relaxation, edge probability in [0, 1]."""
    dx, dy = _sobel_pair(x, ksize)
    g = _smooth_norm(dx, dy, l2, eps)
    # Soft sector weights from the doubled angle: (cos 2t, sin 2t) = ((dx^2 - dy^2), 2 dx dy) / |g|^2.
    r2 = dx * dx + dy * dy + eps
    c2, s2 = (dx * dx - dy * dy) / r2, 2 * dx * dy / r2
    # Across-edge neighbours for gradient angles 0, 45, 90, 135 degrees (y down): the
    # gradient (dx, dy) points from (i, j) to (i + sign(dy), j + sign(dx)).
    sectors = (((0, 1), 1.0, 0.0), ((1, 1), 0.0, 1.0), ((1, 0), -1.0, 0.0), ((1, -1), 0.0, -1.0))
    logits = torch.stack([_SECTOR_SHARPNESS * (c * c2 + s * s2) for _, c, s in sectors])
    weights = torch.softmax(logits, dim=0)
    nms = 0
    for k, ((di, dj), _, _) in enumerate(sectors):
        nb_max = torch.maximum(_soft_shift(g, di, dj), _soft_shift(g, -di, -dj))
        nms = nms + weights[k] * torch.sigmoid((g - nb_max) / temperature)
    strong = nms * torch.sigmoid((g - high_t) / temperature)
    cand = nms * torch.sigmoid((g - low_t) / temperature)
    reach = strong
    for _ in range(soft_iterations):
        # Noisy-OR of "a neighbour is reached and I am a candidate": smooth, monotone.
        miss = 1 - reach
        for di, dj in _NEIGHBOURS:
            miss = miss * (1 - cand * _soft_shift(reach, di, dj))
        reach = 1 - miss
    return reach


#: Default sigmoid width of the smoothed thresholds, as a fraction of the high threshold.
DEFAULT_RELATIVE_TEMPERATURE = 0.05

#: Sharpness of the soft sector assignment (softmax over cos(2 (angle - sector))).
_SECTOR_SHARPNESS = 6.0


def _check_temperatures(temperature, relative_temperature) -> None:
    for name, value, optional in (("temperature", temperature, True),
                                  ("relative_temperature", relative_temperature, False)):
        if value is None and optional:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite positive number{' or None' if optional else ''}, "
                             f"got {value!r}")


def _width(temperature: float | None, relative_temperature: float, high_t: torch.Tensor) -> torch.Tensor:
    """The sigmoid width per image, ``(B, 1, 1, 1)``: ``temperature`` when given, else
    ``max(relative_temperature * high, 1)`` (differentiable in ``high``; at least one
    magnitude unit, as the exact magnitudes are integers and a narrower sigmoid is a step)."""
    if temperature is not None:
        return torch.full_like(high_t, float(temperature))
    return (relative_temperature * high_t).clamp(min=1.0)


def _canny_surrogate(x, low_t, high_t, low_i, ksize, l2, width, eps, use_compile=None):
    """Smooth stand-in whose gradient the exact forward borrows (straight-through).

    ``edge ~ nms * sigmoid((g - low) / T) * sigmoid((M - high) / T)`` with the exact NMS mask,
    the float gradient norm ``g``, and ``M`` the largest ``g`` of the pixel's component of exact
    candidates (NMS survivors with ``m > low``): hysteresis keeps a component exactly when its
    largest magnitude is above ``high``, so raising ``high`` past ``M`` removes the whole
    component, and the gradient in ``high`` counts its pixels. A pixel that is not a candidate
    takes the largest ``M`` of its 8 neighbours' components (or its own ``g``, if larger): below
    ``low`` beside a chain, lowering ``low`` would join it to that chain. ``width`` is held
    constant (detached): it is the smoothing's scale, not part of the edge model.
    """
    dx, dy = _sobel_pair(x, ksize)
    g = _smooth_norm(dx, dy, l2, eps)
    with torch.no_grad():
        # the exact forward's first two stages with the thresholds (-1, low): bit 0 marks every
        # NMS survivor (m >= 0 > -1), bit 1 the candidates; then their link code, no strong bit
        marked = _dense_integer(x.detach(), torch.full_like(low_i, -1), low_i, ksize, l2, use_compile, link=False)
        interior = marked[..., 1:-1, 1:-1]
        nms, candidates = (interior & 1) != 0, (interior & 2) != 0
        pix, root, _ = _component_roots(_link_code_valid((marked >> 1) & 1, torch.zeros_like(interior)))
    flat = g.reshape(-1)
    largest = flat.new_zeros(pix.numel() + 1).scatter_reduce(0, root, flat[pix], reduce="amax", include_self=False)
    on_candidates = torch.zeros_like(flat).index_put((pix,), largest[root]).view_as(g)
    beside = F.max_pool2d(on_candidates, 3, stride=1, padding=1)
    peak = torch.where(candidates, on_candidates, torch.maximum(g, beside))
    width = width.detach()
    return nms.to(x.dtype) * torch.sigmoid((g - low_t) / width) * torch.sigmoid((peak - high_t) / width)


def canny(
    image: torch.Tensor,
    low,
    high,
    *,
    aperture_size: int = 3,
    l2_gradient: bool = False,
    exact: bool = True,
    temperature: float | None = None,
    relative_temperature: float = DEFAULT_RELATIVE_TEMPERATURE,
    soft: bool = False,
    soft_iterations: int = 8,
    use_compile: bool | None = None,
    dtype: torch.dtype | None = None,
) -> torch.Tensor:
    """Canny edges, equal to ``cv2.Canny(img, low, high, aperture_size, l2_gradient)`` on 8-bit input.

    No blur is applied (as in OpenCV). In exact mode the forward pass is OpenCV's, bit for bit;
    when the input or a threshold requires grad, the gradient is that of a smooth surrogate
    (sigmoid-smoothed thresholds on the float gradient norm, exact NMS mask, each pixel's
    hysteresis component, see Notes) attached with the straight-through trick, so values stay
    exactly 0/255. ``soft=True`` returns the fully smooth
    relaxation instead (soft sector NMS, sigmoid thresholds, noisy-OR hysteresis propagation).

    Args:
        image: ``(B, 1, H, W)`` image on the 0-255 scale, uint8 or floating (exact mode needs
            integer values in [0, 255]).
        low: first threshold (number, 0-d tensor, or ``(B,)`` tensor for one per image).
        high: second threshold; the two are swapped when ``low > high``, as in OpenCV.
        aperture_size: Sobel size, 3, 5 or 7.
        l2_gradient: use the L2 norm (OpenCV compares ``dx^2 + dy^2`` with squared thresholds).
        exact: exact OpenCV forward (``False`` is the same as ``soft=True``).
        temperature: sigmoid width ``T`` of the smoothed thresholds in gradient-magnitude units
            (the thresholds' units; smaller is sharper), the same for every image. ``None``
            (the default): ``T = max(relative_temperature * high, 1)`` per image.
        relative_temperature: ``T`` as a fraction of the (larger) threshold when
            ``temperature`` is ``None``; it keeps the gradient alive at any threshold scale.
        soft: fully smooth relaxation (forward no longer equals OpenCV; any float input).
        soft_iterations: propagation steps of the soft hysteresis.
        use_compile: ``None``: on a CPU with ``aperture_size=3``, wirenet's C++ loop
            (``csrc/canny.cpp``; ``WIRENET_NATIVE=0`` turns it off), else the ``torch.compile``
            dense kernel for images of 1 Mpx and more when the compiler works (falling back to
            eager otherwise). ``True``/``False``: the compiled/eager tensor stages. All give the
            same edges.
        dtype: the edge map's dtype: ``None`` for float32 (or the input's floating dtype), or
            ``torch.uint8`` in exact mode without gradients (a quarter of the memory, for a
            consumer that only reads which pixels are edges).

    Returns:
        ``(B, 1, H, W)`` float32 (or ``dtype``) edge map on the 0-255 scale: exactly 0 or 255
        in exact mode, ``255 * probability`` in soft mode.

    Notes:
        OpenCV's rule, verified against the installed cv2 (4.10-4.13, 5.1): thresholds swapped if
        ``low > high``; for ``aperture_size=7`` both are divided by 16 and the 7x7 Sobel is
        scaled by 1/16 with rounding half to even into int16; for L2 they are clipped at 32767
        and squared (when positive); then floored, and a pixel counts when ``m > floor(t)``.
        A floor beyond int32 (a threshold of ``2**31`` or more) keeps no edge with OpenCV 5,
        which saturates it, and every candidate with OpenCV 4.x, which makes it ``INT_MIN``;
        the op follows the installed cv2 (:mod:`wirenet.ops._opencv_version`).
        Sobel is int16 with BORDER_REPLICATE; NMS and hysteresis as in
        :func:`non_max_suppression` and :func:`hysteresis` (8-connected; ``method="auto"``).

        Gradients in exact mode: the surrogate is
        ``nms * sigmoid((g - low) / T) * sigmoid((M - high) / T)``, ``g`` the float gradient
        norm (L1, or L2 not squared, in the thresholds' units), ``M`` the largest ``g`` of the
        pixel's 8-connected component of candidates (its neighbours' for a pixel that is not
        one): hysteresis keeps a component exactly when ``M > high``, so raising ``high`` past
        ``M`` removes all of it. ``T`` is held constant in the backward pass. The earlier
        surrogate, ``nms * (s_high + (1 - s_high) * s_low * near)`` with a fixed ``T = 2``,
        gave ``high`` a say only at pixels neither on nor beside an edge (``1 - s_low * near``
        is 0 there), and its sigmoid's slope falls as ``e^-k`` at ``k T`` from the threshold
        (0 in float32 once the magnitudes are hundreds of ``T`` away). Measured, d(edge count)/d(high): the finite difference over +-10 % of ``high``
        vs the old surrogate vs this one with the default ``T``, float32, images blurred 5 x 5
        (skimage camera 512 x 512; astronaut, grey, resized to 2000 x 1500): camera ``(1, 100)``
        -140 vs -3.3 vs -152; ``(100, 200)`` -9.0 vs -0.29 vs -10.4; ``(300, 600)`` -7.3 vs
        -7e-4 vs -6.3; astronaut ``(1, 100)`` -462 vs -32 vs -480; ``(100, 200)`` -155 vs -3.1
        vs -148. The gradient in ``low`` has the right sign but is smaller than the finite
        difference (camera ``(20, 60)``: -107 vs -302; ``(100, 200)``: -7.4 vs -20): raising
        ``low`` also cuts chains apart, which the surrogate does not model.
        In soft mode ``T`` follows ``high`` differentiably (the soft output is a smooth
        function of both thresholds; ``torch.autograd.gradcheck`` holds).

    References:
        J. Canny, "A Computational Approach to Edge Detection", IEEE TPAMI 8(6), 1986.
        OpenCV ``modules/imgproc/src/canny.cpp``.

    Example:
        >>> img = torch.zeros(1, 1, 6, 6, dtype=torch.uint8); img[..., 3:] = 200
        >>> canny(img, 50, 100)[0, 0, 0].tolist()
        [0.0, 0.0, 255.0, 0.0, 0.0, 0.0]
    """
    check_image_batch(image)
    aperture_size = _check_ksize(aperture_size, "aperture_size", (3, 5, 7))
    _check_temperatures(temperature, relative_temperature)
    if isinstance(soft_iterations, bool) or not isinstance(soft_iterations, int) or soft_iterations < 0:
        raise ValueError(f"soft_iterations must be a non-negative int, got {soft_iterations!r}")
    batch = image.shape[0]
    lo, hi = _thresholds(low, high, batch, image.device)
    wants_grad = torch.is_grad_enabled() and (
        image.requires_grad or any(isinstance(t, torch.Tensor) and t.requires_grad for t in (low, high)))
    out_dtype = output_dtype(image, dtype, exact=exact and not soft, wants_grad=wants_grad)
    eps = 1e-6
    if soft or not exact:
        x = image.to(out_dtype)
        low_t, high_t = _threshold_view(low, batch, x), _threshold_view(high, batch, x)
        low_t, high_t = torch.minimum(low_t, high_t), torch.maximum(low_t, high_t)
        width = _width(temperature, relative_temperature, high_t)
        return 255 * _canny_soft(x, low_t, high_t, aperture_size, l2_gradient, width, soft_iterations, eps)
    check_8bit_values(image)
    with torch.no_grad():
        out = _canny_exact(image, lo, hi, aperture_size, l2_gradient, use_compile, out_dtype)
    if wants_grad:
        x = image.to(out_dtype)
        low_t, high_t = _threshold_view(low, batch, x), _threshold_view(high, batch, x)
        low_t, high_t = torch.minimum(low_t, high_t), torch.maximum(low_t, high_t)
        low_i, _ = _integer_thresholds(lo, hi, aperture_size, l2_gradient)
        width = _width(temperature, relative_temperature, high_t)
        sur = 255 * _canny_surrogate(x, low_t, high_t, low_i, aperture_size, l2_gradient, width, eps, use_compile)
        out = out + (sur - sur.detach())
    return out


class Canny(nn.Module):
    """Canny edge detector with learnable thresholds (a thin wrapper of :func:`canny`).

    Args:
        low: initial first threshold (OpenCV's ``threshold1``).
        high: initial second threshold (``threshold2``).
        aperture_size, l2_gradient, exact, temperature, relative_temperature, soft,
            soft_iterations: as in :func:`canny`.
        learnable: make ``low`` and ``high`` ``nn.Parameter`` s (else buffers). Both are kept in
            float64, like OpenCV's double thresholds, so that the floor rule sees the same value.

    Example:
        >>> det = Canny(1.0, 100.0)
        >>> img = torch.zeros(2, 1, 8, 8); img[..., 4:] = 255
        >>> det(img).shape
        torch.Size([2, 1, 8, 8])
    """

    def __init__(self, low: float = 1.0, high: float = 100.0, *, aperture_size: int = 3,
                 l2_gradient: bool = False, exact: bool = True, temperature: float | None = None,
                 relative_temperature: float = DEFAULT_RELATIVE_TEMPERATURE, soft: bool = False,
                 soft_iterations: int = 8, learnable: bool = True) -> None:
        super().__init__()
        for name, value in (("low", low), ("high", high)):
            t = torch.tensor(float(value), dtype=torch.float64)
            if learnable:
                setattr(self, name, nn.Parameter(t))
            else:
                self.register_buffer(name, t)
        self.aperture_size = _check_ksize(aperture_size, "aperture_size", (3, 5, 7))
        self.l2_gradient = bool(l2_gradient)
        self.exact = bool(exact)
        _check_temperatures(temperature, relative_temperature)
        self.temperature = None if temperature is None else float(temperature)
        self.relative_temperature = float(relative_temperature)
        self.soft = bool(soft)
        self.soft_iterations = int(soft_iterations)

    def forward(self, image: torch.Tensor, *, dtype: torch.dtype | None = None,
                scale: torch.Tensor | None = None) -> torch.Tensor:
        """Edges of ``image``; with ``scale`` (``(B,)``, e.g. :func:`mean_gradient`) the
        thresholds are ``low * scale`` and ``high * scale``, one pair per image."""
        low, high = self.low, self.high
        if scale is not None:
            scale = scale.to(device=low.device, dtype=torch.float64)
            low, high = low * scale, high * scale
        return canny(image, low, high, aperture_size=self.aperture_size,
                     l2_gradient=self.l2_gradient, exact=self.exact, temperature=self.temperature,
                     relative_temperature=self.relative_temperature, soft=self.soft,
                     soft_iterations=self.soft_iterations, dtype=dtype)

    def extra_repr(self) -> str:
        return (f"low={self.low.item():g}, high={self.high.item():g}, aperture_size={self.aperture_size}, "
                f"l2_gradient={self.l2_gradient}, exact={self.exact}, soft={self.soft}")
