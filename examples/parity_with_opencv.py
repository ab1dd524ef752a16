"""wirenet.cv against cv2 on a batch of real photographs: the differing pixels, op by op, and
cv2.HoughLinesP's segments on their edges, row by row.

    python examples/parity_with_opencv.py
"""

import cv2
import numpy as np
import skimage.data
import torch

from wirenet import cv, paper
from wirenet.camera import CameraModel


def photographs(width=640, height=480):
    grey = [skimage.data.camera(), skimage.data.coins(), skimage.data.moon(),
            cv2.cvtColor(skimage.data.astronaut(), cv2.COLOR_RGB2GRAY)]
    return np.stack([cv2.resize(g, (width, height), interpolation=cv2.INTER_AREA) for g in grey])


def main():
    images = photographs()
    batch = torch.from_numpy(images)
    camera = CameraModel.preset("C2").for_image(images.shape[2], images.shape[1])
    sharpen = np.array(paper.SHARPEN_KERNEL, np.float32)
    cases = {
        "GaussianBlur 5x5": (lambda b: cv.GaussianBlur(b, (5, 5), 0), lambda im: cv2.GaussianBlur(im, (5, 5), 0)),
        "filter2D sharpen": (lambda b: cv.filter2D(b, -1, sharpen), lambda im: cv2.filter2D(im, -1, sharpen)),
        "Canny(1, 100)": (lambda b: cv.Canny(b, 1, 100), lambda im: cv2.Canny(im, 1, 100)),
        "undistort C2": (lambda b: cv.undistort(b, camera.K, camera.dist_coeffs),
                         lambda im: cv2.undistort(im, camera.K, camera.dist_coeffs)),
    }
    for name, (ours, theirs) in cases.items():
        got = ours(batch).numpy()
        expected = np.stack([theirs(im) for im in images])
        print(f"{name:18s} {int((got != expected).sum()):6d} differing pixels of {expected.size}")
    edges = np.stack([cv2.Canny(im, 50, 150) for im in images])
    ours = cv.HoughLinesP(torch.from_numpy(edges), 1, np.pi / 180, 30, minLineLength=20, maxLineGap=3)
    rows = differing = 0
    for got, im in zip(ours, edges):
        expected = cv2.HoughLinesP(im, 1, np.pi / 180, 30, minLineLength=20, maxLineGap=3).reshape(-1, 4)
        rows += len(expected)
        differing += len(expected) != len(got) or bool((got.numpy() != expected).any())
    print(f"{'HoughLinesP':18s} {differing:6d} differing images of {len(edges)} ({rows} segments, in cv2's order)")


if __name__ == "__main__":
    main()
