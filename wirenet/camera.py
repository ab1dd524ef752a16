"""Pinhole camera with OpenCV's distortion model: presets, JSON files, scaling.

The model is OpenCV's (``cv2.undistort``, ``cv2.projectPoints``): for normalised coordinates
``(x, y)`` and ``r^2 = x^2 + y^2``

.. math::

    k_r = \\frac{1 + k_1 r^2 + k_2 r^4 + k_3 r^6}{1 + k_4 r^2 + k_5 r^4 + k_6 r^6},\\quad
    x_d = x k_r + 2 p_1 x y + p_2 (r^2 + 2 x^2),\\quad
    y_d = y k_r + p_1 (r^2 + 2 y^2) + 2 p_2 x y.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from wirenet import paper

__all__ = ["CameraModel", "CameraError", "REQUIRED_KEYS"]

#: Keys a camera JSON file must have (contract 2); k4..k6, width, height and name are optional.
REQUIRED_KEYS: tuple[str, ...] = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
_OPTIONAL_FLOAT_KEYS: tuple[str, ...] = ("k4", "k5", "k6")


class CameraError(ValueError):
    """A camera file or size that cannot be used; the message says which and why."""


@dataclasses.dataclass(frozen=True)
class CameraModel:
    """Intrinsics, OpenCV distortion coefficients and the image size they belong to.

    Args:
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels.
        k1..k6, p1, p2: OpenCV's radial (k) and tangential (p) coefficients.
        width, height: the image size the calibration belongs to, or ``None`` when unknown
            (then :meth:`for_image` accepts any size as is).
        name: a label, e.g. ``"C1"``.

    Example:
        >>> cam = CameraModel.preset("C2")
        >>> cam.width, cam.height
        (4000, 3000)
        >>> small = cam.for_image(1000, 750)
        >>> round(small.fx, 2)
        946.61
    """

    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0
    k4: float = 0.0
    k5: float = 0.0
    k6: float = 0.0
    width: int | None = None
    height: int | None = None
    name: str = ""

    def __post_init__(self) -> None:
        for key in ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"):
            value = getattr(self, key)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise CameraError(f"camera {self.name or '(unnamed)'}: {key} must be a finite number, got {value!r}")
        if self.fx <= 0 or self.fy <= 0:
            raise CameraError(f"camera {self.name or '(unnamed)'}: fx and fy must be positive, got {self.fx}, {self.fy}")
        if (self.width is None) != (self.height is None):
            raise CameraError(f"camera {self.name or '(unnamed)'}: give both width and height or neither")
        if self.width is not None and (int(self.width) != self.width or int(self.height) != self.height
                                       or self.width <= 0 or self.height <= 0):
            raise CameraError(f"camera {self.name or '(unnamed)'}: width and height must be positive integers, "
                              f"got {self.width} x {self.height}")

    # ----------------------------------------------------------------- construction
    @classmethod
    def preset(cls, name: str) -> "CameraModel":
        """One of the paper's Table II cameras ``C1``..``C4`` at 4000 x 3000."""
        key = name.upper()
        if key not in paper.CAMERAS_TABLE_II:
            raise CameraError(f"unknown camera preset {name!r}; choose one of {', '.join(paper.CAMERAS_TABLE_II)} "
                              f"or give a JSON file")
        width, height = paper.PAPER_IMAGE_SIZE
        return cls(**paper.CAMERAS_TABLE_II[key], width=width, height=height, name=key)

    @classmethod
    def without_distortion(cls) -> "CameraModel":
        """A camera whose images are taken as they are: no distortion and no size.

        For images already undistorted, or from a lens whose distortion is negligible where no
        calibration is at hand (``--camera none``): undistortion leaves every pixel where it is
        (``K`` is then irrelevant: the unit matrix here), any image size is accepted, and a
        detection's x is the image's own x at its middle row.

        Example:
            >>> cam = CameraModel.without_distortion()
            >>> cam.name, cam.for_image(1920, 1080) is cam, bool(cam.dist_coeffs.any())
            ('none', True, False)
        """
        return cls(fx=1.0, fy=1.0, cx=0.0, cy=0.0, name="none")

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, source: str = "camera") -> "CameraModel":
        """Build from a contract-2 mapping; ``source`` names the file in error messages."""
        if not isinstance(data, dict):
            raise CameraError(f"{source}: expected a JSON object, got {type(data).__name__}")
        missing = [k for k in REQUIRED_KEYS if k not in data]
        if missing:
            raise CameraError(f"{source}: missing required key(s) {', '.join(missing)} "
                              f"(a camera needs {', '.join(REQUIRED_KEYS)})")
        kwargs: dict[str, Any] = {}
        for key in REQUIRED_KEYS + _OPTIONAL_FLOAT_KEYS:
            if key in data:
                value = data[key]
                if not isinstance(value, (int, float)) or isinstance(value, bool):
                    raise CameraError(f"{source}: {key} must be a number, got {value!r}")
                kwargs[key] = float(value)
        for key in ("width", "height"):
            if key in data and data[key] is not None:
                value = data[key]
                if not isinstance(value, (int, float)) or isinstance(value, bool) or int(value) != value:
                    raise CameraError(f"{source}: {key} must be an integer, got {value!r}")
                kwargs[key] = int(value)
        kwargs["name"] = str(data.get("name", ""))
        try:
            return cls(**kwargs)
        except CameraError as exc:
            raise CameraError(f"{source}: {exc}") from None

    @classmethod
    def load(cls, path: str | Path) -> "CameraModel":
        """Read a contract-2 JSON file."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise CameraError(f"{path}: cannot read camera file ({exc.strerror or exc})") from None
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CameraError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
        camera = cls.from_dict(data, source=str(path))
        return camera if camera.name else dataclasses.replace(camera, name=path.stem)

    @classmethod
    def resolve(cls, spec: str | Path) -> "CameraModel":
        """``C1``..``C4``, ``none`` (:meth:`without_distortion`) or a path to a JSON file (what
        ``--camera`` takes)."""
        text = str(spec)
        if text.upper() in paper.CAMERAS_TABLE_II:
            return cls.preset(text)
        if text.lower() == "none":
            return cls.without_distortion()
        if not Path(text).exists():
            raise CameraError(f"--camera {text!r}: neither a preset ({', '.join(paper.CAMERAS_TABLE_II)}), "
                              f"'none' nor an existing JSON file")
        return cls.load(text)

    # ----------------------------------------------------------------- export
    def to_dict(self) -> dict[str, Any]:
        data: dict[str, Any] = {k: getattr(self, k) for k in REQUIRED_KEYS + _OPTIONAL_FLOAT_KEYS}
        if self.width is not None:
            data["width"], data["height"] = int(self.width), int(self.height)
        if self.name:
            data["name"] = self.name
        return data

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")

    # ----------------------------------------------------------------- OpenCV views
    @property
    def K(self) -> np.ndarray:
        """3 x 3 camera matrix, float64."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        """OpenCV's ``[k1, k2, p1, p2, k3, k4, k5, k6]``, float64."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3, self.k4, self.k5, self.k6])

    @property
    def size(self) -> tuple[int, int] | None:
        """``(width, height)`` or ``None``."""
        return None if self.width is None else (int(self.width), int(self.height))

    # ----------------------------------------------------------------- resolution
    def scaled(self, width: int, height: int) -> "CameraModel":
        """The same camera at another resolution (same field of view, same distortion).

        Pixel coordinates follow OpenCV's convention that pixel centres sit at integers, so a
        point at ``u`` maps to ``(u + 0.5) * s - 0.5`` with ``s = new_width / width``.
        """
        if self.width is None:
            raise CameraError(f"camera {self.name or '(unnamed)'} has no size to scale from")
        sx, sy = width / self.width, height / self.height
        return dataclasses.replace(
            self, fx=self.fx * sx, fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5, cy=(self.cy + 0.5) * sy - 0.5,
            width=int(width), height=int(height))

    def for_image(self, width: int, height: int, *, rtol: float = 0.01) -> "CameraModel":
        """This camera for an image of ``width x height``: itself, scaled, or a clear refusal.

        A camera without a size is used as it is. A size with the camera's aspect ratio (within
        ``rtol``) scales the camera; any other size raises :class:`CameraError`.
        """
        if self.width is None or (width, height) == (self.width, self.height):
            return self
        ours, theirs = self.width / self.height, width / height
        if abs(ours - theirs) > rtol * ours:
            raise CameraError(
                f"image is {width} x {height} (aspect {theirs:.4f}) but camera {self.name or '(unnamed)'} is "
                f"{self.width} x {self.height} (aspect {ours:.4f}): not the same camera at another resolution")
        return self.scaled(width, height)

    # ----------------------------------------------------------------- geometry
    def distort_normalized(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply the distortion model to normalised coordinates (float64 in, float64 out)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        r2 = x * x + y * y
        radial = (1 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))) / (1 + r2 * (self.k4 + r2 * (self.k5 + r2 * self.k6)))
        xd = x * radial + 2 * self.p1 * x * y + self.p2 * (r2 + 2 * x * x)
        yd = y * radial + self.p1 * (r2 + 2 * y * y) + 2 * self.p2 * x * y
        return xd, yd

    def distort_pixels(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Undistorted pixel coordinates -> distorted (raw image) pixel coordinates.

        This is what ``cv2.undistort`` samples: the undistorted pixel ``(u, v)`` takes the raw
        image's value at ``distort_pixels(u, v)``.
        """
        x = (np.asarray(u, dtype=np.float64) - self.cx) / self.fx
        y = (np.asarray(v, dtype=np.float64) - self.cy) / self.fy
        xd, yd = self.distort_normalized(x, y)
        return xd * self.fx + self.cx, yd * self.fy + self.cy

    def undistort_pixels(self, ud: np.ndarray, vd: np.ndarray, *, iterations: int = 20) -> tuple[np.ndarray, np.ndarray]:
        """Distorted pixel coordinates -> undistorted pixel coordinates (same K).

        Notes:
            Newton's method on the 2 x 2 system ``distort(p) = p_d`` with an analytic Jacobian,
            started at ``p_d``; it converges to 1e-9 px within a few steps over the whole
            4000 x 3000 frame of the Table II cameras. (``cv2.undistortPoints`` uses 5 fixed-point
            iterations by default, which leaves errors of tenths of a pixel in the corners.)
        """
        xd = (np.asarray(ud, dtype=np.float64) - self.cx) / self.fx
        yd = (np.asarray(vd, dtype=np.float64) - self.cy) / self.fy
        x, y = xd.copy(), yd.copy()
        k1, k2, k3, k4, k5, k6, p1, p2 = self.k1, self.k2, self.k3, self.k4, self.k5, self.k6, self.p1, self.p2
        for _ in range(iterations):
            r2 = x * x + y * y
            num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
            radial = num / den
            dnum = k1 + r2 * (2 * k2 + 3 * k3 * r2)
            dden = k4 + r2 * (2 * k5 + 3 * k6 * r2)
            dradial = (dnum * den - num * dden) / (den * den)  # d radial / d r2
            fx_ = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - xd
            fy_ = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - yd
            j11 = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
            j12 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
            j21 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
            j22 = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
            det = j11 * j22 - j12 * j21
            dx = (fx_ * j22 - fy_ * j12) / det
            dy = (fy_ * j11 - fx_ * j21) / det
            x = x - dx
            y = y - dy
            if np.all(np.abs(dx) < 1e-13) and np.all(np.abs(dy) < 1e-13):
                break
        return x * self.fx + self.cx, y * self.fy + self.cy
