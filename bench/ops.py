"""Each op, torch batched against the cv2 per-image loop on the same images, in one run.

    python bench/ops.py                                # 4000x3000 and 1000x750, batches 1 4 8
    python bench/ops.py --sizes 1000x750 --batches 1 4 --ops canny gaussian_blur
    python bench/ops.py --device cuda                  # where a CUDA GPU is available

Prints a table and writes JSON records ``{op, impl, size, batch, ms_per_image, ratio_vs_opencv,
first_call_ms}`` (``ratio_vs_opencv > 1`` means wirenet is faster; ``first_call_ms`` includes any
compilation and is reported apart from the steady-state time). The images are a real photograph
(scikit-image's ``camera``) resized to the size with sensor-like noise, so edge densities are
realistic; every image of a batch differs.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import skimage.data
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from wirenet import paper  # noqa: E402  (after the path set-up, so the checkout is used)
from wirenet.camera import CameraModel  # noqa: E402
from wirenet.ops.canny import canny  # noqa: E402
from wirenet.ops.fft_highpass import fft_highpass  # noqa: E402
from wirenet.ops.filter2d import emboss, sharpen  # noqa: E402
from wirenet.ops.gaussian_blur import gaussian_blur  # noqa: E402
from wirenet.ops.hough import hough_accumulator  # noqa: E402
from wirenet.ops.undistort import undistort  # noqa: E402
from wirenet.reference import fft_highpass_numpy  # noqa: E402


def make_images(width: int, height: int, count: int, seed: int = 0) -> list[np.ndarray]:
    base = cv2.resize(skimage.data.camera(), (width, height), interpolation=cv2.INTER_CUBIC).astype(np.float32)
    rng = np.random.default_rng(seed)
    images = []
    for i in range(count):
        shifted = np.roll(base, shift=(i * 37) % width, axis=1)
        noisy = shifted + rng.normal(0, 4, shifted.shape).astype(np.float32)
        images.append(np.clip(np.rint(noisy), 0, 255).astype(np.uint8))
    return images


def cases(width: int, height: int):
    """(op name, cv2 per-image function, torch batched function)."""
    camera = CameraModel.preset("C2").for_image(width, height)
    sharpen_k = np.array(paper.SHARPEN_KERNEL, np.float32)
    emboss_k = np.array(paper.EMBOSS_KERNEL, np.float32)
    low, high = paper.CANNY_THRESHOLDS
    radius = round(paper.FOURIER_MASK_RADIUS["RtoR"] * width / 4000)
    u8 = torch.uint8
    return [
        # the 8-bit ops return uint8 on both sides (dtype=torch.uint8), as the pipeline runs them
        ("gaussian_blur_5x5", lambda im: cv2.GaussianBlur(im, (5, 5), 0), lambda x: gaussian_blur(x, 5, 0.0, dtype=u8)),
        ("gaussian_blur_7x7", lambda im: cv2.GaussianBlur(im, (7, 7), 0), lambda x: gaussian_blur(x, 7, 0.0, dtype=u8)),
        ("sharpen", lambda im: cv2.filter2D(im, -1, sharpen_k), lambda x: sharpen(x, dtype=u8)),
        ("emboss", lambda im: cv2.filter2D(im, -1, emboss_k), lambda x: emboss(x, dtype=u8)),
        ("canny_1_100", lambda im: cv2.Canny(im, low, high), lambda x: canny(x, low, high, dtype=u8)),
        ("undistort", lambda im: cv2.undistort(im, camera.K, camera.dist_coeffs), lambda x: undistort(x, camera)),
        ("fft_highpass", lambda im: fft_highpass_numpy(im, radius), lambda x: fft_highpass(x, radius)),
        # the same grid on both sides: 7 angles (0..6 degrees) and all 180; votes only, no peaks above 1e9
        # Hough ops take Canny edge maps of the images (made before timing, the same for both sides)
        ("hough_7_angles", lambda im: cv2.HoughLinesWithAccumulator(im, 1, math.radians(1), 10 ** 9,
                                                                     min_theta=0, max_theta=math.radians(6)),
         lambda x: hough_accumulator(x, theta=math.radians(1), max_theta=math.radians(6))),
        ("hough_180_angles", lambda im: cv2.HoughLinesWithAccumulator(im, 1, math.radians(1), 10 ** 9),
         lambda x: hough_accumulator(x, theta=math.radians(1))),
    ]


def _time(fn, repeats: int, sync) -> tuple[float, float]:
    start = time.perf_counter()
    fn()
    sync()
    first = time.perf_counter() - start
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - start)
    return first, min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["4000x3000", "1000x750"])
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 4, 8])
    parser.add_argument("--ops", nargs="+", default=None, help="names of ops to run (default: all)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None, help="torch and cv2 threads (default: all cores)")
    parser.add_argument("--out", type=Path, default=Path("bench/results/ops.json"))
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
        cv2.setNumThreads(args.threads)
    device = torch.device(args.device)
    sync = (lambda: torch.cuda.synchronize()) if device.type == "cuda" else (lambda: None)
    if device.type == "cuda":
        torch.backends.cuda.matmul.allow_tf32 = False
        torch.backends.cudnn.allow_tf32 = False
    records = []
    print(f"{'op':22s} {'size':>10s} {'impl':>8s} {'batch':>5s} {'ms/img':>9s} {'ratio':>7s} {'first ms':>9s}")
    for size in args.sizes:
        width, height = map(int, size.lower().split("x"))
        photos = make_images(width, height, max(args.batches))
        edge_maps = None
        for op, cv_fn, torch_fn in cases(width, height):
            if args.ops and op not in args.ops:
                continue
            images = photos
            if op.startswith("hough"):
                edge_maps = edge_maps or [cv2.Canny(im, 50, 150) for im in photos]
                images = edge_maps
            # OpenCV: the per-image loop over the same images (one image at a time, as the paper ran it)
            loop = images[: max(args.batches)]
            first, best = _time(lambda: [cv_fn(im) for im in loop], args.repeats, lambda: None)
            cv_ms = best * 1000 / len(loop)
            records.append(dict(op=op, impl="opencv", size=size, batch=1, ms_per_image=cv_ms, ratio_vs_opencv=1.0,
                                first_call_ms=first * 1000 / len(loop)))
            print(f"{op:22s} {size:>10s} {'opencv':>8s} {1:5d} {cv_ms:9.2f} {1.0:7.2f} {first * 1000 / len(loop):9.1f}")
            for batch in args.batches:
                x = torch.from_numpy(np.stack(images[:batch]))[:, None].to(device)
                try:
                    first, best = _time(lambda: torch_fn(x), args.repeats, sync)
                except RuntimeError as exc:  # e.g. out of memory at a large batch: report, go on
                    print(f"{op:22s} {size:>10s} {'torch':>8s} {batch:5d}   failed: {exc}")
                    continue
                ms = best * 1000 / batch
                records.append(dict(op=op, impl=f"torch-{device.type}", size=size, batch=batch, ms_per_image=ms,
                                    ratio_vs_opencv=cv_ms / ms, first_call_ms=first * 1000 / batch))
                print(f"{op:22s} {size:>10s} {'torch':>8s} {batch:5d} {ms:9.2f} {cv_ms / ms:7.2f} {first * 1000 / batch:9.1f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = dict(torch=torch.__version__, cv2=cv2.__version__, threads=torch.get_num_threads(),
                machine=platform.machine(), processor=platform.processor(), device=str(device),
                cuda=torch.cuda.get_device_name(0) if device.type == "cuda" else None)
    args.out.write_text(json.dumps({"meta": meta, "records": records}, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
