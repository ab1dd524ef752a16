"""cv2's names and signatures over wirenet's batched torch ops: the parity surface (contract 5).

Each function takes ``src`` as a torch tensor ``(B, 1, H, W)`` or ``(B, H, W)`` holding 8-bit
values (uint8, or a floating dtype with integer values in [0, 255]) and returns a tensor of the
same layout and dtype, equal bit for bit to the cv2 function applied to each image. Line outputs
are lists with one tensor per image, in OpenCV 5's layout (``(N, 2)``, ``(N, 3)``, ``(N, 4)``) and
empty ``(0, k)`` tensors where cv2 returns ``None``.

The one exception is :func:`HoughLinesP`: ``cv2.HoughLinesP`` visits the edge pixels in a
pseudo-random order that decides its answer, so no batched algorithm reproduces it bit for bit;
wirenet's deterministic version gives cv2's segments on isolated straight lines and differs
elsewhere by the amounts measured in its docstring.

Only cv2's default border modes are offered (``BORDER_REFLECT_101`` for the filters,
``BORDER_REPLICATE`` inside Canny, ``BORDER_CONSTANT`` 0 for undistortion); ``ddepth`` must be
``-1`` (8-bit output). The functions compute with torch alone, on the tensor's device.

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
from wirenet.ops.segments import hough_segments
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
    """``cv2.HoughLinesP`` per image, deterministic: NOT bit-exact (cv2's answer is randomised).

    Non-zero pixels are edge points. The segments come from
    :func:`wirenet.ops.segments.hough_segments` (every edge pixel goes to the strongest line
    through it; see its Notes), with cv2's parameter rules: ``minLineLength`` and ``maxLineGap``
    rounded half to even (``cvRound``), a ``threshold`` of 0 acting as 1, and each segment's end
    points in the order cv2's walk reports them. Segments are ordered by their line's votes;
    cv2's order is its visiting order.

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
        ValueError: a bad image or a parameter out of range, named in the message.

    Notes:
        Measured against the installed cv2 (5.1), segment sets compared with their end points in
        order (300 random maps each, 20-120 px sides, ``rho=1``, ``theta=pi/180``, ``threshold``
        3-19, ``minLineLength`` 0-24, ``maxLineGap`` 0-3):

        - one vertical 1-px line: identical on 300 of 300. cv2's answer does not depend on its
          order there: every pixel it visits votes for the line's angle-0 cell, other cells get
          subsets of those votes, and ties go to the first angle. ``tests/test_cv.py`` asserts
          it (holes the gap rule bridges included); two such lines can already differ, when
          cv2's partial votes favour a slanted cell through both;
        - one horizontal line: 84.7 %; one 45-degree line: 81.3 %; one 135-degree line: 78.3 %.
          cv2 walks the first cell whose partial count reaches ``threshold``, and for these a
          neighbouring angle ties or leads (ties go to the smallest angle), so its walk leaves
          the line and cuts or drops the segment; every pixel here goes to its line's full cell;
        - one line at any angle (``cv2.line``): 48.3 %; one to three such lines: 28.3 %; one to
          three vertical or horizontal lines: 84.3 %;
        - random sparse edges (0.5-5 % of the pixels) plus one to three lines: 25.7 %; the edge
          pixels on cv2's segments within 1 px of ours: 0.734 on average, the converse 0.660;
          3.24 segments per map from cv2, 3.61 from this.

        On photographs' edges (``cv2.Canny(img, 50, 150)``, ``threshold=30, minLineLength=20,
        maxLineGap=3``) the same two coverages, with cv2 against itself after toggling one
        corner pixel (another point count, so another visiting order) in brackets: camera
        0.61 / 0.56 (0.59 / 0.56), coins 0.56 / 0.62 (0.62 / 0.65), text 0.84 / 0.78
        (0.77 / 0.76), astronaut 0.46 / 0.51 (0.45 / 0.47), page 0.92 / 0.83 (0.81 / 0.83);
        segment counts cv2 vs this 310 / 295, 148 / 140, 58 / 64, 147 / 141, 167 / 201. That is,
        where cv2 depends on its order this is about as far from it as cv2 is from itself.

    Example:
        >>> import cv2, numpy as np, torch
        >>> edges = np.zeros((2, 40, 60), np.uint8)
        >>> edges[1, 5:35, 10] = edges[1, 0:20, 40] = 255  # two vertical lines in the second image
        >>> [s.tolist() for s in HoughLinesP(torch.from_numpy(edges), 1, np.pi / 180, 10, minLineLength=10)]
        [[], [[10, 34, 10, 5], [40, 19, 40, 0]]]
        >>> sorted(cv2.HoughLinesP(edges[1], 1, np.pi / 180, 10, minLineLength=10).tolist())
        [[10, 34, 10, 5], [40, 19, 40, 0]]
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
    return hough_segments(batch, rho=rho, theta=theta, threshold=max(1, int(threshold)),
                          min_line_length=lengths[0], max_line_gap=lengths[1], opencv_end_order=True)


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
