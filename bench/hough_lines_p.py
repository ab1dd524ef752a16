"""The paper's segments stage alone: cv2.HoughLinesP against its bit-exact torch versions, per batch.

    python bench/hough_lines_p.py                          # LtoR, GCH/GSCH/GECH, 4 frames at 4000x3000
    python bench/hough_lines_p.py --view RtoR --batches 1 2 4 --repeats 5
    python bench/hough_lines_p.py --methods chunks         # the tensor replay alone

Both ``method``\ s of :func:`~wirenet.ops.hough_probabilistic.hough_lines_probabilistic` are timed:
``loop``, the sequential C++ loop (built before any timing), and ``chunks``, the tensor replay.

The edge maps are what :func:`wirenet.reference.detect` feeds ``cv2.HoughLinesP`` for twin frames of
sessions 1-4 (the frames ``bench/pipeline.py`` times), made once before any timing. Each preset's
maps go through ``cv2.HoughLinesP`` one at a time and through
:func:`wirenet.ops.hough_probabilistic.hough_lines_probabilistic` in batches; every torch result
is checked to equal cv2's before it is timed. Prints a table and writes JSON records ``{preset,
impl, method, batch, ms_per_image, ratio_vs_opencv, edge_points, segments}`` (best of ``--repeats``;
``ratio_vs_opencv > 1``: torch faster).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from wirenet import paper, reference, synth  # noqa: E402  (after the path set-up, so the checkout is used)
from wirenet.ops.hough_probabilistic import hough_lines_probabilistic  # noqa: E402
from _timing import best_ms  # noqa: E402  (beside this script)


def edge_maps(view: str, preset: str, frames: list[np.ndarray]) -> list[np.ndarray]:
    camera, params = synth.view_camera(view), reference.paper_params(preset, view)
    return [reference.detect(frame, camera, params, return_debug=True)[1].edges for frame in frames]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--view", choices=list(paper.VIEWS), default="LtoR")
    parser.add_argument("--presets", nargs="+", default=["gch", "gsch", "gech"], choices=list(paper.METHODS))
    parser.add_argument("--images", type=int, default=4, help="frames (sessions 1-4 in turn)")
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 2, 4])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--methods", nargs="+", default=["loop", "chunks"], choices=["loop", "chunks"])
    parser.add_argument("--threads", type=int, default=None, help="torch and cv2 threads (default: all cores)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench/results/hough_lines_p.json")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
        cv2.setNumThreads(args.threads)
    frames = [synth.render_frame(args.view, 1 + k % 4, 40 + 97 * k, scale=1.0)[0] for k in range(args.images)]
    records = []
    print(f"{'preset':6s} {'impl':>13s} {'batch':>5s} {'ms/img':>9s} {'ratio':>7s}  edge points, segments per map")
    for preset in args.presets:
        maps = edge_maps(args.view, preset, frames)
        p = reference.paper_params(preset, args.view)
        options = dict(rho=p.hough_rho, theta=p.hough_theta, threshold=p.hough_threshold,
                       min_line_length=p.min_line_length, max_line_gap=p.max_line_gap)

        def opencv(edges: np.ndarray) -> np.ndarray:
            lines = cv2.HoughLinesP(edges, p.hough_rho, p.hough_theta, p.hough_threshold,
                                    minLineLength=p.min_line_length, maxLineGap=p.max_line_gap)
            return np.zeros((0, 4), np.int32) if lines is None else lines.reshape(-1, 4)

        expected = [opencv(edges) for edges in maps]
        shape = dict(edge_points=[int(np.count_nonzero(e)) for e in maps], segments=[len(s) for s in expected])
        cv_ms = best_ms(lambda: [opencv(edges) for edges in maps], args.repeats) / len(maps)
        records.append(dict(preset=preset, impl="opencv", batch=1, ms_per_image=cv_ms, ratio_vs_opencv=1.0, **shape))
        print(f"{preset:6s} {'opencv':>13s} {1:5d} {cv_ms:9.1f} {1.0:7.2f}  {shape['edge_points']}, {shape['segments']}")
        stacked = torch.from_numpy(np.stack(maps))[:, None]
        for method in args.methods:
            for batch in args.batches:
                batches = [stacked[i:i + batch] for i in range(0, len(maps), batch)]

                def run() -> list[torch.Tensor]:
                    return [lines for b in batches for lines in hough_lines_probabilistic(b, method=method, **options)]

                if not all(np.array_equal(g.numpy(), e) for g, e in zip(run(), expected)):
                    raise SystemExit(f"{preset}, method {method}: the torch segments differ from cv2.HoughLinesP's")
                ms = best_ms(run, args.repeats) / len(maps)
                records.append(dict(preset=preset, impl="torch-cpu", method=method, batch=batch, ms_per_image=ms,
                                    ratio_vs_opencv=cv_ms / ms, **shape))
                print(f"{preset:6s} {'torch ' + method:>13s} {batch:5d} {ms:9.1f} {cv_ms / ms:7.2f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = dict(view=args.view, torch=torch.__version__, cv2=cv2.__version__, threads=torch.get_num_threads(),
                machine=platform.machine(), processor=platform.processor())
    args.out.write_text(json.dumps({"meta": meta, "records": records}, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
