"""wirenet: batched, differentiable, OpenCV-exact detection of extremely thin lines.

Start at the README; the stages are in :mod:`wirenet.ops`, the cv2-signature parity surface in
:mod:`wirenet.cv`, the paper's OpenCV pipeline in :mod:`wirenet.reference`.
"""

import os

# torch's CPU allocator asks Linux for transparent huge pages for its large tensors when this is
# set. Where THP is "madvise" (a common default), a fresh 48 MB image buffer otherwise takes 12 k
# page faults, about 15 ms on two cores, more than most of the ops that fill it: the paper's
# presets at 4000 x 3000 run 1.35-1.7x faster with it. torch reads it once, when it first
# allocates, so it is set before anything here does; set it to 0 beforehand to opt out.
os.environ.setdefault("THP_MEM_ALLOC_ENABLE", "1")

from wirenet.camera import CameraError, CameraModel  # noqa: E402  (after the allocator's setting)

__version__ = "0.1.0"
__all__ = ["CameraModel", "CameraError", "__version__"]
