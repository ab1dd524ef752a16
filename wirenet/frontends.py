"""A learned front-end: a small CNN from raw images to ridge maps, for the paper's accumulator and head.

:class:`CNNFrontEnd` takes the place of :class:`wirenet.pipeline.PaperFrontEnd` in a
:class:`wirenet.pipeline.Pipeline`: raw ``(B, 1, H, W)`` 8-bit images in, ``(B, 1, H, W)`` maps on
the 0-255 scale out (255 = "wire pixel", like a Canny edge), so the same near-vertical accumulator
and head read it. The image is first undistorted with the OpenCV-exact op (the head reports x in
``cv2.undistort``'s frame), then :func:`ridge_cnn` runs a few convolutions. The weights are
camera-independent; :func:`save_frontend` / :func:`load_frontend` keep them in a ``torch.save``
file with the network's shape, so a file trained for one camera serves any.

Example:
    >>> from wirenet.camera import CameraModel
    >>> front = CNNFrontEnd(CameraModel.preset("C2"), channels=4, seed=0)
    >>> front(torch.randint(0, 256, (2, 1, 30, 40), dtype=torch.uint8)).shape
    torch.Size([2, 1, 30, 40])
    >>> sum(p.numel() for p in front.net.parameters())
    289
"""

from __future__ import annotations

import os
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from wirenet.camera import CameraModel
from wirenet.ops.undistort import Undistort

__all__ = ["FRONTEND_FORMAT", "CNNFrontEnd", "RidgeNet", "load_frontend", "ridge_cnn", "save_frontend"]

#: The ``format`` entry of a saved front-end file.
FRONTEND_FORMAT = "wirenet-cnn-frontend/1"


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
    if not 0 < keep_fraction <= 1:
        raise ValueError(f"keep_fraction must be in (0, 1], got {keep_fraction!r}")
    # centred and scaled so that the first layer's weights work at any brightness
    x = images.to(torch.float32) / 127.5 - 1.0
    logits = net(x)
    y = 255.0 * torch.sigmoid(logits)
    if keep_fraction >= 1:
        return y
    with torch.no_grad():
        # chosen on the logits, not on y: a saturated sigmoid makes whole regions exactly 255, every
        # pixel of them a "maximum" at the quantile, and the map dense (measured: 47-93 % of the
        # pixels kept after training); a flat run keeps no pixel (strictly above its left neighbour)
        padded = F.pad(logits, (1, 1, 0, 0), mode="replicate")
        keep = (logits > padded[..., :-2]) & (logits >= padded[..., 2:])
        # the threshold from every 7th pixel: a quantile of the whole map costs a full sort
        level = torch.quantile(logits.flatten(1)[:, ::7], 1 - keep_fraction, dim=1).view(-1, 1, 1, 1)
        keep &= logits >= level
    # straight-through selection: a pixel left out still learns what its votes would add (the
    # accumulator's gradient reaches every pixel), so the net can raise a wire it does not yet keep
    return y * keep + (y - y.detach()) * ~keep


class RidgeNet(nn.Module):
    """Three ``padding="same"`` convolutions with ReLUs: ``1 -> C (5x5) -> C (3x3) -> 1 (3x3)`` logits.

    ``9 C^2 + 36 C + 1`` weights (2,881 for ``C = 16``); a 9-pixel receptive field, enough to tell
    a one-pixel ridge from a step edge and to average a few rows along the wire.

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
            self.conv3.weight.mul_(0.1)
            self.conv3.bias.fill_(float(bias))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.conv1(x))
        x = F.relu(self.conv2(x))
        return self.conv3(x)

    def extra_repr(self) -> str:
        return f"channels={self.channels}"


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

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():  # nothing before the network learns; the exact remap needs no graph
            x = self.undistort(images)
        return ridge_cnn(x, self.net, keep_fraction=self.keep_fraction)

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
