"""Batched torch ops on ``(B, 1, H, W)`` images on the 0-255 scale, one op per file.

Each op is a function holding the numerics plus a thin ``nn.Module`` holding its learnable
parameters. In exact mode the forward pass equals OpenCV bit for bit on 8-bit input.
"""

from wirenet.ops.canny import Canny, canny, hysteresis, non_max_suppression, sobel
from wirenet.ops.fft_highpass import FFTHighPass, fft_highpass
from wirenet.ops.filter2d import Emboss, Filter2D, Sharpen, emboss, filter2d, sharpen
from wirenet.ops.gaussian_blur import GaussianBlur, gaussian_blur
from wirenet.ops.hough import HoughAccumulator, hough_accumulator, hough_grid, hough_lines, hough_peaks
from wirenet.ops.thin_ridge import ThinRidge, thin_ridge
from wirenet.ops.undistort import Undistort, get_optimal_new_camera_matrix, undistort, undistort_points

__all__ = ["Canny", "canny", "hysteresis", "non_max_suppression", "sobel", "FFTHighPass", "fft_highpass",
           "Emboss", "Filter2D", "Sharpen", "emboss", "filter2d", "sharpen", "GaussianBlur", "gaussian_blur",
           "HoughAccumulator", "hough_accumulator", "hough_grid", "hough_lines", "hough_peaks", "ThinRidge",
           "thin_ridge", "Undistort", "get_optimal_new_camera_matrix", "undistort", "undistort_points"]
