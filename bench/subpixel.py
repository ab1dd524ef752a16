"""Sub-pixel bias of wirenet's detector on a wire plumb in the raw image, per ridge-point estimator.

    python bench/subpixel.py                    # 4000 x 3000, 8 phases, four wires, both estimators
    python bench/subpixel.py --size 2000 1500 --phases 16

A wire that runs straight down the raw image puts every row at the same sub-pixel phase, so a
bias of the per-point estimate does not average out along the height (a tilted or distorted wire
crosses all phases and hides it). Each frame is a flat wall with one wire drawn by
:func:`wirenet.synth.add_wire` (0.46 px wide, area-integrated, through a distortion-free camera)
at ``x = W / 2 + 0.3 + k / phases``, plus Gaussian noise; the detector runs with
``camera=None`` and ``PlumbParams(subpixel=...)``. Prints the largest and mean ``|x - truth|``
over the phases for each wire and estimator, and writes them as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from wirenet.camera import CameraModel  # noqa: E402  (after the path set-up, so the checkout is used)
from wirenet.plumb import PlumbParams, plumb_line  # noqa: E402
from wirenet.synth import add_wire  # noqa: E402

#: (contrast in grey levels, noise sigma, lens blur sigma in px)
WIRES = ((20.0, 1.0, 0.5), (8.0, 1.5, 0.5), (20.0, 1.0, 0.3), (20.0, 1.0, 0.9))
ESTIMATORS = ("parabola", "gaussian")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", nargs=2, type=int, default=[4000, 3000], metavar=("W", "H"))
    parser.add_argument("--phases", type=int, default=8)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "subpixel.json")
    args = parser.parse_args()
    width, height = args.size
    if args.phases < 1 or width < 100 or height < 100:
        parser.error("--phases must be at least 1 and --size at least 100 x 100")
    torch.set_num_threads(2)
    pinhole = CameraModel(fx=width, fy=width, cx=(width - 1) / 2, cy=(height - 1) / 2, width=width, height=height)
    rng = np.random.default_rng(args.seed)
    records = []
    print(f"{'contrast':>8s} {'noise':>5s} {'blur':>4s}  " + "  ".join(f"{e + ' max / mean px':>24s}" for e in ESTIMATORS))
    for contrast, noise, blur in WIRES:
        errors = {e: [] for e in ESTIMATORS}
        for k in range(args.phases):
            x = width / 2 + 0.3 + k / args.phases
            image = add_wire(np.full((height, width), 100, np.float32), pinhole, x, contrast=contrast, psf_sigma=blur)
            image = torch.from_numpy(image + rng.normal(0, noise, image.shape).astype(np.float32))[None, None]
            for estimator in ESTIMATORS:
                out = plumb_line(image, None, params=PlumbParams(subpixel=estimator))
                errors[estimator].append(abs(float(out["x"][0]) - x) if bool(out["found"][0]) else float("nan"))
        for estimator, e in errors.items():
            records.append(dict(contrast=contrast, noise=noise, blur=blur, estimator=estimator, width=width,
                                height=height, errors=e, max_error=float(np.max(e)), mean_error=float(np.mean(e))))
        print(f"{contrast:8.1f} {noise:5.1f} {blur:4.1f}  " + "  ".join(
            f"{np.max(e):11.3f} / {np.mean(e):.3f}  " for e in errors.values()), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(dict(phases=args.phases, seed=args.seed, records=records), indent=1) + "\n")
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
