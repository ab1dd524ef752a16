"""wirenet's detector on a twin's frames with a sensor's column noise or gains added, with and without its checks.

    wirenet synth twin123 --per-cell 8 --seed 123
    python bench/column_noise.py twin123 --column-noise 0.35
    python bench/column_noise.py twin123 --column-noise 0.2 --every 2
    python bench/column_noise.py twin123 --column-gain 0.02

Reads a labelled folder (contract 4: ``labels.csv`` with ``file`` and ``x``, view folders as
``wirenet synth`` writes them), adds to every frame a column offset of its own N(0, SD) grey levels
per pixel column (the same in every row, drawn per frame from ``--seed``) and, with
``--column-gain G``, scales its even and odd columns by ``1 + G`` and ``1 - G`` (two readout
channels' gains), encodes it as a JPEG of quality 92 again (as the twin's own), and runs the
default detector on it twice: with :func:`wirenet.plumb.column_pattern`'s and
:func:`wirenet.plumb.column_gain`'s checks (the default) and without them
(``column_pattern_stripes=None``). Prints right (found within 3 px at 4000 px width), wrong
lines, not found and false detections for both, and writes JSON ``{args, summary, frames}``
(``bench/results/column_noise.json``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from wirenet import metrics  # noqa: E402  (after the path set-up, so the checkout is used)

SETTINGS = {"with the checks": {}, "without them": {"column_pattern_stripes": None}}


def one_frame(job: tuple[str, float | None, float, float, int]) -> dict:
    import cv2
    import numpy as np
    import torch

    from wirenet import paper
    from wirenet.camera import CameraModel
    from wirenet.data import infer_view, read_gray
    from wirenet.plumb import PlumbParams, detect_plumb

    torch.set_num_threads(1)
    path, x, column_noise, column_gain, seed = job
    image = read_gray(Path(path))
    offsets = np.random.default_rng(seed).normal(0.0, column_noise, image.shape[1])
    gains = 1 + column_gain * (-1.0) ** np.arange(image.shape[1])
    noisy = np.clip(np.rint((image + offsets) * gains), 0, 255).astype(np.uint8)
    ok, encoded = cv2.imencode(".jpg", noisy, [cv2.IMWRITE_JPEG_QUALITY, 92])
    if not ok:
        raise RuntimeError(f"JPEG encoding failed for {path}")
    noisy = cv2.imdecode(encoded, cv2.IMREAD_GRAYSCALE)
    view = infer_view(Path(path)) or "RtoR"  # as wirenet detect: from the folder, else RtoR
    camera = CameraModel.preset(paper.VIEW_CAMERA[view]).for_image(noisy.shape[1], noisy.shape[0])
    tolerance = 3 * noisy.shape[1] / 4000
    row = {"file": path, "view": view, "x": x}
    for name, overrides in SETTINGS.items():
        detection, = detect_plumb(torch.from_numpy(noisy)[None], camera, PlumbParams(**overrides))
        if x is None:
            outcome = "false detection" if detection.found else "right"
        elif not detection.found:
            outcome = "not found"
        else:
            outcome = "right" if abs(detection.x - x) <= tolerance else "wrong line"
        row[name] = {"found": detection.found, "x": detection.x, "z": detection.score, "outcome": outcome}
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a labelled folder (labels.csv), e.g. from wirenet synth")
    parser.add_argument("--column-noise", type=float, default=0.0, metavar="SD",
                        help="standard deviation of each pixel column's offset, grey levels (default 0)")
    parser.add_argument("--column-gain", type=float, default=0.0, metavar="G",
                        help="even and odd pixel columns scaled by 1 + G and 1 - G (default 0)")
    parser.add_argument("--every", type=int, default=1, help="take every N-th labelled frame (default 1: all)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the column offsets (frame k draws seed + k)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "column_noise.json")
    args = parser.parse_args()
    if not (math.isfinite(args.column_noise) and args.column_noise >= 0):
        parser.error(f"--column-noise must be a finite standard deviation >= 0, got {args.column_noise}")
    if not (math.isfinite(args.column_gain) and 0 <= args.column_gain < 1):
        parser.error(f"--column-gain must be a gain difference in [0, 1), got {args.column_gain}")
    if not (args.column_noise or args.column_gain):
        parser.error("give --column-noise SD or --column-gain G (or both)")
    if args.every < 1:
        parser.error(f"--every must be >= 1, got {args.every}")
    labels_file = args.folder / "labels.csv"
    if not labels_file.is_file():
        parser.error(f"{args.folder}: no labels.csv (a labelled folder, e.g. from wirenet synth)")
    labels = list(metrics.load_labels(labels_file).values())[::args.every]
    jobs = [(str(args.folder / label.file), label.x, args.column_noise, args.column_gain, args.seed + k)
            for k, label in enumerate(labels)]
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        rows = list(pool.map(one_frame, jobs))
    wires = sum(1 for r in rows if r["x"] is not None)
    summary = {}
    print(f"{args.folder}: {len(rows)} frames ({wires} with a wire), column noise {args.column_noise:g} grey levels, "
          f"odd and even columns' gains 1 -+ {args.column_gain:g}")
    for name in SETTINGS:
        counts = {kind: sum(1 for r in rows if r[name]["outcome"] == kind and r["x"] is not None)
                  for kind in ("right", "wrong line", "not found")}
        counts["false detection"] = sum(1 for r in rows if r[name]["outcome"] == "false detection")
        summary[name] = counts
        print(f"  {name:<15} right {counts['right']} of {wires}, wrong lines {counts['wrong line']}, "
              f"not found {counts['not found']}; false detections {counts['false detection']} of {len(rows) - wires}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "summary": summary,
                                    "frames": rows}, indent=1) + "\n", encoding="utf-8")
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
