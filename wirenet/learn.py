"""Learning a preset's parameters from labelled images (``wirenet learn``), and using them (``detect --params``).

The trainable pipeline is the paper's front-end (or the CNN of :mod:`wirenet.frontends`), a
near-vertical vote accumulator with a learnable angle band (:class:`BandVotes`) and the
differentiable soft-argmax head with a learnable "found" threshold (:class:`FoundHead`). Its
parameters, in the units a person would set them:

=================  =========================================  ================================
key                what                                        valid range (projected after each step)
=================  =========================================  ================================
``blur_sigma``     Gaussian sigma (GCH, GSCH, GECH)             [0.2, 5]
``sharpen_amount`` GSCH's sharpening amount (1 = the paper's)   [0, 4]
``fourier_radius`` FCH's mask radius, bins at 4000 px width     [1, 2000]
``canny_low``      Canny's low threshold                        [0, 1000], and <= ``canny_high``
``canny_high``     Canny's high threshold                       [0, 1000]
``band_deg``       the accumulator's angle band from vertical   [0.5, 10]
``min_votes``      votes a line needs to be a wire, at 4000 px  [1, 100000]
``temperature``    the soft-argmax temperature                  [0.01, 1]
=================  =========================================  ================================

plus ``blur_ksize`` (the preset's kernel side, odd, not learnt). Lengths at 4000 px are scaled to
each image's width as everywhere in wirenet (:meth:`wirenet.reference.ReferenceParams.for_width`).

Gradient training (:func:`train`, ``--search gradient``) keeps the forward pass OpenCV-exact and
takes the gradients of the ops' surrogates (straight-through: the loss it lowers is the deployed
pipeline's). Since the exact forward is piecewise constant in the thresholds, the loss
(:func:`detection_loss`) has four hinges on log-votes that each give a gradient where the detector
is wrong or only just right:

- ``separation``: the true line's votes (cells within 3 px of the labelled x) at least 20 % ahead
  of every other line's (wire images);
- ``support``: the true line voted for by at least 30 % of the image's rows (wire images), so that
  "no edges at all" is no cheap way out of losing to a crack;
- ``x``: ``log(1 + (dx / tol)^2)`` of the head's soft x against the label (wire images);
- ``found``: the head's score 20 % above ``min_votes`` on wire images, 20 % below it on the others.

Canny's surrogate is widened while training (``canny_width``, sigmoids half the high threshold
wide), so that a chain at a fraction of the threshold still feels it. Parameters are updated by
Adam with a step size per parameter in its own units (e.g. 8 % of the
start value of a Canny threshold), then projected into the ranges above. The baseline
(:func:`random_search`, ``--search random``) draws the same parameters at random and is given the
same budget of pipeline evaluations: ``epochs x training images`` forward passes (the gradient
run's backward passes come on top of its budget). Both pick, among their epochs or draws, the
parameters with the best validation detection rate (ties: the lower validation loss).

A CNN front-end (``frontend="cnn"``) learns differently: its weights are taught by a dense term,
:func:`wirenet.frontends.wire_ridge_loss` (the labelled line's pixels in every row against the
rest, from the labels' ``tilt`` column, weight ``ridge_weight``), while the detection loss trains
the accumulator's band and the head. The detection loss reaches the network only through the
accumulator's few winning lines: measured on a 1000 x 750 twin, that gradient alone (or with the
dense term at weight 1 or 30) left the network at 0 % found and its training loss rising, so its
share is ``end_to_end`` (default 0).

A params file is JSON::

    {"format": "wirenet-params/1", "name": "gch-learned", "preset": "gch", "frontend": "paper",
     "views": {"RtoR": {"blur_ksize": 5, "blur_sigma": 1.1, "canny_low": 1.0, ...}}, "training": {...}}

With ``"frontend": "cnn"`` each view also holds ``cnn_weights``, a :func:`torch.save` file next to
the params file (:func:`wirenet.frontends.save_frontend`), named relative to it. A top-level
``"canny_units": "mean_gradient"`` (``train(canny_units=...)``, ``--canny-units``) says that the
Canny thresholds are multiples of each image's mean gradient magnitude rather than the paper's
gradient units (``"gradient"``, the default when the key is absent).

Example:
    >>> from wirenet.camera import CameraModel
    >>> pipe = build_learnable("gch", "RtoR", CameraModel.preset("C2"))
    >>> sorted(get_values(pipe))
    ['band_deg', 'blur_ksize', 'blur_sigma', 'canny_high', 'canny_low', 'min_votes', 'temperature']
"""

from __future__ import annotations

import copy
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from wirenet import paper, reference
from wirenet.camera import CameraModel
from wirenet.data import infer_view, read_gray
from wirenet.detection import Detection
from wirenet.frontends import CNNFrontEnd, RidgeNet, load_frontend, save_frontend, sparse_ridges, wire_ridge_loss
from wirenet.heads import Frame, SoftDetections, middle_row_x, soft_argmax
from wirenet.ops.canny import mean_gradient
from wirenet.ops.hough import hough_accumulator, hough_grid
from wirenet.ops.segments import vertical_band

# _roi: Pipeline.forward's crop rule, shared rather than copied
from wirenet.pipeline import CANNY_UNITS, PaperFrontEnd, Pipeline, _roi

__all__ = ["AUGMENTS", "MAX_BAND_DEG", "PARAMS_FORMAT", "RANGES", "BandVotes", "FoundHead", "Sample", "build_learnable",
           "detection_loss", "evaluate", "exposure", "forward_parts", "get_values", "load_labelled", "load_params",
           "params_engine", "project_", "random_search", "save_params", "set_values_", "split_twin", "train"]

PARAMS_FORMAT = "wirenet-params/1"
FRONTENDS = ("paper", "cnn")
SEARCHES = ("gradient", "random")
#: The accumulator holds the angles up to this far from vertical; ``band_deg`` masks within it.
MAX_BAND_DEG = 10.0
#: valid ranges of the learnable values (closed intervals); see the module docstring.
RANGES: dict[str, tuple[float, float]] = {
    "blur_sigma": (0.2, 5.0), "sharpen_amount": (0.0, 4.0), "fourier_radius": (1.0, 2000.0),
    "canny_low": (0.0, 1000.0), "canny_high": (0.0, 1000.0), "band_deg": (0.5, MAX_BAND_DEG),
    "min_votes": (1.0, 1e5), "temperature": (0.01, 1.0),
}
#: Width of the loss's hinges in log-votes: 10 % more votes is one unit of the hinge.
_HINGE_SOFTNESS = 0.1
#: The margin each hinge asks for: 20 % more votes than the competitor or the threshold.
_MARGIN = math.log(1.2)
#: The support term asks the true line for votes from this fraction of the image's rows.
_SUPPORT_ROWS = 0.3
#: ``augment="exposure"`` draws factors up to this much darker or brighter.
_EXPOSURE_RANGE = 4.0
AUGMENTS = ("none", "exposure")
#: The Canny surrogate's width while training (a fraction of the high threshold), see :func:`train`.
DEFAULT_CANNY_WIDTH = 0.5


# ----------------------------------------------------------------------------- modules


class BandVotes(nn.Module):
    """Lines stage: near-vertical weighted soft-ρ votes, angles beyond a learnable band masked out.

    ``forward(edges, frame)`` returns ``(accumulator, grid)`` like
    :class:`wirenet.pipeline.VoteAccumulator` over :data:`MAX_BAND_DEG`, times a mask that is
    exactly ``|angle from vertical| <= band_deg`` in the forward pass and the sigmoid of it (0.5
    degree wide) in the backward pass (straight-through), so ``band_deg`` gets a gradient.

    Example:
        >>> votes = BandVotes(band_deg=5.0)
        >>> acc, grid = votes(torch.zeros(1, 1, 30, 40), Frame(30, 40))
        >>> acc.shape
        torch.Size([1, 21, 141])
    """

    def __init__(self, *, band_deg: float = 5.0, rho: float = 1.0, theta: float = math.pi / 180) -> None:
        super().__init__()
        self.band_deg = nn.Parameter(torch.tensor(float(band_deg), dtype=torch.float64))
        thetas = vertical_band(MAX_BAND_DEG, theta=theta)
        self.register_buffer("thetas", thetas)
        self.register_buffer("deviation_deg", torch.rad2deg(torch.minimum(thetas, math.pi - thetas)))
        self.rho = float(rho)

    def forward(self, edges: torch.Tensor, frame: Frame):
        _, _, height, width = edges.shape
        acc = hough_accumulator(edges, rho=self.rho, thetas=self.thetas, weighted=True, soft_rho=True) / 255.0
        grid = hough_grid(height, width, rho=self.rho, thetas=self.thetas, device=edges.device)
        # in float64, with vertical_band's slack: the grid angle at exactly the band is in
        hard = (self.deviation_deg <= self.band_deg.detach() + 1e-9).to(acc.dtype)
        soft = torch.sigmoid((self.band_deg - self.deviation_deg) / 0.5).to(acc.dtype)
        mask = hard + (soft - soft.detach())
        return acc * mask[None, :, None], grid

    def extra_repr(self) -> str:
        return f"band_deg={float(self.band_deg.detach()):g}, rho={self.rho:g}"


class FoundHead(nn.Module):
    """Head: :func:`wirenet.heads.soft_argmax` with a learnable temperature and "found" threshold.

    ``forward((accumulator, grid), frame)`` returns :class:`~wirenet.heads.SoftDetections` with
    ``found = score >= min_votes * width / 4000``; both ``temperature`` and ``min_votes`` are held
    as logs (always positive).

    Args:
        min_votes: votes at 4000 px width (the paper's ``hough_threshold``, 100).
        temperature: the soft-argmax temperature (a fraction of the best line's votes).
        window_px: half-window around the peak at 4000 px (scaled, at least 3 px).

    Example:
        >>> FoundHead(min_votes=100.0)
        FoundHead(min_votes=100, temperature=0.1, window_px=10)
    """

    def __init__(self, *, min_votes: float, temperature: float = 0.1, window_px: float = 10.0) -> None:
        super().__init__()
        self.log_min_votes = nn.Parameter(torch.tensor(math.log(min_votes), dtype=torch.float64))
        self.log_temperature = nn.Parameter(torch.tensor(math.log(temperature), dtype=torch.float64))
        self.window_px = float(window_px)

    def min_votes_at(self, width: int) -> torch.Tensor:
        """The threshold in votes for a frame ``width`` pixels wide (with gradient)."""
        return self.log_min_votes.exp() * (width / paper.PAPER_IMAGE_SIZE[0])

    def forward(self, votes, frame: Frame) -> SoftDetections:
        accumulator, grid = votes
        window = max(self.window_px * frame.width / paper.PAPER_IMAGE_SIZE[0], 3.0)
        out = soft_argmax(accumulator, grid, frame, min_votes=0.0, temperature=self.log_temperature.exp(),
                          window_px=window)
        found = (out.score.detach() >= self.min_votes_at(frame.width).detach().to(out.score.dtype)) & (out.score > 0)
        return SoftDetections(out.x, out.score, found)

    def extra_repr(self) -> str:
        return (f"min_votes={float(self.log_min_votes.detach().exp()):g}, "
                f"temperature={float(self.log_temperature.detach().exp()):g}, window_px={self.window_px:g}")


def build_learnable(preset: str, view: str, camera: CameraModel, *, values: dict[str, Any] | None = None,
                    frontend: str | nn.Module = "paper", device: torch.device | str = "cpu",
                    cnn_channels: int = 16, seed: int = 0, canny_units: str = "gradient") -> Pipeline:
    """The trainable pipeline of ``preset`` for ``view``: front-end -> :class:`BandVotes` -> :class:`FoundHead`.

    Args:
        preset: ``"gch"``, ``"gsch"``, ``"gech"`` or ``"fch"``: the front-end (with ``frontend="paper"``)
            and the hand-set starting values (Tables III-VIII; blur sigma from the kernel size).
        view: picks the per-view values (FCH's radius).
        camera: the raw images' camera.
        values: learnable values to start from instead (keys of :data:`RANGES`).
        frontend: ``"paper"``, ``"cnn"`` (a new :class:`wirenet.frontends.CNNFrontEnd`) or a
            ready front-end module.
        cnn_channels, seed: the new CNN's width and initialisation.
        canny_units: the paper front-end's threshold units, ``"gradient"`` or ``"mean_gradient"``
            (:class:`wirenet.pipeline.PaperFrontEnd`); with ``"mean_gradient"`` the thresholds
            are multiples of each image's mean gradient. The pipeline starts from the paper's
            numbers either way; :func:`train` converts them to the new units.

    Example:
        >>> from wirenet.camera import CameraModel
        >>> pipe = build_learnable("fch", "LtoR", CameraModel.preset("C1"))
        >>> get_values(pipe)["fourier_radius"]
        40.0
    """
    params = reference.paper_params(preset, view)
    if isinstance(frontend, nn.Module):
        front = frontend
    elif frontend == "paper":
        front = PaperFrontEnd(camera, params, learn_blur_sigma=True, canny_units=canny_units)
    elif frontend == "cnn":
        front = CNNFrontEnd(camera, channels=cnn_channels, seed=seed)
    else:
        raise ValueError(f"frontend must be one of {', '.join(FRONTENDS)} or a module, got {frontend!r}")
    lines = BandVotes(band_deg=params.vertical_tolerance_deg, rho=params.hough_rho, theta=params.hough_theta)
    head = FoundHead(min_votes=float(params.hough_threshold), window_px=params.window_px / 2)
    pipeline = Pipeline(front, lines, head, camera=camera, crop_roi=params.crop_roi)
    if values:
        set_values_(pipeline, values)
    return pipeline.to(device)


def _slots(pipeline: Pipeline) -> dict[str, tuple[nn.Module, str, str]]:
    """Per value key: (module, attribute, encoding) where the value lives ("lin" or "log")."""
    slots: dict[str, tuple[nn.Module, str, str]] = {}
    front = pipeline.front_end
    if isinstance(front, PaperFrontEnd):
        if front.blur is not None and front.blur.log_sigma is not None:
            slots["blur_sigma"] = (front.blur, "log_sigma", "log")
        if front.filter is not None and hasattr(front.filter, "amount"):
            slots["sharpen_amount"] = (front.filter, "amount", "lin")
        if front.highpass is not None:
            slots["fourier_radius"] = (front.highpass, "radius", "lin")
        slots["canny_low"] = (front.canny, "low", "lin")
        slots["canny_high"] = (front.canny, "high", "lin")
    if isinstance(pipeline.lines, BandVotes):
        slots["band_deg"] = (pipeline.lines, "band_deg", "lin")
    if isinstance(pipeline.head, FoundHead):
        slots["min_votes"] = (pipeline.head, "log_min_votes", "log")
        slots["temperature"] = (pipeline.head, "log_temperature", "log")
    return slots


def get_values(pipeline: Pipeline) -> dict[str, Any]:
    """The pipeline's learnable values as plain numbers (and ``blur_ksize``, fixed), for a params file."""
    out: dict[str, Any] = {}
    front = pipeline.front_end
    if isinstance(front, PaperFrontEnd) and front.blur is not None:
        out["blur_ksize"] = int(front.params.gaussian_ksize)
    for key, (module, attr, enc) in _slots(pipeline).items():
        value = float(getattr(module, attr).detach())
        if enc == "log":  # exp(log(v)) may round just past a range's end
            lo, hi = RANGES[key]
            value = min(max(math.exp(value), lo), hi) if lo <= math.exp(value) * (1 + 1e-12) and \
                math.exp(value) <= hi * (1 + 1e-12) else math.exp(value)
        out[key] = value
    return out


def set_values_(pipeline: Pipeline, values: dict[str, Any]) -> Pipeline:
    """Write ``values`` (keys of :data:`RANGES`; others ignored) into the pipeline's parameters, in place."""
    slots = _slots(pipeline)
    with torch.no_grad():
        for key, value in values.items():
            if key in slots:
                module, attr, enc = slots[key]
                getattr(module, attr).fill_(math.log(value) if enc == "log" else float(value))
    return pipeline


def project_(pipeline: Pipeline) -> Pipeline:
    """Clamp every learnable value into :data:`RANGES` and make ``canny_low <= canny_high``, in place.

    Two thresholds the wrong way round are both set to their mean (the nearest valid pair).
    """
    slots = _slots(pipeline)
    with torch.no_grad():
        for key, (module, attr, enc) in slots.items():
            lo, hi = RANGES[key]
            p = getattr(module, attr)
            p.clamp_(math.log(lo), math.log(hi)) if enc == "log" else p.clamp_(lo, hi)
        if "canny_low" in slots:
            low, high = slots["canny_low"][0].low, slots["canny_high"][0].high
            if bool(low > high):
                mean = (low + high) / 2
                low.copy_(mean)
                high.copy_(mean)
    return pipeline


# ----------------------------------------------------------------------------- data


@dataclass(frozen=True)
class Sample:
    """One labelled image: its file, the label's x (``None``: no wire), its view, the wire's tilt if known."""

    path: Path
    x: float | None
    view: str
    tilt: float | None = None


def load_labelled(folder: str | os.PathLike, *, view: str | None = None) -> list[Sample]:
    """The labelled images of ``folder``: its ``labels.csv`` (columns ``file,x``; ``file`` relative to it).

    The view of each image is the label's ``view`` column, else the folder it lies in, else
    :data:`wirenet.detect.DEFAULT_VIEW`. Only images of ``view`` are kept when it is given.

    Raises:
        ValueError: no labels file, a labelled file that does not exist, or no image left; the
            message names the file.
    """
    from wirenet import metrics
    from wirenet.detect import DEFAULT_VIEW

    folder = Path(folder)
    labels_file = folder / "labels.csv"
    if not labels_file.is_file():
        raise ValueError(f"{folder}: no labels.csv (a labelled folder holds images and a labels.csv with "
                         f"the columns file,x)")
    samples = []
    for label in metrics.load_labels(labels_file).values():
        path = folder / label.file
        if not path.is_file():
            raise ValueError(f"{labels_file}: {label.file}: no such image file")
        sample_view = label.view if label.view in paper.VIEWS else (infer_view(path) or DEFAULT_VIEW)
        if view is None or sample_view == view:
            samples.append(Sample(path, label.x, sample_view, label.tilt))
    if not samples:
        raise ValueError(f"{labels_file}: no labelled images" + (f" of view {view}" if view else ""))
    return samples


def split_twin(twin: str | os.PathLike, out: str | os.PathLike, *, sessions: Sequence[int],
               keep: Callable[[int], bool] | None = None) -> Path:
    """A labelled folder holding some sessions of a twin: links to its images and a filtered labels.csv.

    Args:
        twin: a folder from :func:`wirenet.synth.render_twin`.
        out: the new folder (created).
        sessions: the sessions to keep.
        keep: a test on each label's position within its (session, view) cell (0, 1, ...), to
            split one cell between training and validation.

    Returns:
        ``out``.
    """
    import csv

    twin, out = Path(twin), Path(out)
    with open(twin / "labels.csv", newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        fields, rows = reader.fieldnames, list(reader)
    kept, position = [], {}
    for row in rows:
        cell = (row["session"], row["view"])
        k = position.setdefault(cell, 0)
        position[cell] = k + 1
        if int(row["session"]) in sessions and (keep is None or keep(k)):
            kept.append(row)
            target = out / row["file"]
            target.parent.mkdir(parents=True, exist_ok=True)
            if not target.exists():
                os.symlink(os.path.realpath(twin / row["file"]), target)
    with open(out / "labels.csv", "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields, lineterminator="\n")
        writer.writeheader()
        writer.writerows(kept)
    return out


def _load_images(samples: Sequence[Sample]) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """Group the samples by image size: per size ``(images (N, 1, H, W) uint8, x (N,), tilt (N,))``.

    ``x`` and ``tilt`` are float64, ``nan`` where the image holds no wire or the tilt is unknown.
    """
    groups: dict[tuple[int, int], tuple[list, list, list]] = {}
    for sample in samples:
        image = read_gray(sample.path)
        images, xs, tilts = groups.setdefault(image.shape, ([], [], []))
        images.append(torch.from_numpy(image))
        xs.append(math.nan if sample.x is None else sample.x)
        tilts.append(math.nan if sample.tilt is None else sample.tilt)
    return [(torch.stack(images)[:, None], torch.tensor(xs, dtype=torch.float64), torch.tensor(tilts, dtype=torch.float64))
            for images, xs, tilts in groups.values()]


def _batches(data, batch_size: int, generator: torch.Generator | None):
    """Batches within each size group, in a random order when ``generator`` is given."""
    batches = []
    for g, (_, xs, _) in enumerate(data):
        order = torch.randperm(len(xs), generator=generator) if generator is not None else torch.arange(len(xs))
        batches += [(g, order[i:i + batch_size]) for i in range(0, len(xs), batch_size)]
    if generator is not None:
        batches = [batches[i] for i in torch.randperm(len(batches), generator=generator).tolist()]
    return [tuple(t[idx] for t in data[g]) for g, idx in batches]


def exposure(images: torch.Tensor, factors: torch.Tensor) -> torch.Tensor:
    """Images as a longer or shorter exposure: each ``(N, 1, H, W)`` 8-bit image times its factor, rounded, clipped.

    The augmentation of ``augment="exposure"``: a dark session is the same scene with less light
    (fewer grey levels between wire and wall, the same quantisation), so thresholds learnt on
    bright frames only are tuned to contrasts that a dark frame never reaches.

    Example:
        >>> exposure(torch.tensor([[[[100, 200]]]], dtype=torch.uint8), torch.tensor([0.5])).flatten().tolist()
        [50, 100]
    """
    scaled = images.to(torch.float32) * factors.to(torch.float32).view(-1, 1, 1, 1)
    return scaled.round().clamp(0, 255).to(torch.uint8)


def _exposure_factors(n: int, generator: torch.Generator) -> torch.Tensor:
    """Per image: 1 with probability 1/2, else log-uniform in [1/4, 4]."""
    log_factor = (torch.rand(n, generator=generator, dtype=torch.float64) * 2 - 1) * math.log(_EXPOSURE_RANGE)
    keep = torch.rand(n, generator=generator) < 0.5
    return torch.where(keep, torch.ones(n, dtype=torch.float64), log_factor.exp())


def _with_exposures(data, seed: int):
    """``data`` and one copy of each image at another exposure: darker (1/4 to 1/2) or brighter (2 to 4), alternately."""
    generator = torch.Generator().manual_seed(seed)
    out = list(data)
    for images, xs, tilts in data:
        n = len(xs)
        magnitude = (torch.rand(n, generator=generator, dtype=torch.float64) + 1) * math.log(2)
        sign = torch.where(torch.arange(n) % 2 == 0, -1.0, 1.0).to(torch.float64)
        out.append((exposure(images, (sign * magnitude).exp()), xs, tilts))
    return out


# ----------------------------------------------------------------------------- loss


def forward_parts(pipeline: Pipeline, images: torch.Tensor):
    """``pipeline(images)`` keeping what the loss needs: ``(detections, accumulator, grid, frame)``."""
    return _forward(pipeline, images)[:4]


def _scale_gradient(x: torch.Tensor, factor: float) -> torch.Tensor:
    """``x`` in the forward pass; its gradient times ``factor`` in the backward pass."""
    return x if factor == 1.0 else x * factor + x.detach() * (1.0 - factor)


def _forward(pipeline: Pipeline, images: torch.Tensor, *, end_to_end: float = 1.0):
    """:func:`forward_parts` plus a CNN front-end's logits (``None`` for the paper's) and the crop ``(x0, y0, w, h)``.

    ``end_to_end`` scales the gradient that reaches the CNN through the accumulator (not the logits returned).
    """
    _, _, height, width = images.shape
    images = images.to(pipeline.device)
    logits = None
    if isinstance(pipeline.front_end, CNNFrontEnd):
        logits = pipeline.front_end.logits(images)
        edges = sparse_ridges(_scale_gradient(logits, end_to_end), keep_fraction=pipeline.front_end.keep_fraction)
    else:
        edges = pipeline.front_end(images)
    camera = None if pipeline.camera is None else pipeline.camera.for_image(width, height)
    x0, y0, w, h = _roi(camera, pipeline.crop_roi, width, height)
    frame = Frame(height, width, x0, y0)
    accumulator, grid = pipeline.lines(edges[..., y0:y0 + h, x0:x0 + w], frame)
    return pipeline.head((accumulator, grid), frame), accumulator, grid, frame, logits, (x0, y0, w, h)


def detection_loss(out: SoftDetections, accumulator: torch.Tensor, grid, frame: Frame, truth: torch.Tensor,
                   min_votes: torch.Tensor, *, separation_weight: float = 1.0, support_weight: float = 1.0,
                   x_weight: float = 1.0, found_weight: float = 1.0) -> tuple[torch.Tensor, dict[str, float]]:
    """The training loss of a batch and its parts (see the module docstring).

    Args:
        out: the head's :class:`~wirenet.heads.SoftDetections` (``(B,)`` x and score).
        accumulator: ``(B, Θ, R)`` votes, grid and frame: what the head saw.
        truth: ``(B,)`` float64 labelled x, ``nan`` where the image holds no wire.
        min_votes: the head's threshold in votes at this frame's width (0-d tensor, with gradient).
        separation_weight, support_weight, x_weight, found_weight: the terms' weights.

    Returns:
        ``(loss, {"separation", "support", "x", "found"})``: the loss a 0-d tensor (the mean over
        the batch of each image's terms), the parts as numbers (means over the images each applies to).

    Notes:
        All four terms are hinges, ``softplus(z / 0.1)``, on log-votes ``L = log(1 + votes)``:
        scaling every vote alike (a higher threshold, a stronger blur) moves no difference of
        logs. With ``t`` the soft maximum of ``L`` over the cells within 3 px of the label and
        ``c`` that over the other cells:

        - separation: ``c - t + log 1.2``, the true line ahead of every other by 20 %;
        - support: ``log(0.3 H) - t``, the true line voted for by 30 % of the ``H`` rows. Without
          it, losing to a crack has a way out that costs little: no edges at all (``t = c = 0``,
          and a lower ``min_votes``); the earlier cross-entropy over cells even preferred it
          (measured: GCH's high threshold then rose every step until no edge was left);
        - found: ``log(min_votes) - log(1 + score) + log 1.2`` on wire images, the opposite on
          images without one (``log(1 + score)``, so that a score of 0 still has a gradient);
        - x: ``log(1 + (dx / tol)^2)`` of the head's soft x against the label (wire images).
    """
    dtype = torch.float64
    truth = truth.to(device=accumulator.device, dtype=dtype)
    wire = ~torch.isnan(truth)
    tolerance = reference_tolerance(frame.width)
    log_votes = torch.log1p(accumulator.to(dtype).flatten(1))
    cell_x = middle_row_x(grid, frame, dtype).flatten()
    near = (cell_x[None] - torch.nan_to_num(truth)[:, None]).abs() <= max(tolerance, 3.0)
    none = torch.full_like(log_votes, -math.inf)
    h = _HINGE_SOFTNESS
    true_line = h * torch.logsumexp(torch.where(near, log_votes, none) / h, dim=1)
    true_line = torch.where(near.any(dim=1), true_line, torch.zeros_like(true_line))  # the line left the crop
    others = h * torch.logsumexp(torch.where(near, none, log_votes) / h, dim=1)
    separation = F.softplus((others - true_line + _MARGIN) / h)
    support = F.softplus((math.log(_SUPPORT_ROWS * frame.height) - true_line) / h)
    log_threshold = torch.log(min_votes.to(dtype))
    log_score = torch.log1p(out.score.to(dtype).clamp(min=0))
    found = torch.where(wire, F.softplus((log_threshold - log_score + _MARGIN) / h),
                        F.softplus((log_score - log_threshold + _MARGIN) / h))
    dx = (out.x.to(dtype) - torch.nan_to_num(truth)) / tolerance
    x_term = torch.log1p(dx * dx)
    zero = torch.zeros_like(found)
    per_image = (found_weight * found + torch.where(
        wire, separation_weight * separation + support_weight * support + x_weight * x_term, zero))

    def part(values: torch.Tensor, where: torch.Tensor) -> float:
        return float(values.detach()[where].mean()) if bool(where.any()) else 0.0

    everywhere = torch.ones_like(wire)
    return per_image.mean(), {"separation": part(separation, wire), "support": part(support, wire),
                              "x": part(x_term, wire), "found": part(found, everywhere)}


def reference_tolerance(width: int) -> float:
    """The detection-rate tolerance in pixels at this width (3 px at 4000 px, :mod:`wirenet.metrics`)."""
    from wirenet.metrics import TOLERANCE_PX_AT_4000

    return TOLERANCE_PX_AT_4000 * width / paper.PAPER_IMAGE_SIZE[0]


def _right(detections: Sequence[Detection], truth: torch.Tensor, width: int) -> int:
    tolerance = reference_tolerance(width)
    right = 0
    for d, t in zip(detections, truth.tolist()):
        if math.isnan(t):
            right += not d.found
        else:
            right += d.found and abs(d.x - t) <= tolerance
    return right


def evaluate(pipeline: Pipeline, data, *, batch_size: int = 4) -> dict[str, float]:
    """Detection rate (%) and mean loss of ``pipeline`` on loaded data (no gradients).

    Returns:
        ``{"rate", "loss", "images"}``.
    """
    right = images = 0
    loss_sum = 0.0
    with torch.no_grad():
        for batch, truth, _ in _batches(data, batch_size, None):
            out, acc, grid, frame = forward_parts(pipeline, batch)
            loss, _ = detection_loss(out, acc, grid, frame, truth, pipeline.head.min_votes_at(frame.width))
            right += _right(out.detections(), truth, frame.width)
            loss_sum += float(loss.detach()) * len(truth)
            images += len(truth)
    return {"rate": 100.0 * right / images, "loss": loss_sum / images, "images": images}


# ----------------------------------------------------------------------------- training


def _optimizer(pipeline: Pipeline, lr_scale: float, *, canny_unit: float = 1.0) -> torch.optim.Optimizer:
    """Adam with a step size per parameter in its own units (Adam's steps are about ``lr`` whatever the
    gradient's size, and a Canny threshold, a log-sigma and a conv weight live on different scales).

    ``canny_unit``: one gradient-magnitude unit in the thresholds' units (``1 / s`` for thresholds
    counted in a mean gradient ``s``), the smallest step a threshold takes."""
    slots = _slots(pipeline)
    values = get_values(pipeline)
    steps = {"blur_sigma": 0.1, "sharpen_amount": 0.1, "band_deg": 0.5, "min_votes": 0.1, "temperature": 0.1,
             "canny_low": max(canny_unit, 0.08 * values.get("canny_low", 0.0)),
             "canny_high": max(canny_unit, 0.08 * values.get("canny_high", 0.0)),
             "fourier_radius": max(1.0, 0.08 * values.get("fourier_radius", 0.0))}
    groups, seen = [], set()
    for key, (module, attr, _) in slots.items():
        p = getattr(module, attr)
        groups.append({"params": [p], "lr": steps[key] * lr_scale, "name": key})
        seen.add(id(p))
    rest = [p for p in pipeline.parameters() if p.requires_grad and id(p) not in seen]
    if rest:  # the CNN's weights
        # 1e-2: with the dense ridge term, 12 epochs at 3e-3 reached 33 % validation, at 1e-2 67 %
        groups.append({"params": rest, "lr": 1e-2 * lr_scale, "name": "cnn"})
    return torch.optim.Adam(groups)


def _freeze_fixed(pipeline: Pipeline) -> None:
    """Parameters that are not learnt here (the Emboss kernel, distortion) get no gradient."""
    learnt = {id(getattr(m, a)) for m, a, _ in _slots(pipeline).values()}
    cnn = pipeline.front_end.net if hasattr(pipeline.front_end, "net") else None
    learnt |= {id(p) for p in (cnn.parameters() if cnn is not None else ())}
    for p in pipeline.parameters():
        if id(p) not in learnt:
            p.requires_grad_(False)


def _draw(rng: np.random.Generator, start: dict[str, Any], *, canny_unit: float = 1.0) -> dict[str, Any]:
    """One random-search candidate: each learnable value drawn over a range around the paper's
    (Canny's high threshold 5 to 300 gradient units, ``canny_unit`` each)."""
    def log_uniform(lo: float, hi: float) -> float:
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))

    values = dict(start)
    if "blur_sigma" in start:
        values["blur_sigma"] = log_uniform(0.3, 3.0)
    if "sharpen_amount" in start:
        values["sharpen_amount"] = float(rng.uniform(0.0, 3.0))
    if "fourier_radius" in start:
        values["fourier_radius"] = log_uniform(10.0, 1000.0)
    if "canny_high" in start:
        high = log_uniform(5.0 * canny_unit, 300.0 * canny_unit)
        values["canny_high"], values["canny_low"] = high, float(rng.uniform(0.0, high))
    values["band_deg"] = float(rng.uniform(1.0, MAX_BAND_DEG))
    values["min_votes"] = start["min_votes"] * log_uniform(0.25, 4.0)
    values["temperature"] = log_uniform(0.02, 0.5)
    return values


def _fingerprint(**config: Any) -> str:
    return json.dumps(config, sort_keys=True, default=str)


def train(train_dir: str | os.PathLike, val_dir: str | os.PathLike, *, out: str | os.PathLike, preset: str = "gch",
          view: str | None = None, frontend: str = "paper", search: str = "gradient", epochs: int = 6,
          patience: int = 3, batch_size: int = 4, lr_scale: float = 1.0, seed: int = 0, cnn_channels: int = 16,
          augment: str = "none", canny_width: float = DEFAULT_CANNY_WIDTH, ridge_weight: float = 1.0,
          end_to_end: float = 0.0, canny_units: str = "gradient",
          camera: CameraModel | None = None, device: str = "cpu", restart: bool = False, progress: bool = True,
          plot: str | os.PathLike | None = None, log: Callable[[str], None] = print,
          stop_after_epochs: int | None = None) -> dict[str, Any]:
    """Learn a preset's parameters (or a CNN front-end) from labelled folders; write a params file.

    Args:
        train_dir, val_dir: labelled folders (images and a ``labels.csv``, see :func:`load_labelled`).
        out: the params JSON to write; its checkpoint is ``out`` with ``.ckpt.pt`` appended.
        preset: the paper's method whose front-end and starting values are learnt.
        view: learn this view only; ``None``: every view in ``train_dir``, one set each.
        frontend: ``"paper"`` or ``"cnn"`` (:class:`wirenet.frontends.CNNFrontEnd`, its weights
            saved next to ``out``).
        search: ``"gradient"`` (Adam through the surrogates) or ``"random"`` (the baseline, same
            number of pipeline evaluations).
        epochs: passes over the training images (for ``random``: candidates, the first the hand-set values).
        patience: stop after this many epochs in a row in which neither the validation rate nor
            the validation loss improved on its best so far (gradient only; the parameters kept
            are still those of the best rate, see :func:`_epoch_improves`).
        batch_size: images per step.
        lr_scale: factor on every step size.
        seed: data order, CNN initialisation and random draws.
        canny_width: the width of the Canny surrogate's sigmoids while training, as a fraction of
            the high threshold (:func:`wirenet.ops.canny.canny`'s ``relative_temperature``; the
            forward pass stays exact, only the gradient changes). The op's own 0.05 feels a
            chain only within a few percent of a threshold; a dark frame's wire, at a fifth of
            it, needs about 0.5 to be felt at all.
        ridge_weight: the CNN front-end's dense term (:func:`wirenet.frontends.wire_ridge_loss`,
            the labelled line's pixels against the rest, from the labels' ``tilt`` column) added
            to the detection loss with this weight; ``0``: the detection loss alone. Ignored for
            the paper's front-end.
        end_to_end: the factor on the detection loss's gradient that reaches the CNN through the
            accumulator (the band and the head always get all of it). ``0`` (the default): the
            network learns from its dense term alone. Measured on a 1000 x 750 twin (RtoR, 12
            epochs): the full gradient (``1``, dense term weight 1 or 30) left the validation
            rate at 0 % and the training loss rising; ``1e-3`` and ``0`` both reached 67 %.
        augment: ``"none"``, or ``"exposure"``: each training image of a gradient step is, with
            probability 1/2, shown at an exposure log-uniform between 1/4 and 4 times its own
            (:func:`exposure`), and both searches validate on the validation images plus one
            copy of each, darker (1/4 to 1/2) or brighter (2 to 4), so that the parameters they
            keep hold up under other light (e.g. a dark session never trained on).
        canny_units: ``"gradient"`` (the paper's thresholds, in gradient-magnitude units) or
            ``"mean_gradient"``: the thresholds learnt (or drawn) are multiples of each image's
            own mean gradient magnitude (:class:`wirenet.pipeline.PaperFrontEnd`), which follow
            a frame shown darker or brighter. Both searches then start from the paper's
            thresholds divided by the median mean gradient ``s`` of the view's training images,
            and count a threshold's smallest step (and random search its range) in units of ``1 / s``.
            Written to the params file as its top-level ``"canny_units"``.
        camera: the camera of every image; ``None``: each view's camera from the paper.
        restart: ignore an existing checkpoint.
        plot: where to draw loss and validation rate per epoch (PNG; needs matplotlib);
            ``None``: ``out`` with ``.png``.
        stop_after_epochs: leave after this many epochs of this call, checkpoint kept (for tests
            of resuming; an interrupted run behaves the same).

    Returns:
        The params written to ``out`` (a dict), or ``{}`` when stopped by ``stop_after_epochs``.

    Raises:
        ValueError: bad arguments or data, or a checkpoint of another configuration.
    """
    if preset not in paper.METHODS:
        raise ValueError(f"--preset {preset!r}: choose one of {', '.join(paper.METHODS)}")
    if frontend not in FRONTENDS:
        raise ValueError(f"--frontend {frontend!r}: choose one of {', '.join(FRONTENDS)}")
    if search not in SEARCHES:
        raise ValueError(f"--search {search!r}: choose one of {', '.join(SEARCHES)}")
    for flag, value, zero_ok in (("--canny-width", canny_width, False), ("--ridge-weight", ridge_weight, True),
                                 ("--end-to-end", end_to_end, True)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                math.isfinite(value) and (value >= 0 if zero_ok else value > 0)):
            kind = "a finite number >= 0" if zero_ok else "a finite positive number"
            raise ValueError(f"{flag} must be {kind}, got {value!r}")
    if augment not in AUGMENTS:
        raise ValueError(f"--augment {augment!r}: choose one of {', '.join(AUGMENTS)}")
    if view is not None and view not in paper.VIEWS:
        raise ValueError(f"--view {view!r}: choose one of {', '.join(paper.VIEWS)}")
    if canny_units not in CANNY_UNITS:
        raise ValueError(f"--canny-units {canny_units!r}: choose one of {', '.join(CANNY_UNITS)}")
    if canny_units != "gradient" and frontend == "cnn":
        raise ValueError("--canny-units applies to the paper's front-end; a CNN front-end has no Canny")
    if search == "random" and frontend == "cnn":
        raise ValueError("--search random draws the preset's parameters; a CNN front-end is trained by gradient")
    for name, value in (("epochs", epochs), ("batch_size", batch_size), ("patience", patience)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    out = Path(out)
    try:  # before any training: a checkpoint that cannot be written would lose an epoch's work
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"--out {out}: cannot create its folder ({exc.strerror or exc})") from None
    train_samples = load_labelled(train_dir, view=view)
    val_samples = load_labelled(val_dir, view=view)
    views = sorted({s.view for s in train_samples}, key=paper.VIEWS.index)
    ckpt_path = Path(str(out) + ".ckpt.pt")
    fingerprint = _fingerprint(train=os.path.realpath(train_dir), val=os.path.realpath(val_dir), preset=preset,
                               views=views, frontend=frontend, search=search, batch_size=batch_size,
                               lr_scale=lr_scale, seed=seed, cnn_channels=cnn_channels, camera=camera,
                               augment=augment, canny_width=canny_width,
                               **({"canny_units": canny_units} if canny_units != "gradient" else {}),
                               **({"ridge_weight": ridge_weight, "end_to_end": end_to_end} if frontend == "cnn" else {}))
    state: dict[str, Any] = {"fingerprint": fingerprint, "views": {}}
    if ckpt_path.exists() and not restart:
        state = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        if state.get("fingerprint") != fingerprint:
            raise ValueError(f"{ckpt_path}: a checkpoint of another configuration (data, preset, search or "
                             f"options differ); pass --restart to start over, or another --out")
        log(f"resuming from {ckpt_path}")
    result: dict[str, Any] = {"format": PARAMS_FORMAT, "preset": preset, "frontend": frontend,
                              "name": "cnn" if frontend == "cnn" else f"{preset}-{'learned' if search == 'gradient' else 'random'}",
                              **({"canny_units": canny_units} if canny_units != "gradient" else {}),
                              "views": {}, "training": {}}
    epochs_run = 0
    for v in views:
        base = camera or CameraModel.preset(paper.VIEW_CAMERA[v])
        train_data = _load_images([s for s in train_samples if s.view == v])
        val_samples_v = [s for s in val_samples if s.view == v]
        if not val_samples_v:
            raise ValueError(f"{val_dir}: no labelled images of view {v} to validate on (--train has some)")
        val_data = _load_images(val_samples_v)
        if augment == "exposure":
            val_data = _with_exposures(val_data, seed)
        n_train = sum(len(x) for _, x, _ in train_data)
        pipeline = build_learnable(preset, v, base, frontend=frontend, device=device, cnn_channels=cnn_channels,
                                   seed=seed, canny_units=canny_units)
        _freeze_fixed(pipeline)
        canny_unit, scale_info = 1.0, {}
        if canny_units == "mean_gradient":
            typical = _median_mean_gradient(pipeline, train_data, batch_size)
            if not typical > 0:
                raise ValueError(f"{train_dir}: the training images of view {v} have no gradient at all; "
                                 f"thresholds relative to it (--canny-units mean_gradient) are undefined")
            canny_unit, scale_info = 1.0 / typical, {"mean_gradient_median": typical}
            hand = reference.paper_params(preset, v)
            set_values_(pipeline, {"canny_low": hand.canny_low * canny_unit, "canny_high": hand.canny_high * canny_unit})
        if isinstance(pipeline.front_end, PaperFrontEnd):
            pipeline.front_end.canny.relative_temperature = float(canny_width)
        hand_set = get_values(pipeline)
        optimizer = _optimizer(pipeline, lr_scale, canny_unit=canny_unit) if search == "gradient" else None
        vs = state["views"].get(v)
        if vs is None:
            vs = {"epoch": 0, "history": [], "best": None, "bad_epochs": 0, "done": False, "evaluations": 0}
        else:
            pipeline.load_state_dict(vs["model"])
            if optimizer is not None and vs.get("optim") is not None:
                optimizer.load_state_dict(vs["optim"])
        start = time.perf_counter() - vs.get("seconds", 0.0)
        if vs["epoch"] == 0 and not vs["history"]:
            # epoch 0: the hand-set values, the reference both searches start from
            metrics0 = evaluate(pipeline, val_data, batch_size=batch_size)
            vs["history"].append({"epoch": 0, "train_loss": None, "val_rate": metrics0["rate"],
                                  "val_loss": metrics0["loss"], "values": get_values(pipeline)})
            vs["best"] = _snapshot(pipeline, metrics0, 0)
            vs["lowest_val_loss"] = metrics0["loss"]
            vs["hand_set_val_rate"] = metrics0["rate"]
        desc = f"learn {preset if frontend == 'paper' else 'cnn'} {v} ({search})"
        from tqdm.auto import tqdm

        with tqdm(total=epochs * n_train, initial=vs["epoch"] * n_train, disable=not progress, unit="img",
                  desc=desc, dynamic_ncols=True) as bar:
            while not vs["done"] and vs["epoch"] < epochs:
                if stop_after_epochs is not None and epochs_run >= stop_after_epochs:
                    return {}
                epoch = vs["epoch"] + 1
                if search == "gradient":
                    pipeline.train()
                    generator = torch.Generator().manual_seed(seed * 100003 + epoch)
                    loss_sum = 0.0
                    for batch, truth, tilt in _batches(train_data, batch_size, generator):
                        if augment == "exposure":
                            batch = exposure(batch, _exposure_factors(len(truth), generator))
                        out_b, acc, grid, frame, logits, roi = _forward(pipeline, batch, end_to_end=end_to_end)
                        loss, _ = detection_loss(out_b, acc, grid, frame, truth,
                                                 pipeline.head.min_votes_at(frame.width))
                        if logits is not None and ridge_weight > 0:
                            loss = loss + ridge_weight * wire_ridge_loss(logits, truth, tilt, roi=roi)
                        optimizer.zero_grad(set_to_none=True)
                        loss.backward()
                        optimizer.step()
                        project_(pipeline)
                        loss_sum += float(loss.detach()) * len(truth)
                        vs["evaluations"] += len(truth)
                        bar.update(len(truth))
                        bar.set_postfix(loss=f"{float(loss.detach()):.3f}")
                    train_loss = loss_sum / n_train
                    pipeline.eval()
                else:
                    # candidate `epoch` (the hand-set values were candidate 0, on the validation set only)
                    rng = np.random.default_rng([seed, paper.VIEWS.index(v), epoch])
                    set_values_(pipeline, _draw(rng, hand_set, canny_unit=canny_unit))
                    project_(pipeline)
                    train_metrics = evaluate(pipeline, train_data, batch_size=batch_size)
                    train_loss = train_metrics["loss"]
                    vs["evaluations"] += n_train
                    bar.update(n_train)
                val = evaluate(pipeline, val_data, batch_size=batch_size)
                vs["epoch"] = epoch
                vs["history"].append({"epoch": epoch, "train_loss": train_loss, "val_rate": val["rate"],
                                      "val_loss": val["loss"], "values": get_values(pipeline)})
                bar.set_postfix(loss=f"{train_loss:.3f}", val=f"{val['rate']:.0f}%")
                better_pick, lower_loss = _epoch_improves(val, vs)
                if better_pick:
                    vs["best"] = _snapshot(pipeline, val, epoch)
                if lower_loss:
                    vs["lowest_val_loss"] = val["loss"]
                if better_pick or lower_loss:
                    vs["bad_epochs"] = 0
                else:
                    vs["bad_epochs"] += 1
                    if search == "gradient" and vs["bad_epochs"] >= patience:
                        vs["done"] = True
                        log(f"{v}: no better validation rate or loss for {patience} epochs, stopped after epoch {epoch}")
                vs["model"] = pipeline.state_dict()
                vs["optim"] = optimizer.state_dict() if optimizer is not None else None
                vs["seconds"] = time.perf_counter() - start
                state["views"][v] = vs
                _save_checkpoint(state, ckpt_path)
                epochs_run += 1
        vs["done"] = True
        state["views"][v] = vs
        _save_checkpoint(state, ckpt_path)
        best = vs["best"]
        entry = dict(best["values"])
        if frontend == "cnn":
            net = RidgeNet(channels=cnn_channels)
            net.load_state_dict(best["cnn"])
            weights = out.with_name(f"{out.stem}.{v}.cnn.pt")
            save_frontend(net, weights, view=v, epoch=best["epoch"])
            entry["cnn_weights"] = weights.name
        result["views"][v] = entry
        result["training"][v] = {
            "train": str(train_dir), "val": str(val_dir), "train_images": n_train, "search": search,
            "augment": augment, "canny_width": canny_width, **scale_info,
            **({"ridge_weight": ridge_weight, "end_to_end": end_to_end} if frontend == "cnn" else {}), "val_images": sum(len(x) for _, x, _ in val_data),
            "best_epoch": best["epoch"], "val_rate": best["val_rate"], "hand_set_val_rate": vs["hand_set_val_rate"],
            "evaluations": vs["evaluations"], "seconds": round(vs.get("seconds", 0.0), 1),
            "history": [{k: h[k] for k in ("epoch", "train_loss", "val_rate", "val_loss")} for h in vs["history"]],
        }
        log(f"{v}: validation rate {vs['hand_set_val_rate']:.1f}% hand-set -> {best['val_rate']:.1f}% "
            f"(epoch {best['epoch']}, {vs['evaluations']} pipeline evaluations, {vs.get('seconds', 0):.0f} s)")
        if best["epoch"] == 0 and len(vs["history"]) > 1:
            kept = "the untrained network's weights" if frontend == "cnn" else "the hand-set values"
            hint = ("more --epochs or --patience, or more training images" if search == "gradient"
                    else "more --epochs, i.e. candidates")
            log(f"{v}: no epoch beat epoch 0 on the validation images; {kept} are kept ({hint} may help)")
    save_params(out, result)
    _plot(result, Path(plot) if plot else out.with_suffix(".png"), log)
    return result


def _epoch_improves(val: dict[str, float], vs: dict[str, Any]) -> tuple[bool, bool]:
    """Whether an epoch's validation ``val`` gives a better pick than ``vs["best"]`` (a higher
    rate; at the same rate, a lower loss), and whether it lowers the lowest validation loss so far.

    The pick is rate first, since the rate is what the parameters are for. Early stopping waits
    while either improves: a CNN front-end that starts by reporting nothing scores every frame
    without a wire as right, and its first trained epochs, which report lines, score lower while
    its validation loss falls by five times or more (measured: RtoL of two twin seeds, stopped
    after six epochs under a rule that waited for the rate alone).
    """
    lowest = vs.get("lowest_val_loss")
    if lowest is None:  # a checkpoint written before the lowest loss was kept
        lowest = min((h["val_loss"] for h in vs["history"][:-1]), default=math.inf)
    better_pick = (val["rate"], -val["loss"]) > (vs["best"]["val_rate"], -vs["best"]["val_loss"])
    return better_pick, val["loss"] < lowest


def _median_mean_gradient(pipeline: Pipeline, data, batch_size: int) -> float:
    """The median over ``data``'s images of the mean gradient of what Canny sees (its threshold scale)."""
    front = pipeline.front_end
    scales = []
    with torch.no_grad():
        for batch, _, _ in _batches(data, batch_size, None):
            scales.append(mean_gradient(front.preprocess(batch.to(pipeline.device))).cpu())
    return float(torch.cat(scales).median())


def _snapshot(pipeline: Pipeline, metrics: dict[str, float], epoch: int) -> dict[str, Any]:
    snap = {"epoch": epoch, "val_rate": metrics["rate"], "val_loss": metrics["loss"], "values": get_values(pipeline)}
    if hasattr(pipeline.front_end, "net"):
        snap["cnn"] = copy.deepcopy({k: v.detach().cpu() for k, v in pipeline.front_end.net.state_dict().items()})
    return snap


def _save_checkpoint(state: dict[str, Any], path: Path) -> None:
    partial = Path(str(path) + ".part")
    torch.save(state, partial)
    os.replace(partial, path)  # a run killed while saving keeps the previous checkpoint


def _plot(result: dict[str, Any], path: Path, log: Callable[[str], None]) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log("matplotlib is not installed (pip install 'wirenet[plot]'): no plot; the history is in the params file")
        return
    fig, (ax_loss, ax_rate) = plt.subplots(1, 2, figsize=(9, 3.5))
    for v, info in result["training"].items():
        epochs = [h["epoch"] for h in info["history"]]
        ax_loss.plot(epochs[1:], [h["train_loss"] for h in info["history"]][1:], marker="o", label=f"{v} train")
        ax_loss.plot(epochs, [h["val_loss"] for h in info["history"]], ls="--", label=f"{v} val")
        ax_rate.plot(epochs, [h["val_rate"] for h in info["history"]], marker="o", label=v)
    ax_loss.set(xlabel="epoch (random search: candidate)", ylabel="loss", title="loss")
    ax_rate.set(xlabel="epoch (random search: candidate)", ylabel="%", title="validation detection rate", ylim=(-5, 105))
    ax_loss.legend(fontsize=7)
    ax_rate.legend(fontsize=7)
    fig.suptitle(f"wirenet learn: {result['name']}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    log(f"plot: {path}")


def random_search(train_dir, val_dir, *, out, **options: Any) -> dict[str, Any]:
    """:func:`train` with ``search="random"``: the paper's way of setting parameters, as a baseline."""
    return train(train_dir, val_dir, out=out, search="random", **options)


# ----------------------------------------------------------------------------- params files


def save_params(path: str | os.PathLike, params: dict[str, Any]) -> None:
    """Write a params dict as indented JSON (checked first with the rules of :func:`load_params`)."""
    _check_params(params, Path(path))
    partial = Path(str(path) + ".part")
    partial.write_text(json.dumps(params, indent=1) + "\n", encoding="utf-8")
    os.replace(partial, path)


def load_params(path: str | os.PathLike) -> dict[str, Any]:
    """Read and check a params file.

    Raises:
        ValueError: a missing or unreadable file, or a bad entry; the message names the file and
            the key (e.g. ``params.json: views.RtoR.canny_high: must be a number in [0, 1000]``).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the params file ({exc.strerror or exc})") from None
    try:
        params = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    _check_params(params, path)
    return params


def _check_params(params: Any, path: Path) -> None:
    def bad(key: str, why: str) -> ValueError:
        return ValueError(f"{path}: {key}: {why}")

    if not isinstance(params, dict):
        raise bad("(top level)", "must be a JSON object")
    if params.get("format") != PARAMS_FORMAT:
        raise bad("format", f"must be {PARAMS_FORMAT!r}, got {params.get('format')!r}")
    if params.get("preset") not in paper.METHODS:
        raise bad("preset", f"must be one of {', '.join(paper.METHODS)}, got {params.get('preset')!r}")
    if params.get("frontend", "paper") not in FRONTENDS:
        raise bad("frontend", f"must be one of {', '.join(FRONTENDS)}, got {params.get('frontend')!r}")
    if not isinstance(params.get("name", ""), str):
        raise bad("name", "must be a string")
    if params.get("canny_units", "gradient") not in CANNY_UNITS:
        raise bad("canny_units", f"must be one of {', '.join(CANNY_UNITS)}, got {params.get('canny_units')!r}")
    if params.get("canny_units", "gradient") != "gradient" and params.get("frontend", "paper") != "paper":
        raise bad("canny_units", "applies to the paper's front-end only (a cnn front-end has no Canny)")
    views = params.get("views")
    if not isinstance(views, dict) or not views:
        raise bad("views", "must be an object with one entry per view (LtoL, LtoR, RtoL, RtoR)")
    for view, values in views.items():
        if view not in paper.VIEWS:
            raise bad(f"views.{view}", f"not a view; use {', '.join(paper.VIEWS)}")
        if not isinstance(values, dict):
            raise bad(f"views.{view}", "must be an object of parameter values")
        for key, value in values.items():
            where = f"views.{view}.{key}"
            if key == "blur_ksize":
                if isinstance(value, bool) or not isinstance(value, int) or value < 1 or value % 2 == 0:
                    raise bad(where, f"must be an odd positive integer, got {value!r}")
            elif key == "cnn_weights":
                if not isinstance(value, str) or not value:
                    raise bad(where, "must be the name of a weights file (relative to the params file)")
            elif key in RANGES:
                lo, hi = RANGES[key]
                if isinstance(value, bool) or not isinstance(value, (int, float)) or not lo <= value <= hi:
                    raise bad(where, f"must be a number in [{lo:g}, {hi:g}], got {value!r}")
            else:
                raise bad(where, f"unknown key; known: blur_ksize, cnn_weights, {', '.join(RANGES)}")
        if "canny_low" in values and "canny_high" in values and values["canny_low"] > values["canny_high"]:
            raise bad(f"views.{view}.canny_low", f"must be <= canny_high ({values['canny_high']!r}), "
                                                 f"got {values['canny_low']!r}")
        if params.get("frontend") == "cnn" and "cnn_weights" not in values:
            raise bad(f"views.{view}.cnn_weights", "missing: a cnn front-end needs its weights file")
        expected = reference.paper_params(params["preset"], view).gaussian_ksize
        if params.get("frontend", "paper") == "paper" and values.get("blur_ksize", expected) != expected:
            raise bad(f"views.{view}.blur_ksize", f"{params['preset']}'s kernel is {expected}; it is not learnt")


def params_engine(params: dict[str, Any] | str | os.PathLike, *, device: str = "cpu",
                  base: str | os.PathLike | None = None):
    """A ``wirenet.detect`` engine ``(images, camera, view) -> detections`` running learnt params.

    Args:
        params: a params dict (then ``base``, the folder its CNN weights are named from) or a file.
        device: torch device.

    Each view's values come from ``params["views"][view]``; a file with a single view serves every
    view; another view is refused (an error naming the file and the view).
    """
    label = "params"
    if not isinstance(params, dict):
        label = str(params)
        base = Path(params).parent
        params = load_params(params)
    base = Path(base or ".")
    views = params["views"]
    pipelines: dict[tuple, Pipeline] = {}

    def run(images, camera, view):
        values = views.get(view)
        key = view
        if values is None:
            if len(views) != 1:
                raise ValueError(f"{label}: views.{view}: no parameters for this view (the file has "
                                 f"{', '.join(views)})")
            key, values = next(iter(views.items()))
        if (key, camera) not in pipelines:
            pipelines.clear()
            frontend: Any = "paper"
            if params.get("frontend") == "cnn":
                frontend = CNNFrontEnd(camera, net=load_frontend(base / values["cnn_weights"]))
            pipe = build_learnable(params["preset"], key, camera, values=values, frontend=frontend, device=device,
                                   canny_units=params.get("canny_units", "gradient"))
            pipelines[(key, camera)] = pipe.eval()
        pipe = pipelines[(key, camera)]
        with torch.no_grad():
            out = pipe(torch.from_numpy(np.stack(images))[:, None].to(device))
        return out.detections()

    return run
