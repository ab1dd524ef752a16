"""Finding the few set pixels of a large, mostly empty map, eight bytes at a time."""

from __future__ import annotations

import torch

__all__ = ["flat_nonzero"]


def flat_nonzero(flat: torch.Tensor, bits: int | None = None) -> torch.Tensor:
    """Indices, in order, of the elements of a 1-D tensor that are non-zero (``bits=None``) or,
    for an integer tensor, that have one of ``bits`` set.

    Edge maps and link codes are sparse: the data is read as 64-bit words, and only the words
    with a relevant bit are looked at element by element. A word of zero bits holds only zeros;
    other words are tested exactly (so ``-0.0`` is a zero). ``torch.nonzero`` over the elements
    costs several times as much on a map of 12 M pixels with a few thousand set.

    Example:
        >>> flat_nonzero(torch.tensor([0, 3, 0, 0, 0, 0, 0, 0, 0, 64, 0], dtype=torch.uint8)).tolist()
        [1, 9]
        >>> flat_nonzero(torch.tensor([0, 3, 0, 0, 0, 0, 0, 0, 0, 64, 0], dtype=torch.uint8), bits=64).tolist()
        [9]
    """
    if flat.dim() != 1:
        raise ValueError(f"flat must be 1-D, got shape {tuple(flat.shape)}")
    if flat.dtype == torch.bool:
        flat = flat.view(torch.uint8)
    if bits is not None and flat.is_floating_point():
        raise TypeError(f"bits needs an integer tensor, got {flat.dtype}")

    def is_set(x: torch.Tensor) -> torch.Tensor:
        return x != 0 if bits is None else (x & bits) != 0

    size = flat.element_size()
    per_word = 8 // size
    if per_word < 2 or flat.numel() < 8 or not flat.is_contiguous() or flat.storage_offset() % per_word:
        return torch.nonzero(is_set(flat), as_tuple=True)[0]
    body = flat.numel() - flat.numel() % per_word
    words = flat[:body].view(torch.int64)
    if bits is not None:
        pattern = 0
        for k in range(per_word):  # the bits in every element of a word
            pattern |= (bits & ((1 << 8 * size) - 1)) << (8 * size * k)
        words = words & (pattern - (1 << 64) if pattern >= 1 << 63 else pattern)
    hit = torch.nonzero(words, as_tuple=True)[0]
    row, column = torch.nonzero(is_set(flat[:body].view(-1, per_word)[hit]), as_tuple=True)
    found = hit[row] * per_word + column
    if body == flat.numel():
        return found
    tail = torch.nonzero(is_set(flat[body:]), as_tuple=True)[0] + body
    return torch.cat([found, tail])
