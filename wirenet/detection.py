"""What a detector says about one image."""

from __future__ import annotations

import dataclasses
import math

__all__ = ["Detection"]


@dataclasses.dataclass(frozen=True)
class Detection:
    """The wire in one image, or its absence.

    Attributes:
        found: whether the detector claims a wire.
        x: the wire's x at the image's middle row ``(H - 1) / 2``, in pixels of the undistorted
            frame that ``cv2.undistort(img, K, D)`` produces (contract 3); ``None`` when not found.
        score: the detector's confidence (larger is surer); its scale depends on the detector.
    """

    found: bool
    x: float | None
    score: float

    def __post_init__(self) -> None:
        if self.found and (self.x is None or not math.isfinite(self.x)):
            raise ValueError(f"a found wire needs a finite x, got {self.x!r}")
        if not self.found and self.x is not None:
            object.__setattr__(self, "x", None)

    @classmethod
    def none(cls, score: float = 0.0) -> "Detection":
        return cls(False, None, float(score))
