"""Scenes shared by the detector's test files (``tests/test_plumb*.py``)."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from wirenet.camera import CameraModel
from wirenet.synth import add_wire, view_camera


def faint_line(amplitude: float, seed: int, x: float = 400.3, width: int = 800, height: int = 600) -> torch.Tensor:
    """Noise of 3 grey levels with a PSF-blurred line of ``amplitude`` grey levels times pixels."""
    rng = np.random.default_rng(seed)
    columns = np.arange(width)
    line = np.exp(-0.5 * ((columns - x) / 0.6) ** 2)
    image = 100 + rng.normal(0, 3, (height, width)) + amplitude * line / line.sum()
    return torch.from_numpy(np.clip(np.rint(image), 0, 255).astype(np.uint8))[None, None]


def column_noise_scene(seed: int, sd: float, *, wire: bool, x_wire: float = 1400.0, tilt: float = 0.003,
                       contrast: float = 12.0, gain: float = 0.0,
                       light: tuple[float, float] = (0.4, 1.8)) -> tuple[np.ndarray, CameraModel]:
    """A shaded wall at 2000 x 1500 (LtoL's camera, principal point x 943.6), noise of 2 grey levels,
    every raw pixel column offset by N(0, ``sd``) before a JPEG of quality 92, and with ``wire`` a
    wire of ``contrast`` grey levels at ``x_wire``, tilted ``tilt``. With ``gain``, the wall is lit
    from below (``light``: from the top row to the bottom one, 0.4 to 1.8 times as bright by
    default) and the even and odd columns scaled by ``1 + gain`` and ``1 - gain`` (two readout
    channels' gains)."""
    camera = view_camera("LtoL", scale=0.5)
    width, height = camera.size
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[:height, :width]
    wall = (50 + 15 * np.sin(x / 230.0 + seed) * np.cos(y / 190.0)).astype(np.float32)
    if gain:
        wall = (wall * np.linspace(*light, height)[:, None]).astype(np.float32)
    if wire:
        wall = add_wire(wall, camera, x_wire, contrast=contrast, tilt=tilt, width_px=0.23, psf_sigma=0.3)
    if gain:
        wall = wall * (1 + gain * (-1.0) ** np.arange(width))
    noisy = wall + rng.normal(0, 2.0, wall.shape) + rng.normal(0, sd, width)
    image = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return cv2.imdecode(cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 92])[1], cv2.IMREAD_GRAYSCALE), camera
