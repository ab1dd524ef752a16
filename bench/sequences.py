"""The default detector on stretches of consecutive twin frames, with and without the sequence prior.

    python bench/sequences.py --seed 4242 --frames 24            # all 16 cells, full resolution
    python bench/sequences.py --views LtoR --sessions 3 --frames 48 --dir seq/

Renders, per view and session, ``--frames`` consecutive full-resolution frames around the
sequence's first run of frames without a wire (``session<s>/<view>/<number>.jpg`` and a
``labels.csv``), runs ``wirenet detect`` twice (the default, and ``--no-track``) and prints the
per-cell rates of ``wirenet evaluate`` for both, frames without a wire counting as right when
none is reported. Writes ``bench/results/sequences.json``. About 10 minutes on two cores for
the 16 cells of 24 frames.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
import time
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from wirenet import metrics, paper, synth  # noqa: E402  (after the path set-up, so the checkout is used)
from wirenet.detect import run_detect  # noqa: E402


def render(root: Path, view: str, session: int, seed: int, frames: int) -> list[dict]:
    count = paper.IMAGES_PER_SESSION[session]
    absent = synth.frames_without_wire(view, session, seed=seed)
    start = max(0, min(absent[0] - frames // 2, count - frames)) if absent else 0
    folder = root / f"session{session}" / view
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for index in range(start, start + frames):
        image, info = synth.render_frame(view, session, index, seed=seed)
        name = f"{index:05d}.jpg"
        cv2.imwrite(str(folder / name), image, [cv2.IMWRITE_JPEG_QUALITY, 92])
        rows.append({"file": f"session{session}/{view}/{name}", "x": "" if info["x"] is None else f"{info['x']:.4f}"})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=4242)
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--views", nargs="+", default=list(paper.VIEWS), choices=paper.VIEWS)
    parser.add_argument("--sessions", nargs="+", type=int, default=[1, 2, 3, 4], choices=[1, 2, 3, 4])
    parser.add_argument("--dir", type=Path, help="keep the frames and results here (default: a temporary folder)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench/results/sequences.json")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        root = args.dir or Path(scratch)
        start = time.perf_counter()
        labels = [row for view in args.views for session in args.sessions
                  for row in render(root, view, session, args.seed, args.frames)]
        with open(root / "labels.csv", "w", newline="", encoding="utf-8") as handle:
            writer = csv.DictWriter(handle, fieldnames=["file", "x"])
            writer.writeheader()
            writer.writerows(labels)
        print(f"rendered {len(labels)} frames in {time.perf_counter() - start:.0f} s")
        truth = metrics.load_labels(root / "labels.csv")
        results = {}
        for name, track in (("prior", True), ("alone", False)):
            out = root / f"results-{name}.csv"
            out.unlink(missing_ok=True)
            start = time.perf_counter()
            run_detect([root], out=out, track=track, progress=False, log=lambda m: None)
            seconds = time.perf_counter() - start
            pairs = metrics.match_labels(metrics.load_results(out), truth, labels_root=root)
            results[name] = {"seconds": seconds, "cells": metrics.score_cells(pairs)}
        print(f"{'view':5s} {'session':>7s} {'prior %':>8s} {'alone %':>8s} {'false det. (prior)':>19s}")
        for prior, alone in zip(results["prior"]["cells"], results["alone"]["cells"]):
            print(f"{prior.view:5s} {prior.session:7d} {prior.detection_rate:8.1f} {alone.detection_rate:8.1f} "
                  f"{prior.false_detections:>10d}/{prior.no_wire}")
        for name in results:
            print(f"{name}: {results[name]['seconds']:.0f} s")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"seed": args.seed, "frames": args.frames, "runs": {
        name: {"seconds": r["seconds"], "cells": [
            {"view": c.view, "session": c.session, "images": c.images, "right": c.right, "no_wire": c.no_wire,
             "false_detections": c.false_detections, "rate": c.detection_rate, "median_error_px": c.median_error}
            for c in r["cells"]]} for name, r in results.items()}}, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
