"""The paper's methods as torch pipelines: front-end -> lines -> head, batched, on any device.

A :class:`Pipeline` is three modules:

- a **front-end** mapping raw ``(B, 1, H, W)`` images to ``(B, 1, H, W)`` edge or ridge maps (for
  the paper: :class:`PaperFrontEnd`, undistortion, the method's filters and Canny, each stage
  bit-exact with OpenCV); any module with that signature can replace it (a small CNN, say);
- a **lines** stage ``(edges, frame) -> votes``: the segments of ``cv2.HoughLinesP``'s parameters
  (:class:`PaperSegments`) or a near-vertical accumulator (:class:`VoteAccumulator`);
- a **head** ``(votes, frame) -> detections``: the paper's Hough averaging
  (:class:`PaperAverage`), a sub-pixel peak or the differentiable soft-argmax
  (:mod:`wirenet.heads`).

:func:`build_pipeline` makes the paper's four methods (``gch``, ``gsch``, ``gech``, ``fch``) for a
view, with the parameters of :func:`wirenet.reference.paper_params` so that both engines share
one source of truth; :func:`detect_batch` runs a pipeline on a batch of 8-bit images. Every
computation on the images is torch; OpenCV is not called (the valid region of a cropping camera is
:func:`wirenet.reference.valid_roi`'s rule applied to torch's undistortion of a white frame).

Example:
    >>> import numpy as np
    >>> from wirenet.camera import CameraModel
    >>> image = np.full((1, 300, 400), 100, np.uint8)
    >>> image[0, :, 200] = 200  # a bright vertical line, one pixel wide
    >>> camera = CameraModel(fx=400.0, fy=400.0, cx=199.5, cy=149.5, width=400, height=300)
    >>> [d.found for d in detect_batch(build_pipeline("gch", "RtoR", camera), image)]
    [True]
"""

from __future__ import annotations

import functools
import math
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn

from wirenet import paper, reference
from wirenet.camera import CameraModel
from wirenet.detection import Detection
from wirenet.heads import Frame, SoftDetections, hough_average, peak_subpixel, soft_argmax
from wirenet.ops.canny import Canny, mean_gradient
from wirenet.ops.fft_highpass import fft_highpass
from wirenet.ops.filter2d import LAPLACIAN_4, Emboss, Filter2D, Sharpen
from wirenet.ops.gaussian_blur import GaussianBlur
from wirenet.ops.hough import hough_accumulator, hough_grid
from wirenet.ops.hough_probabilistic import hough_lines_probabilistic
from wirenet.ops.segments import hough_segments, vertical_band
from wirenet.ops.undistort import Undistort, undistort

__all__ = ["Pipeline", "PaperFrontEnd", "WidthScaledHighPass", "PaperSegments", "PaperAverage", "VoteAccumulator",
           "PaperVoteHead", "build_pipeline", "detect_batch", "PRESETS", "HEADS", "SEGMENTS", "DEFAULT_BAND_DEG",
           "CANNY_UNITS"]

PRESETS: tuple[str, ...] = paper.METHODS
HEADS: tuple[str, ...] = ("average", "subpixel", "soft")
#: The lines stage's algorithms: ``"opencv"`` is ``cv2.HoughLinesP`` bit for bit
#: (:func:`wirenet.ops.hough_probabilistic.hough_lines_probabilistic`), ``"tensor"`` the faster
#: deterministic :func:`wirenet.ops.segments.hough_segments` on a band of angles.
SEGMENTS: tuple[str, ...] = ("opencv", "tensor")
#: What :class:`PaperFrontEnd`'s Canny thresholds are counted in (see its ``canny_units``).
CANNY_UNITS: tuple[str, ...] = ("gradient", "mean_gradient")
#: With ``segments="tensor"``, the lines stage votes on the grid angles within this many degrees
#: of vertical. The paper keeps segments within ``vertical_tolerance_deg`` (5) of vertical; the
#: wider band lets slanted texture compete for edge pixels as it does in OpenCV's full-range
#: accumulator. Measured on 256 twin detections at 2000 x 1500 (mean agreement with six OpenCV
#: visiting orders; OpenCV with itself: 0.684): band 5 degrees 0.628, 20 degrees 0.646, full
#: range 0.665, at 0.08 s, 0.2 s and 0.85 s per 4000 x 3000 edge map on one CPU thread.
DEFAULT_BAND_DEG = 20.0
#: Canny marks both sides of a thin bright or dark line, two or three pixels apart after the
#: presets' blur whatever the image size: the vote heads take at least this half-width.
_EDGE_PAIR_PX = 3.0


@functools.lru_cache(maxsize=32)
def _roi(camera: CameraModel | None, crop: bool, width: int, height: int) -> tuple[int, int, int, int]:
    """:func:`wirenet.reference.valid_roi`, with torch's undistortion of the white frame (bit-exact to cv2's)."""
    if camera is None or not crop:
        return 0, 0, width, height
    white = torch.full((1, 1, height, width), 255, dtype=torch.uint8)
    invalid = undistort(white, camera.for_image(width, height))[0, 0] != 255
    return reference.roi_of_valid_pixels(invalid.numpy(), name=camera.name)


class WidthScaledHighPass(nn.Module):
    """FCH's high-pass with a learnable radius given at the paper's width, scaled to each image.

    ``forward(image, width, dtype=None)`` runs :func:`wirenet.ops.fft_highpass.fft_highpass` with the radius
    ``round(radius * width / 4000)`` (Python's rounding, as
    :meth:`wirenet.reference.ReferenceParams.for_width`), or ``radius`` itself when
    ``scale_with_width`` is off; the rounding is straight-through, so the radius gets gradients.

    Args:
        radius: the mask radius in frequency bins at 4000 px width (Table VI).
        to_uint8: ``"clip"`` or ``"minmax"`` (:attr:`ReferenceParams.fft_to_uint8`).
        scale_with_width: scale the radius with the full frame's width.

    Example:
        >>> highpass = WidthScaledHighPass(200.0)
        >>> highpass(torch.randint(0, 256, (1, 1, 30, 40), dtype=torch.uint8), 400).shape
        torch.Size([1, 1, 30, 40])
    """

    def __init__(self, radius: float, *, to_uint8: str = "clip", scale_with_width: bool = True) -> None:
        super().__init__()
        if isinstance(radius, bool) or not isinstance(radius, (int, float)) or not radius >= 0:
            raise ValueError(f"radius must be a number >= 0, got {radius!r}")
        self.radius = nn.Parameter(torch.tensor(float(radius), dtype=torch.float64))
        self.to_uint8 = to_uint8
        self.scale_with_width = bool(scale_with_width)

    def forward(self, image: torch.Tensor, width: int, *, dtype: torch.dtype | None = None) -> torch.Tensor:
        radius = self.radius * (width / paper.PAPER_IMAGE_SIZE[0]) if self.scale_with_width else self.radius
        radius = radius.clamp(min=0)
        radius = radius + (torch.round(radius) - radius).detach()  # the reference's integer radius
        return fft_highpass(image, radius.to(image.device), to_uint8=self.to_uint8, dtype=dtype)

    def extra_repr(self) -> str:
        return (f"radius={float(self.radius.detach()):g}, to_uint8={self.to_uint8!r}, "
                f"scale_with_width={self.scale_with_width}")


class PaperFrontEnd(nn.Module):
    """The paper's steps 1-3: undistort, (crop the valid region,) pre-process, Canny.

    Raw ``(B, 1, H, W)`` 8-bit images in, ``(B, 1, H, W)`` Canny edge maps (0/255) out: uint8
    without gradients, float32 when they are tracked; outside the valid region of a cropping
    camera the map is 0. Each stage is the torch op that equals
    OpenCV bit for bit, so the edge map is ``cv2.Canny``'s on the reference's pre-processed image.

    Args:
        camera: the raw images' camera (scaled to each batch's size).
        params: :func:`wirenet.reference.paper_params` (lengths at 4000 px; scaled per image).
        learn_blur_sigma: hold the Gaussian's sigma as a learnable parameter, starting from
            OpenCV's sigma for the kernel size (``0.3 ((k - 1) / 2 - 1) + 0.8``). The paper's
            sigma 0 selects OpenCV's fixed binomial table for sizes 5 and 7, which has no sigma
            to learn; with this option the forward pass is ``cv2.GaussianBlur`` with that sigma.
        canny_units: what Canny's thresholds are counted in. ``"gradient"`` (the paper's):
            gradient-magnitude units, as ``cv2.Canny`` takes them. ``"mean_gradient"``:
            multiples of each pre-processed image's own mean gradient magnitude
            (:func:`wirenet.ops.canny.mean_gradient`), so that one pair of thresholds follows a
            frame shown darker or brighter; the edges are then ``cv2.Canny(pre,
            low * s, high * s)`` with ``s`` that image's mean, bit for bit.

    Learnable parameters: the Gaussian sigma (with ``learn_blur_sigma``), GSCH's sharpening
    amount, FCH's mask radius, Canny's two thresholds; gradients pass every stage through its
    op's surrogate (see each op).

    Example:
        >>> from wirenet.camera import CameraModel
        >>> front = PaperFrontEnd(CameraModel.preset("C2"), reference.paper_params("gsch", "RtoR"))
        >>> front(torch.randint(0, 256, (2, 1, 75, 100), dtype=torch.uint8)).shape
        torch.Size([2, 1, 75, 100])
    """

    def __init__(self, camera: CameraModel, params: reference.ReferenceParams, *,
                 learn_blur_sigma: bool = False, canny_units: str = "gradient") -> None:
        super().__init__()
        if not isinstance(params, reference.ReferenceParams):
            raise TypeError(f"params must be a ReferenceParams (see reference.paper_params), "
                            f"got {type(params).__name__}")
        if canny_units not in CANNY_UNITS:
            raise ValueError(f"canny_units must be one of {', '.join(CANNY_UNITS)}, got {canny_units!r}")
        self.canny_units = canny_units
        self.camera = camera
        self.params = params
        self.undistort = Undistort(camera)
        k = params.gaussian_ksize
        self.blur = None
        if k:
            sigma = 0.3 * ((k - 1) * 0.5 - 1) + 0.8 if learn_blur_sigma else 0.0
            self.blur = GaussianBlur(k, sigma)
        self.filter = None
        self.highpass = None
        if params.method == "gsch":
            laplacian = np.asarray(LAPLACIAN_4, np.float64)
            kernel = np.asarray(params.sharpen_kernel, np.float64)
            delta = np.zeros_like(laplacian)
            delta[1, 1] = 1
            is_sharpen = kernel.shape == (3, 3) and np.array_equal(kernel, delta + laplacian)
            self.filter = Sharpen(1.0) if is_sharpen else Filter2D(params.sharpen_kernel, learnable=False)
        elif params.method == "gech":
            self.filter = Emboss(params.emboss_kernel)
        elif params.method == "fch":
            self.highpass = WidthScaledHighPass(float(params.fourier_radius), to_uint8=params.fft_to_uint8,
                                                scale_with_width=params.scale_lengths_with_width)
        self.canny = Canny(params.canny_low, params.canny_high)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        _, _, height, width = images.shape
        x, (x0, y0, w, h), hard = self._preprocess(images)
        scale = mean_gradient(x) if self.canny_units == "mean_gradient" else None
        edges = self.canny(x, dtype=torch.uint8 if hard else None, scale=scale)
        if (w, h) == (width, height):
            return edges
        return torch.nn.functional.pad(edges, (x0, width - x0 - w, y0, height - y0 - h))

    def preprocess(self, images: torch.Tensor) -> torch.Tensor:
        """Steps 1-2 alone: the (cropped) 8-bit image Canny sees, ``(B, 1, h, w)``."""
        return self._preprocess(images)[0]

    def _preprocess(self, images: torch.Tensor):
        _, _, height, width = images.shape
        # Every stage gives exact 8-bit values; without gradients they travel as uint8, which
        # spares each stage a check of its input and the float copies (a third of the time).
        hard = not torch.is_grad_enabled() or not (
            images.requires_grad or any(p.requires_grad for p in self.parameters()))

        u8 = torch.uint8 if hard else None
        x = self.undistort(images, dtype=u8 if self.undistort.exact else None)
        x0, y0, w, h = _roi(self.camera.for_image(width, height), self.params.crop_roi, width, height)
        x = x[..., y0:y0 + h, x0:x0 + w]
        if self.blur is not None:
            x = self.blur(x, dtype=u8)
        if self.filter is not None:
            x = self.filter(x, dtype=u8)
        if self.highpass is not None:
            x = self.highpass(x, width, dtype=u8)
        return x, (x0, y0, w, h), hard

    def extra_repr(self) -> str:
        units = "" if self.canny_units == "gradient" else f", canny_units={self.canny_units!r}"
        return f"method={self.params.method!r}, camera={self.camera.name or '(unnamed)'}{units}"


class PaperSegments(nn.Module):
    """Lines stage: ``cv2.HoughLinesP``'s segments with the paper's parameters, scaled to each
    frame's width (:meth:`ReferenceParams.for_width`).

    ``forward(edges, frame)`` takes the (cropped) edge map and returns per image ``(N, 4)`` int32
    segments in its coordinates.

    Args:
        params: the unscaled parameters (``hough_rho``, ``hough_theta``, ``hough_threshold``,
            ``min_line_length``, ``max_line_gap``).
        segments: ``"opencv"``, the segments of ``cv2.HoughLinesP`` bit for bit
            (:func:`wirenet.ops.hough_probabilistic.hough_lines_probabilistic`: the reference
            engine's answer; sequential, as OpenCV's algorithm is: a C++ loop on a CPU, chunks of
            points in tensor operations elsewhere), or ``"tensor"``,
            :func:`wirenet.ops.segments.hough_segments` (every pixel to its strongest line, all
            at once: faster on dense edge maps, not OpenCV's segments where lines share pixels).
        band_deg: ``"tensor"`` only: vote on the grid angles within this many degrees of
            vertical (see :data:`DEFAULT_BAND_DEG`); ``None`` for OpenCV's full range ``[0, pi)``.

    Example:
        >>> stage = PaperSegments(reference.paper_params("gch", "RtoR"))
        >>> edges = torch.zeros(1, 1, 300, 400); edges[0, 0, :, 50] = 255
        >>> stage(edges, Frame(300, 400))[0].tolist()
        [[50, 299, 50, 0]]
        >>> PaperSegments(reference.paper_params("gch", "RtoR"), segments="tensor")(edges, Frame(300, 400))[0].tolist()
        [[50, 0, 50, 299]]
    """

    def __init__(self, params: reference.ReferenceParams, *, segments: str = "opencv",
                 band_deg: float | None = DEFAULT_BAND_DEG) -> None:
        super().__init__()
        if segments not in SEGMENTS:
            raise ValueError(f"segments must be one of {', '.join(SEGMENTS)}, got {segments!r}")
        self.params = params
        self.segments = segments
        self.band_deg = band_deg if segments == "tensor" else None
        thetas = None if self.band_deg is None else vertical_band(self.band_deg, theta=params.hough_theta)
        self.register_buffer("thetas", thetas)

    def forward(self, edges: torch.Tensor, frame: Frame) -> list[torch.Tensor]:
        p = self.params.for_width(frame.width)
        options = dict(rho=p.hough_rho, theta=p.hough_theta, threshold=p.hough_threshold,
                       min_line_length=p.min_line_length, max_line_gap=p.max_line_gap)
        if self.segments == "opencv":
            return hough_lines_probabilistic(edges, **options)
        return hough_segments(edges, thetas=self.thetas, **options)

    def extra_repr(self) -> str:
        if self.segments == "opencv":
            return "segments='opencv'"
        return f"segments='tensor', band_deg={self.band_deg}"


class PaperAverage(nn.Module):
    """Head: the paper's Hough averaging (:func:`wirenet.heads.hough_average`) with the
    reference's rules and window, scaled to each frame's width.

    Example:
        >>> head = PaperAverage(reference.paper_params("gch", "RtoR"))
        >>> head([torch.tensor([[50, 0, 50, 299]])], Frame(300, 400))
        [Detection(found=True, x=50.0, score=1.0)]
    """

    def __init__(self, params: reference.ReferenceParams) -> None:
        super().__init__()
        self.params = params

    def forward(self, segments: Sequence[torch.Tensor], frame: Frame) -> list[Detection]:
        p = self.params.for_width(frame.width)
        return hough_average(segments, frame, vertical_tolerance_deg=p.vertical_tolerance_deg,
                             segment_x=p.segment_x, window_px=p.window_px, window_weight=p.window_weight,
                             min_segments=p.min_segments)


class VoteAccumulator(nn.Module):
    """Lines stage: a near-vertical Hough accumulator with weighted, soft-ρ votes (differentiable).

    ``forward(edges, frame)`` returns ``(accumulator, grid)``: ``(B, Θ, R)`` votes of
    :func:`wirenet.ops.hough.hough_accumulator` (``weighted=True, soft_rho=True``) times
    ``value_scale`` (``1 / 255`` turns Canny's 0/255 into vote counts), and its grid.

    Args:
        band_deg: the grid angles within this many degrees of vertical (at most 60).
        rho, theta: the grid's resolution.
        value_scale: factor on the votes.

    Example:
        >>> stage = VoteAccumulator(band_deg=2.0)
        >>> acc, grid = stage(torch.zeros(1, 1, 30, 40), Frame(30, 40))
        >>> acc.shape
        torch.Size([1, 5, 141])
    """

    def __init__(self, *, band_deg: float = 5.0, rho: float = 1.0, theta: float = math.pi / 180,
                 value_scale: float = 1 / 255) -> None:
        super().__init__()
        if not 0 <= band_deg <= 60:
            raise ValueError(f"band_deg must be in [0, 60] (heads need near-vertical lines), got {band_deg!r}")
        self.register_buffer("thetas", vertical_band(band_deg, theta=theta))
        self.rho, self.band_deg, self.value_scale = float(rho), float(band_deg), float(value_scale)

    def forward(self, edges: torch.Tensor, frame: Frame):
        _, _, height, width = edges.shape
        acc = hough_accumulator(edges, rho=self.rho, thetas=self.thetas, weighted=True, soft_rho=True)
        grid = hough_grid(height, width, rho=self.rho, thetas=self.thetas, device=edges.device)
        return acc * self.value_scale, grid

    def extra_repr(self) -> str:
        return f"band_deg={self.band_deg:g}, rho={self.rho:g}, value_scale={self.value_scale:g}"


class Pipeline(nn.Module):
    """Front-end -> lines -> head, on batches of raw ``(B, 1, H, W)`` images.

    Args:
        front_end: ``(B, 1, H, W) -> (B, 1, H, W)`` edge or ridge map (any module).
        lines: ``(edges, frame) -> votes``, e.g. :class:`PaperSegments`, :class:`VoteAccumulator`.
        head: ``(votes, frame) -> detections``, e.g. :class:`PaperAverage`,
            :class:`wirenet.heads.SoftArgmax`.
        camera: with ``crop_roi``, the lines stage sees only the valid region of
            ``cv2.undistort``'s frame for this camera (:func:`wirenet.reference.valid_roi`).
        crop_roi: see ``camera``.

    ``forward(images)`` returns what the head returns: one :class:`~wirenet.detection.Detection`
    per image, or :class:`~wirenet.heads.SoftDetections` (tensors with gradients) for the
    differentiable head. x is always in the uncropped undistorted frame (contract 3).

    Example:
        >>> from wirenet.heads import SoftArgmax
        >>> pipe = Pipeline(nn.Identity(), VoteAccumulator(band_deg=2.0), SoftArgmax(min_votes=10.0))
        >>> edges = torch.zeros(1, 1, 40, 30); edges[0, 0, :, 12] = 255
        >>> out = pipe(edges)
        >>> round(out.x.item(), 2), bool(out.found[0])
        (12.0, True)
    """

    def __init__(self, front_end: nn.Module, lines: nn.Module, head: nn.Module, *, camera: CameraModel | None = None,
                 crop_roi: bool = False) -> None:
        super().__init__()
        for name, module in (("front_end", front_end), ("lines", lines), ("head", head)):
            if not isinstance(module, nn.Module):
                raise TypeError(f"{name} must be a torch.nn.Module, got {type(module).__name__}")
        if camera is not None and not isinstance(camera, CameraModel):
            raise TypeError(f"camera must be a CameraModel or None, got {type(camera).__name__}")
        self.front_end, self.lines, self.head = front_end, lines, head
        self.camera, self.crop_roi = camera, bool(crop_roi)
        self.register_buffer("_anchor", torch.zeros(0), persistent=False)  # follows .to(device)

    @property
    def device(self) -> torch.device:
        return self._anchor.device

    def forward(self, images: torch.Tensor):
        if not isinstance(images, torch.Tensor) or images.dim() != 4 or images.shape[1] != 1:
            shape = tuple(images.shape) if isinstance(images, torch.Tensor) else type(images).__name__
            raise ValueError(f"images must be a (B, 1, H, W) tensor, got {shape}")
        _, _, height, width = images.shape
        edges = self.front_end(images)
        if edges.shape[-2:] != images.shape[-2:] or edges.dim() != 4:
            raise ValueError(f"the front-end must map (B, 1, H, W) to (B, 1, H, W); it returned {tuple(edges.shape)} "
                             f"for {tuple(images.shape)}")
        camera = None if self.camera is None else self.camera.for_image(width, height)
        x0, y0, w, h = _roi(camera, self.crop_roi, width, height)
        frame = Frame(height, width, x0, y0)
        votes = self.lines(edges[..., y0:y0 + h, x0:x0 + w], frame)
        return self.head(votes, frame)


def build_pipeline(preset: str, view: str, camera: CameraModel, *, device: torch.device | str = "cpu",
                   head: str = "average", segments: str = "opencv", band_deg: float | None = DEFAULT_BAND_DEG,
                   learn_blur_sigma: bool = False, **overrides: Any) -> Pipeline:
    """The paper's method ``preset`` for ``view`` as a torch :class:`Pipeline`.

    Args:
        preset: ``"gch"``, ``"gsch"``, ``"gech"`` or ``"fch"``.
        view: ``"LtoL"``, ``"LtoR"``, ``"RtoL"`` or ``"RtoR"`` (Tables III-VIII's per-view values).
        camera: the raw images' camera (scaled to each batch's size when the aspect ratio agrees).
        device: where the pipeline's buffers and parameters live.
        head: ``"average"`` (the paper's Hough averaging of segments: the reference engine's
            answer), ``"subpixel"`` (:func:`wirenet.heads.peak_subpixel` on a 5-degree band
            accumulator) or ``"soft"`` (the differentiable :func:`wirenet.heads.soft_argmax`).
        segments: the ``"average"`` head's segments: ``"opencv"`` (``cv2.HoughLinesP`` bit for
            bit, so the pipeline gives the reference engine's answer) or ``"tensor"`` (faster on
            dense edge maps; see :class:`PaperSegments`).
        band_deg: ``segments="tensor"`` only: its angle band, ``None`` for the full range.
        learn_blur_sigma: see :class:`PaperFrontEnd` (changes the blur's forward pass).
        **overrides: fields of :class:`wirenet.reference.ReferenceParams` (e.g. ``fft_to_uint8``).

    Returns:
        A :class:`Pipeline` on ``device``, in eval mode.

    Notes:
        The parameters are :func:`wirenet.reference.paper_params` ``(preset, view, **overrides)``,
        the same object the reference engine uses; lengths, thresholds, the window and the FFT
        radius are scaled to each batch's width by :meth:`ReferenceParams.for_width`. The
        ``"subpixel"`` and ``"soft"`` heads report a wire when the best near-vertical line holds
        at least ``hough_threshold`` votes.

    Example:
        >>> from wirenet.camera import CameraModel
        >>> pipe = build_pipeline("fch", "LtoL", CameraModel.preset("C3"))
        >>> type(pipe.front_end).__name__, type(pipe.lines).__name__, type(pipe.head).__name__
        ('PaperFrontEnd', 'PaperSegments', 'PaperAverage')
    """
    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {', '.join(PRESETS)} (the paper's methods; compose other "
                         f"front-ends, lines stages and heads with Pipeline(...)), got {preset!r}")
    if head not in HEADS:
        raise ValueError(f"head must be one of {', '.join(HEADS)}, got {head!r}")
    if segments not in SEGMENTS:
        raise ValueError(f"segments must be one of {', '.join(SEGMENTS)}, got {segments!r}")
    if not isinstance(camera, CameraModel):
        raise TypeError(f"camera must be a CameraModel, got {type(camera).__name__}")
    params = reference.paper_params(preset, view, **overrides)
    front_end = PaperFrontEnd(camera, params, learn_blur_sigma=learn_blur_sigma)
    if head == "average":
        lines, head_module = PaperSegments(params, segments=segments, band_deg=band_deg), PaperAverage(params)
    else:
        lines = VoteAccumulator(band_deg=params.vertical_tolerance_deg, rho=params.hough_rho, theta=params.hough_theta)
        head_module = PaperVoteHead(params, soft=head == "soft")
    pipeline = Pipeline(front_end, lines, head_module, camera=camera, crop_roi=params.crop_roi)
    return pipeline.to(device).eval()


class PaperVoteHead(nn.Module):
    """Head on a near-vertical accumulator whose thresholds follow the frame's width.

    ``forward((accumulator, grid), frame)``: :func:`wirenet.heads.soft_argmax` (``soft=True``;
    :class:`~wirenet.heads.SoftDetections` with gradients, a learnable temperature) or
    :func:`wirenet.heads.peak_subpixel`, reporting a wire when the line holds at least the paper's
    ``hough_threshold`` votes; both look half the averaging window (at least 3 px) either side.

    Example:
        >>> PaperVoteHead(reference.paper_params("gch", "RtoR"), soft=True)
        PaperVoteHead(soft=True, temperature=0.1)
    """

    def __init__(self, params: reference.ReferenceParams, *, soft: bool, temperature: float = 0.1) -> None:
        super().__init__()
        self.params, self.soft = params, bool(soft)
        self.log_temperature = nn.Parameter(torch.tensor(math.log(temperature), dtype=torch.float64)) if soft else None

    def forward(self, votes, frame: Frame):
        accumulator, grid = votes
        p = self.params.for_width(frame.width)
        # half the averaging window, and never less than the few pixels between a wire's two edges
        window = max(p.window_px / 2, _EDGE_PAIR_PX)
        if not self.soft:
            return peak_subpixel(accumulator, grid, frame, min_votes=float(p.hough_threshold), window_px=window)
        return soft_argmax(accumulator, grid, frame, min_votes=float(p.hough_threshold),
                           temperature=self.log_temperature.exp(), window_px=window)

    def extra_repr(self) -> str:
        if not self.soft:
            return "soft=False"
        return f"soft=True, temperature={float(self.log_temperature.detach().exp()):g}"


def _as_batch(images: Any, device: torch.device) -> torch.Tensor:
    if isinstance(images, np.ndarray):
        if images.dtype != np.uint8:
            raise TypeError(f"images must be uint8 (8-bit grey), got dtype {images.dtype}")
        images = torch.from_numpy(np.ascontiguousarray(images))
    if not isinstance(images, torch.Tensor):
        raise TypeError(f"images must be a numpy array or torch tensor of shape (B, H, W), got {type(images).__name__}")
    if images.dim() == 3:
        images = images[:, None]
    if images.dim() != 4 or images.shape[1] != 1:
        raise ValueError(f"images must have shape (B, H, W) or (B, 1, H, W) (grey), got {tuple(images.shape)}")
    if images.numel() == 0:
        raise ValueError(f"images is empty: shape {tuple(images.shape)}")
    return images.to(device)


def detect_batch(pipeline: Pipeline, images: Any) -> list[Detection]:
    """Run ``pipeline`` on a batch of raw 8-bit grey images; one :class:`Detection` per image.

    Args:
        pipeline: from :func:`build_pipeline` (or any :class:`Pipeline`).
        images: ``(B, H, W)`` (or ``(B, 1, H, W)``) uint8 numpy array or tensor of 8-bit values,
            one size per batch; moved to the pipeline's device.

    Returns:
        ``x`` in pixels of the uncropped ``cv2.undistort`` frame of each image (contract 3).

    Example:
        >>> from wirenet.camera import CameraModel
        >>> pipe = build_pipeline("gch", "RtoR", CameraModel.preset("C2"))
        >>> detect_batch(pipe, np.zeros((2, 75, 100), np.uint8))
        [Detection(found=False, x=None, score=0.0), Detection(found=False, x=None, score=0.0)]
    """
    if not isinstance(pipeline, Pipeline):
        raise TypeError(f"pipeline must be a wirenet.pipeline.Pipeline, got {type(pipeline).__name__}")
    batch = _as_batch(images, pipeline.device)
    with torch.no_grad():
        out = pipeline(batch)
    return out.detections() if isinstance(out, SoftDetections) else list(out)
