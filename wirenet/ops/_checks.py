"""Input validation shared by every op: one place, one wording of the errors."""

from __future__ import annotations

import math

import torch

__all__ = ["check_image_batch", "check_8bit_values", "output_dtype", "as_bchw", "restore_layout"]


def check_image_batch(image: torch.Tensor, name: str = "image", *, allow_nan: bool = False) -> None:
    """Require a non-empty ``(B, 1, H, W)`` tensor of a real dtype (and, by default, no NaN)."""
    if not isinstance(image, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor of shape (B, 1, H, W), got {type(image).__name__}")
    if image.dim() != 4:
        raise ValueError(f"{name} must have shape (B, 1, H, W), got {tuple(image.shape)} ({image.dim()} dims)")
    if image.shape[1] != 1:
        raise ValueError(f"{name} must have one channel, shape (B, 1, H, W), got C={image.shape[1]}")
    if image.numel() == 0:
        raise ValueError(f"{name} is empty: shape {tuple(image.shape)}")
    if image.is_complex() or image.dtype == torch.bool:
        raise TypeError(f"{name} must be a real integer or floating tensor, got {image.dtype}")
    # One reduction instead of a full-size mask: the sum is finite when every value is (a sum
    # that overflows on finite values falls back to the exact test).
    if not allow_nan and image.is_floating_point() and not math.isfinite(float(image.detach().sum())) \
            and not bool(torch.isfinite(image).all()):
        raise ValueError(f"{name} holds NaN or infinite values")


def check_8bit_values(image: torch.Tensor, name: str = "image") -> None:
    """Exact (OpenCV-parity) mode takes 8-bit values only: integers in [0, 255], any dtype."""
    if image.dtype == torch.uint8:
        return
    if image.is_floating_point():
        if bool((image != image.round()).any()):
            raise ValueError(f"{name}: exact mode needs 8-bit values (integers in [0, 255]); "
                             f"got non-integer values (use the float/soft mode, or round first)")
    lo, hi = image.min().item(), image.max().item()
    if lo < 0 or hi > 255:
        raise ValueError(f"{name}: exact mode needs 8-bit values in [0, 255]; got range [{lo}, {hi}]")


def output_dtype(image: torch.Tensor, dtype: torch.dtype | None, *, exact: bool, wants_grad: bool) -> torch.dtype:
    """The dtype an 8-bit op returns: float32 (or the input's floating dtype) by default, or
    ``torch.uint8`` on request where the values are exact 8-bit integers and carry no gradient
    (the exact forward without autograd): a quarter of the memory to write and read back."""
    default = image.dtype if image.is_floating_point() else torch.float32
    if dtype is None or dtype == default:
        return default
    if dtype != torch.uint8 or not exact or wants_grad:
        raise ValueError(f"dtype must be None, {default} or (exact mode, without gradients) torch.uint8, got {dtype}"
                         + (" with gradients tracked" if dtype == torch.uint8 and wants_grad else ""))
    return dtype


def as_bchw(src: torch.Tensor, name: str = "src") -> tuple[torch.Tensor, bool]:
    """Accept contract 5's ``(B, 1, H, W)`` or ``(B, H, W)``; return ``(B, 1, H, W)`` and whether it was 3-D."""
    if not isinstance(src, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor of shape (B, 1, H, W) or (B, H, W), got {type(src).__name__}")
    if src.dim() == 3:
        return src.unsqueeze(1), True
    if src.dim() == 4:
        return src, False
    raise ValueError(f"{name} must have shape (B, 1, H, W) or (B, H, W), got {tuple(src.shape)}")


def restore_layout(out: torch.Tensor, was_3d: bool) -> torch.Tensor:
    """Undo :func:`as_bchw`."""
    return out.squeeze(1) if was_3d else out
