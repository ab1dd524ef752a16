"""FFT high-pass filter (the paper's FCH pre-processing), batched, with a learnable mask radius."""

from __future__ import annotations

import math
from numbers import Real

import torch
from torch import nn

from wirenet.ops._checks import check_8bit_values, check_image_batch, output_dtype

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
    dtype: torch.dtype | None = None,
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
        dtype: ``None`` for the float dtype below, or ``torch.uint8`` in exact mode without
            gradients (a quarter of the memory to write).

    Returns:
        ``(B, 1, H, W)`` on the 0-255 scale, float32 (or the input's floating dtype, or ``dtype``). In exact mode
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
        columns. Only the columns ``kx <= radius`` of the row spectrum meet the disk, so the op
        computes the part the mask removes, ``low = irfft_rows(ifft_cols(fft_cols(S) * disk))``
        from those columns ``S`` alone, and returns ``|image - low|``: the same result as the
        recipe's, whose inverse transform of everything else only gives back the image. The
        paper's radii (40-500 at 4000 x 3000) cost little beyond one forward and one inverse row
        FFT. Without autograd on a CPU the rows go through both transforms and the conversion to
        8 bits in blocks that stay in the cache: one read of the image in each direction and one
        write of the result, where whole-image passes would move the float64 image, spectrum and
        result through memory several times (1.3 times faster at 4000 x 3000 on two cores).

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

    work_dtype = torch.float64 if exact or image.dtype == torch.float64 else torch.float32
    batch, _, height, width = image.shape
    r = _radius_tensor(radius, batch, image.device)
    track_grad = torch.is_grad_enabled() and (image.requires_grad or r.requires_grad)
    out_dtype = output_dtype(image, dtype, exact=exact, wants_grad=track_grad)

    # Columns of the row spectrum that the mask can touch (its pass weight is exactly 1 beyond).
    ncols = _columns_within(r, width // 2 + 1, _SOFT_REACH * temperature if soft else 0.0)
    stop = (1.0 - _pass_weight(r, height, ncols, soft=soft, temperature=temperature)).to(work_dtype)
    if to_uint8 == "minmax":  # the stretch calls a result flat below this range (see _FLAT_RTOL)
        flat_bound = _FLAT_RTOL[work_dtype] * image.reshape(batch, -1).abs().amax(dim=1).to(work_dtype)
        flat_bound = flat_bound.view(batch, 1, 1)
    else:
        flat_bound = None
    options = dict(to_uint8=to_uint8, exact=exact)

    rows = image[:, 0]
    if not track_grad and image.device.type == "cpu":
        # Row blocks that stay in the cache: the same transforms of the same rows (a row's
        # transform does not depend on how many rows the call holds: the tests compare this path
        # with the whole-image one bit for bit), without the full-size float64 image, spectrum
        # and result travelling through memory several times.
        low = _disk_part(_row_spectra_by_blocks(rows, ncols, work_dtype), stop)
        return _subtract_by_blocks(rows, low, flat_bound, out_dtype=out_dtype, **options).unsqueeze(1)

    x = rows.to(work_dtype)
    spec = torch.fft.rfft(x, dim=-1)
    low = _disk_part(spec[..., :ncols], stop)
    if track_grad and r.requires_grad and not soft:
        low = _radius_surrogate(low, spec, r, temperature)
    high = x - torch.fft.irfft(low, n=width, dim=-1)
    if track_grad:
        out = _to_8bit(high.abs(), flat_bound, **options)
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
        to_uint8, soft, temperature, exact: as in :func:`fft_highpass`.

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
    ) -> None:
        super().__init__()
        radius_t = _radius_tensor(radius, 1, torch.device("cpu")).reshape(())
        if learnable:
            self.radius = nn.Parameter(radius_t)
        else:
            self.register_buffer("radius", radius_t)
        _check_options(to_uint8, temperature)
        self.to_uint8, self.soft, self.temperature, self.exact = to_uint8, soft, temperature, exact

    def forward(self, image: torch.Tensor, *, dtype: torch.dtype | None = None) -> torch.Tensor:
        return fft_highpass(image, self.radius, to_uint8=self.to_uint8, soft=self.soft,
                            temperature=self.temperature, exact=self.exact, dtype=dtype)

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


def _radius_surrogate(low: torch.Tensor, spec: torch.Tensor, r: torch.Tensor, temperature: float) -> torch.Tensor:
    """``low`` (the removed part of the row spectrum, its first columns) minus a term that is
    exactly 0 in the forward pass and gives the hard mask's output the gradient wrt ``r`` of the
    sigmoid mask of ``temperature`` (straight-through), as wide as the sigmoid reaches.

    Kept apart from the hard mask so that the forward values do not depend on it: extra columns
    sent through the column transforms would come back with round-off.
    """
    height, half = spec.shape[-2:]
    ncols = _columns_within(r, half, _SOFT_REACH * temperature)
    smooth = torch.sigmoid((_bin_distance2(height, ncols, r.device).sqrt() - r) / temperature)
    delta = (smooth - smooth.detach()).to(spec.real.dtype)  # forward: zeros
    term = torch.fft.ifft(torch.fft.fft(spec[..., :ncols], dim=-2) * delta, dim=-2)
    if ncols > low.shape[-1]:
        low = torch.cat([low, torch.zeros_like(term[..., low.shape[-1]:])], dim=-1)
    return low - term  # the pass weight's change moves energy out of the removed part


#: Values (rows x width, over the batch) per block of the CPU path: about 2**20 float64, 8 MB, held
#: in the cache with their spectrum; smaller blocks make more calls, larger ones spill out of it
#: (two images of 4000 x 3000 in blocks of 16, 64, 128 and 256 rows: 84, 67, 65 and 68 ms).
_BLOCK_VALUES = 1 << 20


def _block_rows(batch: int, width: int) -> int:
    return max(1, _BLOCK_VALUES // (batch * width))


def _disk_part(columns: torch.Tensor, stop: torch.Tensor) -> torch.Tensor:
    """The removed part of the row spectrum's first columns ``(B, H, ncols)``: back along the
    columns after weighting each bin by ``stop`` (1 inside the disk)."""
    return torch.fft.ifft(torch.fft.fft(columns, dim=-2) * stop, dim=-2)


def _row_spectra_by_blocks(rows: torch.Tensor, ncols: int, work_dtype: torch.dtype) -> torch.Tensor:
    """The first ``ncols`` columns of each row's real FFT, ``(B, H, W) -> (B, H, ncols)`` complex,
    a block of rows at a time."""
    batch, height, width = rows.shape
    step = _block_rows(batch, width)
    columns = torch.empty((batch, height, ncols), dtype=work_dtype.to_complex(), device=rows.device)
    for r0 in range(0, height, step):
        block = rows[:, r0:r0 + step].to(work_dtype)
        columns[:, r0:r0 + step] = torch.fft.rfft(block, dim=-1)[..., :ncols]
    return columns


def _subtract_by_blocks(rows: torch.Tensor, low: torch.Tensor, flat_bound: torch.Tensor | None, *,
                        to_uint8: str, exact: bool, out_dtype: torch.dtype) -> torch.Tensor:
    """``|rows - irfft(low)|`` brought to 8 bits (:func:`_to_8bit_inplace`), a block of rows at a
    time; ``"minmax"`` needs the whole image's range first, so it keeps the magnitude in full."""
    batch, height, width = rows.shape
    work_dtype = low.real.dtype
    keep = to_uint8 == "minmax"
    out = torch.empty((batch, height, width), dtype=work_dtype if keep else out_dtype, device=rows.device)
    step = _block_rows(batch, width)
    for r0 in range(0, height, step):
        back = torch.fft.irfft(low[:, r0:r0 + step], n=width, dim=-1)
        back = torch.sub(rows[:, r0:r0 + step], back, out=back).abs_()  # promotes 8-bit rows in the same pass
        out[:, r0:r0 + step] = back if keep else _to_8bit_inplace(back, None, to_uint8=to_uint8, exact=exact)
    if keep:
        out = _to_8bit_inplace(out, flat_bound, to_uint8=to_uint8, exact=exact).to(out_dtype)
    return out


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
