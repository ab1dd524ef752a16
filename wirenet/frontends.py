"""A learned front-end: a small CNN from raw images to ridge maps, for the paper's accumulator and head.

:class:`CNNFrontEnd` takes the place of :class:`wirenet.pipeline.PaperFrontEnd` in a
:class:`wirenet.pipeline.Pipeline`: raw ``(B, 1, H, W)`` 8-bit images in, ``(B, 1, H, W)`` maps on
the 0-255 scale out (255 = "wire pixel", like a Canny edge), so the same near-vertical accumulator
and head read it. The image is first undistorted with the OpenCV-exact op (the head reports x in
``cv2.undistort``'s frame), put in units of its own noise (:func:`noise_normalise`), and
:func:`ridge_cnn` runs a few convolutions. ``wirenet learn --frontend cnn`` teaches them which
pixels are wire with :func:`wire_ridge_loss` (dense: the labelled line in every row). The weights are
camera-independent; :func:`save_frontend` / :func:`load_frontend` keep them in a ``torch.save``
file with the network's shape, so a file trained for one camera serves any.

Example:
    >>> from wirenet.camera import CameraModel
    >>> front = CNNFrontEnd(CameraModel.preset("C2"), channels=4, seed=0)
    >>> front(torch.randint(0, 256, (2, 1, 30, 40), dtype=torch.uint8)).shape
    torch.Size([2, 1, 30, 40])
    >>> sum(p.numel() for p in front.net.parameters())
    321
"""

from __future__ import annotations

import math
import os
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from wirenet.camera import CameraModel
from wirenet.ops.undistort import Undistort

__all__ = ["FRONTEND_FORMAT", "LOCAL_COLUMNS", "CNNFrontEnd", "RidgeNet", "load_frontend", "noise_normalise",
           "ridge_cnn", "ridge_logits", "save_frontend", "sparse_ridges", "wire_ridge_loss"]

#: The ``format`` entry of a saved front-end file.
FRONTEND_FORMAT = "wirenet-cnn-frontend/3"  # /2: noise-normalised input, the column layer; /3: local contrast


def noise_normalise(images: torch.Tensor) -> torch.Tensor:
    """Each pixel's local contrast in units of the image's own pixel noise, bounded: what
    :func:`ridge_logits` feeds the network.

    Args:
        images: ``(B, 1, H, W)`` on the 0-255 scale (uint8 or float).

    Returns:
        ``(B, 1, H, W)`` float32, ``c tanh(d / c)`` with ``d = (image - local) / (4 s)`` and
        ``c = 4``: ``local`` the mean of the pixel's row over the :data:`LOCAL_COLUMNS` columns
        centred on it (replicated at the borders), ``s`` the robust spread (1.4826 MAD) of the
        image's horizontal second differences, ``sqrt(6)`` times the pixel noise for white noise,
        taken from every 4th row, at least 0.25 grey levels (a flat image).

    Raises:
        ValueError: ``images`` is not ``(B, 1, H, W)`` or is under 3 pixels wide.

    Notes:
        A dark session is the same scene with fewer grey levels: its wire is a few levels against
        noise of one or two. Scaled to 0-255 alone, the network would see a bright session's wire
        and a dark session's as different signals (measured on a 1000 x 750 twin, RtoL, 200 steps of
        the dense term: 1 of 6 validation wires localised with a fixed scale, 4 with this one).
        In noise units they are the same, and a ridge of a given signal-to-noise ratio gets
        the same answer in any light.

        A wire is a local feature, and the network's ReLU layers extrapolate linearly: measured
        from the image's mean, the glare and bright bands of a dark frame stood 20-40 noise units
        out, beyond anything the bright training frames showed, and a trained net's logits there
        reached 38 (a "line" in every LtoR session-3 frame of seed 11, 350 px from the wire). From
        the row's local mean and bounded at 4 units (16 spreads; a bright session's wire stands
        at 2-5), shading and glare look alike in every session, and a step edge saturates while
        keeping its shape. With the ranking term of :func:`wire_ridge_loss`,
        ``examples/train_cnn_frontend.py`` on four views found 14 and 13 of 24 session-3 frames
        of twin seeds 11 and 12, against 11 and 9 with the image's mean (docs/learning.md, "The
        CNN front-end").

    Example:
        >>> x = noise_normalise(torch.randint(0, 256, (2, 1, 16, 16), dtype=torch.uint8))
        >>> x.shape, x.dtype, bool(x.abs().max() < 4)
        (torch.Size([2, 1, 16, 16]), torch.float32, True)
    """
    if images.dim() != 4 or images.shape[1] != 1 or images.shape[-1] < 3:
        raise ValueError(f"images must be (B, 1, H, W) with W >= 3 (the noise is read from second differences "
                         f"along the rows), got {tuple(images.shape)}")
    x = images.to(torch.float32)
    sample = x[:, 0, ::4]
    d2 = (sample[..., 2:] - 2 * sample[..., 1:-1] + sample[..., :-2]).flatten(1)
    median = d2.median(dim=1, keepdim=True).values
    spread = 1.4826 * (d2 - median).abs().median(dim=1).values.clamp(min=0.25)
    half = LOCAL_COLUMNS // 2
    local = F.avg_pool2d(F.pad(x, (half, half, 0, 0), mode="replicate"), (1, LOCAL_COLUMNS), stride=1)
    contrast = (x - local) / (4.0 * spread.view(-1, 1, 1, 1))
    return _INPUT_BOUND * torch.tanh(contrast / _INPUT_BOUND)


#: Columns of the row over which :func:`noise_normalise` takes each pixel's local mean.
LOCAL_COLUMNS = 15

#: :func:`noise_normalise`'s soft bound, in its units (4 spreads of the second differences).
_INPUT_BOUND = 4.0


def ridge_logits(images: torch.Tensor, net: nn.Module) -> torch.Tensor:
    """``net``'s ``(B, 1, H, W)`` logits for 8-bit-scale images (uint8 or float on 0-255), in noise units (:func:`noise_normalise`)."""
    return net(noise_normalise(images))


def sparse_ridges(logits: torch.Tensor, *, keep_fraction: float = 0.05) -> torch.Tensor:
    """Map ``(B, 1, H, W)`` logits to a sparse 0-255 ridge map (see :func:`ridge_cnn`)."""
    if not 0 < keep_fraction <= 1:
        raise ValueError(f"keep_fraction must be in (0, 1], got {keep_fraction!r}")
    y = 255.0 * torch.sigmoid(logits)
    if keep_fraction >= 1:
        return y
    with torch.no_grad():
        # chosen on the logits, not on y: a saturated sigmoid makes whole regions exactly 255, every
        # pixel of them a "maximum" at the quantile, and the map dense (measured: 47-93 % of the
        # pixels kept after training); a flat run keeps no pixel (strictly above its left neighbour)
        padded = F.pad(logits, (1, 1, 0, 0), mode="replicate")
        keep = (logits > padded[..., :-2]) & (logits >= padded[..., 2:])
        # a border column has one neighbour only: with the replicated pad, any rise towards the
        # border made it a "ridge" (measured: the trained net's lines sat at x = W - 1)
        keep[..., 0] = False
        keep[..., -1] = False
        # the threshold from every 7th pixel: a quantile of the whole map costs a full sort
        level = torch.quantile(logits.flatten(1)[:, ::7], 1 - keep_fraction, dim=1).view(-1, 1, 1, 1)
        keep &= logits >= level
    # straight-through selection: a pixel left out still learns what its votes would add (the
    # accumulator's gradient reaches every pixel), so the net can raise a wire it does not yet keep
    return y * keep + (y - y.detach()) * ~keep


def ridge_cnn(images: torch.Tensor, net: nn.Module, *, keep_fraction: float = 0.05) -> torch.Tensor:
    """Run ``net`` on 8-bit-scale images and map its logits to a sparse 0-255 ridge map.

    Args:
        images: ``(B, 1, H, W)`` images on the 0-255 scale (uint8 or float).
        net: any ``(B, 1, H, W) -> (B, 1, H, W)`` module of logits (a :class:`RidgeNet`).
        keep_fraction: per image, only pixels among this top fraction of the map that are also
            horizontal local maxima (a near-vertical ridge's cross-section) keep their value;
            ``1.0`` keeps every pixel.

    Returns:
        ``(B, 1, H, W)`` float32, ``255 * sigmoid(logits)`` where kept, else 0: bounded like a
        Canny map, never negative (votes are weights), and sparse, because the accumulator's cost
        grows with the non-zero pixels (a dense map costs 50 times a Canny map's votes). The
        selection is piecewise constant and straight-through: gradients reach every pixel, as
        if it were kept.

    Example:
        >>> out = ridge_cnn(torch.zeros(1, 1, 8, 8), RidgeNet(channels=2, seed=0), keep_fraction=1.0)
        >>> out.shape
        torch.Size([1, 1, 8, 8])
    """
    return sparse_ridges(ridge_logits(images, net), keep_fraction=keep_fraction)


def wire_ridge_loss(logits: torch.Tensor, x: torch.Tensor, tilt: torch.Tensor, *,
                    roi: tuple[int, int, int, int] | None = None, guard_px: float = 2.0,
                    rank_weight: float = 1.0) -> torch.Tensor:
    """Dense supervision of a ridge map by the labelled wire line: balanced binary cross-entropy and a
    per-row ranking term.

    Args:
        logits: ``(B, 1, H, W)`` ridge logits in the undistorted frame (:meth:`CNNFrontEnd.logits`).
        x: ``(B,)`` the wire's x at the middle row (``nan``: no wire in the image).
        tilt: ``(B,)`` its slope dx/dy (``nan``: unknown; such wire images add nothing).
        roi: ``(x0, y0, w, h)``, the region the accumulator sees (``None``: the whole map).
        guard_px: pixels between 0.5 and this far from the line count neither way.
        rank_weight: weight of the ranking term (``0``: the balanced cross-entropy alone).

    Returns:
        0-d tensor, the mean over the images that have a term: on a wire image the mean BCE of its
        wire pixels (within half a pixel of the line ``u = x + tilt (v - (H - 1) / 2)``, one or two
        per row) plus that of its background (farther than ``guard_px``), plus ``rank_weight``
        times the mean over its rows of ``-log`` of the wire pixels' share of the row's softmax
        (the guard band included: the wire must also outrank its neighbours); on an image without a
        wire, the background's BCE alone. ``0`` (with a gradient) when no image has a term.

    Notes:
        The detection loss reaches the network only through the accumulator's few winning lines,
        which is a weak and noisy signal at the start (measured: 72 Adam steps left it flat and
        the net at 0 % found). A twin knows the wire's line in every row, so the network can be
        told directly which pixels are wire; the two means weigh the one wire pixel of a row as
        much as its thousand others.

        The accumulator then counts, row by row, the pixels that stand out: a rope's border or a
        cable that outranks the wire in its rows wins the line, though its few pixels weigh
        nothing in the background's mean. The ranking term (a softmax cross-entropy over each
        row, the wire as the class) spends its gradient on exactly the pixels that outrank the
        wire there. With it, ``examples/train_cnn_frontend.py`` on four views (seed 11) validated
        22 of 24 frames instead of 17 (seed 12: 22) (docs/learning.md, "The CNN front-end").

        The cross-entropy leaves the guard band out (a wire blurred over two or three pixels makes
        its neighbours wire-like), but the ranking term takes it in: without it nothing placed the
        row's largest logit on the wire's own pixel rather than one or two beside it, and the trained
        nets' ridges sat 1-2 px off in whole views (the accumulator then votes for the wrong pixel).

    Example:
        >>> logits = torch.zeros(1, 1, 6, 8, requires_grad=True)
        >>> loss = wire_ridge_loss(logits, torch.tensor([3.0]), torch.tensor([0.0]))
        >>> loss.backward(); bool(logits.grad[0, 0, 0, 3] < 0), bool(logits.grad[0, 0, 0, 7] > 0)
        (True, True)
    """
    if logits.dim() != 4 or logits.shape[1] != 1:
        raise ValueError(f"logits must be (B, 1, H, W), got {tuple(logits.shape)}")
    b, _, height, width = logits.shape
    if x.shape != (b,) or tilt.shape != (b,):
        raise ValueError(f"x and tilt must be ({b},) for {b} images, got {tuple(x.shape)} and {tuple(tilt.shape)}")
    x0, y0, w, h = roi if roi is not None else (0, 0, width, height)
    if not logits.is_floating_point():
        raise TypeError(f"logits must be a floating-point tensor, got {logits.dtype}")
    z = logits[:, 0, y0:y0 + h, x0:x0 + w]
    x = x.to(device=z.device, dtype=torch.float64)
    tilt = tilt.to(device=z.device, dtype=torch.float64)
    wire = ~torch.isnan(x)
    rows = torch.arange(y0, y0 + h, device=z.device, dtype=torch.float64) - (height - 1) / 2
    line = torch.nan_to_num(x)[:, None] + torch.nan_to_num(tilt)[:, None] * rows[None]  # (B, h)
    cols = torch.arange(x0, x0 + w, device=z.device, dtype=torch.float64)
    distance = (cols[None, None] - line[..., None]).abs()  # (B, h, w)
    positive = (distance <= 0.5) & wire[:, None, None]
    negative = (distance > guard_px) | ~wire[:, None, None]
    pos_loss = F.softplus(-z)  # -log sigmoid(z)
    neg_loss = F.softplus(z)   # -log (1 - sigmoid(z))

    def mean_over(values: torch.Tensor, where: torch.Tensor) -> torch.Tensor:
        count = where.flatten(1).sum(1)
        return (values * where).flatten(1).sum(1) / count.clamp(min=1), count > 0

    pos, has_pos = mean_over(pos_loss, positive)
    neg, has_neg = mean_over(neg_loss, negative)
    usable = has_neg & (has_pos | ~wire) & ~(wire & torch.isnan(tilt))
    per_image = torch.where(has_pos, pos, torch.zeros_like(pos)) + neg
    if rank_weight:
        per_image = per_image + rank_weight * _row_rank_loss(z, positive)
    if not bool(usable.any()):
        return logits.sum() * 0.0
    return per_image[usable].mean()


def _row_rank_loss(z: torch.Tensor, positive: torch.Tensor) -> torch.Tensor:
    """``(B,)``: per image, the mean over its rows with a wire pixel of ``logsumexp(row) - logsumexp(wire
    pixels)`` (``z`` and the wire mask ``(B, h, w)``); 0 without one."""
    none = torch.full_like(z, -math.inf)
    has_row = positive.any(dim=-1)  # (B, h)
    row_all = torch.logsumexp(z, dim=-1)
    row_wire = torch.logsumexp(torch.where(positive, z, none), dim=-1)
    # rows without a wire pixel (an image without a wire, a line leaving the region) add nothing
    per_row = torch.where(has_row, row_all - torch.where(has_row, row_wire, row_all), torch.zeros_like(row_all))
    return per_row.sum(dim=-1) / has_row.sum(dim=-1).clamp(min=1)


class RidgeNet(nn.Module):
    """Convolutions with ReLUs: ``1 -> C (5x5) -> C (3x3) -> C (vertical, per channel) -> 1 (3x3)`` logits.

    ``9 C^2 + 44 C + 1`` weights (3,009 for ``C = 16``). The first two layers see 7 x 7 pixels,
    enough to tell a one-pixel ridge from a step edge; the third averages each channel along the
    column, 7 taps 4 rows apart (25 rows), because the wire is plumb and its answer adds up down
    the frame while noise does not (the averaging the classical detector does in row blocks).

    Args:
        channels: the hidden width ``C``.
        seed: initialises the weights (``torch.Generator``), so a run is repeatable.
        bias: the output bias at start: ``sigmoid(-4)`` is 2 % of 255, so an untrained map votes
            little everywhere instead of flooding the accumulator.

    The first layer's two first filters start as a horizontal second difference, bright and dark
    ridges (the wire is near-vertical and of either polarity); the rest are He-initialised.
    """

    def __init__(self, *, channels: int = 16, seed: int = 0, bias: float = -4.0) -> None:
        super().__init__()
        if isinstance(channels, bool) or not isinstance(channels, int) or channels < 2:
            raise ValueError(f"channels must be an integer >= 2, got {channels!r}")
        self.channels = channels
        self.conv1 = nn.Conv2d(1, channels, 5, padding=2, padding_mode="replicate")
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1, padding_mode="replicate")
        self.column = nn.Conv2d(channels, channels, (7, 1), padding=(12, 0), dilation=(4, 1), groups=channels,
                                padding_mode="replicate")
        self.conv3 = nn.Conv2d(channels, 1, 3, padding=1, padding_mode="replicate")
        generator = torch.Generator().manual_seed(int(seed))
        with torch.no_grad():
            for conv in (self.conv1, self.conv2, self.conv3):
                fan_in = conv.in_channels * conv.kernel_size[0] * conv.kernel_size[1]
                conv.weight.copy_(torch.randn(conv.weight.shape, generator=generator) * (2.0 / fan_in) ** 0.5)
                conv.bias.zero_()
            ridge = torch.tensor([-1.0, 2.0, -1.0]).repeat(5, 1) / 5  # d2/dx2, averaged over 5 rows
            self.conv1.weight[0, 0].zero_()
            self.conv1.weight[0, 0, :, 1:4] = ridge
            self.conv1.weight[1, 0].zero_()
            self.conv1.weight[1, 0, :, 1:4] = -ridge
            self.column.weight.fill_(1.0 / 7.0)  # starts as a plain average down the column
            self.column.bias.zero_()
            self.conv3.weight.mul_(0.1)
            self.conv3.bias.fill_(float(bias))

    @property
    def halo_rows(self) -> int:
        """Rows above and below an output row that its value depends on (16 for this layout)."""
        return sum(conv.dilation[0] * (conv.kernel_size[0] - 1) // 2
                   for conv in (self.conv1, self.conv2, self.column, self.conv3))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if torch.is_grad_enabled() or x.shape[-2] <= 2 * _STRIPE_ROWS:
            return self._layers(x)
        # Without autograd, one image and a stripe of rows at a time, each with the rows its
        # outputs depend on: the same sums (each output reads only real rows of its image, and the
        # replicated borders are the image's own), up to the convolution library's choice of
        # kernel by shape (a few 1e-6 on small images, where batch 1 and batch 2 of one image differ
        # as much; bit for bit on 4000 x 3000 frames), in a seventh of the memory. Whole 4000 x
        # 3000 frames held 16 channels of 768 MB per image in each layer: a batch of two peaked at
        # 7.7 GB and took 9.3 s on its first call (fresh pages); stripes of 512 rows: 1.2 GB,
        # 2.3 s from the first call on, 1.9-2.4 s for the whole frames after their first call.
        height, halo = x.shape[-2], self.halo_rows
        out = None
        for b in range(x.shape[0]):
            for r0 in range(0, height, _STRIPE_ROWS):
                r1 = min(height, r0 + _STRIPE_ROWS)
                a, e = max(0, r0 - halo), min(height, r1 + halo)
                y = self._layers(x[b:b + 1, :, a:e])
                if out is None:
                    out = y.new_empty((x.shape[0], y.shape[1], height, y.shape[-1]))
                out[b:b + 1, :, r0:r1] = y[..., r0 - a:r1 - a, :]
        return out

    def _layers(self, x: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.conv1(x))
        x = F.relu(self.conv2(x))
        return self.conv3(self.column(x))

    def extra_repr(self) -> str:
        return f"channels={self.channels}"


#: Rows per stripe of :class:`RidgeNet`'s forward pass without autograd (see there).
_STRIPE_ROWS = 512


class CNNFrontEnd(nn.Module):
    """Undistort (OpenCV-exact), then :func:`ridge_cnn`: a drop-in front-end for :class:`~wirenet.pipeline.Pipeline`.

    Args:
        camera: the raw images' camera (scaled to each batch's size).
        channels, seed: of the :class:`RidgeNet` (ignored when ``net`` is given).
        net: an existing network (e.g. from :func:`load_frontend`).

    Outside the undistorted frame's valid region the map is whatever the network makes of black;
    the pipeline's ``crop_roi`` keeps the lines stage off it, as for the paper's front-end.
    """

    def __init__(self, camera: CameraModel, *, channels: int = 16, seed: int = 0, net: nn.Module | None = None,
                 keep_fraction: float = 0.05) -> None:
        super().__init__()
        self.keep_fraction = float(keep_fraction)
        if not isinstance(camera, CameraModel):
            raise TypeError(f"camera must be a CameraModel, got {type(camera).__name__}")
        self.camera = camera
        self.undistort = Undistort(camera)
        self.net = net if net is not None else RidgeNet(channels=channels, seed=seed)

    def logits(self, images: torch.Tensor) -> torch.Tensor:
        """The network's ``(B, 1, H, W)`` logits on the undistorted images (what :func:`wire_ridge_loss` reads)."""
        with torch.no_grad():  # nothing before the network learns; the exact remap needs no graph
            x = self.undistort(images)
        return ridge_logits(x, self.net)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return sparse_ridges(self.logits(images), keep_fraction=self.keep_fraction)

    def extra_repr(self) -> str:
        return f"camera={self.camera.name or '(unnamed)'}"


def save_frontend(net: RidgeNet, path: str | os.PathLike, **extra: Any) -> None:
    """``torch.save`` a :class:`RidgeNet`'s shape and weights (plus ``extra`` metadata) to ``path``.

    Example:
        >>> import tempfile, pathlib
        >>> with tempfile.TemporaryDirectory() as d:
        ...     save_frontend(RidgeNet(channels=2), pathlib.Path(d) / "w.pt")
        ...     load_frontend(pathlib.Path(d) / "w.pt").channels
        2
    """
    if not isinstance(net, RidgeNet):
        raise TypeError(f"net must be a RidgeNet, got {type(net).__name__}")
    state = {k: v.detach().cpu() for k, v in net.state_dict().items()}
    torch.save({"format": FRONTEND_FORMAT, "channels": net.channels, "state_dict": state, "extra": extra}, path)


def load_frontend(path: str | os.PathLike) -> RidgeNet:
    """A :class:`RidgeNet` from a :func:`save_frontend` file (``weights_only`` loading: no code runs).

    Raises:
        ValueError: the file is missing, not such a file, or its weights do not fit; the message
            names the file.
    """
    if not os.path.isfile(path):
        raise ValueError(f"{path}: CNN front-end weights file not found")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001  (torch raises many types for a damaged or foreign file)
        raise ValueError(f"{path}: not a readable torch.save file ({type(exc).__name__}: {exc})") from None
    if not isinstance(blob, dict) or blob.get("format") != FRONTEND_FORMAT:
        raise ValueError(f"{path}: not a wirenet CNN front-end file (key 'format' should be {FRONTEND_FORMAT!r})")
    net = RidgeNet(channels=int(blob.get("channels", 0)))
    try:
        net.load_state_dict(blob["state_dict"])
    except (KeyError, RuntimeError) as exc:
        raise ValueError(f"{path}: key 'state_dict' does not fit a RidgeNet with {net.channels} channels: {exc}") from None
    return net
