"""Test images shared by the parity tests, and the one exactness check they all make."""

from __future__ import annotations

import cv2
import numpy as np
import skimage.data
import torch


def synthetic_images(seed: int, kind: str, batch: int, height: int, width: int) -> np.ndarray:
    """``(batch, height, width)`` uint8: ``random``, ``constant``, ``extremes`` (0/255) or structured."""
    rng = np.random.default_rng(seed)
    if kind == "random":
        return rng.integers(0, 256, (batch, height, width), dtype=np.uint8)
    if kind == "constant":
        return np.full((batch, height, width), rng.integers(0, 256), np.uint8)
    if kind == "extremes":
        return (rng.integers(0, 2, (batch, height, width)) * 255).astype(np.uint8)
    y, x = np.mgrid[:height, :width]  # ramps, a checkerboard, a one-pixel bright line
    stack = [((x * 255) // max(width - 1, 1)), ((x + y) % 2) * 255, np.where(x == width // 2, 250, 3)]
    return np.stack([stack[i % 3] for i in range(batch)]).astype(np.uint8)


def photographs() -> dict[str, np.ndarray]:
    """scikit-image's grey photographs (and the astronaut made grey)."""
    astronaut = cv2.cvtColor(skimage.data.astronaut(), cv2.COLOR_RGB2GRAY)
    return {"camera": skimage.data.camera(), "coins": skimage.data.coins(), "moon": skimage.data.moon(),
            "astronaut": astronaut, "text": skimage.data.text()}


def assert_exact(outputs: dict[str, torch.Tensor], expected: np.ndarray, batch: torch.Tensor,
                 uint8_outputs: tuple[str, ...] = ()) -> None:
    """Each named output is float32 (uint8 for those named in ``uint8_outputs``) of the batch's
    shape, integer-valued, and equal to ``expected``."""
    for name, out in outputs.items():
        dtype = torch.uint8 if name in uint8_outputs else torch.float32
        assert out.dtype == dtype and out.shape == batch.shape, f"{name}: {out.dtype} {tuple(out.shape)}"
        assert torch.equal(out, out.round()), f"{name}: exact mode returned non-integers"
        got = out.squeeze(1).to(torch.uint8).numpy()
        differing = int((got != expected).sum())
        assert differing == 0, f"{name}: {differing} of {expected.size} pixels differ from cv2"
