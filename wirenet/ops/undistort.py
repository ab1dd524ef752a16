"""Lens undistortion with OpenCV's numerics: maps, fixed-point remap, points, optimal new camera matrix.

``undistort(image, camera)`` equals ``cv2.undistort(src, K, D)`` (and ``cv2.undistort(src, K, D, None, K_new)``)
bit for bit on 8-bit input. OpenCV computes, per output pixel ``(u, v)``:

1. the source position ``K . distort(K_new^-1 . (u, v, 1))`` in float64 (see :mod:`wirenet.camera` for the
   model), the way its AVX2 build evaluates it: rows in stripes of ``4096 // width`` with the principal point
   shifted per stripe, the inverse of ``K_new`` by adjugate and determinant, the per-row coordinate advanced
   by repeated addition in blocks of 8 columns, fused multiply-adds (one rounding) in the vector loop and, by
   compiler contraction, in the scalar tail of each row;
2. quantisation to 1/32 pixel, ``round(32 * position)`` half to even, split into a 16-bit pixel part and a
   5+5-bit fraction (vector columns saturate to int16, the scalar tail wraps around). A position beyond
   int32 saturates (NaN becomes ``INT32_MAX``) with OpenCV 5 and becomes ``INT32_MIN`` with OpenCV 4.x;
   the op follows the installed cv2 (:mod:`wirenet.ops._opencv_version`);
3. bilinear interpolation with integer weights on a ``2**15`` scale, ``(sum + 2**14) >> 15``, taps outside
   the image counting as 0 (``BORDER_CONSTANT``), a pixel whose four taps all lie outside being 0.

Float64 evaluation order matters only where a position lands within rounding error of a 1/64-pixel tie; the
maps here are computed in plain float64 and every such near-tie pixel is recomputed with an exact emulation
of the fused multiply-add, so even constructed ties (e.g. ``K_new`` shifted by 1/64 px) match.

The float mode (``exact=False``) samples the same float64 maps bilinearly without quantisation, which is
differentiable with respect to the image and, when the distortion coefficients are given as a tensor, to
them.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import threading
from typing import Any, Callable, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from wirenet.camera import CameraError, CameraModel
from wirenet.ops._checks import check_8bit_values, check_image_batch
from wirenet.ops._native import native_available, native_module
from wirenet.ops._opencv_version import INT32_MAX, INT32_MIN, outer_rectangle_from_border, overflow_gives_int_min

__all__ = [
    "undistort_maps",
    "undistort",
    "remap_bilinear_exact",
    "remap_bilinear",
    "Undistort",
    "undistort_points",
    "distort_points",
    "get_optimal_new_camera_matrix",
    "clear_undistort_cache",
]

_INTER_BITS = 5  # OpenCV's INTER_BITS: positions are quantised to 1/32 pixel
_INTER_TAB_SIZE = 1 << _INTER_BITS
_VECTOR_COLUMNS = 8  # columns per iteration of OpenCV's AVX2 map loop (two vectors of four float64)
_STRIPE_PIXELS = 4096  # cv2.undistort computes its map for 4096 // width rows at a time
_TIE_MARGIN = 1e-9  # relative distance to a 1/32-px rounding tie below which a position is re-evaluated exactly
_SPLITTER = 134217729.0  # 2**27 + 1: Veltkamp splitting of a float64 into two 26-bit halves
# Map rows are computed in chunks of about this many pixels (bounds the float64 temporaries).
_CHUNK_PIXELS = {"cpu": 1 << 17, "cuda": 1 << 22}
_CACHE_SIZE = 6

Coefficients = tuple[Any, Any, Any, Any, Any, Any, Any, Any]  # k1, k2, p1, p2, k3, k4, k5, k6


# ----------------------------------------------------------------------------- exact float64 arithmetic
def _two_sum(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``a + b = s + e`` exactly (Knuth)."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _two_product(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``a * b = p + e`` exactly (Dekker, with Veltkamp's splitting)."""
    p = a * b
    ca = _SPLITTER * a
    a_hi = ca - (ca - a)
    a_lo = a - a_hi
    cb = _SPLITTER * b
    b_hi = cb - (cb - b)
    b_lo = b - b_hi
    return p, ((a_hi * b_hi - p) + a_hi * b_lo + a_lo * b_hi) + a_lo * b_lo


def _add_round_to_odd(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a + b`` rounded to odd: an inexact sum takes the neighbour whose last mantissa bit is 1."""
    s, e = _two_sum(a, b)
    inexact_even = (e != 0) & ((s.view(torch.int64) & 1) == 0)
    toward = torch.where(e > 0, torch.full_like(s, math.inf), torch.full_like(s, -math.inf))
    return torch.where(inexact_even, torch.nextafter(s, toward), s)


def _fused_multiply_add(a: Any, b: Any, c: Any) -> torch.Tensor:
    """``a * b + c`` with a single rounding, as a hardware FMA computes it (float64).

    Notes:
        ``a * b = p_hi + p_lo`` and ``c + p_hi = s_hi + s_lo`` exactly; the correctly rounded sum of the
        three parts is ``RN(s_hi + RO(s_lo + p_lo))`` with ``RO`` rounding to odd (Boldo and Melquiond,
        "Emulation of FMA and correctly rounded sums: proved algorithms using rounding to odd", IEEE Trans.
        Computers 57(4), 2008). Where the splitting overflows (operands beyond ~1e299, infinities) the
        plain ``a * b + c`` is returned: it agrees with a hardware FMA on infinite and NaN results.
    """
    ref = next(t for t in (a, b, c) if isinstance(t, torch.Tensor))
    a, b, c = (torch.as_tensor(t, dtype=torch.float64, device=ref.device) for t in (a, b, c))
    a, b, c = torch.broadcast_tensors(a, b, c)
    p_hi, p_lo = _two_product(a, b)
    s_hi, s_lo = _two_sum(c, p_hi)
    fused = s_hi + _add_round_to_odd(s_lo, p_lo)
    return torch.where(torch.isfinite(fused), fused, a * b + c)


def _multiply_add(a: Any, b: Any, c: Any) -> Any:
    """``a * b + c`` with two roundings (what plain float arithmetic gives)."""
    return a * b + c


# ----------------------------------------------------------------------------- the distortion model
def _coefficients(camera: CameraModel) -> Coefficients:
    return (camera.k1, camera.k2, camera.p1, camera.p2, camera.k3, camera.k4, camera.k5, camera.k6)


def _distort_vector_order(x, y, c: Coefficients, fma: Callable = _multiply_add):
    """Distorted normalised coordinates, operations in the order of OpenCV's vectorised map loop."""
    k1, k2, p1, p2, k3, k4, k5, k6 = c
    xx, yy = x * x, y * y
    r2 = xx + yy
    radial = fma(fma(fma(k3, r2, k2), r2, k1), r2, 1.0) / fma(fma(fma(k6, r2, k5), r2, k4), r2, 1.0)
    two_xy = x * y * 2.0
    xd = fma(p1, two_xy, fma(2.0 * xx + r2, p2, x * radial))
    yd = fma(p2, two_xy, fma(2.0 * yy + r2, p1, y * radial))
    return xd, yd


def _distort_scalar_order(x, y, c: Coefficients, fma: Callable = _multiply_add):
    """The same, in the order of OpenCV's scalar tail loop as the compiler contracts it into FMAs."""
    k1, k2, p1, p2, k3, k4, k5, k6 = c
    xx, yy = x * x, y * y
    r2 = xx + yy
    radial = fma(fma(fma(k3, r2, k2), r2, k1), r2, 1.0) / fma(fma(fma(k6, r2, k5), r2, k4), r2, 1.0)
    two_xy = 2.0 * x * y
    xd = fma(p2, r2 + 2.0 * xx, fma(x, radial, p1 * two_xy))
    yd = fma(p2, two_xy, fma(y, radial, p1 * (r2 + 2.0 * yy)))
    return xd, yd


def _opencv_pixels_fused(x: torch.Tensor, y: torch.Tensor, camera: CameraModel, in_tail: torch.Tensor
                         ) -> tuple[torch.Tensor, torch.Tensor]:
    """Source pixels exactly as OpenCV's map loop rounds them (vector or scalar-tail order per element).

    OpenCV also evaluates its thin-prism terms (zero coefficients) and the identity tilt matrix; they
    change nothing but turn an infinite intermediate into NaN (``0 * inf``), so they are evaluated too,
    each loop in its own order: the vector loop forms ``r2 * r2`` first (``inf`` once ``r2`` passes
    1e154, and ``0 * inf`` is NaN), the scalar tail ``s2 * r2 * r2`` from the left (``0 * r2 * r2``
    stays 0 while ``r2`` is finite).
    """
    c = _coefficients(camera)
    fma = _fused_multiply_add
    r2 = x * x + y * y
    xd_v, yd_v = _distort_vector_order(x, y, c, fma)
    xd_v, yd_v = fma(0.0, r2, fma(0.0, r2 * r2, xd_v)), fma(0.0, r2, fma(0.0, r2 * r2, yd_v))
    xd_s, yd_s = _distort_scalar_order(x, y, c, fma)
    xd_s, yd_s = fma(0.0 * r2, r2, fma(0.0, r2, xd_s)), fma(0.0 * r2, r2, fma(0.0, r2, yd_s))
    xd, yd = torch.where(in_tail, xd_s, xd_v), torch.where(in_tail, yd_s, yd_v)
    tilt_x = fma(1.0, xd, fma(0.0, yd, 0.0))
    tilt_y = fma(0.0, xd, fma(1.0, yd, 0.0))
    tilt_z = fma(0.0, xd, fma(0.0, yd, 1.0))
    inv_z = torch.where(tilt_z == 0, torch.ones_like(tilt_z), 1.0 / tilt_z)
    return fma(camera.fx * inv_z, tilt_x, camera.cx), fma(camera.fy * inv_z, tilt_y, camera.cy)


# ----------------------------------------------------------------------------- matrices
def _matrix_values(matrix: Any, name: str) -> tuple[float, ...]:
    """Nine finite Python floats from a (3, 3) array, tensor or nested list."""
    if isinstance(matrix, torch.Tensor):
        matrix = matrix.detach().cpu().double().numpy()
    try:
        values = np.asarray(matrix, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a 3 x 3 matrix, got {type(matrix).__name__}") from None
    if values.shape != (3, 3):
        raise ValueError(f"{name} must have shape (3, 3), got {values.shape}")
    if not np.isfinite(values).all():
        raise ValueError(f"{name} holds NaN or infinite values")
    return tuple(float(v) for v in values.ravel())


def _determinant3x3(m: Sequence[Any]) -> Any:
    """OpenCV's ``det3``: expansion along the first row."""
    return (m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6])
            + m[2] * (m[3] * m[7] - m[4] * m[6]))


def _inverse3x3(m: Sequence[Any]) -> list[Any]:
    """``cv::invert(M, DECOMP_LU)`` for 3 x 3: adjugate times the rounded reciprocal of the determinant."""
    d = 1.0 / _determinant3x3(m)
    return [(m[4] * m[8] - m[5] * m[7]) * d, (m[2] * m[7] - m[1] * m[8]) * d, (m[1] * m[5] - m[2] * m[4]) * d,
            (m[5] * m[6] - m[3] * m[8]) * d, (m[0] * m[8] - m[2] * m[6]) * d, (m[2] * m[3] - m[0] * m[5]) * d,
            (m[3] * m[7] - m[4] * m[6]) * d, (m[1] * m[6] - m[0] * m[7]) * d, (m[0] * m[4] - m[1] * m[3]) * d]


def _new_matrix(camera: CameraModel, new_camera_matrix: Any) -> tuple[float, ...]:
    values = _matrix_values(camera.K if new_camera_matrix is None else new_camera_matrix, "new_camera_matrix")
    if _determinant3x3(values) == 0:
        raise ValueError("new_camera_matrix is singular (determinant 0)")
    return values


def _check_size(size: Any, camera: CameraModel) -> tuple[int, int]:
    if size is None:
        if camera.size is None:
            raise CameraError(f"camera {camera.name or '(unnamed)'} has no size: give size=(width, height)")
        return camera.size
    if (not isinstance(size, (tuple, list)) or len(size) != 2
            or not all(isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s > 0 for s in size)):
        raise ValueError(f"size must be (width, height) with positive integers, got {size!r}")
    return int(size[0]), int(size[1])


# ----------------------------------------------------------------------------- OpenCV's map
def _opencv_source_positions(camera: CameraModel, new_k: tuple[float, ...], width: int, height: int, *,
                             striped: bool, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """Float64 ``(H, W)`` source positions exactly as OpenCV's AVX2 ``initUndistortRectifyMap`` computes them.

    ``striped=True`` reproduces the maps inside ``cv2.undistort`` (stripes of ``4096 // width`` rows whose
    new camera matrix has its ``cy`` lowered by the stripe's first row).
    """
    f64 = dict(dtype=torch.float64, device=device)
    coeffs = _coefficients(camera)
    fx, fy, u0, v0 = camera.fx, camera.fy, camera.cx, camera.cy
    rows = torch.arange(height, **f64)
    if striped:
        stripe = min(max(1, _STRIPE_PIXELS // width), height)
        first_row = torch.div(rows, stripe, rounding_mode="floor") * stripe
    else:
        first_row = torch.zeros_like(rows)
    local_row = rows - first_row
    matrix: list[Any] = [torch.full((height,), v, **f64) for v in new_k]
    matrix[5] = new_k[5] - first_row
    ir = _inverse3x3(matrix)
    row_x = _fused_multiply_add(local_row, ir[1], ir[2])
    row_y = _fused_multiply_add(local_row, ir[4], ir[5])
    row_w = _fused_multiply_add(local_row, ir[7], ir[8])

    # Per-row accumulators, advanced by repeated addition like the C++ loop: 8 columns per vector
    # iteration (lane k adds k * ir[0] to the block's start), then one column at a time in the tail.
    blocks = width // _VECTOR_COLUMNS
    vector_cols = blocks * _VECTOR_COLUMNS
    tail_cols = width - vector_cols
    starts = torch.empty((3, height, blocks), **f64)
    acc = torch.stack([row_x, row_y, row_w])
    step = torch.stack([ir[0], ir[3], ir[6]])
    for b in range(blocks):
        starts[:, :, b] = acc
        acc = acc + _VECTOR_COLUMNS * step
    tail = torch.empty((3, height, tail_cols), **f64)
    for t in range(tail_cols):
        tail[:, :, t] = acc
        acc = acc + step
    lanes = step[:, :, None] * torch.arange(_VECTOR_COLUMNS, **f64)  # (3, H, 8)

    map_x = torch.empty((height, width), **f64)
    map_y = torch.empty((height, width), **f64)
    chunk = max(1, _CHUNK_PIXELS.get(device.type, 1 << 22) // width)
    for r0 in range(0, height, chunk):
        r1 = min(height, r0 + chunk)
        vx = starts[:, r0:r1, :, None] + lanes[:, r0:r1, None, :]  # (3, n, blocks, 8)
        inv_w = 1.0 / vx[2]
        x = torch.cat([(vx[0] * inv_w).reshape(r1 - r0, vector_cols), tail[0, r0:r1] * (1.0 / tail[2, r0:r1])], 1)
        y = torch.cat([(vx[1] * inv_w).reshape(r1 - r0, vector_cols), tail[1, r0:r1] * (1.0 / tail[2, r0:r1])], 1)
        xd, yd = _distort_vector_order(x, y, coeffs)
        u = fx * xd + u0
        v = fy * yd + v0
        # Redo exactly: positions whose 1/32-px rounding could depend on the evaluation order (plain and
        # fused evaluation differ by a few ulps, ~1e-12 px, far inside the margin), and positions beyond
        # int32 or with overflowing r^4, where OpenCV's exact sequence decides between saturation and NaN.
        u32, v32 = u * _INTER_TAB_SIZE, v * _INTER_TAB_SIZE
        redo = ((_distance_to_half(u32) <= _TIE_MARGIN * (1.0 + u32.abs()))
                | (_distance_to_half(v32) <= _TIE_MARGIN * (1.0 + v32.abs()))
                | ~(u32.abs() < 2.0**31) | ~(v32.abs() < 2.0**31) | ~(x.abs() < 1e76) | ~(y.abs() < 1e76))
        idx = redo.nonzero(as_tuple=True)
        if idx[0].numel():
            u[idx], v[idx] = _opencv_pixels_fused(x[idx], y[idx], camera, idx[1] >= vector_cols)
        map_x[r0:r1] = u
        map_y[r0:r1] = v
    return map_x, map_y


def _distance_to_half(t: torch.Tensor) -> torch.Tensor:
    """Distance of ``t`` to the nearest half-integer (the ties of rounding to integers)."""
    return 0.5 - (t - torch.round(t)).abs()


def _quantize(position: torch.Tensor) -> torch.Tensor:
    """``cvRound(32 * position)`` as int64: half to even; beyond int32 and NaN as the installed OpenCV
    converts them (saturated, NaN to ``INT32_MAX``, in OpenCV 5; all ``INT32_MIN`` in 4.x)."""
    scaled = torch.round(position.double() * _INTER_TAB_SIZE)
    beyond = torch.isnan(scaled) | (scaled > INT32_MAX) | (scaled < INT32_MIN)
    if bool(beyond.any()):
        if overflow_gives_int_min():  # OpenCV 4.x: every one of them INT32_MIN
            scaled = torch.where(beyond, torch.full_like(scaled, INT32_MIN), scaled)
        else:  # OpenCV 5 saturates (the clamp below), NaN to INT32_MAX
            scaled = torch.where(torch.isnan(scaled), torch.full_like(scaled, INT32_MAX), scaled)
    return scaled.clamp(INT32_MIN, INT32_MAX).to(torch.int64)


def _to_int16(value: torch.Tensor, wrap: torch.Tensor | None) -> torch.Tensor:
    """Saturate to int16 (vector stores), or wrap modulo 2**16 where ``wrap`` (scalar ``(short)`` casts)."""
    saturated = value.clamp(-(2**15), 2**15 - 1)
    if wrap is None:
        return saturated
    return torch.where(wrap, ((value + 2**15) & 0xFFFF) - 2**15, saturated)


@dataclasses.dataclass(frozen=True)
class _FixedPointPlan:
    """Per output pixel: where the four taps are in the flat source and how to weigh them."""

    index: torch.Tensor  # (H_out * W_out,) int32: flat index of the top-left tap (may be -W-1 at the border)
    code: torch.Tensor  # (H_out * W_out,) int16: 1/32 fractions a (y), b (x) and which taps are inside
    out_height: int
    out_width: int
    src_height: int
    src_width: int


_TAP_BITS = 10  # bits 10..13 of the code: taps (0,0), (0,1), (1,0), (1,1) inside the source


def _fixed_point_plan(map_x: torch.Tensor, map_y: torch.Tensor, src_height: int, src_width: int, *,
                      wrap_from_column: int | None = None) -> _FixedPointPlan:
    """OpenCV's CV_16SC2 + CV_16UC1 map (``convertMaps``), turned into gather indices and tap codes.

    Columns from ``wrap_from_column`` on wrap their int16 pixel part instead of saturating (the scalar
    tail of OpenCV's map loop). Taps outside the source are flagged off: they count as 0
    (``BORDER_CONSTANT``), and a pixel with no tap inside is 0.
    """
    out_height, out_width = map_x.shape
    device = map_x.device
    index = torch.empty((out_height, out_width), dtype=torch.int32, device=device)
    code = torch.empty((out_height, out_width), dtype=torch.int16, device=device)
    wrap = None
    if wrap_from_column is not None and wrap_from_column < out_width:
        wrap = torch.arange(out_width, device=device) >= wrap_from_column
    chunk = max(1, _CHUNK_PIXELS.get(device.type, 1 << 22) // out_width)
    for r0 in range(0, out_height, chunk):
        rows = slice(r0, min(out_height, r0 + chunk))
        iu, iv = _quantize(map_x[rows]), _quantize(map_y[rows])
        sx = _to_int16(iu >> _INTER_BITS, wrap)
        sy = _to_int16(iv >> _INTER_BITS, wrap)
        col0, col1 = (sx >= 0) & (sx < src_width), (sx >= -1) & (sx < src_width - 1)
        row0, row1 = (sy >= 0) & (sy < src_height), (sy >= -1) & (sy < src_height - 1)
        taps = ((row0 & col0).long() | (row0 & col1).long() << 1 | (row1 & col0).long() << 2
                | (row1 & col1).long() << 3)
        index[rows] = torch.where(taps > 0, sy * src_width + sx, torch.zeros_like(sx))
        code[rows] = ((iv & (_INTER_TAB_SIZE - 1)) * _INTER_TAB_SIZE + (iu & (_INTER_TAB_SIZE - 1))
                      | (taps << _TAP_BITS))
    return _FixedPointPlan(index.reshape(-1), code.reshape(-1), out_height, out_width, src_height, src_width)


def _bilinear_fixed_point(source: torch.Tensor, index: torch.Tensor, code: torch.Tensor, width: int,
                          out_dtype: torch.dtype) -> torch.Tensor:
    """``(B, H*W)`` 8-bit sources -> ``(B, N)`` results of OpenCV's fixed-point bilinear, in ``out_dtype``.

    OpenCV's weight for the taps ``(0,0), (0,1), (1,0), (1,1)`` at fractions ``(a, b)`` (in 1/32) is
    ``32 * [(32-a)(32-b), (32-a) b, a (32-b), a b]``, whose sum is ``2**15``; entry ``(0, 0)`` saturates to
    ``(32767, 0, 0, 1)``, which gives the same results. So ``(sum + 2**14) >> 15`` equals the sum with
    weights in 1/32 units, ``(s + 2**9) >> 10``: every intermediate fits int32 exactly.
    """
    base = index.long()
    code = code.int()
    a = (code >> _INTER_BITS) & (_INTER_TAB_SIZE - 1)
    b = code & (_INTER_TAB_SIZE - 1)
    last = source.shape[1] - 1

    def tap(offset: int, bit: int) -> torch.Tensor:
        value = source[:, (base + offset).clamp(0, last)].int()
        return value * ((code >> (_TAP_BITS + bit)) & 1)

    top = tap(0, 0) * (_INTER_TAB_SIZE - b) + tap(1, 1) * b
    bottom = tap(width, 2) * (_INTER_TAB_SIZE - b) + tap(width + 1, 3) * b
    return ((top * (_INTER_TAB_SIZE - a) + bottom * a + (1 << 9)) >> 10).to(out_dtype)


_compiled_kernel: Callable | None = None
_compile_failed = False
_compile_lock = threading.Lock()


def _run_fixed_point(source: torch.Tensor, plan: _FixedPointPlan, out_dtype: torch.dtype,
                     compile: bool | None) -> torch.Tensor:
    """The gather-and-blend kernel: ``compile=None`` takes the C++ loop (``csrc/remap.cpp``) for uint8
    sources on a CPU where it builds, else ``torch.compile``'s kernel for large images; ``True``
    and ``False`` ask for the compiled and the eager tensor kernel."""
    global _compiled_kernel, _compile_failed
    if (compile is None and source.device.type == "cpu" and source.dtype == torch.uint8
            and out_dtype in (torch.uint8, torch.float32) and native_available("remap")):
        # one pass that reads the plan once for the whole batch, where the tensor kernel
        # gathers each tap of each image as a full-size temporary
        out = torch.empty((source.shape[0], plan.index.numel()), dtype=out_dtype)
        native_module("remap").remap_fixed_point(source.contiguous().numpy(), plan.index.numpy(), plan.code.numpy(),
                                                 plan.src_width, out.numpy(), torch.get_num_threads())
        return out
    args = (source, plan.index, plan.code, plan.src_width, out_dtype)
    use_compiled = compile if compile is not None else plan.index.numel() >= 1 << 20
    if use_compiled and not _compile_failed:
        with _compile_lock:
            if _compiled_kernel is None:
                _compiled_kernel = torch.compile(_bilinear_fixed_point, dynamic=True)
        try:
            return _compiled_kernel(*args)
        except Exception:  # no working compiler here: stay eager from now on
            if compile:
                raise
            _compile_failed = True
    # Eager: in chunks of pixels, so that the temporaries stay small.
    out = torch.empty((source.shape[0], plan.index.numel()), dtype=out_dtype, device=source.device)
    step = _CHUNK_PIXELS.get(source.device.type, 1 << 22)
    for i in range(0, plan.index.numel(), step):
        out[:, i:i + step] = _bilinear_fixed_point(source, plan.index[i:i + step], plan.code[i:i + step],
                                                   plan.src_width, out_dtype)
    return out


def _remap_exact_with_plan(image: torch.Tensor, plan: _FixedPointPlan, out_dtype: torch.dtype,
                           compile: bool | None) -> torch.Tensor:
    """Exact remap of ``(B, 1, H, W)`` 8-bit values, read in place (no padded copy)."""
    batch = image.shape[0]
    out = _run_fixed_point(image.reshape(batch, -1), plan, out_dtype, compile)
    return out.reshape(batch, 1, plan.out_height, plan.out_width)


# ----------------------------------------------------------------------------- cache
_cache: "collections.OrderedDict[tuple, Any]" = collections.OrderedDict()
_cache_lock = threading.Lock()


def _cached(key: tuple, build: Callable[[], Any]) -> Any:
    with _cache_lock:
        if key in _cache:
            _cache.move_to_end(key)
            return _cache[key]
    value = build()
    with _cache_lock:
        _cache[key] = value
        while len(_cache) > _CACHE_SIZE:
            _cache.popitem(last=False)
    return value


def clear_undistort_cache() -> None:
    """Forget the cached maps and remap plans (they hold a few hundred MB at 4000 x 3000)."""
    with _cache_lock:
        _cache.clear()


def _camera_key(camera: CameraModel) -> tuple:
    return (camera.fx, camera.fy, camera.cx, camera.cy) + _coefficients(camera)


def _maps_cached(camera: CameraModel, new_k: tuple[float, ...], width: int, height: int, striped: bool,
                 device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    key = ("maps", _camera_key(camera), new_k, width, height, striped, str(device))
    return _cached(key, lambda: _opencv_source_positions(camera, new_k, width, height, striped=striped,
                                                         device=device))


def _plan_cached(camera: CameraModel, new_k: tuple[float, ...], width: int, height: int,
                 device: torch.device) -> _FixedPointPlan:
    key = ("plan", _camera_key(camera), new_k, width, height, str(device))

    def build() -> _FixedPointPlan:
        map_x, map_y = _maps_cached(camera, new_k, width, height, True, device)
        return _fixed_point_plan(map_x, map_y, height, width,
                                 wrap_from_column=(width // _VECTOR_COLUMNS) * _VECTOR_COLUMNS)

    return _cached(key, build)


# ----------------------------------------------------------------------------- public: maps and remaps
def undistort_maps(camera: CameraModel, *, new_camera_matrix: Any = None, size: tuple[int, int] | None = None,
                   device: torch.device | str | None = None, striped: bool = True
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """Source positions in the raw image for every pixel of the undistorted one, as OpenCV computes them.

    Args:
        camera: intrinsics and distortion of the raw image, used as they are (not rescaled to ``size``).
        new_camera_matrix: the undistorted image's camera matrix ``(3, 3)``; ``None`` keeps ``camera.K``
            (``cv2.undistort``'s default; ``cv2.initUndistortRectifyMap`` would centre the principal point).
        size: output ``(width, height)``; defaults to the camera's size.
        device: where the maps live (default CPU).
        striped: ``True`` gives the maps inside ``cv2.undistort``, ``False`` those of
            ``cv2.initUndistortRectifyMap(K, D, None, new_camera_matrix, size, m1type)``; they differ only in
            the last float64 bit, which can flip a 1/32-pixel rounding at exact ties.

    Returns:
        ``(map_x, map_y)``, float64 tensors of shape ``(H, W)``: pixel ``(u, v)`` of the undistorted image
        takes the raw image's value at ``(map_x[v, u], map_y[v, u])``. Computed once per camera, matrix,
        size, device and ``striped`` (an LRU cache); the returned tensors are copies.

    Example:
        >>> cam = CameraModel.preset("C1").for_image(160, 120)
        >>> map_x, map_y = undistort_maps(cam)
        >>> map_x.shape, map_x.dtype
        (torch.Size([120, 160]), torch.float64)
    """
    if not isinstance(camera, CameraModel):
        raise TypeError(f"camera must be a CameraModel, got {type(camera).__name__}")
    width, height = _check_size(size, camera)
    new_k = _new_matrix(camera, new_camera_matrix)
    device = torch.device(device) if device is not None else torch.device("cpu")
    map_x, map_y = _maps_cached(camera, new_k, width, height, bool(striped), device)
    return map_x.clone(), map_y.clone()


def _check_maps(map_x: Any, map_y: Any) -> None:
    for name, m in (("map_x", map_x), ("map_y", map_y)):
        if not isinstance(m, torch.Tensor):
            raise TypeError(f"{name} must be a torch.Tensor of shape (H, W), got {type(m).__name__}")
        if m.dim() != 2 or m.numel() == 0:
            raise ValueError(f"{name} must be a non-empty (H, W) tensor, got shape {tuple(m.shape)}")
        if not m.is_floating_point():
            raise TypeError(f"{name} must be a floating tensor, got {m.dtype}")
    if map_x.shape != map_y.shape:
        raise ValueError(f"map_x and map_y must have the same shape, got {tuple(map_x.shape)} and {tuple(map_y.shape)}")


def _output_dtype(image: torch.Tensor, dtype: torch.dtype | None = None, *, exact: bool = True) -> torch.dtype:
    """The requested output dtype, else float32 or the input's float dtype."""
    if dtype is None:
        return image.dtype if image.is_floating_point() else torch.float32
    if not isinstance(dtype, torch.dtype):
        raise TypeError(f"dtype must be a torch.dtype, got {type(dtype).__name__}")
    if dtype == torch.bool or dtype.is_complex or dtype == torch.int8 or (not exact and not dtype.is_floating_point):
        kind = "a floating dtype" if not exact else "a dtype holding 0..255"
        raise ValueError(f"dtype must be {kind}, got {dtype}")
    return dtype


def remap_bilinear_exact(image: torch.Tensor, map_x: torch.Tensor, map_y: torch.Tensor, *,
                         dtype: torch.dtype | None = None, compile: bool | None = None) -> torch.Tensor:
    """OpenCV's fixed-point bilinear remap of 8-bit images with zero border.

    Equals ``cv2.remap(src, *cv2.convertMaps(map_x, map_y, cv2.CV_16SC2), cv2.INTER_LINEAR,
    borderMode=cv2.BORDER_CONSTANT)``: positions rounded to 1/32 pixel (half to even), weights on a
    ``2**15`` scale, taps outside the image count as 0. (``cv2.remap`` with float maps takes another,
    unquantised path in OpenCV 5; ``cv2.undistort`` uses this one.)

    Args:
        image: ``(B, 1, H, W)`` 8-bit values (uint8 or integer-valued float).
        map_x, map_y: ``(H_out, W_out)`` float source positions (pixel centres at integers); NaN counts as
            outside.
        dtype: output dtype; default float32, or the input's float dtype. ``torch.uint8`` skips the float
            output (4x less memory to write at 4000 x 3000).
        compile: ``None``: on a CPU, wirenet's C++ loop for uint8 images and a uint8 or float32 output
            (``csrc/remap.cpp``; ``WIRENET_NATIVE=0`` turns it off), else the ``torch.compile``d kernel for
            outputs of a megapixel or more, falling back to eager when no compiler works. ``True``: the
            compiled kernel; ``False``: the eager tensor kernel. All give the same values.

    Returns:
        ``(B, 1, H_out, W_out)`` tensor of exact 8-bit results in ``dtype``.

    Example:
        >>> img = torch.arange(12, dtype=torch.uint8).reshape(1, 1, 3, 4)
        >>> mx = torch.tensor([[0.5, 3.0]]); my = torch.tensor([[1.0, 2.0]])
        >>> remap_bilinear_exact(img, mx, my)  # 4.5 rounds half up
        tensor([[[[ 5., 11.]]]])
    """
    check_image_batch(image, "image")
    check_8bit_values(image, "image")
    _check_maps(map_x, map_y)
    _, _, height, width = image.shape
    out_dtype = _output_dtype(image, dtype)
    plan = _fixed_point_plan(map_x.to(image.device), map_y.to(image.device), height, width)
    return _remap_exact_with_plan(image, plan, out_dtype, compile)


def remap_bilinear(image: torch.Tensor, map_x: torch.Tensor, map_y: torch.Tensor) -> torch.Tensor:
    """Differentiable bilinear remap with zero border (no quantisation): the float counterpart.

    Taps outside the image count as 0, like OpenCV's ``BORDER_CONSTANT``; gradients flow to the image and
    to the maps (hence to whatever computed them, e.g. distortion coefficients).

    Args:
        image: ``(B, 1, H, W)`` on the 0-255 scale (any real dtype; integer input is sampled as float32).
        map_x, map_y: ``(H_out, W_out)`` finite float source positions.

    Returns:
        ``(B, 1, H_out, W_out)`` in the image's float dtype (float32 for integer input).

    Example:
        >>> img = torch.tensor([[[[0.0, 10.0]]]])
        >>> remap_bilinear(img, torch.tensor([[0.25]]), torch.tensor([[0.0]]))
        tensor([[[[2.5000]]]])
    """
    check_image_batch(image, "image")
    _check_maps(map_x, map_y)
    if not (bool(torch.isfinite(map_x).all()) and bool(torch.isfinite(map_y).all())):
        raise ValueError("map_x and map_y must be finite in the float remap")
    dtype = _output_dtype(image)
    batch, _, height, width = image.shape
    pad = 2  # a tap index clamped to [-2, W] then reads zeros whenever the true taps are outside
    padded = F.pad(image.to(dtype)[:, 0], (pad, pad, pad, pad)).reshape(batch, -1)
    padded_width = width + 2 * pad
    map_x = map_x.to(image.device)
    map_y = map_y.to(image.device)
    x0 = torch.floor(map_x.detach())
    y0 = torch.floor(map_y.detach())
    wx = (map_x - x0).to(dtype).reshape(-1)
    wy = (map_y - y0).to(dtype).reshape(-1)
    cx = x0.clamp(-pad, width).long() + pad
    cy = y0.clamp(-pad, height).long() + pad
    index = (cy * padded_width + cx).reshape(-1)
    top = padded[:, index] * (1 - wx) + padded[:, index + 1] * wx
    bottom = padded[:, index + padded_width] * (1 - wx) + padded[:, index + padded_width + 1] * wx
    out = top * (1 - wy) + bottom * wy
    return out.reshape(batch, 1, *map_x.shape)


# ----------------------------------------------------------------------------- public: undistort
def _check_dist_coeffs(dist_coeffs: Any) -> torch.Tensor:
    if not isinstance(dist_coeffs, torch.Tensor):
        raise TypeError(f"dist_coeffs must be a torch.Tensor [k1, k2, p1, p2, k3, k4, k5, k6], "
                        f"got {type(dist_coeffs).__name__}")
    if dist_coeffs.dim() != 1 or dist_coeffs.numel() not in (4, 5, 8):
        raise ValueError(f"dist_coeffs must be a 1-D tensor of 4, 5 or 8 OpenCV coefficients "
                         f"[k1, k2, p1, p2(, k3(, k4, k5, k6))], got shape {tuple(dist_coeffs.shape)}")
    if not dist_coeffs.is_floating_point() or not bool(torch.isfinite(dist_coeffs).all()):
        raise ValueError("dist_coeffs must be a finite floating tensor")
    return F.pad(dist_coeffs, (0, 8 - dist_coeffs.numel()))


def _camera_with(camera: CameraModel, coeffs: torch.Tensor) -> CameraModel:
    values = [float(v) for v in coeffs.detach().cpu().double()]
    return dataclasses.replace(camera, **dict(zip(("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"), values)))


def _differentiable_maps(camera: CameraModel, coeffs: torch.Tensor, new_k: tuple[float, ...], width: int,
                         height: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """Source positions from coefficient tensors (plain float64, autograd through the coefficients)."""
    coeffs = coeffs.to(device=device, dtype=torch.float64)
    ir = _inverse3x3(new_k)
    u = torch.arange(width, dtype=torch.float64, device=device)[None, :]
    v = torch.arange(height, dtype=torch.float64, device=device)[:, None]
    w = ir[6] * u + ir[7] * v + ir[8]
    x = (ir[0] * u + ir[1] * v + ir[2]) / w
    y = (ir[3] * u + ir[4] * v + ir[5]) / w
    xd, yd = _distort_vector_order(x, y, tuple(coeffs.unbind()))
    return camera.fx * xd + camera.cx, camera.fy * yd + camera.cy


def undistort(image: torch.Tensor, camera: CameraModel, *, new_camera_matrix: Any = None, exact: bool = True,
              dist_coeffs: torch.Tensor | None = None, dtype: torch.dtype | None = None,
              compile: bool | None = None) -> torch.Tensor:
    """Undistort a batch of images; in exact mode bit for bit ``cv2.undistort(src, K, D, None, K_new)``.

    Args:
        image: ``(B, 1, H, W)`` on the 0-255 scale; exact mode needs 8-bit values (uint8 or integer floats).
        camera: the raw images' camera, matched to the image by ``camera.for_image(W, H)`` (scaled when
            the aspect ratio agrees, refused otherwise).
        new_camera_matrix: ``(3, 3)`` camera matrix of the output, relative to the image size; default
            the (matched) camera's K, as in ``cv2.undistort``.
        exact: ``True``: OpenCV's fixed-point result, with gradients through the float mode
            (straight-through). ``False``: the float mode only, bilinear sampling at unquantised positions.
        dist_coeffs: optional tensor ``[k1, k2, p1, p2(, k3(, k4, k5, k6))]`` replacing the camera's
            coefficients; gradients flow into it through the float maps (the exact forward uses its
            current values, computing and caching their maps).
        dtype: output dtype; default float32, or the input's float dtype. Exact mode also takes integer
            dtypes such as ``torch.uint8`` (no gradient then); the float mode needs a floating one.
        compile: passed to the exact kernel (see :func:`remap_bilinear_exact`).

    Returns:
        ``(B, 1, H, W)`` tensor in ``dtype``. In exact mode the values are OpenCV's 8-bit results, so
        ``out.to(torch.uint8)`` equals ``cv2.undistort`` for each image.

    Notes:
        The float mode differs from the exact one by the 1/32-pixel quantisation of positions and the final
        rounding: at most ``0.5 + (|dI/dx| + |dI/dy|) / 64`` grey levels for local gradient ``dI``.

    Example:
        >>> cam = CameraModel.preset("C2")
        >>> img = torch.randint(0, 256, (2, 1, 150, 200), dtype=torch.uint8)
        >>> undistort(img, cam).shape
        torch.Size([2, 1, 150, 200])
    """
    check_image_batch(image, "image")
    if not isinstance(camera, CameraModel):
        raise TypeError(f"camera must be a CameraModel, got {type(camera).__name__}")
    if exact:
        check_8bit_values(image, "image")
    out_dtype = _output_dtype(image, dtype, exact=exact)
    _, _, height, width = image.shape
    camera = camera.for_image(width, height)
    new_k = _new_matrix(camera, new_camera_matrix)
    device = image.device
    coeffs = None if dist_coeffs is None else _check_dist_coeffs(dist_coeffs)
    if coeffs is not None:
        camera = _camera_with(camera, coeffs)

    def soft() -> torch.Tensor:
        if coeffs is not None and coeffs.requires_grad and torch.is_grad_enabled():
            map_x, map_y = _differentiable_maps(camera, coeffs, new_k, width, height, device)
        else:
            map_x, map_y = _maps_cached(camera, new_k, width, height, True, device)
        return remap_bilinear(image, map_x, map_y).to(out_dtype)

    if not exact:
        return soft()
    plan = _plan_cached(camera, new_k, width, height, device)
    out = _remap_exact_with_plan(image, plan, out_dtype, compile)
    needs_grad = torch.is_grad_enabled() and (image.requires_grad or (coeffs is not None and coeffs.requires_grad))
    if needs_grad and out_dtype.is_floating_point:
        surrogate = soft()
        out = surrogate + (out - surrogate).detach()
    return out


class Undistort(nn.Module):
    """Undistortion with a fixed camera; optionally learnable distortion coefficients.

    Args:
        camera: the raw images' camera (matched to each batch's size by ``camera.for_image``).
        new_camera_matrix: ``(3, 3)`` output camera matrix, default the camera's own.
        exact: OpenCV's fixed-point forward (``True``) or the float mode.
        learn_distortion: hold ``[k1, k2, p1, p2, k3, k4, k5, k6]`` as a float64 ``nn.Parameter``
            ``dist_coeffs`` that receives gradients through the float maps.

    Example:
        >>> layer = Undistort(CameraModel.preset("C3"))
        >>> layer(torch.zeros(1, 1, 30, 40)).shape
        torch.Size([1, 1, 30, 40])
    """

    def __init__(self, camera: CameraModel, *, new_camera_matrix: Any = None, exact: bool = True,
                 learn_distortion: bool = False) -> None:
        super().__init__()
        if not isinstance(camera, CameraModel):
            raise TypeError(f"camera must be a CameraModel, got {type(camera).__name__}")
        self.camera = camera
        self.new_camera_matrix = None if new_camera_matrix is None else np.array(
            _matrix_values(new_camera_matrix, "new_camera_matrix")).reshape(3, 3)
        self.exact = exact
        self.dist_coeffs = (nn.Parameter(torch.tensor(camera.dist_coeffs, dtype=torch.float64))
                            if learn_distortion else None)

    def forward(self, image: torch.Tensor, *, dtype: torch.dtype | None = None) -> torch.Tensor:
        """``dtype``: as in :func:`undistort` (``torch.uint8`` for 8-bit output without gradients)."""
        return undistort(image, self.camera, new_camera_matrix=self.new_camera_matrix, exact=self.exact,
                         dist_coeffs=self.dist_coeffs, dtype=dtype)

    def extra_repr(self) -> str:
        return (f"camera={self.camera.name or '(unnamed)'}, exact={self.exact}, "
                f"learn_distortion={self.dist_coeffs is not None}")


# ----------------------------------------------------------------------------- public: points
def _check_points(points: Any) -> torch.Tensor:
    if not isinstance(points, torch.Tensor):
        raise TypeError(f"points must be a torch.Tensor of shape (N, 2) or (B, N, 2), got {type(points).__name__}")
    if points.dim() not in (2, 3) or points.shape[-1] != 2:
        raise ValueError(f"points must have shape (N, 2) or (B, N, 2), got {tuple(points.shape)}")
    if not points.is_floating_point():
        raise TypeError(f"points must be a floating tensor, got {points.dtype}")
    if not bool(torch.isfinite(points).all()):
        raise ValueError("points hold NaN or infinite values")
    return points


def _apply_matrix(m: Sequence[float], x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(x, y) -> M . (x, y, 1)`` dehomogenised, in OpenCV's order (``undistortPoints``' final step)."""
    inv_w = 1.0 / (m[6] * x + m[7] * y + m[8])
    return (m[0] * x + m[1] * y + m[2]) * inv_w, (m[3] * x + m[4] * y + m[5]) * inv_w


def undistort_points(points: torch.Tensor, camera: CameraModel, *, new_camera_matrix: Any = None,
                     method: str = "newton", iterations: int | None = None,
                     normalized: bool = False) -> torch.Tensor:
    """Raw (distorted) pixel coordinates -> undistorted coordinates.

    Args:
        points: ``(N, 2)`` or ``(B, N, 2)`` float tensor of ``(x, y)`` pixels of the raw image.
        camera: the raw image's camera (its K as it is).
        new_camera_matrix: camera matrix of the result, default ``camera.K``.
        method: ``"newton"`` (default): Newton's method on the distortion model, accurate to ~1e-9 px.
            ``"opencv"``: ``cv2.undistortPoints``' fixed-point iteration (5 steps by default, as its default
            criteria; tenths of a pixel off in strongly distorted corners), reproduced to ~1e-12 px.
        iterations: number of steps (default 5 for ``"opencv"``; for ``"newton"`` at most 20, stopping once
            converged).
        normalized: return normalised coordinates (``cv2.undistortPoints`` without ``P``) instead of pixels.

    Returns:
        Tensor of the input's shape and dtype (computed in float64).

    Example:
        >>> cam = CameraModel.preset("C1")
        >>> pts = torch.tensor([[100.0, 200.0], [1988.85, 1469.96]], dtype=torch.float64)
        >>> undistort_points(pts, cam)[1]
        tensor([1988.8500, 1469.9600], dtype=torch.float64)
    """
    points = _check_points(points)
    if not isinstance(camera, CameraModel):
        raise TypeError(f"camera must be a CameraModel, got {type(camera).__name__}")
    if method not in ("newton", "opencv"):
        raise ValueError(f"method must be 'newton' or 'opencv', got {method!r}")
    if iterations is not None and (not isinstance(iterations, int) or isinstance(iterations, bool) or iterations < 0):
        raise ValueError(f"iterations must be a non-negative integer, got {iterations!r}")
    out_matrix = None if normalized else _new_matrix(camera, new_camera_matrix)
    pts = points.double()
    k1, k2, p1, p2, k3, k4, k5, k6 = _coefficients(camera)
    ifx, ify = 1.0 / camera.fx, 1.0 / camera.fy
    x0 = (pts[..., 0] - camera.cx) * ifx
    y0 = (pts[..., 1] - camera.cy) * ify
    x, y = x0, y0
    if method == "opencv":
        stopped = torch.zeros_like(x0, dtype=torch.bool)
        for _ in range(5 if iterations is None else iterations):
            r2 = x * x + y * y
            icdist = (1 + ((k6 * r2 + k5) * r2 + k4) * r2) / (1 + ((k3 * r2 + k2) * r2 + k1) * r2)
            # OpenCV gives up on a point whose inverse radial factor turns negative: it keeps the start.
            stop_now = (icdist < 0) & ~stopped
            delta_x = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            delta_y = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            x_next, y_next = (x0 - delta_x) * icdist, (y0 - delta_y) * icdist
            x = torch.where(stopped, x, torch.where(stop_now, x0, x_next))
            y = torch.where(stopped, y, torch.where(stop_now, y0, y_next))
            stopped = stopped | stop_now
    else:
        for _ in range(20 if iterations is None else iterations):
            r2 = x * x + y * y
            num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
            radial = num / den
            d_num = k1 + r2 * (2 * k2 + 3 * k3 * r2)
            d_den = k4 + r2 * (2 * k5 + 3 * k6 * r2)
            d_radial = (d_num * den - num * d_den) / (den * den)  # d radial / d r^2
            fx_ = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - x0
            fy_ = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - y0
            j11 = radial + 2 * x * x * d_radial + 2 * p1 * y + 6 * p2 * x
            j12 = 2 * x * y * d_radial + 2 * p1 * x + 2 * p2 * y
            j22 = radial + 2 * y * y * d_radial + 6 * p1 * y + 2 * p2 * x
            det = j11 * j22 - j12 * j12
            dx = (fx_ * j22 - fy_ * j12) / det
            dy = (fy_ * j11 - fx_ * j12) / det
            x, y = x - dx, y - dy
            if iterations is None and bool((dx.abs().max() < 1e-15) & (dy.abs().max() < 1e-15)):
                break
    if out_matrix is not None:
        x, y = _apply_matrix(out_matrix, x, y)
    return torch.stack([x, y], -1).to(points.dtype)


def distort_points(points: torch.Tensor, camera: CameraModel, *, new_camera_matrix: Any = None,
                   normalized: bool = False) -> torch.Tensor:
    """Undistorted coordinates -> raw (distorted) pixel coordinates: what the undistortion map samples.

    Args:
        points: ``(N, 2)`` or ``(B, N, 2)`` float tensor: pixels of the undistorted image (camera matrix
            ``new_camera_matrix``, default ``camera.K``), or normalised coordinates if ``normalized``.
        camera: the raw image's camera.
        new_camera_matrix: camera matrix of the undistorted input, default ``camera.K``.
        normalized: the input holds normalised coordinates.

    Returns:
        Raw-image pixel coordinates, the input's shape and dtype (float64 inside; differentiable).

    Example:
        >>> cam = CameraModel.preset("C1")
        >>> p = torch.tensor([[300.0, 400.0]], dtype=torch.float64)
        >>> torch.allclose(undistort_points(distort_points(p, cam), cam), p)
        True
    """
    points = _check_points(points)
    if not isinstance(camera, CameraModel):
        raise TypeError(f"camera must be a CameraModel, got {type(camera).__name__}")
    pts = points.double()
    x, y = pts[..., 0], pts[..., 1]
    if not normalized:
        x, y = _apply_matrix(_inverse3x3(_new_matrix(camera, new_camera_matrix)), x, y)
    xd, yd = _distort_vector_order(x, y, _coefficients(camera))
    return torch.stack([camera.fx * xd + camera.cx, camera.fy * yd + camera.cy], -1).to(points.dtype)


# ----------------------------------------------------------------------------- public: optimal new K
def _undistort_rectangles(camera: CameraModel, size: tuple[int, int], matrix: tuple[float, ...] | None):
    """OpenCV's ``getUndistortRectangles``: inner and outer rectangle ``(x, y, w, h)`` of the undistorted image.

    A 9 x 9 grid of points spanning the image goes through ``cv2.undistortPoints`` (5 fixed-point steps)
    into ``matrix``'s pixels (normalised coordinates when ``None``). The inner rectangle is bounded by
    the innermost point of each border side; the outer one by the extremes of the 32 border points
    from OpenCV 4.12 on, of all 81 points before (:mod:`wirenet.ops._opencv_version`). The two differ
    only where the distortion folds the frame, so that an interior point lands beyond the border's.
    """
    n = 9
    width, height = size
    step_x, step_y = (width - 1) / (n - 1), (height - 1) / (n - 1)
    grid = [(gx, gy) for gy in range(n) for gx in range(n)]
    pts = torch.tensor([(gx * step_x, gy * step_y) for gx, gy in grid], dtype=torch.float64)
    out = undistort_points(pts, camera, method="opencv", iterations=5, normalized=True)
    if matrix is not None:  # applied forward, as cv2 does: a singular (or NaN) matrix is no error here
        out = torch.stack(_apply_matrix([float(v) for v in matrix], out[:, 0], out[:, 1]), -1)
    out = out.tolist()
    big = float(np.finfo(np.float32).max)
    ix0, ix1, iy0, iy1 = -big, big, -big, big
    ox0, ox1, oy0, oy1 = big, -big, big, -big
    border_only = outer_rectangle_from_border()
    for (gx, gy), (px, py) in zip(grid, out):
        if not border_only or gx in (0, n - 1) or gy in (0, n - 1):
            ox0, ox1, oy0, oy1 = min(ox0, px), max(ox1, px), min(oy0, py), max(oy1, py)
        if gx == 0:
            ix0 = max(ix0, px)
        if gx == n - 1:
            ix1 = min(ix1, px)
        if gy == 0:
            iy0 = max(iy0, py)
        if gy == n - 1:
            iy1 = min(iy1, py)
    return (ix0, iy0, ix1 - ix0, iy1 - iy0), (ox0, oy0, ox1 - ox0, oy1 - oy0)


def _float64_rectangles(camera: CameraModel, size: tuple[int, int], matrix: tuple[Any, ...] | None):
    """:func:`_undistort_rectangles` in NumPy float64 scalars, which divide by 0 as C++ does."""
    return tuple(tuple(np.float64(v) for v in rect) for rect in _undistort_rectangles(camera, size, matrix))


def _intersect(rect: tuple[int, int, int, int], width: int, height: int) -> tuple[int, int, int, int]:
    """``cv::Rect &= Rect(0, 0, width, height)``: an empty intersection is ``(0, 0, 0, 0)``."""
    x, y, w, h = rect
    x1, y1 = max(x, 0), max(y, 0)
    w1, h1 = min(x + w, width) - x1, min(y + h, height) - y1
    return (x1, y1, w1, h1) if w1 > 0 and h1 > 0 and w > 0 and h > 0 else (0, 0, 0, 0)


def _to_int(value: float, rounding: Callable[[float], Any]) -> int:
    """``cvRound`` / ``cvCeil`` / ``cvFloor`` into int32: non-finite values give ``INT32_MIN``; finite ones
    beyond int32 saturate (OpenCV 5) or give ``INT32_MIN`` (4.x; :mod:`wirenet.ops._opencv_version`)."""
    if not math.isfinite(value):
        return INT32_MIN
    result = int(rounding(value))
    if INT32_MIN <= result <= INT32_MAX:
        return result
    return INT32_MIN if overflow_gives_int_min() or result < 0 else INT32_MAX


def get_optimal_new_camera_matrix(camera: CameraModel, alpha: float, *, new_size: tuple[int, int] | None = None,
                                  center_principal_point: bool = False
                                  ) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """``cv2.getOptimalNewCameraMatrix(K, D, size, alpha, new_size, center_principal_point)``.

    Args:
        camera: the raw images' camera; must have a size (the image size).
        alpha: 0 keeps only valid pixels (the inner rectangle of the undistorted border fills the output),
            1 keeps every source pixel (the outer rectangle), values between interpolate.
        new_size: output ``(width, height)``, default the camera's size.
        center_principal_point: put the principal point at the output's centre (one scale for both axes).

    Returns:
        ``(K_new, roi)``: float64 ``(3, 3)`` numpy matrix and ``(x, y, w, h)`` of the all-valid region in the
        output, both as OpenCV computes them.

    Notes:
        OpenCV undistorts a 9 x 9 grid of points spanning the image with ``undistortPoints``' 5
        fixed-point steps; the inner rectangle is bounded by the innermost point of each border side, the
        outer one by the extremes of all points. The ROI is the inner rectangle in the new camera, rounded
        (or, centred, ceil/floored) and clipped to the output.

    Example:
        >>> k_new, roi = get_optimal_new_camera_matrix(CameraModel.preset("C1"), 0.0)
        >>> k_new.shape, len(roi)
        ((3, 3), 4)
    """
    if not isinstance(camera, CameraModel):
        raise TypeError(f"camera must be a CameraModel, got {type(camera).__name__}")
    if camera.size is None:
        raise CameraError(f"camera {camera.name or '(unnamed)'} has no size: get_optimal_new_camera_matrix needs "
                          f"the image size")
    if not isinstance(alpha, (int, float)) or isinstance(alpha, bool) or not math.isfinite(alpha):
        raise ValueError(f"alpha must be a finite number, got {alpha!r}")
    alpha = float(alpha)
    size = camera.size
    out_w, out_h = size if new_size is None else _check_size(new_size, camera)
    with np.errstate(all="ignore"):  # a 1-px side divides by 0, extreme cameras overflow: inf and NaN, as in C++
        m, roi = _optimal_matrix(camera, alpha, size, out_w, out_h, center_principal_point)
    return np.array(m, dtype=np.float64).reshape(3, 3), _intersect(roi, out_w, out_h)


def _optimal_matrix(camera: CameraModel, alpha: float, size: tuple[int, int], out_w: int, out_h: int,
                    center_principal_point: bool) -> tuple[list[Any], tuple[int, int, int, int]]:
    """:func:`get_optimal_new_camera_matrix`'s arithmetic, in NumPy float64 scalars (IEEE division)."""
    m = [np.float64(v) for v in camera.K.ravel()]
    if center_principal_point:
        cx0, cy0 = m[2], m[5]
        cx, cy = (out_w - 1) * 0.5, (out_h - 1) * 0.5
        inner, outer = _float64_rectangles(camera, size, tuple(m))
        s0 = max(max(max(cx / (cx0 - inner[0]), cy / (cy0 - inner[1])), cx / (inner[0] + inner[2] - cx0)),
                 cy / (inner[1] + inner[3] - cy0))
        s1 = min(min(min(cx / (cx0 - outer[0]), cy / (cy0 - outer[1])), cx / (outer[0] + outer[2] - cx0)),
                 cy / (outer[1] + outer[3] - cy0))
        s = s0 * (1 - alpha) + s1 * alpha
        m[0] *= s
        m[4] *= s
        m[2], m[5] = cx, cy
        rx, ry = (inner[0] - cx0) * s + cx, (inner[1] - cy0) * s + cy
        roi = (_to_int(rx, math.ceil), _to_int(ry, math.ceil), _to_int(inner[2] * s, math.floor),
               _to_int(inner[3] * s, math.floor))
    else:
        inner, outer = _float64_rectangles(camera, size, None)
        fx0, fy0 = (out_w - 1) / inner[2], (out_h - 1) / inner[3]
        cx0, cy0 = -fx0 * inner[0], -fy0 * inner[1]
        fx1, fy1 = (out_w - 1) / outer[2], (out_h - 1) / outer[3]
        cx1, cy1 = -fx1 * outer[0], -fy1 * outer[1]
        m[0] = fx0 * (1 - alpha) + fx1 * alpha
        m[4] = fy0 * (1 - alpha) + fy1 * alpha
        m[2] = cx0 * (1 - alpha) + cx1 * alpha
        m[5] = cy0 * (1 - alpha) + cy1 * alpha
        inner, _ = _undistort_rectangles(camera, size, tuple(m))
        roi = tuple(_to_int(v, round) for v in inner)
    return m, roi
