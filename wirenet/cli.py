"""The ``wirenet`` command: ``demo``, ``synth``, ``detect``, ``evaluate``.

Run ``wirenet COMMAND --help`` for each command's options.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Sequence

from wirenet import paper

__all__ = ["main"]


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    from wirenet.detect import DEFAULT_PRESET, ENGINES, PRESETS

    parser = argparse.ArgumentParser(prog="wirenet", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    demo = sub.add_parser("demo", help="build a small synthetic twin, run the paper's four methods and wirenet's "
                                       "detector, print Table IX")
    demo.add_argument("--dir", type=Path, help="where to build the twin and write results (default: a temporary folder)")
    demo.add_argument("--scale", type=_positive_float, default=1.0,
                      help="resolution relative to 4000x3000 (default 1: the paper's parameters are for full size)")
    demo.add_argument("--per-cell", type=_positive_int, default=1, help="images per session and view (default 1)")
    demo.add_argument("--seed", type=int, default=2026)
    demo.add_argument("--methods", nargs="+", choices=PRESETS, default=list(PRESETS),
                      help="presets to run: the paper's on the opencv engine, wirenet's on torch (default: all)")
    demo.add_argument("--no-progress", action="store_true")

    synth = sub.add_parser("synth", help="render a synthetic twin of the paper's dataset with labels")
    synth.add_argument("out", type=Path, help="output folder (session*/VIEW/*.jpg and labels.csv)")
    synth.add_argument("--scale", type=_positive_float, default=0.25, help="resolution relative to 4000x3000")
    synth.add_argument("--per-cell", type=_positive_int, default=8, help="images per session and view")
    synth.add_argument("--full", action="store_true", help="the paper's 828/801/805/811 images per camera per session")
    synth.add_argument("--seed", type=int, default=0)
    synth.add_argument("--workers", type=_positive_int, default=None, help="rendering processes (default: up to 2)")
    synth.add_argument("--no-progress", action="store_true")

    detect = sub.add_parser("detect", help="find the wire in image files and folders, one CSV row per file")
    detect.add_argument("paths", nargs="+", help="image files and folders (searched recursively)")
    detect.add_argument("--camera", help="C1|C2|C3|C4 or a camera JSON file (default: each view folder's camera)")
    detect.add_argument("--preset", choices=PRESETS, default=DEFAULT_PRESET,
                        help=f"detector preset (default: {DEFAULT_PRESET})")
    detect.add_argument("--view", choices=paper.VIEWS,
                        help="use this view's paper parameters for every file (default: from the folder, else RtoR)")
    detect.add_argument("--engine", choices=ENGINES, default="torch",
                        help="torch (batched, CPU or CUDA) or opencv (the paper's pipeline, image by image); "
                             "default torch")
    detect.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda (default cpu)")
    detect.add_argument("--threads", type=_positive_int, default=1,
                        help="torch CPU threads (default 1: the detector's tensors are small and memory-bound, "
                             "and OpenMP threads that wait on a busy core cost more than they save)")
    detect.add_argument("--out", required=True, type=Path, help="results CSV; an existing one is resumed")
    detect.add_argument("--batch-size", type=_positive_int, default=8,
                        help="images per engine call; their rows are made durable together (default 8)")
    detect.add_argument("--no-progress", action="store_true")

    evaluate = sub.add_parser("evaluate", help="detection rate and error per view x session x method")
    evaluate.add_argument("files", nargs="+", metavar="FILE",
                          help="one or more results CSVs, then the labels CSV (last)")
    evaluate.add_argument("--markdown", type=Path, help="also write the table as Markdown here")
    evaluate.add_argument("--csv", type=Path, help="also write one row per cell as CSV here")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return {"demo": _demo, "synth": _synth, "detect": _detect, "evaluate": _evaluate}[args.command](args, parser)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the output went to a reader that stopped early (| head): not an error
        sys.stdout = open(os.devnull, "w")
        return 0


def _fail(parser: argparse.ArgumentParser, message: str) -> int:
    parser.exit(2, f"wirenet: error: {message}\n")
    return 2  # unreachable; parser.exit raises SystemExit


def _synth(args, parser) -> int:
    from wirenet.synth import render_twin

    start = time.perf_counter()
    labels = render_twin(args.out, scale=args.scale, per_cell=args.per_cell, seed=args.seed, full=args.full,
                         progress=not args.no_progress, workers=args.workers)
    with open(labels, newline="", encoding="utf-8") as handle:
        count = sum(1 for _ in csv.DictReader(handle))
    print(f"wrote {count} images and {labels} in {time.perf_counter() - start:.1f} s")
    return 0


def _detect(args, parser) -> int:
    from wirenet.camera import CameraError, CameraModel
    from wirenet.data import DataError
    from wirenet.detect import run_detect

    try:
        camera = CameraModel.resolve(args.camera) if args.camera else None
    except CameraError as exc:
        return _fail(parser, str(exc))
    if args.engine == "torch":
        import torch

        torch.set_num_threads(args.threads)
    start = time.perf_counter()
    try:
        summary = run_detect(args.paths, out=args.out, preset=args.preset, engine=args.engine, device=args.device,
                             camera=camera, view=args.view, batch_size=args.batch_size,
                             progress=not args.no_progress, log=lambda m: print(m, file=sys.stderr))
    except (DataError, ValueError) as exc:
        return _fail(parser, str(exc))
    seconds = time.perf_counter() - start
    print(f"{summary.files} files in {seconds:.1f} s ({summary.files / seconds if seconds else 0:.2f} img/s): "
          f"{summary.found} found, {summary.errors} unreadable, {summary.skipped} already done -> {args.out}")
    return 0


def _evaluate(args, parser) -> int:
    from wirenet import metrics

    if len(args.files) < 2:
        return _fail(parser, "evaluate needs a results CSV and a labels CSV")
    *result_files, labels_file = args.files
    for file in args.files:
        if not Path(file).is_file():
            return _fail(parser, f"{file}: no such file")
    try:
        labels = metrics.load_labels(labels_file)
        pairs = []
        for file in result_files:
            pairs += metrics.match_labels(metrics.load_results(file), labels, labels_root=Path(labels_file).parent)
    except ValueError as exc:
        return _fail(parser, str(exc))
    unmatched = sum(label is None for _, label in pairs)
    cells = metrics.score_cells(pairs)
    table = metrics.table_ix_markdown(cells)
    print(table)
    if unmatched:
        print(f"note: {unmatched} result rows had no label and were left out", file=sys.stderr)
    if args.markdown:
        args.markdown.write_text(table, encoding="utf-8")
    if args.csv:
        with open(args.csv, "w", newline="", encoding="utf-8") as handle:
            writer = csv.DictWriter(handle, fieldnames=metrics.CELL_COLUMNS)
            writer.writeheader()
            writer.writerows(metrics.cells_csv_rows(cells))
    return 0


def _demo(args, parser) -> int:
    from wirenet import metrics
    from wirenet.detect import run_detect
    from wirenet.synth import render_twin

    with tempfile.TemporaryDirectory(prefix="wirenet-demo-") as tmp:
        root = args.dir or Path(tmp)
        twin = root / "twin"
        progress = not args.no_progress
        start = time.perf_counter()
        labels_file = render_twin(twin, scale=args.scale, per_cell=args.per_cell, seed=args.seed, progress=progress)
        print(f"twin: {labels_file} ({time.perf_counter() - start:.1f} s)")
        labels = metrics.load_labels(labels_file)
        pairs = []
        for method in args.methods:
            out = root / f"results-{method}.csv"
            start = time.perf_counter()
            engine = "torch" if method == "wirenet" else "opencv"
            if engine == "torch":
                import torch

                torch.set_num_threads(1)  # as wirenet detect does by default (see its --threads)
            summary = run_detect([twin], out=out, preset=method, engine=engine, progress=progress)
            print(f"{method}: {summary.files + summary.skipped} images in {time.perf_counter() - start:.1f} s -> {out}")
            pairs += metrics.match_labels(metrics.load_results(out), labels, labels_root=twin)
        table = metrics.table_ix_markdown(metrics.score_cells(pairs))
        print()
        print(f"The paper's methods (OpenCV) and wirenet's detector (torch) on a {args.per_cell}-per-cell twin "
              f"at {args.scale:g} x 4000x3000 (seed {args.seed}):")
        print()
        print(table)
        (root / "table.md").write_text(table, encoding="utf-8")
        if args.dir is None:
            print("(built in a temporary folder, now removed; pass --dir to keep it)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
