"""cv2's names and signatures over wirenet's batched torch ops: the parity surface (contract 5).

Each function takes ``src`` as a torch tensor ``(B, 1, H, W)`` or ``(B, H, W)`` holding 8-bit
values (uint8, or a floating dtype with integer values in [0, 255]) and returns a tensor of the
same layout and dtype, equal bit for bit to the cv2 function applied to each image. Line outputs
are lists with one tensor per image, in OpenCV 5's layout (``(N, 2)``, ``(N, 3)``, ``(N, 4)``) and
empty ``(0, k)`` tensors where cv2 returns ``None``.

:func:`HoughLinesP` included: ``cv2.HoughLinesP`` looks randomised, but its generator is seeded
afresh on every call, and :func:`wirenet.ops.hough_probabilistic.hough_lines_probabilistic`
replays it (on a CPU in wirenet's own C++ loop, built on first use with torch's extension
toolchain; elsewhere in chunks of tensor operations).

Only cv2's default border modes are offered (``BORDER_REFLECT_101`` for the filters,
``BORDER_REPLICATE`` inside Canny, ``BORDER_CONSTANT`` 0 for undistortion); ``ddepth`` must be
``-1`` (8-bit output). The functions compute with torch alone, on the tensor's device
(:func:`HoughLinesP`'s sequential loop on a CPU excepted, see above).

Example:
    >>> import cv2, numpy as np, torch
    >>> from wirenet import cv
    >>> img = (np.random.default_rng(0).random((2, 30, 40)) * 255).astype(np.uint8)
    >>> out = cv.GaussianBlur(torch.from_numpy(img), (5, 5), 0)
    >>> bool((out[1].numpy() == cv2.GaussianBlur(img[1], (5, 5), 0)).all())
    True
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch

from wirenet.camera import CameraModel
from wirenet.ops._checks import as_bchw, check_8bit_values, restore_layout
from wirenet.ops.canny import canny
from wirenet.ops.filter2d import filter2d
from wirenet.ops.gaussian_blur import gaussian_blur
from wirenet.ops.hough import hough_lines
from wirenet.ops.hough_probabilistic import hough_lines_probabilistic
from wirenet.ops.undistort import undistort as _undistort

__all__ = ["GaussianBlur", "filter2D", "Canny", "HoughLines", "HoughLinesWithAccumulator", "HoughLinesP",
           "undistort"]


def _prepare(src: torch.Tensor, name: str = "src") -> tuple[torch.Tensor, bool]:
    image, was_3d = as_bchw(src, name)
    if image.shape[1] != 1:
        raise ValueError(f"{name} must be single-channel: (B, 1, H, W) or (B, H, W), got {tuple(src.shape)}")
    check_8bit_values(image, name)
    return image, was_3d


def _finish(out: torch.Tensor, src: torch.Tensor, was_3d: bool) -> torch.Tensor:
    return restore_layout(out.to(src.dtype), was_3d)


def GaussianBlur(src: torch.Tensor, ksize: Sequence[int], sigmaX: float, sigmaY: float = 0) -> torch.Tensor:  # noqa: N802,N803
    """``cv2.GaussianBlur(src, ksize, sigmaX, sigmaY)`` per image; ``ksize`` is ``(width, height)``."""
    image, was_3d = _prepare(src)
    kx, ky = _pair(ksize, "ksize")
    return _finish(gaussian_blur(image, (kx, ky), float(sigmaX), sigma_y=float(sigmaY)), src, was_3d)


def filter2D(src: torch.Tensor, ddepth: int, kernel, anchor: Sequence[int] = (-1, -1)) -> torch.Tensor:  # noqa: N802
    """``cv2.filter2D(src, ddepth, kernel, anchor=anchor)`` per image, with ``ddepth=-1``."""
    if ddepth not in (-1, 0):  # 0 is cv2.CV_8U
        raise ValueError(f"ddepth must be -1 (same as the 8-bit source), got {ddepth}")
    image, was_3d = _prepare(src)
    kernel = torch.as_tensor(np.asarray(kernel, dtype=np.float32) if not isinstance(kernel, torch.Tensor) else kernel)
    if kernel.dim() != 2:
        raise ValueError(f"kernel must be 2-D (kh, kw), got shape {tuple(kernel.shape)}")
    return _finish(filter2d(image, kernel.to(image.device), anchor=tuple(anchor)), src, was_3d)


def Canny(image: torch.Tensor, threshold1: float, threshold2: float, apertureSize: int = 3,  # noqa: N802,N803
          L2gradient: bool = False) -> torch.Tensor:  # noqa: N803
    """``cv2.Canny(image, threshold1, threshold2, apertureSize, L2gradient)`` per image: 0/255 edges."""
    batch, was_3d = _prepare(image, "image")
    edges = canny(batch, threshold1, threshold2, aperture_size=apertureSize, l2_gradient=L2gradient)
    return _finish(edges, image, was_3d)


def HoughLines(image: torch.Tensor, rho: float, theta: float, threshold: float, srn: float = 0,  # noqa: N802
               stn: float = 0, min_theta: float = 0.0, max_theta: float = math.pi,
               use_edgeval: bool = False) -> list[torch.Tensor]:
    """``cv2.HoughLines``: per image an ``(N, 2)`` float32 tensor of ``(rho, theta)``, strongest first."""
    return [lines[:, :2] for lines in HoughLinesWithAccumulator(image, rho, theta, threshold, srn, stn, min_theta,
                                                                max_theta, use_edgeval)]


def HoughLinesWithAccumulator(image: torch.Tensor, rho: float, theta: float, threshold: float,  # noqa: N802
                              srn: float = 0, stn: float = 0, min_theta: float = 0.0, max_theta: float = math.pi,
                              use_edgeval: bool = False) -> list[torch.Tensor]:
    """``cv2.HoughLinesWithAccumulator``: per image an ``(N, 3)`` float32 tensor of ``(rho, theta, votes)``."""
    if srn or stn:
        raise ValueError("srn and stn (the multi-scale Hough transform) are not supported: pass 0")
    batch, _ = _prepare(image, "image")
    return hough_lines(batch, rho, theta, threshold, min_theta=min_theta, max_theta=max_theta,
                       use_edgeval=use_edgeval)


def HoughLinesP(image: torch.Tensor, rho: float, theta: float, threshold: int,
                minLineLength: float = 0, maxLineGap: float = 0) -> list[torch.Tensor]:
    """``cv2.HoughLinesP`` per image, bit for bit: the same segments in the same order.

    Non-zero pixels are edge points. The segments come from
    :func:`wirenet.ops.hough_probabilistic.hough_lines_probabilistic`, which replays OpenCV's
    pseudo-random visiting order (its generator is seeded with ``2**64 - 1`` on every call) and
    its walks; ``minLineLength`` and ``maxLineGap`` are rounded half to even as cv2's ``cvRound``
    does. For a faster deterministic algorithm with the same parameters, not bit-exact, see
    :func:`wirenet.ops.segments.hough_segments`.

    Args:
        image: ``(B, 1, H, W)`` or ``(B, H, W)`` tensor of 8-bit values (an edge map).
        rho: distance resolution in pixels (> 0).
        theta: angle resolution in radians (> 0).
        threshold: accumulator votes a line needs (an integer >= 0).
        minLineLength: keep a segment when ``|x2 - x1|`` or ``|y2 - y1|`` is at least this (>= 0).
        maxLineGap: a segment goes on over at most this many empty steps (>= 0).

    Returns:
        Per image an ``(N, 4)`` int32 tensor ``x1, y1, x2, y2`` (OpenCV 5's layout) on the
        image's device; ``(0, 4)`` where cv2 returns ``None``.

    Raises:
        ValueError: a bad image or a parameter out of range, named in the message (OpenCV 5
            refuses a negative threshold, length or gap as well; 4.x runs with them).

    Notes:
        Measured against the installed cv2 (5.1; the suite passes with 4.10-4.13 too) by
        ``tests/test_hough_probabilistic.py`` and ``tests/test_cv.py``: identical arrays, rows in
        order, on every hypothesis-drawn batch of random and drawn-line maps (70 per default run,
        1,400 in two deep runs; 1-90 px sides, ``rho`` 0.5-2, ``theta`` 0.003-0.035, ``threshold``
        0-30, ``minLineLength`` 0-30, ``maxLineGap`` 0-6), on five photographs' Canny edges and on
        the twin's edge maps of all four methods, at 800 x 600 and at 4000 x 3000.

    Example:
        >>> import cv2, numpy as np, torch
        >>> edges = np.zeros((2, 40, 60), np.uint8)
        >>> edges[1, 5:35, 10] = edges[1, 0:20, 40] = 255  # two vertical lines in the second image
        >>> _ = cv2.line(edges[1], (0, 39), (59, 10), 255)
        >>> [s.tolist() for s in HoughLinesP(torch.from_numpy(edges), 1, np.pi / 180, 10, minLineLength=10)]
        [[], [[2, 38, 43, 18], [10, 33, 10, 5], [40, 18, 40, 0]]]
        >>> cv2.HoughLinesP(edges[1], 1, np.pi / 180, 10, minLineLength=10).reshape(-1, 4).tolist()  # 4.x: (N, 1, 4)
        [[2, 38, 43, 18], [10, 33, 10, 5], [40, 18, 40, 0]]
    """
    rho = _positive(rho, "rho")
    theta = _positive(theta, "theta")
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) or not math.isfinite(threshold) \
            or threshold != int(threshold) or threshold < 0:
        raise ValueError(f"threshold must be an integer >= 0, got {threshold!r}")
    lengths = []
    for name, value in (("minLineLength", minLineLength), ("maxLineGap", maxLineGap)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
            raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        lengths.append(round(value))  # cvRound: half to even, as Python's round
    batch, _ = _prepare(image, "image")
    return hough_lines_probabilistic(batch, rho=rho, theta=theta, threshold=int(threshold),
                                     min_line_length=lengths[0], max_line_gap=lengths[1])


def _positive(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def undistort(src: torch.Tensor, cameraMatrix, distCoeffs, newCameraMatrix=None) -> torch.Tensor:  # noqa: N803
    """``cv2.undistort(src, cameraMatrix, distCoeffs, None, newCameraMatrix)`` per image."""
    image, was_3d = _prepare(src)
    camera = camera_from_opencv(cameraMatrix, distCoeffs)
    new_k = None if newCameraMatrix is None else np.asarray(newCameraMatrix)
    # uint8 out directly where the source is uint8: no float32 round trip of a large image
    out = _undistort(image, camera, new_camera_matrix=new_k, dtype=src.dtype if src.dtype == torch.uint8 else None)
    return _finish(out, src, was_3d)


def camera_from_opencv(camera_matrix, dist_coeffs) -> CameraModel:
    """A size-less :class:`CameraModel` from cv2's ``K`` and ``[k1, k2, p1, p2[, k3[, k4, k5, k6]]]``."""
    K = np.asarray(camera_matrix, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"cameraMatrix must be 3 x 3, got shape {K.shape}")
    if K[0, 1] != 0 or K[1, 0] != 0 or not np.allclose(K[2], [0, 0, 1]):
        raise ValueError("cameraMatrix must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)")
    D = np.zeros(8) if dist_coeffs is None else np.asarray(dist_coeffs, dtype=np.float64).ravel()
    if D.size not in (0, 4, 5, 8):
        raise ValueError(f"distCoeffs must have 4, 5 or 8 elements (thin-prism and tilt terms are not supported), "
                         f"got {D.size}")
    D = np.concatenate([D, np.zeros(8 - D.size)])
    k1, k2, p1, p2, k3, k4, k5, k6 = (float(v) for v in D)
    return CameraModel(fx=float(K[0, 0]), fy=float(K[1, 1]), cx=float(K[0, 2]), cy=float(K[1, 2]),
                       k1=k1, k2=k2, p1=p1, p2=p2, k3=k3, k4=k4, k5=k5, k6=k6)


def _pair(value, name: str) -> tuple[int, int]:
    if isinstance(value, int):
        return value, value
    values = tuple(value)
    if len(values) != 2:
        raise ValueError(f"{name} must be (width, height), got {value!r}")
    return int(values[0]), int(values[1])
