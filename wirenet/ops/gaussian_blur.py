"""Gaussian blur as ``cv2.GaussianBlur`` on 8-bit images (fixed point, bit exact), with a learnable sigma."""

from __future__ import annotations

import functools
import math
import operator
import struct
from fractions import Fraction

import torch
from torch import nn

from wirenet.ops._checks import check_8bit_values, check_image_batch, output_dtype
from wirenet.ops._native import native_available, native_module
from wirenet.ops.filter2d import (CompiledKernel, correlate_valid, pad_reflect101, reflect101_index, shifted_sum,
                                  taps_operand, use_compiled)

__all__ = [
    "gaussian_blur",
    "GaussianBlur",
    "gaussian_kernel1d",
    "opencv_gaussian_kernel",
    "opencv_gaussian_kernel_fixed_point",
    "opencv_gaussian_ksize",
]

#: cv2's kernels for ``sigma <= 0`` and these sizes (binomial-like tables, not sampled Gaussians).
OPENCV_SMALL_KERNELS: dict[int, tuple[float, ...]] = {
    1: (1.0,),
    3: (0.25, 0.5, 0.25),
    5: (1 / 16, 4 / 16, 6 / 16, 4 / 16, 1 / 16),
    7: (8 / 256, 28 / 256, 56 / 256, 72 / 256, 56 / 256, 28 / 256, 8 / 256),
    9: (4 / 256, 13 / 256, 30 / 256, 51 / 256, 60 / 256, 51 / 256, 30 / 256, 13 / 256, 4 / 256),
}

#: The 8-bit path quantises each 1-D kernel to integers summing to ``2**8``; the separable sum of
#: products then carries 16 fractional bits.
_KERNEL_BITS = 8
_DBL_EPSILON = 2.220446049250313e-16


def gaussian_blur(
    image: torch.Tensor,
    ksize: int | tuple[int, int],
    sigma: float | torch.Tensor = 0.0,
    *,
    sigma_y: float | torch.Tensor | None = None,
    exact: bool = True,
    dtype: torch.dtype | None = None,
) -> torch.Tensor:
    r"""Blur each image with a separable Gaussian, as ``cv2.GaussianBlur(src, ksize, sigma, sigmaY=sigma_y)``.

    Border ``BORDER_REFLECT_101`` (cv2's default), reflected as often as needed when the kernel
    is larger than the image.

    Args:
        image: ``(B, 1, H, W)`` images on the 0-255 scale, uint8 or floating.
        ksize: odd positive kernel size, or ``(kx, ky)`` in cv2's order (width, height); a 0
            entry is derived from the sigma of that axis as cv2 does for 8-bit images,
            ``round(6 * sigma + 1) | 1``.
        sigma: horizontal standard deviation in pixels: a number or a 0-d / one-element tensor,
            which may require grad. ``<= 0`` means cv2's default for the kernel size: the tables
            :data:`OPENCV_SMALL_KERNELS` for sizes 1 to 9, else ``sigma = 0.15 * ksize + 0.35``.
        sigma_y: vertical standard deviation; ``None`` or ``<= 0`` means ``sigma`` (cv2's ``sigmaY=0``).
        exact: reproduce cv2's 8-bit fixed-point result in the forward pass, with gradients (to the
            image and to the sigmas) through the float Gaussian blur (straight-through).
            ``exact=False`` returns that float blur itself: sampled normalised Gaussian kernels,
            no quantisation, no rounding, any real input values.
        dtype: ``None`` for the float dtype below, or ``torch.uint8`` in exact mode without
            gradients (cv2's own output type: a quarter of the memory to write).

    Returns:
        ``(B, 1, H, W)``, float32 (or the input's floating dtype, or ``dtype``). In exact mode the
        values are integers and ``out.to(torch.uint8)`` equals ``cv2.GaussianBlur`` on the uint8 image.

    Raises:
        TypeError, ValueError: bad image (see :mod:`wirenet.ops._checks`), a kernel size that is
            not odd and positive (or 0 without a positive sigma), a non-finite sigma, a sigma
            tensor with more than one element, or non-8-bit values in exact mode.

    Notes:
        cv2's 8-bit path (``GaussianBlurFixedPoint``), reproduced exactly:

        1. The double kernel of ``cv2.getGaussianKernel`` (:func:`opencv_gaussian_kernel`, bit
           exact, including cv2's own ``exp``) is quantised to integers summing to 256 by error
           diffusion from the outer taps inwards, the centre tap taking the remainder
           (:func:`opencv_gaussian_kernel_fixed_point`).
        2. Horizontal pass: integer sums ``h = sum_i kx_i * src`` (at most ``255 * 256``).
        3. Vertical pass: ``acc = sum_j ky_j * h`` (16 fractional bits), output
           ``(acc + 2**15) >> 16``, i.e. round half up.

        Every intermediate is an integer below ``2**24``, so float32 holds them exactly in any
        summation order, on CPU and CUDA alike. Measured against cv2 5.1: 0 differing pixels on
        random images from 1x1 up (kernels larger than the image included), real photographs,
        sizes 1 to 201, ``sigma`` 0.05 to 30, ``sigma_y != sigma`` and non-square kernels; cv2
        showed no fallback from this fixed-point path for 8-bit input. (A 1-pixel-high image
        makes cv2 drop the vertical kernel; reflection maps every row to the only one, which
        gives the same result.) On a CPU the integers are summed by wirenet's C++ loop
        (``csrc/gaussian_blur.cpp``, a stripe of rows at a time; ``WIRENET_NATIVE=0`` turns it
        off), elsewhere by the tensor path; both give these values.

    Example:
        >>> img = torch.randint(0, 256, (2, 1, 32, 48), dtype=torch.uint8)
        >>> gaussian_blur(img, 5).shape
        torch.Size([2, 1, 32, 48])
        >>> sigma = torch.tensor(1.5, requires_grad=True)
        >>> gaussian_blur(img, 7, sigma).var().backward()
        >>> bool(sigma.grad < 0)
        True
    """
    check_image_batch(image)
    sx_value, sx_tensor = _as_sigma(sigma, "sigma")
    if sigma_y is None:
        sy_value, sy_tensor = sx_value, sx_tensor
    else:
        sy_value, sy_tensor = _as_sigma(sigma_y, "sigma_y")
        if sy_value <= 0:  # cv2: sigmaY <= 0 means sigmaX
            sy_value, sy_tensor = sx_value, sx_tensor
    kx, ky = _ksize_pair(ksize)
    kx = opencv_gaussian_ksize(sx_value) if kx == 0 else kx
    ky = opencv_gaussian_ksize(sy_value) if ky == 0 else ky
    needs_grad = torch.is_grad_enabled() and (image.requires_grad or any(
        isinstance(s, torch.Tensor) and s.requires_grad for s in (sx_tensor, sy_tensor)))
    out_dtype = output_dtype(image, dtype, exact=exact, wants_grad=needs_grad)

    if not exact:
        return _blur_float(image, gaussian_kernel1d(kx, sx_tensor), gaussian_kernel1d(ky, sy_tensor)).to(out_dtype)

    check_8bit_values(image)
    if ky == kx and abs(sx_value - sy_value) < _DBL_EPSILON:  # cv2 then reuses the x kernel
        sy_value = sx_value
    with torch.no_grad():
        hard = _blur_fixed_point(
            image,
            opencv_gaussian_kernel_fixed_point(kx, max(sx_value, 0.0)),
            opencv_gaussian_kernel_fixed_point(ky, max(sy_value, 0.0)),
            out_dtype,
        )
    if not needs_grad:
        return hard
    soft = _blur_float(image, gaussian_kernel1d(kx, sx_tensor), gaussian_kernel1d(ky, sy_tensor)).to(out_dtype)
    # straight-through: the value is exactly ``hard`` (``soft + (hard - soft)`` can be off by an ulp),
    # the gradient that of ``soft``
    return hard + (soft - soft.detach())


class GaussianBlur(nn.Module):
    """:func:`gaussian_blur` with a learnable sigma, parameterised by its log (always positive).

    Args:
        ksize: as in :func:`gaussian_blur`.
        sigma: initial horizontal sigma. ``<= 0`` selects cv2's default kernel for ``ksize``, a
            fixed kernel: nothing is learnt then.
        sigma_y: initial vertical sigma, learnt separately; ``None`` or ``<= 0`` ties it to ``sigma``.
        exact: as in :func:`gaussian_blur`.
        learnable: hold ``log(sigma)`` as an ``nn.Parameter`` (default) rather than a buffer.

    Example:
        >>> blur = GaussianBlur(5, 1.2)
        >>> out = blur(torch.randint(0, 256, (2, 1, 16, 16), dtype=torch.uint8))
        >>> out.var().backward()
        >>> blur.log_sigma.grad is not None
        True
    """

    def __init__(self, ksize: int | tuple[int, int], sigma: float = 0.0, *, sigma_y: float | None = None,
                 exact: bool = True, learnable: bool = True) -> None:
        super().__init__()
        kx, ky = _ksize_pair(ksize)
        sigma = _as_sigma(float(sigma), "sigma")[0]
        sigma_y = None if sigma_y is None or sigma_y <= 0 else _as_sigma(float(sigma_y), "sigma_y")[0]
        if (kx == 0 and sigma <= 0) or (ky == 0 and (sigma_y or sigma) <= 0):
            raise ValueError(f"ksize {ksize!r} has a 0 entry (derive from sigma) but its sigma is not positive")
        self.ksize = ksize
        self.exact = exact
        self._register_log("log_sigma", sigma, learnable)
        self._register_log("log_sigma_y", sigma_y, learnable)

    def _register_log(self, name: str, value: float | None, learnable: bool) -> None:
        if value is None or value <= 0:
            self.register_buffer(name, None)
            return
        log_value = torch.tensor(math.log(value), dtype=torch.float64)
        if learnable:
            setattr(self, name, nn.Parameter(log_value))
        else:
            self.register_buffer(name, log_value)

    @property
    def sigma(self) -> torch.Tensor | float:
        """The horizontal sigma (0.0 when the module uses cv2's default kernel)."""
        return 0.0 if self.log_sigma is None else self.log_sigma.exp()

    @property
    def sigma_y(self) -> torch.Tensor | None:
        """The vertical sigma, ``None`` when tied to :attr:`sigma`."""
        return None if self.log_sigma_y is None else self.log_sigma_y.exp()

    def forward(self, image: torch.Tensor, *, dtype: torch.dtype | None = None) -> torch.Tensor:
        return gaussian_blur(image, self.ksize, self.sigma, sigma_y=self.sigma_y, exact=self.exact, dtype=dtype)

    def extra_repr(self) -> str:
        sx, sy = self.sigma, self.sigma_y
        sx = sx.item() if isinstance(sx, torch.Tensor) else sx
        sy = "tied" if sy is None else format(sy.item(), ".6g")
        return f"ksize={self.ksize}, sigma={sx:.6g}, sigma_y={sy}, exact={self.exact}"


# --------------------------------------------------------------------------------------------
# Kernels


def opencv_gaussian_ksize(sigma: float) -> int:
    """cv2's kernel size for a sigma on 8-bit images: ``round(6 * sigma + 1) | 1`` (half to even)."""
    if not sigma > 0:
        raise ValueError(f"ksize 0 asks for a size derived from sigma, which must then be positive; got {sigma}")
    return round(sigma * 6 + 1) | 1


@functools.lru_cache(maxsize=256)
def opencv_gaussian_kernel(ksize: int, sigma: float) -> tuple[float, ...]:
    """``cv2.getGaussianKernel(ksize, sigma, cv2.CV_64F)``, bit for bit.

    Sizes 1-9 with ``sigma <= 0`` are tables; otherwise ``sigma`` (or ``0.15 * ksize + 0.35``,
    one fused multiply-add) gives ``exp(-x**2 / (2 sigma**2))`` for the outer taps, the centre
    is 1, and everything is scaled by ``1 / sum`` with cv2's own summation order and ``exp``.
    """
    _check_ksize(ksize, "ksize")
    if sigma <= 0 and ksize in OPENCV_SMALL_KERNELS:
        return OPENCV_SMALL_KERNELS[ksize]
    if sigma <= 0:
        sigma = float(Fraction(ksize) * Fraction(0.15) + Fraction(0.35))  # one rounding, as fma
    scale = -0.125 / (sigma * sigma)  # x runs over odd numbers 1-n .. n-1, i.e. twice the offset
    outer = [_opencv_exp(float(x * x) * scale) for x in range(1 - ksize, 0, 2)]
    total = 0.0
    for t in outer:
        total += t
    total = total * 2.0 + 1.0
    norm = 1.0 / total
    taps = tuple(t * norm for t in outer)
    return taps + (norm,) + taps[::-1]


@functools.lru_cache(maxsize=256)
def opencv_gaussian_kernel_fixed_point(ksize: int, sigma: float) -> tuple[int, ...]:
    """cv2's 8-bit kernel: :func:`opencv_gaussian_kernel` quantised to integers summing to 256.

    Error diffusion from the outer taps inwards (``v = round_half_even(k * 256 + err)``,
    ``err = k * 256 + err - v``, mirrored), the centre tap taking what is left.
    """
    kernel = opencv_gaussian_kernel(ksize, sigma)
    one = 1 << _KERNEL_BITS
    err = 0.0
    outer = []
    for k in kernel[: ksize // 2]:
        adjusted = k * one + err
        v = round(adjusted)
        err = adjusted - v
        outer.append(v)
    return tuple(outer) + (one - 2 * sum(outer),) + tuple(reversed(outer))


def gaussian_kernel1d(ksize: int, sigma: float | torch.Tensor) -> torch.Tensor:
    """Normalised sampled Gaussian of ``ksize`` taps (float64), differentiable in a tensor ``sigma``.

    ``sigma <= 0`` gives cv2's default kernel for the size (a constant).
    """
    value = float(sigma.detach()) if isinstance(sigma, torch.Tensor) else float(sigma)
    if value <= 0:
        return torch.tensor(opencv_gaussian_kernel(ksize, 0.0), dtype=torch.float64)
    x = torch.arange(ksize, dtype=torch.float64) - (ksize - 1) / 2
    if isinstance(sigma, torch.Tensor):
        x = x.to(sigma.device)
        sigma = sigma.to(torch.float64)
    w = torch.exp(-(x * x) / (2 * sigma * sigma))
    return w / w.sum()


# cv2's exp (softfloat): 2**(x / ln 2) split as 2**(n / 64) * 2**(r / 64), |r| <= 1/2, with a
# 64-entry table of 2**(i / 64) and a degree-5 polynomial in r / 64, all in double precision.
def _two_pow_64ths() -> tuple[float, ...]:
    def root64(a: int) -> int:  # integer 64th root, Newton's method
        x = 1 << ((a.bit_length() + 63) // 64)
        while True:
            y = (63 * x + a // x**63) // 64
            if y >= x:
                return x
            x = y

    table = []
    for i in range(64):  # the double nearest to 2**(i/64): mantissa round(2**(52 + i/64))
        m = root64(1 << (52 * 64 + i))
        if (2 * m + 1) ** 64 <= 1 << (53 * 64 + i):
            m += 1
        table.append(m / 2**52)
    return tuple(table)


def _double(bits: int) -> float:
    return struct.unpack("<d", struct.pack("<Q", bits))[0]


_EXP_TABLE = _two_pow_64ths()
_EXP_SCALE = _double(0x3F83CE0F3E46F431)  # the polynomial's coefficients are stored divided by it
_EXP_POLY = tuple(_double(c) / _EXP_SCALE for c in (
    0x3F55E7AA1566C2A4, 0x3F83B2A72B4F3CD3, 0x3FAC6B08D81FEC75, 0x3FCEBFBDFF82A45A, 0x3FE62E42FEFA39F1,
)) + (1.0 / _EXP_SCALE,)
_EXP_PRESCALE = _double(0x3FF71547652B82FE) * 64.0  # 64 / ln 2


def _opencv_exp(x: float) -> float:
    """``cv::exp(softdouble)`` for finite ``x``, bit for bit."""
    x0 = math.copysign(3000.0 * 64, x) if abs(x) >= 2048.0 else x * _EXP_PRESCALE
    n = round(x0)  # half to even, as cvRound
    e = min(max((n >> 6) + 1023, 0), 2047)  # the biased exponent of 2**(n // 64), clamped
    power = 0.0 if e == 0 else math.inf if e == 2047 else math.ldexp(1.0, e - 1023)
    r = (x0 - n) * (1.0 / 64)
    poly = 0.0
    for i, c in enumerate(_EXP_POLY):
        poly = c if i == 0 else poly * r + c
    return power * _EXP_SCALE * _EXP_TABLE[n & 63] * poly


# --------------------------------------------------------------------------------------------
# Passes


def _blur_fixed_point(image: torch.Tensor, kx: tuple[int, ...], ky: tuple[int, ...],
                      dtype: torch.dtype) -> torch.Tensor:
    height, width = image.shape[-2:]
    rx, ry = len(kx) // 2, len(ky) // 2
    if image.device.type == "cpu" and native_available("gaussian_blur"):
        # a stripe of rows at a time in int32 (csrc/gaussian_blur.cpp): the same integers, and the
        # horizontal sums stay in the cache
        pixels = image[:, 0].to(torch.uint8).contiguous()
        out = torch.empty(pixels.shape, dtype=dtype if dtype in (torch.uint8, torch.float32) else torch.float32)
        native_module("gaussian_blur").gaussian_blur_fixed_point(
            pixels.numpy(), torch.tensor(kx, dtype=torch.int32).numpy(), torch.tensor(ky, dtype=torch.int32).numpy(),
            reflect101_index(width, rx, rx).numpy(), reflect101_index(height, ry, ry).numpy(), out.numpy(),
            torch.get_num_threads())
        return out.unsqueeze(1).to(dtype)
    if max(len(kx), len(ky)) <= _COMPILE_MAX_KSIZE and use_compiled(image):
        xpad = taps_operand(pad_reflect101(image.to(torch.uint8), ry, ry, rx, rx))
        weights = [torch.tensor(k, dtype=torch.float32) for k in (kx, ky)]
        out = _BLUR_8U_COMPILED(xpad, weights[0], weights[1], height, width, dtype)
        if out is not None:
            return out
    x = pad_reflect101(image.to(torch.float32), 0, 0, rx, rx)
    h = shifted_sum(x, [(0, j, float(w)) for j, w in enumerate(kx) if w], height, width)
    h = pad_reflect101(h, ry, ry, 0, 0)
    acc = shifted_sum(h, [(i, 0, float(w)) for i, w in enumerate(ky) if w], height, width)
    return acc.add_(1 << 15).mul_(2.0**-16).floor_().to(dtype)


def _blur_fixed_point_fused(xpad: torch.Tensor, kx: torch.Tensor, ky: torch.Tensor, height: int,
                            width: int, dtype: torch.dtype) -> torch.Tensor:
    """:func:`_blur_fixed_point` as one expression (rows of the horizontal pass recomputed per
    vertical tap, the kernels symmetric), for ``torch.compile``: no full-size intermediates."""
    nx, ny = kx.shape[0], ky.shape[0]

    def horizontal(i: int) -> torch.Tensor:
        rows = xpad[..., i : i + height, :].to(torch.float32)
        h = rows[..., nx // 2 : nx // 2 + width] * kx[nx // 2]
        for j in range(nx // 2):
            h = h + (rows[..., j : j + width] + rows[..., nx - 1 - j : nx - 1 - j + width]) * kx[j]
        return h

    acc = horizontal(ny // 2) * ky[ny // 2]
    for i in range(ny // 2):
        acc = acc + (horizontal(i) + horizontal(ny - 1 - i)) * ky[i]
    return torch.floor((acc + (1 << 15)) * 2.0**-16).to(dtype)


_BLUR_8U_COMPILED = CompiledKernel(_blur_fixed_point_fused)
#: Kernel sizes up to this are fused by the compiled path (the paper uses 5 and 7).
_COMPILE_MAX_KSIZE = 9


def _blur_float(image: torch.Tensor, kx: torch.Tensor, ky: torch.Tensor) -> torch.Tensor:
    dtype = torch.float64 if image.dtype == torch.float64 else torch.float32
    rx, ry = kx.numel() // 2, ky.numel() // 2
    x = pad_reflect101(image.to(dtype), ry, ry, rx, rx)
    x = correlate_valid(x, kx.to(image.device, dtype).reshape(1, -1))
    return correlate_valid(x, ky.to(image.device, dtype).reshape(-1, 1))


def _as_sigma(sigma, name: str) -> tuple[float, float | torch.Tensor]:
    if isinstance(sigma, torch.Tensor):
        if sigma.numel() != 1:
            raise ValueError(f"{name} must be a number or a one-element tensor, got shape {tuple(sigma.shape)}")
        if sigma.is_complex() or sigma.dtype == torch.bool:
            raise TypeError(f"{name} must be real, got {sigma.dtype}")
        value = float(sigma.detach().reshape(()).item())
        tensor = sigma.reshape(())
    else:
        try:
            value = tensor = float(sigma)
        except (TypeError, ValueError):
            raise TypeError(f"{name} must be a number or a one-element tensor, got {type(sigma).__name__}") from None
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value, tensor


def _ksize_pair(ksize) -> tuple[int, int]:
    if isinstance(ksize, (tuple, list)):
        if len(ksize) != 2:
            raise ValueError(f"ksize must be an int or a pair (kx, ky), got {ksize!r}")
        kx, ky = ksize
    else:
        kx = ky = ksize
    pair = []
    for name, k in (("ksize (x)", kx), ("ksize (y)", ky)):
        try:
            k = operator.index(k)
        except TypeError:
            raise TypeError(f"{name} must be an int, got {k!r}") from None
        if k != 0:
            _check_ksize(k, name)
        pair.append(k)
    return pair[0], pair[1]


def _check_ksize(k: int, name: str) -> None:
    if k < 1 or k % 2 == 0:
        raise ValueError(f"{name} must be odd and positive (or 0 to derive it from sigma), got {k}")
