"""A sequence prior for the plumb-line detector: where the wire was a few frames ago, it still is.

The cameras ride a platform, so within a sequence the wire's image position drifts by at most a
pixel or so per frame. A frame whose own evidence is too weak to report the wire anywhere in the
image (the detector's ``z_min``) may still show it clearly *at the place where it just was*: looked
for within a few pixels, a lower bar (``PlumbParams.window_z_min``) keeps the same rate of false
detections, since noise has far fewer places to reach it.

:class:`WireTracks` remembers, per folder, the frame number and x of the last frame with a wire,
and proposes the window for the next ones (frames of another width in the same folder are another
sequence). Frame numbers are the trailing digits of the file names
(``00042.jpg`` is frame 42); files without them, or more than ``max_gap`` frames after the last
wire, get no window, so sparse samples of a sequence are detected frame by frame as before.

What the prior cannot do: find a wire that no frame shows clearly (a track needs one frame above
``z_min`` to start), or tell a frame where the wire is invisible from one without a wire: both show
nothing at the predicted place, and both are reported as no wire.

Example:
    >>> tracks = WireTracks()
    >>> tracks.update("seq/00010.jpg", True, 1200.0, width=4000)
    >>> tracks.window("seq/00012.jpg", width=4000)
    (1196.0, 1204.0)
    >>> tracks.window("seq/00030.jpg", width=4000) is None  # too long ago
    True
"""

from __future__ import annotations

import dataclasses
import os
import re

__all__ = ["TrackParams", "WireTracks"]

_FRAME_NUMBER = re.compile(r"(\d+)$")


@dataclasses.dataclass(frozen=True)
class TrackParams:
    """Settings of :class:`WireTracks`; lengths in pixels at 4000 px width (scaled to the image).

    Attributes:
        max_gap: frames after the last wire for which a window is proposed.
        gate, gate_per_frame: the window's half-width is ``gate + gate_per_frame * gap`` for a frame
            ``gap`` frames after the last wire (the drift is below a pixel per frame).
    """

    max_gap: int = 8
    gate: float = 2.0
    gate_per_frame: float = 1.0


def frame_of(path: str | os.PathLike) -> tuple[str, int] | None:
    """``(folder, frame number)`` of a file whose name ends in digits, else ``None``."""
    path = os.fspath(path)
    match = _FRAME_NUMBER.search(os.path.splitext(os.path.basename(path))[0])
    return None if match is None else (os.path.dirname(path), int(match.group(1)))


class WireTracks:
    """The last wire of each folder's sequence, and the window it proposes for the next frames.

    Args:
        params: see :class:`TrackParams`.

    The state after a frame depends only on the results of the frames before it (the frame number
    and x of the last one with a wire), so a resumed run that :meth:`update` s from the rows
    already written continues exactly as an uninterrupted run would.
    """

    def __init__(self, params: TrackParams = TrackParams()) -> None:
        self.params = params
        self._last: dict[tuple[str, int], tuple[int, float]] = {}  # (folder, width) -> (frame, x)

    def window(self, path: str | os.PathLike, *, width: int) -> tuple[float, float] | None:
        """``(low, high)`` x of the middle row where to look for the wire in ``path``, or ``None``."""
        frame = frame_of(path)
        if frame is None or (frame[0], width) not in self._last:
            return None
        last_frame, x = self._last[frame[0], width]
        gap = frame[1] - last_frame
        if not 0 < gap <= self.params.max_gap:
            return None
        half = (self.params.gate + self.params.gate_per_frame * gap) * width / 4000
        return (x - half, x + half)

    def update(self, path: str | os.PathLike, found: bool, x: float | None, *, width: int) -> None:
        """Record a frame's result (``x`` as written to the results: 4 decimals) for frames ``width`` wide."""
        frame = frame_of(path)
        if frame is not None and found and x is not None:
            self._last[frame[0], width] = (frame[1], round(float(x), 4))
