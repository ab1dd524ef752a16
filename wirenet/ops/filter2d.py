"""2-D correlation as ``cv2.filter2D(src, -1, kernel)`` on 8-bit images, plus sharpen and emboss."""

from __future__ import annotations

import math
import os
import warnings
from fractions import Fraction
from typing import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from wirenet import paper
from wirenet.ops._checks import check_8bit_values, check_image_batch, output_dtype
from wirenet.ops._opencv_version import filter2d_tail_is_fused

__all__ = ["filter2d", "sharpen", "emboss", "Filter2D", "Sharpen", "Emboss", "LAPLACIAN_4"]

#: The 4-neighbour Laplacian ``L``: ``delta + amount * L`` sharpens, ``amount = 1`` is the paper's kernel.
LAPLACIAN_4: tuple[tuple[int, ...], ...] = ((0, -1, 0), (-1, 4, -1), (0, -1, 0))

#: cv2 >= 4 on x86 (SSE3) switches ``filter2D`` of 8-bit images to its DFT path from this kernel area on.
OPENCV_DFT_KERNEL_AREA = 130

#: Float32 holds every integer below this exactly: correlations whose partial sums stay below it
#: (in units of the kernel's finest binary fraction) are exact in any summation order.
_FLOAT32_EXACT_INT = 1 << 24

#: CPU images of at least this many pixels go through a kernel compiled by ``torch.compile``
#: (one fused loop instead of one pass per tap); set ``WIRENET_COMPILE=0`` to stay eager.
COMPILE_MIN_PIXELS = 1 << 18
#: Kernels up to this many taps are fused by the compiled path.
_COMPILE_MAX_TAPS = 49


def filter2d(
    image: torch.Tensor,
    kernel: torch.Tensor | Sequence[Sequence[float]],
    *,
    anchor: tuple[int, int] | None = None,
    exact: bool = True,
    dtype: torch.dtype | None = None,
) -> torch.Tensor:
    r"""Correlate each image with a 2-D kernel, as ``cv2.filter2D(src, -1, kernel, anchor=anchor)``.

    ``out[y, x] = sum_{i, j} kernel[i, j] * src[y + i - ay, x + j - ax]`` (correlation: the kernel
    is not flipped) with the border reflected without repeating the edge pixel
    (``BORDER_REFLECT_101``, also when the kernel is larger than the image).

    Args:
        image: ``(B, 1, H, W)`` images on the 0-255 scale, uint8 or floating.
        kernel: ``(kh, kw)`` real tensor (or nested sequence) of finite values; it may require grad.
        anchor: ``(ax, ay)`` in cv2's order (column, row) of the kernel tap that lands on the output
            pixel, ``-1`` for the centre ``(kw // 2, kh // 2)``; ``None`` is ``(-1, -1)``.
        exact: reproduce cv2 on 8-bit input (see Notes): the forward pass returns cv2's uint8
            result, gradients flow through the plain float correlation (straight-through rounding
            and saturation). ``exact=False`` returns that float correlation itself: no rounding,
            no saturation, any real input values.
        dtype: ``None`` for the float dtype below, or ``torch.uint8`` in exact mode without
            gradients (cv2's own output type: a quarter of the memory to write).

    Returns:
        ``(B, 1, H, W)``, float32 (or the input's floating dtype, or ``dtype``). In exact mode the
        values are integers in ``[0, 255]`` and ``out.to(torch.uint8)`` equals cv2's output.

    Raises:
        TypeError, ValueError: bad image (see :mod:`wirenet.ops._checks`), a kernel that is not a
            non-empty finite real 2-D tensor, an anchor outside the kernel, or non-8-bit values in
            exact mode.

    Notes:
        cv2 converts the kernel to float32 and accumulates ``s += k * x`` over the non-zero taps
        in row-major order in float32, then rounds half to even and saturates to ``[0, 255]``.
        Its SIMD body fuses each step into one rounding (FMA); the last ``W % 4`` columns of every
        row go through scalar code that rounds product and sum separately (from OpenCV 4.13 on;
        the 4.10-4.12 wheels fuse those too, and the op follows the installed cv2,
        :mod:`wirenet.ops._opencv_version`). Both are reproduced:

        * when every tap is a multiple of ``2**-m`` and ``255 * sum|kernel| * 2**m < 2**24``
          (integer kernels such as the paper's sharpen and emboss, binomial kernels, ...), every
          partial sum is exact in float32, so a float32 sum in any order is cv2's result;
        * otherwise the float32 chain is emulated step by step in float64: products of an 8-bit
          value and a float32 tap are exact in float64, the FMA steps round to odd in float64
          (an error-free sum fixes the last bit) so that the final rounding to float32 is the
          single correct one, and the unfused steps round twice, which float64 makes innocuous.

        The FMA body is what cv2's x86 builds run on CPUs with AVX2 or AVX-512 (where this was
        measured); on a CPU without FMA cv2 itself would round twice in every column.

        For kernels of area ``>= 130`` cv2 switches to a DFT path (float32 ``cv2.dft`` blocks)
        whose rounding noise moves exact ties: this op keeps the direct correlation there.
        Measured against cv2 5.1: 0 differing pixels for integer kernels; otherwise at most 1 grey
        level, only on pixels whose exact value lies within 1e-3 of a half-integer: about 15% of
        the pixels for kernels made of halves (ties everywhere), 0.5-1.5% for kernels in steps of
        1/16 to 1/64, 0.01% for random float kernels. Below area 130: 0 differing pixels.

        No convolution routine is involved in exact mode (shifted sums only), so TF32 settings
        cannot touch it; the float correlation (``exact=False`` and the surrogate gradient) uses
        ``conv2d`` and follows torch's TF32 settings on CUDA.

    Example:
        >>> img = torch.randint(0, 256, (2, 1, 32, 48), dtype=torch.uint8)
        >>> out = filter2d(img, torch.tensor([[0., -1, 0], [-1, 5, -1], [0, -1, 0]]))
        >>> out.shape, out.dtype
        (torch.Size([2, 1, 32, 48]), torch.float32)
    """
    check_image_batch(image)
    kernel = _as_kernel(kernel, image.device)
    kh, kw = kernel.shape
    ax, ay = _normalize_anchor(anchor, kw, kh)
    needs_grad = torch.is_grad_enabled() and (image.requires_grad or kernel.requires_grad)
    out_dtype = output_dtype(image, dtype, exact=exact, wants_grad=needs_grad)
    pads = (ay, kh - 1 - ay, ax, kw - 1 - ax)  # top, bottom, left, right

    if not exact:
        return _correlate_float(image, kernel, pads).to(out_dtype)

    check_8bit_values(image)
    with torch.no_grad():
        hard = _correlate_opencv_8u(image, kernel, pads, out_dtype)
    if not needs_grad:
        return hard
    soft = _correlate_float(image, kernel, pads).to(out_dtype)
    # straight-through: the value is exactly ``hard`` (``soft + (hard - soft)`` can be off by an ulp),
    # the gradient that of ``soft``
    return hard + (soft - soft.detach())


def sharpen(image: torch.Tensor, amount: float | torch.Tensor = 1.0, *, exact: bool = True,
            dtype: torch.dtype | None = None) -> torch.Tensor:
    r"""Sharpen with ``delta + amount * L``, ``L`` the 4-neighbour Laplacian :data:`LAPLACIAN_4`.

    ``amount = 1`` gives the paper's kernel ``[[0, -1, 0], [-1, 5, -1], [0, -1, 0]]``
    (:data:`wirenet.paper.SHARPEN_KERNEL`) exactly; ``amount = 0`` is the identity.

    Args:
        image: ``(B, 1, H, W)`` images on the 0-255 scale, uint8 or floating.
        amount: finite number or 0-d / one-element tensor (may require grad).
        exact: as in :func:`filter2d` (cv2's uint8 result forward, straight-through backward).
        dtype: as in :func:`filter2d`.

    Returns:
        ``(B, 1, H, W)``, float32 (or the input's floating dtype).

    Example:
        >>> img = torch.randint(0, 256, (1, 1, 16, 16), dtype=torch.uint8)
        >>> sharpen(img, 0.5).shape
        torch.Size([1, 1, 16, 16])
    """
    if isinstance(amount, torch.Tensor):
        if amount.numel() != 1:
            raise ValueError(f"amount must be a number or a one-element tensor, got shape {tuple(amount.shape)}")
        if not torch.isfinite(amount.detach()).all():
            raise ValueError(f"amount must be finite, got {amount.item()}")
        amount = amount.reshape(()).to(torch.float64)
    else:
        amount = float(amount)
        if not math.isfinite(amount):
            raise ValueError(f"amount must be finite, got {amount}")
    device = image.device if isinstance(image, torch.Tensor) else None
    laplacian = torch.tensor(LAPLACIAN_4, dtype=torch.float64, device=device)
    delta = torch.zeros_like(laplacian)
    delta[1, 1] = 1.0
    return filter2d(image, delta + amount * laplacian, exact=exact, dtype=dtype)


def emboss(
    image: torch.Tensor,
    kernel: torch.Tensor | Sequence[Sequence[float]] = paper.EMBOSS_KERNEL,
    *,
    exact: bool = True,
    dtype: torch.dtype | None = None,
) -> torch.Tensor:
    r"""Emboss: :func:`filter2d` with the paper's kernel ``[[-5, -4, 0], [-4, -2, 4], [0, 4, 5]]``.

    Args:
        image: ``(B, 1, H, W)`` images on the 0-255 scale, uint8 or floating.
        kernel: the emboss kernel, :data:`wirenet.paper.EMBOSS_KERNEL` by default.
        exact, dtype: as in :func:`filter2d`.

    Returns:
        ``(B, 1, H, W)``, float32 (or the input's floating dtype, or ``dtype``).

    Example:
        >>> img = torch.randint(0, 256, (1, 1, 16, 16), dtype=torch.uint8)
        >>> emboss(img).shape
        torch.Size([1, 1, 16, 16])
    """
    return filter2d(image, kernel, exact=exact, dtype=dtype)


class Filter2D(nn.Module):
    """:func:`filter2d` with the kernel held as a parameter (learnable) or a buffer.

    Args:
        kernel: initial ``(kh, kw)`` kernel.
        anchor: as in :func:`filter2d`.
        exact: as in :func:`filter2d`.
        learnable: hold the kernel as an ``nn.Parameter`` (default) rather than a buffer.

    Example:
        >>> f = Filter2D(torch.ones(3, 3) / 9)
        >>> f(torch.randint(0, 256, (2, 1, 8, 8), dtype=torch.uint8)).shape
        torch.Size([2, 1, 8, 8])
    """

    def __init__(self, kernel, *, anchor: tuple[int, int] | None = None, exact: bool = True,
                 learnable: bool = True) -> None:
        super().__init__()
        kernel = _as_kernel(kernel, None).detach().clone()
        _normalize_anchor(anchor, kernel.shape[1], kernel.shape[0])
        if learnable:
            self.kernel = nn.Parameter(kernel)
        else:
            self.register_buffer("kernel", kernel)
        self.anchor = anchor
        self.exact = exact

    def forward(self, image: torch.Tensor, *, dtype: torch.dtype | None = None) -> torch.Tensor:
        return filter2d(image, self.kernel, anchor=self.anchor, exact=self.exact, dtype=dtype)

    def extra_repr(self) -> str:
        return f"ksize={tuple(self.kernel.shape)}, anchor={self.anchor}, exact={self.exact}"


class Sharpen(nn.Module):
    """:func:`sharpen` with a learnable ``amount`` (an unconstrained scalar parameter).

    Args:
        amount: initial amount; ``1.0`` is the paper's kernel.
        exact: as in :func:`filter2d`.

    Example:
        >>> s = Sharpen(1.0)
        >>> s(torch.randint(0, 256, (2, 1, 8, 8), dtype=torch.uint8)).shape
        torch.Size([2, 1, 8, 8])
    """

    def __init__(self, amount: float = 1.0, *, exact: bool = True) -> None:
        super().__init__()
        self.amount = nn.Parameter(torch.tensor(float(amount), dtype=torch.float64))
        self.exact = exact

    def forward(self, image: torch.Tensor, *, dtype: torch.dtype | None = None) -> torch.Tensor:
        return sharpen(image, self.amount, exact=self.exact, dtype=dtype)

    def extra_repr(self) -> str:
        return f"amount={self.amount.item():.6g}, exact={self.exact}"


class Emboss(nn.Module):
    """:func:`emboss`; the kernel is a buffer unless ``learnable``.

    Args:
        kernel: the emboss kernel, :data:`wirenet.paper.EMBOSS_KERNEL` by default.
        exact: as in :func:`filter2d`.
        learnable: hold the kernel as an ``nn.Parameter`` rather than a buffer (default).

    Example:
        >>> Emboss()(torch.randint(0, 256, (2, 1, 8, 8), dtype=torch.uint8)).shape
        torch.Size([2, 1, 8, 8])
    """

    def __init__(self, kernel=paper.EMBOSS_KERNEL, *, exact: bool = True, learnable: bool = False) -> None:
        super().__init__()
        kernel = _as_kernel(kernel, None).detach().clone()
        if learnable:
            self.kernel = nn.Parameter(kernel)
        else:
            self.register_buffer("kernel", kernel)
        self.exact = exact

    def forward(self, image: torch.Tensor, *, dtype: torch.dtype | None = None) -> torch.Tensor:
        return emboss(image, self.kernel, exact=self.exact, dtype=dtype)

    def extra_repr(self) -> str:
        return f"ksize={tuple(self.kernel.shape)}, exact={self.exact}"


# --------------------------------------------------------------------------------------------
# Borders and the correlation cores, shared with gaussian_blur.


def reflect101_index(size: int, before: int, after: int, device: torch.device | None = None) -> torch.Tensor:
    """Source indices of a ``BORDER_REFLECT_101`` padding of an axis of ``size`` by ``before``/``after``.

    Reflects as often as needed (pads larger than the axis), and maps everything to 0 when
    ``size == 1``, as cv2's ``borderInterpolate`` does.
    """
    index = torch.arange(-before, size + after, device=device)
    if size == 1:
        return torch.zeros_like(index)
    period = 2 * (size - 1)
    index = index.remainder(period)
    return torch.where(index >= size, period - index, index)


def pad_reflect101(x: torch.Tensor, top: int, bottom: int, left: int, right: int) -> torch.Tensor:
    """Pad the last two dims of ``x`` with ``BORDER_REFLECT_101``, for any pad size."""
    h, w = x.shape[-2:]
    if max(top, bottom) < h and max(left, right) < w and (x.is_floating_point() or x.dtype == torch.uint8):
        if top == bottom == left == right == 0:
            return x
        return F.pad(x, (left, right, top, bottom), mode="reflect")
    if top or bottom:
        x = x.index_select(-2, reflect101_index(h, top, bottom, x.device))
    if left or right:
        x = x.index_select(-1, reflect101_index(w, left, right, x.device))
    return x


def correlate_valid(x: torch.Tensor, kernel: torch.Tensor) -> torch.Tensor:
    """Valid correlation of the last two dims of ``x`` with a small 2-D ``kernel``, as a sum of shifted copies.

    The same values as ``F.conv2d`` up to the order of the sums, and differentiable in both
    arguments. On one-channel images it is several times faster than ``F.conv2d`` forward and
    backward on CPU (measured 5-tap blur of two 2000 x 1500 images: 0.08 s against 0.5 s forward,
    0.17 s against 1.2 s for the kernel's gradient), since one channel gives the convolution
    routines nothing to vectorise over.
    """
    kh, kw = kernel.shape
    height, width = x.shape[-2] - kh + 1, x.shape[-1] - kw + 1
    out = None
    for i in range(kh):
        for j in range(kw):
            term = x[..., i : i + height, j : j + width] * kernel[i, j]
            out = term if out is None else out + term
    return out


def _correlate_float(image: torch.Tensor, kernel: torch.Tensor, pads: tuple[int, int, int, int]) -> torch.Tensor:
    """The plain float correlation (the smooth relaxation and the surrogate of exact mode)."""
    dtype = torch.float64 if image.dtype == torch.float64 else torch.float32
    top, bottom, left, right = pads
    x = pad_reflect101(image.to(dtype), top, bottom, left, right)
    return correlate_valid(x, kernel.to(dtype))


def _correlate_opencv_8u(image: torch.Tensor, kernel: torch.Tensor, pads: tuple[int, int, int, int], dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """cv2's 8-bit ``filter2D`` result (integers in [0, 255]) as float32; see :func:`filter2d`."""
    top, bottom, left, right = pads
    height, width = image.shape[-2:]
    kh, kw = kernel.shape
    k32 = kernel.detach().to("cpu", torch.float32)
    taps = [(i, j, float(v)) for (i, j), v in zip(_indices(k32.shape), k32.flatten().tolist()) if v != 0.0]
    if not taps:
        return torch.zeros(image.shape, dtype=dtype, device=image.device)
    if _float32_exact(taps):
        if kh * kw <= _COMPILE_MAX_TAPS and use_compiled(image):
            xpad = taps_operand(pad_reflect101(image.to(torch.uint8), top, bottom, left, right))
            out = _FILTER2D_8U_COMPILED(xpad, k32.to(image.device), height, width, dtype)
            if out is not None:
                return out
        x = pad_reflect101(image.to(torch.float32), top, bottom, left, right)
        acc = shifted_sum(x, taps, height, width)
    else:
        x = pad_reflect101(image.to(torch.float64), top, bottom, left, right)
        # cv2's scalar tail, the last W % 4 columns of each row, rounds twice (fused before 4.13)
        split = width if filter2d_tail_is_fused() else width - width % 4
        acc = torch.empty(image.shape, dtype=torch.float64, device=image.device)
        if split:
            acc[..., :split] = _chain_float32_fused(x[..., : split + left + right], taps, height, split)
        if split < width:
            acc[..., split:] = _chain_float32_unfused(x[..., split:], taps, height, width - split)
    # saturate_cast<uchar>: round half to even, then clamp (float32 inf saturates as well)
    return acc.round_().clamp_(0, 255).to(dtype)


def shifted_sum(x: torch.Tensor, taps: list[tuple[int, int, float]], height: int, width: int) -> torch.Tensor:
    """``sum_t w_t * x[..., i_t:i_t+height, j_t:j_t+width]`` over ``taps = [(i, j, w), ...]``.

    Exact in float32 whenever every partial sum is (integer data and dyadic weights with small
    totals), since then the order does not matter.
    """
    (i, j, w), rest = taps[0], taps[1:]
    acc = x[..., i : i + height, j : j + width] * w
    for i, j, w in rest:
        acc.add_(x[..., i : i + height, j : j + width], alpha=w)
    return acc


def _filter2d_8u_fused(xpad: torch.Tensor, weights: torch.Tensor, height: int, width: int,
                       dtype: torch.dtype) -> torch.Tensor:
    """The exact (float32-exact kernel) 8-bit correlation as one expression, for ``torch.compile``."""
    acc = None
    for i in range(weights.shape[0]):
        rows = xpad[..., i : i + height, :].to(torch.float32)
        for j in range(weights.shape[1]):
            term = rows[..., j : j + width] * weights[i, j]
            acc = term if acc is None else acc + term
    return acc.round().clamp(0, 255).to(dtype)


class CompiledKernel:
    """``fn`` compiled by ``torch.compile`` (static shapes) on first use, or ``None`` when that fails.

    Calling it returns ``fn``'s result, or ``None`` so that the caller takes its eager path: when
    the compiler is unavailable (after one warning), or for new argument shapes beyond
    ``max_shapes`` (one compilation each; past dynamo's recompile limit it would run ``fn``
    eagerly, which for these fused expressions is slower than the caller's eager path).
    With ``dynamic=True`` the sizes are symbolic instead: one compilation serves every shape
    (for element-wise kernels over lists whose length changes from call to call).
    """

    def __init__(self, fn: Callable[..., torch.Tensor], max_shapes: int = 8, *, dynamic: bool = False) -> None:
        self.fn = fn
        self.max_shapes = max_shapes
        self.dynamic = dynamic
        self.compiled: Callable[..., torch.Tensor] | None = None
        self.failed = False
        self.shapes: set[tuple] = set()

    def __call__(self, *args) -> torch.Tensor | None:
        if self.failed:
            return None
        if not self.dynamic:
            signature = tuple((a.shape, a.dtype) if isinstance(a, torch.Tensor) else a for a in args)
            if signature not in self.shapes:
                if len(self.shapes) >= self.max_shapes:
                    return None
                self.shapes.add(signature)
        try:
            if self.compiled is None:
                self.compiled = torch.compile(self.fn, dynamic=self.dynamic)
            return self.compiled(*args)
        except Exception as exc:  # no compiler, unsupported platform, ...: stay eager from now on
            self.failed = True
            warnings.warn(f"wirenet: torch.compile unavailable for {self.fn.__name__} ({type(exc).__name__}: "
                          f"{exc}); using the eager path", RuntimeWarning, stacklevel=3)
            return None


def use_compiled(image: torch.Tensor) -> bool:
    """Whether ``image`` (a large CPU batch, outside a user's own compiled region) takes a compiled kernel."""
    return (
        image.device.type == "cpu"
        and image.shape[-2] * image.shape[-1] >= COMPILE_MIN_PIXELS
        and os.environ.get("WIRENET_COMPILE", "1") != "0"
        and not torch.compiler.is_compiling()
    )


#: torch.compile's AVX2 code reads a uint8 operand 8 bytes at a time through a stack copy (the
#: load stalls on the copy), about 9 ms per tap over 24 Mpx where a float32 tap takes 0.5 ms;
#: AVX-512 has masked loads. So without AVX-512 the multi-tap kernels read float32 copies.
WIDEN_8BIT_TAPS = torch.backends.cpu.get_cpu_capability() != "AVX512"


def taps_operand(image: torch.Tensor) -> torch.Tensor:
    """``image`` as a compiled multi-tap kernel reads it fastest: on a CPU without AVX-512 (see
    :data:`WIDEN_8BIT_TAPS`) uint8 widened to float32 (the same values), else as it is."""
    widen = WIDEN_8BIT_TAPS and image.dtype == torch.uint8 and image.device.type == "cpu"
    return image.to(torch.float32) if widen else image


_FILTER2D_8U_COMPILED = CompiledKernel(_filter2d_8u_fused)


def _chain_float32_fused(x: torch.Tensor, taps, height: int, width: int) -> torch.Tensor:
    """``s = fma(x_t, w_t, s)`` in float32 over the taps, emulated exactly in float64."""
    i, j, w = taps[0]
    s = (x[..., i : i + height, j : j + width] * w).to(torch.float32).to(torch.float64)
    for i, j, w in taps[1:]:
        p = x[..., i : i + height, j : j + width] * w  # exact: 8-bit integer times a float32
        s = _round_to_odd_sum(s, p).to(torch.float32).to(torch.float64)
    return s


def _chain_float32_unfused(x: torch.Tensor, taps, height: int, width: int) -> torch.Tensor:
    """``s = s + round32(x_t * w_t)`` in float32 over the taps (float64 holds float32 values)."""
    s = None
    for i, j, w in taps:
        p = (x[..., i : i + height, j : j + width] * w).to(torch.float32).to(torch.float64)
        # the sum of two float32 values rounded to float64 and then to float32 is correctly rounded
        s = p if s is None else (s + p).to(torch.float32).to(torch.float64)
    return s


def _round_to_odd_sum(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a + b`` in float64 rounded to odd, so that a later rounding to float32 is correct."""
    r = a + b
    b_part = r - a
    err = (a - (r - b_part)) + (b - b_part)  # TwoSum: r + err == a + b exactly
    bits = r.view(torch.int64)
    even = (bits & 1) == 0
    # inexact and even: step one ulp towards the exact value (the odd neighbour)
    step = torch.where((err > 0) == (r > 0), 1, -1)
    bits = torch.where((err != 0) & even, bits + step, bits)
    return bits.view(torch.float64)


def _float32_exact(taps) -> bool:
    """Whether all partial sums of an 8-bit correlation with these taps are exact in float32."""
    fractions = [Fraction(w) for _, _, w in taps]
    scale = max(f.denominator for f in fractions)  # a power of two: float taps are dyadic
    return 255 * sum(abs(f) for f in fractions) * scale < _FLOAT32_EXACT_INT


def _indices(shape) -> list[tuple[int, int]]:
    return [(i, j) for i in range(shape[0]) for j in range(shape[1])]


def _as_kernel(kernel, device) -> torch.Tensor:
    if not isinstance(kernel, torch.Tensor):
        try:
            kernel = torch.as_tensor(kernel, dtype=torch.float64)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"kernel must be a (kh, kw) tensor or nested sequence of numbers: {exc}") from None
    if kernel.dim() != 2:
        raise ValueError(f"kernel must have shape (kh, kw), got {tuple(kernel.shape)}")
    if kernel.numel() == 0:
        raise ValueError(f"kernel is empty: shape {tuple(kernel.shape)}")
    if kernel.is_complex() or kernel.dtype == torch.bool:
        raise TypeError(f"kernel must be real, got {kernel.dtype}")
    if kernel.is_floating_point() and not bool(torch.isfinite(kernel.detach()).all()):
        raise ValueError("kernel holds NaN or infinite values")
    if not kernel.is_floating_point():
        kernel = kernel.to(torch.float64)
    return kernel if device is None else kernel.to(device)


def _normalize_anchor(anchor, kw: int, kh: int) -> tuple[int, int]:
    if anchor is None:
        return kw // 2, kh // 2
    try:
        ax, ay = (int(a) for a in anchor)
    except (TypeError, ValueError):
        raise TypeError(f"anchor must be a pair (ax, ay) of ints, got {anchor!r}") from None
    ax = kw // 2 if ax == -1 else ax
    ay = kh // 2 if ay == -1 else ay
    if not (0 <= ax < kw and 0 <= ay < kh):
        raise ValueError(f"anchor {tuple(anchor)} lies outside the {kw}x{kh} (width x height) kernel")
    return ax, ay
