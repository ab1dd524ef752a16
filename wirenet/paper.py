"""The paper's numbers, in one place.

Hong, Jung, Bae, Song, Kang: *Robust Detection of Extremely Thin Lines Using 0.2mm Piano Wire*.
Everything here is transcribed from the paper (Tables II-IX and the text); nothing is tuned.
Camera intrinsics live in :mod:`wirenet.camera` (``CameraModel.preset``), built from
:data:`CAMERAS_TABLE_II`.
"""

from __future__ import annotations

SESSIONS: tuple[int, ...] = (1, 2, 3, 4)
VIEWS: tuple[str, ...] = ("LtoL", "LtoR", "RtoL", "RtoR")
METHODS: tuple[str, ...] = ("gch", "gsch", "gech", "fch")

#: Images per camera (= per view) in each session; 4 x (828 + 801 + 805 + 811) = 12,980.
IMAGES_PER_SESSION: dict[int, int] = {1: 828, 2: 801, 3: 805, 4: 811}

#: Which camera films which view, which of the two wires it sees, and from how far.
VIEW_CAMERA: dict[str, str] = {"LtoL": "C3", "LtoR": "C1", "RtoL": "C4", "RtoR": "C2"}
VIEW_DIRECTION: dict[str, str] = {"LtoL": "straight", "LtoR": "diagonal", "RtoL": "diagonal", "RtoR": "straight"}

WIRE_DIAMETER_MM = 0.2
WIRE_DISTANCE_MM: dict[str, float] = {"straight": 1570.0, "diagonal": 1740.0}

#: The image size the Table II calibration belongs to (principal points near (1950, 1500)).
PAPER_IMAGE_SIZE: tuple[int, int] = (4000, 3000)  # (width, height)

#: Table II: intrinsics and distortion, OpenCV order k1, k2, p1, p2, k3 (k4..k6 = 0).
CAMERAS_TABLE_II: dict[str, dict[str, float]] = {
    "C1": {"fx": 3859.63, "fy": 3853.00, "cx": 1988.85, "cy": 1469.96,
           "k1": -0.4883, "k2": -0.5526, "p1": 0.0042, "p2": 0.0001, "k3": 3.6464},
    "C2": {"fx": 3786.44, "fy": 3793.20, "cx": 1939.22, "cy": 1564.98,
           "k1": -0.5402, "k2": 0.0792, "p1": 0.0031, "p2": 0.0031, "k3": 0.8875},
    "C3": {"fx": 3812.58, "fy": 3824.67, "cx": 1887.29, "cy": 1544.79,
           "k1": -0.5551, "k2": 0.2221, "p1": 0.0036, "p2": 0.0059, "k3": 0.2079},
    "C4": {"fx": 3811.30, "fy": 3829.32, "cx": 1945.61, "cy": 1647.71,
           "k1": -0.4865, "k2": -0.4850, "p1": -0.0008, "p2": 0.0025, "k3": 2.9886},
}

#: Tables III-VI: Gaussian kernel per method, the sharpening centre, the emboss kernel,
#: the Fourier mask radius per view.
GAUSSIAN_KSIZE: dict[str, int] = {"gch": 5, "gsch": 7, "gech": 5}
SHARPEN_CENTRE = 5
#: The paper gives only "centre pixel 5"; the kernel whose centre is 5 and whose taps sum to 1
#: is the 4-neighbour Laplacian sharpener. wirenet takes that one.
SHARPEN_KERNEL: tuple[tuple[int, ...], ...] = ((0, -1, 0), (-1, 5, -1), (0, -1, 0))
EMBOSS_KERNEL: tuple[tuple[int, ...], ...] = ((-5, -4, 0), (-4, -2, 4), (0, 4, 5))
FOURIER_MASK_RADIUS: dict[str, int] = {"LtoL": 500, "LtoR": 40, "RtoL": 400, "RtoR": 200}

#: Table VII: Canny thresholds for every method and view.
CANNY_THRESHOLDS: tuple[int, int] = (1, 100)

#: Table VIII: probabilistic Hough parameters (pixels at 4000 x 3000). The prose says 100 for the
#: minimum length outside LtoL; the table says 160 / 150. The table is taken.
HOUGH_THRESHOLD = 100
HOUGH_MAX_LINE_GAP = 10
HOUGH_MIN_LINE_LENGTH: dict[str, int] = {"LtoL": 50, "LtoR": 160, "RtoL": 50, "RtoR": 150}

#: Hough averaging: the densest window of x-coordinates, in pixels at 4000 px width.
AVERAGING_WINDOW_PX = 20

#: Table IX: detection rate in percent, sessions 1..4, per view and method.
TABLE_IX: dict[str, dict[str, tuple[float, float, float, float]]] = {
    "LtoL": {"gch": (84.04, 85.75, 85.20, 73.09), "gsch": (40.02, 59.62, 78.98, 31.85),
             "gech": (34.22, 5.88, 1.00, 18.02), "fch": (99.52, 99.75, 0.50, 99.38)},
    "LtoR": {"gch": (36.28, 32.00, 8.33, 39.75), "gsch": (48.37, 44.38, 4.98, 52.47),
             "gech": (0.00, 0.00, 0.00, 0.00), "fch": (59.37, 49.50, 0.12, 61.98)},
    "RtoL": {"gch": (81.14, 90.00, 46.77, 78.15), "gsch": (60.58, 78.75, 46.02, 58.15),
             "gech": (1.21, 2.38, 0.87, 0.99), "fch": (87.79, 92.38, 21.64, 89.14)},
    "RtoR": {"gch": (98.31, 96.13, 86.70, 98.89), "gsch": (99.15, 98.00, 52.11, 99.14),
             "gech": (6.53, 6.38, 0.00, 4.57), "fch": (84.64, 71.38, 16.67, 89.26)},
}

#: Seconds per image on an Apple M1, one image at a time (the paper's conclusion).
SECONDS_PER_IMAGE: dict[str, float] = {"gch": 0.0929, "gsch": 0.1002, "gech": 0.0979, "fch": 1.8541}


def wire_width_px(view: str, fx: float) -> float:
    """Width of the 0.2 mm wire in pixels for a view, from the pinhole model ``f * d / Z``.

    Example:
        >>> round(wire_width_px("RtoR", 3786.44), 3)
        0.482
    """
    return fx * WIRE_DIAMETER_MM / WIRE_DISTANCE_MM[VIEW_DIRECTION[view]]
