"""The few places where OpenCV versions compute differently, and which one the exact ops follow.

The exact ops reproduce the installed cv2 (measured with the opencv-python-headless wheels 4.10, 4.11,
4.12, 4.13 and 5.1 on x86-64), and OpenCV 5 where cv2 cannot be imported. cv2 is imported the first time a
difference matters, never on the common path:

- **Out-of-range integer conversions.** OpenCV rounds and floors to int with ``cvRound`` and
  ``cvFloor``. OpenCV 4.x leaves a value beyond int32 to the CPU's conversion, which on x86-64
  gives ``INT_MIN`` (the "integer indefinite" value) above the range, below it and for NaN alike;
  OpenCV 5 saturates: ``INT_MAX`` above the range and for NaN, ``INT_MIN`` below. This decides
  Canny's thresholds of ``2**31`` or more (every candidate an edge in 4.x, none in 5) and the
  undistortion's fixed-point source positions beyond ``2**31 / 32`` px or NaN.
- **filter2D's last columns.** Its SIMD body fuses each multiply-add into one rounding (FMA). From
  4.13 on, the last ``W % 4`` columns of a row round product and sum separately; the 4.10-4.12
  wheels fuse them too. This decides ties of non-dyadic kernels in those columns.
- **The ρ that HoughLines reports.** Before 4.13, bin ``r`` is reported as
  ``(r - (numrho - 1) * 0.5) * rho``; from 4.13 as ``(r - (numrho - 1) // 2) * rho``, the ρ it
  voted for. They differ by half a step where ``numrho`` is even.
- **getOptimalNewCameraMatrix's outer rectangle** (what ``alpha > 0`` keeps) is bounded by the 32
  border points of its 9 x 9 grid from 4.12 on, by all 81 points before. They differ only where
  the distortion folds the frame back on itself (a 2 x 2 image with ``k1 = -1, k6 = -0.5``:
  ``fx`` 5e-23 from 4.12 on, 5e-165 before); the Table II cameras give the same matrix in every version.

Not followed: before 4.12, ``undistortPoints`` gives NaN where 4.12 on give ``+-inf`` for a point
whose fixed-point iteration overflows (found for a 1-px-wide image with ``k5 = k6 = 0.5``), which
then reaches ``getOptimalNewCameraMatrix``; wirenet computes what 4.12 on compute.
"""

from __future__ import annotations

import functools

INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1


@functools.cache
def installed_opencv() -> tuple[int, int]:
    """``(major, minor)`` of the importable cv2, or ``(5, 0)`` without one."""
    try:
        import cv2
    except ImportError:
        return (5, 0)
    major, minor = (int(part) for part in str(cv2.__version__).split(".")[:2])
    return (major, minor)


def overflow_gives_int_min() -> bool:
    """True where OpenCV converts every double beyond int32, and NaN, to ``INT_MIN`` (4.x)."""
    return installed_opencv() < (5, 0)


def hough_reports_half_bins() -> bool:
    """True where HoughLines reports bin ``r`` as ``(r - (numrho - 1) * 0.5) * rho`` (before 4.13)."""
    return installed_opencv() < (4, 13)


def filter2d_tail_is_fused() -> bool:
    """True where filter2D's last ``W % 4`` columns fuse their multiply-adds as the body does (before 4.13)."""
    return installed_opencv() < (4, 13)


def outer_rectangle_from_border() -> bool:
    """True where getOptimalNewCameraMatrix bounds its outer rectangle by the grid's border points (4.12 on)."""
    return installed_opencv() >= (4, 12)
