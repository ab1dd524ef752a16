"""wirenet: batched, differentiable, OpenCV-exact detection of extremely thin lines.

Start at the README; the stages are in :mod:`wirenet.ops`, the cv2-signature parity surface in
:mod:`wirenet.cv`, the paper's OpenCV pipeline in :mod:`wirenet.reference`.
"""

from wirenet.camera import CameraError, CameraModel

__version__ = "0.1.0"
__all__ = ["CameraModel", "CameraError", "__version__"]
