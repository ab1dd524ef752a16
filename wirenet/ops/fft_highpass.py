"""FFT high-pass filter (the paper's FCH pre-processing), batched, with a learnable mask radius."""

from __future__ import annotations

import math
import warnings
from numbers import Real

import torch
from torch import nn

from wirenet.ops._checks import check_8bit_values, check_image_batch

__all__ = ["fft_highpass", "FFTHighPass"]

_TO_UINT8 = ("minmax", "clip")

#: Beyond ``d = r + 36 T`` a soft mask's pass weight ``sigmoid((d - r) / T)`` is within 2.4e-16 of 1,
#: float64 resolution: those frequencies are passed untouched.
_SOFT_REACH = 36.0

#: The min-max stretch calls an image flat (output zeros) when ``max - min`` of the high-passed
#: magnitude is at most this fraction of the input's peak. FFT round-off is about 1e-15 of the peak
#: in float64 and 1e-6 in float32; a real high-pass of an 8-bit image spans more than 1e-10 of it.
_FLAT_RTOL = {torch.float64: 1e-11, torch.float32: 1e-4}


def fft_highpass(
    image: torch.Tensor,
    radius: float | torch.Tensor,
    *,
    to_uint8: str = "clip",
    soft: bool = False,
    temperature: float = 1.0,
    exact: bool = True,
    compiled: bool = False,
) -> torch.Tensor:
    r"""Remove the low frequencies of each image inside a disk of the centred spectrum.

    The paper's FCH pre-processing, written with NumPy as

    .. code-block:: python

        f = np.fft.fftshift(np.fft.fft2(image.astype(np.float64)))
        f[(y - H // 2) ** 2 + (x - W // 2) ** 2 <= radius ** 2] = 0
        back = np.abs(np.fft.ifft2(np.fft.ifftshift(f)))

    followed by a conversion to 8 bits: ``"clip"`` clips it to ``[0, 255]``, ``"minmax"`` stretches
    it to ``[0, 255]`` per image (``(back - min) / (max - min) * 255``); both round half to even
    (``np.rint``). These are the semantics of :func:`wirenet.reference.fft_highpass_numpy`, its
    default (``"clip"``) and its flat rule included, with the radius allowed to be fractional.

    Args:
        image: ``(B, 1, H, W)`` images on the 0-255 scale, uint8 or floating.
        radius: mask radius in frequency bins (``>= 0``): a number, a 0-d / one-element tensor, or a
            ``(B,)`` tensor with one radius per image. A tensor may require grad.
        to_uint8: ``"clip"`` or ``"minmax"``, see above (the reference explains why the paper's
            FCH is taken to clip).
        soft: the fully smooth relaxation: a sigmoid radial mask in the forward pass and no
            rounding; any real input values (``exact`` is not used then).
        temperature: width, in frequency bins, of the sigmoid mask ``sigmoid((d - radius) / T)``
            (``d`` the distance to the spectrum's centre) used in the forward pass when ``soft`` and
            for the radius's gradient otherwise.
        exact: reproduce the NumPy recipe: hard mask, float64 transforms, rounded output. Needs
            8-bit values. ``exact=False`` keeps the hard mask but skips the rounding and computes in
            the input's floating dtype (float32 for integer input).
        compiled: without autograd, run everything after the inverse FFT (magnitude, min/max,
            stretch, rounding, cast) as ``torch.compile`` kernels, two passes over the image
            instead of up to seven: same values, faster at full resolution. The first call
            compiles (20-40 s on two cores, then cached on disk); falls back to eager, with a
            warning, where compiling fails.

    Returns:
        ``(B, 1, H, W)`` on the 0-255 scale, float32 (or the input's floating dtype). In exact mode
        the values are integers and ``out.to(torch.uint8)`` is the NumPy recipe's output.

    Raises:
        TypeError, ValueError: bad image (see :mod:`wirenet.ops._checks`), a negative or non-finite
            radius, a radius tensor of the wrong shape, an unknown ``to_uint8``, a temperature that
            is not positive, or non-8-bit values in exact mode.

    Notes:
        The centred disk is expressed in the unshifted spectrum: bin ``k`` of a length-``n`` axis
        has the signed frequency ``k`` for ``k < n - n // 2`` and ``k - n`` after, which is what
        ``fftshift`` with centre ``n // 2`` gives for even and odd ``n`` alike (the Nyquist bin
        of an even axis sits at ``-n / 2``). The mask depends on ``ky**2 + kx**2`` only, so it
        keeps the spectrum Hermitian and the inverse transform real.

        The 2-D transform is split into real FFTs along the rows and complex FFTs along the
        columns: only the columns ``kx <= radius`` of the row spectrum meet the mask, so only they
        go through the column transforms, and the paper's radii (40-500 at 4000 x 3000) cost little
        beyond one forward and one inverse row FFT.

        Parity with NumPy is exact except where the recipe itself is decided by round-off:

        - a flat result (constant image, or a disk that covers the whole spectrum): ``back`` is
          FFT noise (about 1e-15 of the peak) that ``"minmax"`` would stretch to ``[0, 255]``; this
          op and the reference return zeros when ``max - min <= 1e-11 * max|image|`` (``1e-4`` in
          float32);
        - exact ties (e.g. ``|x - mean|`` with a mean ending in .5): the recipe rounds them by the
          sign of its round-off, this op by its own; such pixels differ by at most 1.

        Measured against the reference (``tests/test_fft_highpass.py``): 0 differing pixels on
        random and structured images up to 64 x 64, on ``skimage.data`` photographs, and at
        4000 x 3000 (a photograph and a random image, the paper's four radii, both conversions);
        differences only at exact ties. float32 transforms would flip 0.8e-5 to 3.4e-5 of the
        pixels at 4000 x 3000 by one grey level, which is why exact mode computes in float64.

        Gradients: rounding is straight-through; the hard mask gets the radius's gradient of the
        sigmoid mask of ``temperature`` from a term that is exactly zero in the forward pass, so
        tracking gradients does not change the values. A larger radius removes more energy.

    References:
        Hong, Jung, Bae, Song, Kang, *Robust Detection of Extremely Thin Lines Using 0.2 mm Piano
        Wire*, Section III-B (Discrete Fourier Transform) and Tables III-VI (mask radius per view).

    Example:
        >>> img = torch.randint(0, 256, (2, 1, 30, 40), dtype=torch.uint8)
        >>> out = fft_highpass(img, 5)  # the paper: paper.FOURIER_MASK_RADIUS[view] at 4000 x 3000
        >>> out.shape, out.dtype, bool((out == out.round()).all())
        (torch.Size([2, 1, 30, 40]), torch.float32, True)
    """
    check_image_batch(image)
    _check_options(to_uint8, temperature)
    exact = exact and not soft
    if exact:
        check_8bit_values(image)

    out_dtype = image.dtype if image.is_floating_point() else torch.float32
    work_dtype = torch.float64 if exact or image.dtype == torch.float64 else torch.float32
    batch, _, height, width = image.shape
    r = _radius_tensor(radius, batch, image.device)
    track_grad = torch.is_grad_enabled() and (image.requires_grad or r.requires_grad)

    # Columns of the row spectrum that the mask can touch (its pass weight is exactly 1 beyond).
    ncols = _columns_within(r, width // 2 + 1, _SOFT_REACH * temperature if soft else 0.0)
    weight = _pass_weight(r, height, ncols, soft=soft, temperature=temperature).to(work_dtype)
    if to_uint8 == "minmax":  # the stretch calls a result flat below this range (see _FLAT_RTOL)
        flat_bound = _FLAT_RTOL[work_dtype] * image.reshape(batch, -1).abs().amax(dim=1).to(work_dtype)
        flat_bound = flat_bound.view(batch, 1, 1)
    else:
        flat_bound = None

    spec = torch.fft.rfft(image[:, 0].to(work_dtype), dim=-1)
    cols = torch.fft.ifft(torch.fft.fft(spec[..., :ncols], dim=-2) * weight, dim=-2)
    if track_grad:
        spec_in, spec = spec, torch.cat([cols, spec[..., ncols:]], dim=-1)
        if r.requires_grad and not soft:
            spec = spec + _radius_surrogate(spec_in, r, temperature)
    else:
        spec[..., :ncols] = cols
    high = torch.fft.irfft(spec, n=width, dim=-1)
    del spec, cols  # the inverse FFT keeps what its backward needs
    options = dict(to_uint8=to_uint8, exact=exact)
    if track_grad:
        out = _to_8bit(high.abs(), flat_bound, **options)
    elif compiled:
        out = _compiled_tail(high, flat_bound, out_dtype=out_dtype, **options)
    else:
        out = _to_8bit_inplace(high.abs_(), flat_bound, **options)
    return out.to(out_dtype).unsqueeze(1)


class FFTHighPass(nn.Module):
    r"""FFT high-pass with a (learnable) mask radius; see :func:`fft_highpass`.

    Args:
        radius: initial mask radius in frequency bins, e.g. ``paper.FOURIER_MASK_RADIUS[view]``.
            Held in float64, so that the hard disk is the one the number names (``.float()``
            casts it, like any parameter).
        learnable: hold the radius as an ``nn.Parameter`` (else a buffer).
        to_uint8, soft, temperature, exact, compiled: as in :func:`fft_highpass`.

    Shape:
        - Input: ``(B, 1, H, W)``
        - Output: ``(B, 1, H, W)``

    Example:
        >>> highpass = FFTHighPass(4.0)  # the paper: paper.FOURIER_MASK_RADIUS[view] at 4000 x 3000
        >>> out = highpass(torch.randint(0, 256, (1, 1, 30, 40), dtype=torch.uint8))
        >>> out.sum().backward()
        >>> highpass.radius.grad is not None
        True
    """

    def __init__(
        self,
        radius: float = 200.0,
        *,
        learnable: bool = True,
        to_uint8: str = "clip",
        soft: bool = False,
        temperature: float = 1.0,
        exact: bool = True,
        compiled: bool = False,
    ) -> None:
        super().__init__()
        radius_t = _radius_tensor(radius, 1, torch.device("cpu")).reshape(())
        if learnable:
            self.radius = nn.Parameter(radius_t)
        else:
            self.register_buffer("radius", radius_t)
        _check_options(to_uint8, temperature)
        self.to_uint8, self.soft, self.temperature, self.exact = to_uint8, soft, temperature, exact
        self.compiled = compiled

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return fft_highpass(image, self.radius, to_uint8=self.to_uint8, soft=self.soft,
                            temperature=self.temperature, exact=self.exact, compiled=self.compiled)

    def extra_repr(self) -> str:
        return (f"radius={float(self.radius):g}, to_uint8={self.to_uint8!r}, soft={self.soft}, "
                f"temperature={self.temperature:g}, exact={self.exact}")


def _check_options(to_uint8: str, temperature: float) -> None:
    if to_uint8 not in _TO_UINT8:
        raise ValueError(f"to_uint8 must be one of {_TO_UINT8}, got {to_uint8!r}")
    if isinstance(temperature, bool) or not isinstance(temperature, Real) or not (
        math.isfinite(temperature) and temperature > 0
    ):
        raise ValueError(f"temperature must be a finite number > 0, got {temperature!r}")


def _radius_tensor(radius: float | torch.Tensor, batch: int, device: torch.device) -> torch.Tensor:
    """The radius as a float64 ``(1, 1, 1)`` or ``(B, 1, 1)`` tensor on ``device``, validated."""
    if isinstance(radius, torch.Tensor):
        if radius.is_complex() or radius.dtype == torch.bool:
            raise TypeError(f"radius must be a real tensor, got {radius.dtype}")
        if radius.numel() == 1:
            r = radius.reshape(1, 1, 1)
        elif radius.dim() == 1 and radius.shape[0] == batch:
            r = radius.reshape(batch, 1, 1)
        else:
            raise ValueError(f"radius must be a number, a one-element tensor or a ({batch},) tensor, "
                             f"got shape {tuple(radius.shape)}")
        r = r.to(device=device, dtype=torch.float64)
    elif isinstance(radius, Real) and not isinstance(radius, bool):
        r = torch.tensor(float(radius), dtype=torch.float64, device=device).reshape(1, 1, 1)
    else:
        raise TypeError(f"radius must be a number or a tensor, got {type(radius).__name__}")
    if not bool(torch.isfinite(r).all()) or bool((r < 0).any()):
        raise ValueError(f"radius must be finite and >= 0, got {r.detach().flatten().tolist()}")
    return r


def _columns_within(r: torch.Tensor, half: int, margin: float) -> int:
    """How many of the ``half`` columns ``kx = 0, 1, ...`` of the half spectrum lie within
    ``max(r) + margin``."""
    return min(half, math.floor(float(r.detach().max()) + margin) + 1)


def _bin_distance2(height: int, ncols: int, device: torch.device) -> torch.Tensor:
    """``ky**2 + kx**2`` of the half-spectrum bins ``(H, ncols)``, float64 (exact integers).

    Bin ``k`` of the length-``H`` axis has the signed frequency ``k`` for ``k < H - H // 2`` and
    ``k - H`` after: the offset from the centre ``H // 2`` of the ``fftshift``-ed spectrum.
    """
    k = torch.arange(height, device=device, dtype=torch.float64)
    ky = torch.where(k < height - height // 2, k, k - height)
    kx = torch.arange(ncols, device=device, dtype=torch.float64)
    return ky[:, None] ** 2 + kx[None, :] ** 2


def _pass_weight(r: torch.Tensor, height: int, ncols: int, *, soft: bool, temperature: float) -> torch.Tensor:
    """Float64 weight kept at each ``(ky, kx)`` bin of the half spectrum, ``(B|1, H, ncols)``.

    Hard: 0 inside the disk ``ky**2 + kx**2 <= r**2``, else 1 (no gradient). Soft: the sigmoid
    ``sigmoid((d - r) / T)`` of the distance ``d`` to the centre.
    """
    dist2 = _bin_distance2(height, ncols, r.device)
    if soft:
        return torch.sigmoid((dist2.sqrt() - r) / temperature)
    return (dist2 > r.detach() ** 2).to(r.dtype)


def _radius_surrogate(spec: torch.Tensor, r: torch.Tensor, temperature: float) -> torch.Tensor:
    """A term that is exactly 0 in the forward pass and gives the hard mask's output the gradient
    wrt ``r`` of the sigmoid mask (straight-through), shaped like the half spectrum ``spec``.

    Kept apart from the hard mask so that the forward values do not depend on it: extra columns
    sent through the column transforms would come back with round-off.
    """
    height, half = spec.shape[-2:]
    ncols = _columns_within(r, half, _SOFT_REACH * temperature)
    smooth = torch.sigmoid((_bin_distance2(height, ncols, r.device).sqrt() - r) / temperature)
    delta = (smooth - smooth.detach()).to(spec.real.dtype)  # forward: zeros
    term = torch.fft.ifft(torch.fft.fft(spec[..., :ncols], dim=-2) * delta, dim=-2)
    return torch.cat([term, torch.zeros_like(spec[..., ncols:])], dim=-1)


def _to_8bit(back: torch.Tensor, flat_bound: torch.Tensor | None, *, to_uint8: str, exact: bool) -> torch.Tensor:
    """``back`` ``(B, H, W)`` stretched (``"minmax"``) or clipped to [0, 255], rounded when ``exact``
    (straight-through); out of place, differentiable."""
    if to_uint8 == "minmax":
        lo = back.amin(dim=(-2, -1), keepdim=True)
        span = back.amax(dim=(-2, -1), keepdim=True) - lo
        flat = span <= flat_bound
        out = (back - lo) / torch.where(flat, torch.ones_like(span), span) * 255  # NumPy's order
        out = torch.where(flat, torch.zeros_like(out), out)
    else:
        out = back
    if exact:
        out = out.detach().round() + (out - out.detach())
    return out.clamp(0, 255) if to_uint8 == "clip" else out


def _to_8bit_inplace(back: torch.Tensor, flat_bound: torch.Tensor | None, *, to_uint8: str,
                     exact: bool) -> torch.Tensor:
    """:func:`_to_8bit` in the buffer of ``back``, without autograd: on CPU each fresh full-size
    temporary costs about as much as a pass over the image."""
    if to_uint8 == "minmax":
        # aminmax over all elements is one pass, and much faster than over dims
        lo, hi = (torch.stack(bound).view(-1, 1, 1) for bound in zip(*map(torch.aminmax, back)))
        span = hi - lo
        flat = span <= flat_bound
        back.sub_(lo).div_(torch.where(flat, torch.ones_like(span), span)).mul_(255)  # NumPy's order
        if bool(flat.any()):
            back.masked_fill_(flat, 0.0)
    if exact:
        back.round_()
    return back.clamp_(0, 255) if to_uint8 == "clip" else back


def _fused_tail(high: torch.Tensor, flat_bound: torch.Tensor | None, *, to_uint8: str, exact: bool,
                out_dtype: torch.dtype) -> torch.Tensor:
    """``|high|`` to 8 bits and ``out_dtype``: the ops of the eager paths, for torch.compile."""
    return _to_8bit(high.abs(), flat_bound, to_uint8=to_uint8, exact=exact).to(out_dtype)


_compiled_fused_tail = None  # torch.compile(_fused_tail) once asked for; False once compiling failed


def _compiled_tail(high: torch.Tensor, flat_bound: torch.Tensor | None, **options) -> torch.Tensor:
    global _compiled_fused_tail
    if _compiled_fused_tail is None:
        _compiled_fused_tail = torch.compile(_fused_tail, dynamic=True)
    if _compiled_fused_tail is not False:
        try:
            return _compiled_fused_tail(high, flat_bound, **options)
        except Exception as error:  # no C++ compiler, unsupported device, ...
            warnings.warn(f"fft_highpass: torch.compile failed ({type(error).__name__}: {error}); "
                          "using the eager path", RuntimeWarning, stacklevel=3)
            _compiled_fused_tail = False
    return _fused_tail(high, flat_bound, **options)
