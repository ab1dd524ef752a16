"""The ``wirenet`` command: ``demo``, ``synth``, ``detect``, ``evaluate``, ``report``, ``learn``.

Run ``wirenet COMMAND --help`` for each command's options.
"""

from __future__ import annotations

import argparse
import csv
import math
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


def _non_negative_float(text: str) -> float:
    value = float(text)
    if not (value >= 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def _positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text}")
    return value


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or a positive integer, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    from wirenet.detect import DEFAULT_PRESET, ENGINES, PRESETS

    parser = argparse.ArgumentParser(
        prog="wirenet", description="Find a thin plumb wire in camera images, and measure how well it is found.",
        epilog="Run `wirenet COMMAND --help` for each command's options; the README has worked examples.")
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
    demo.add_argument("--no-progress", action="store_true", help="no progress bar (e.g. in logs)")

    synth = sub.add_parser("synth", help="render a synthetic twin of the paper's dataset with labels")
    synth.add_argument("out", type=Path, help="output folder (session*/VIEW/*.jpg and labels.csv)")
    synth.add_argument("--scale", type=_positive_float, default=0.25, help="resolution relative to 4000x3000")
    synth.add_argument("--per-cell", type=_positive_int, default=8, help="images per session and view")
    synth.add_argument("--full", action="store_true", help="the paper's 828/801/805/811 images per camera per session")
    synth.add_argument("--seed", type=int, default=0)
    synth.add_argument("--workers", type=_positive_int, default=None, help="rendering processes (default: up to 2)")
    synth.add_argument("--no-progress", action="store_true", help="no progress bar (e.g. in logs)")

    detect = sub.add_parser("detect", help="find the wire in image files and folders, one CSV row per file")
    detect.add_argument("paths", nargs="+", help="image files and folders (searched recursively)")
    detect.add_argument("--camera", help="C1|C2|C3|C4, a camera JSON file, or none: take the images as they are "
                                         "(already undistorted; any size) (default: each view folder's camera)")
    detect.add_argument("--preset", choices=PRESETS, default=DEFAULT_PRESET,
                        help=f"detector preset (default: {DEFAULT_PRESET})")
    detect.add_argument("--view", choices=paper.VIEWS,
                        help="use this view's paper parameters for every file (default: from the folder, else RtoR)")
    detect.add_argument("--params", type=Path,
                        help="a params file of wirenet learn: run its learnt pipeline (torch; --preset unused)")
    detect.add_argument("--engine", choices=ENGINES, default="torch",
                        help="torch (batched, CPU or CUDA) or opencv (the paper's pipeline, image by image); "
                             "default torch")
    detect.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda (default cpu)")
    detect.add_argument("--threads", type=_positive_int, default=1,
                        help="torch CPU threads (default 1: the detector's tensors are small and memory-bound, "
                             "and OpenMP threads that wait on a busy core cost more than they save)")
    detect.add_argument("--plumb", nargs="+", default=None, metavar="NAME=VALUE",
                        help="settings of the default detector (wirenet.plumb.PlumbParams; docs/detector.md has "
                             "each one's measurements), e.g. line_sign_changes=1 or hot_pixel_min=None; None for "
                             "None (--preset wirenet only; a resumed run needs the same settings)")
    detect.add_argument("--out", required=True, type=Path, help="results CSV; an existing one is resumed")
    detect.add_argument("--batch-size", type=_positive_int, default=8,
                        help="images per engine call; their rows are made durable together (default 8)")
    detect.add_argument("--segments", choices=("opencv", "tensor"), default="opencv",
                        help="the torch engine's segments for the paper's presets: opencv = cv2.HoughLinesP bit for "
                             "bit (the opencv engine's answer), tensor = faster on dense edge maps, not bit-exact")
    detect.add_argument("--no-track", action="store_true",
                        help="no sequence prior: the default detector looks at every frame on its own (by default a "
                             "frame a few numbers after one with a wire is looked at again near that wire)")
    detect.add_argument("--workers", type=_non_negative_int, default=None,
                        help="processes decoding images while the detector runs (default: one per core, 1 to 4; "
                             "0 decodes in the main process)")
    detect.add_argument("--overlays", type=Path, metavar="DIR",
                        help="write pictures of detections here: the frame with the detected line, a zoom on it, "
                             "and the evidence the head used")
    detect.add_argument("--overlay-which", default="missed", metavar="missed|all|GLOB",
                        help="which images get an overlay: missed (no wire found; default), all, or a glob "
                             "pattern on the path such as '*session3/LtoR/*'")
    detect.add_argument("--no-progress", action="store_true", help="no progress bar (e.g. in logs)")

    evaluate = sub.add_parser("evaluate", help="detection rate and error per view x session x method")
    evaluate.add_argument("files", nargs="+", metavar="FILE",
                          help="one or more results CSVs, then the labels CSV (last)")
    evaluate.add_argument("--markdown", type=Path, help="also write the table as Markdown here")
    evaluate.add_argument("--csv", type=Path, help="also write one row per cell as CSV here")

    report = sub.add_parser("report", help="an HTML or Markdown report of results CSVs: Table IX, plots, "
                                           "error rows, worst images with overlays")
    report.add_argument("files", nargs="+", metavar="CSV",
                        help="results CSVs of wirenet detect and, optionally, the labels CSV: a CSV with the "
                             "columns file,x and no path column is taken as the labels, wherever it stands")
    report.add_argument("--labels", type=Path, help="the labels CSV (instead of listing it among the CSVs)")
    report.add_argument("--out", required=True, type=Path,
                        help="report.html (one self-contained file) or report.md (images in report_files/)")
    report.add_argument("--overlays", type=int, default=12,
                        help="worst images to draw as overlays when their files can be read (default 12; 0: none)")
    report.add_argument("--worst", type=_positive_int, default=10,
                        help="rows per method in each worst-images list (default 10)")
    report.add_argument("--camera", help="C1|C2|C3|C4, none or a camera JSON file for the overlays "
                                         "(default: each row's camera column, else its view's camera)")
    report.add_argument("--title", help="the report's title")

    learn = sub.add_parser("learn", help="learn a preset's parameters (or a CNN front-end) from labelled images")
    learn.add_argument("--train", required=True, type=Path, help="labelled folder: images and a labels.csv (file,x)")
    learn.add_argument("--val", required=True, type=Path, help="labelled folder for the validation rate each epoch")
    learn.add_argument("--preset", choices=paper.METHODS, default="gch", help="the paper's method to learn (default gch)")
    learn.add_argument("--view", choices=paper.VIEWS, help="learn this view only (default: every view in --train)")
    learn.add_argument("--out", required=True, type=Path,
                       help="params JSON; its checkpoint OUT.ckpt.pt is resumed when present")
    learn.add_argument("--search", choices=("gradient", "random"), default="gradient",
                       help="gradient through the surrogates, or the random-search baseline with the same "
                            "number of pipeline evaluations (default gradient)")
    learn.add_argument("--frontend", choices=("paper", "cnn"), default="paper",
                       help="the preset's front-end, or a small CNN (weights saved next to --out)")
    learn.add_argument("--augment", choices=("none", "exposure"), default="none",
                       help="exposure: train on images also shown 1/4 to 4 times darker or brighter, and validate "
                            "on a darker or brighter copy of each validation image too (default none)")
    learn.add_argument("--canny-width", type=_positive_float, default=0.5,
                       help="the Canny surrogate's sigmoid width while training, a fraction of the high "
                            "threshold (default 0.5; the forward pass stays exact)")
    learn.add_argument("--canny-units", choices=("gradient", "mean_gradient"), default="gradient",
                       help="Canny's thresholds in gradient-magnitude units (the paper's), or as multiples of "
                            "each image's own mean gradient, which follow a darker or brighter frame (default gradient)")
    learn.add_argument("--ridge-weight", type=_non_negative_float, default=1.0,
                       help="--frontend cnn: weight of the dense term that tells the network the labelled "
                            "line's pixels (needs the labels' tilt column, as a twin's has; default 1, 0: off)")
    learn.add_argument("--end-to-end", type=_non_negative_float, default=0.0,
                       help="--frontend cnn: factor on the detection loss's gradient into the network through "
                            "the accumulator (default 0: the dense term trains it; the band and head always learn)")
    learn.add_argument("--epochs", type=_positive_int, default=6,
                       help="passes over --train (random search: candidates); default 6")
    learn.add_argument("--patience", type=_positive_int, default=3,
                       help="stop after this many epochs without a better validation rate or loss (default 3)")
    learn.add_argument("--batch-size", type=_positive_int, default=4)
    learn.add_argument("--lr-scale", type=_positive_float, default=1.0, help="factor on every step size")
    learn.add_argument("--seed", type=int, default=0)
    learn.add_argument("--camera", help="C1|C2|C3|C4, none or a camera JSON file (default: each view's camera)")
    learn.add_argument("--plot", type=Path, help="loss and validation-rate plot (default OUT with .png; matplotlib)")
    learn.add_argument("--restart", action="store_true", help="ignore an existing checkpoint")
    learn.add_argument("--device", default="cpu")
    learn.add_argument("--threads", type=_positive_int, default=1, help="torch CPU threads (default 1)")
    learn.add_argument("--no-progress", action="store_true", help="no progress bar (e.g. in logs)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return {"demo": _demo, "synth": _synth, "detect": _detect, "evaluate": _evaluate,
                "report": _report, "learn": _learn}[args.command](args, parser)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the output went to a reader that stopped early (| head): not an error
        sys.stdout = open(os.devnull, "w")
        return 0


def _fail(parser: argparse.ArgumentParser, message: str) -> int:
    parser.exit(2, f"wirenet: error: {message}\n")
    return 2  # unreachable; parser.exit raises SystemExit


def _camera_argument(args, parser):
    """``--camera`` as a CameraModel (None when not given); a bad one ends the command with its reason."""
    from wirenet.camera import CameraError, CameraModel


    try:
        return CameraModel.resolve(args.camera) if args.camera else None
    except CameraError as exc:
        return _fail(parser, str(exc))


def _synth(args, parser) -> int:
    from wirenet.synth import render_twin

    start = time.perf_counter()
    try:
        labels = render_twin(args.out, scale=args.scale, per_cell=args.per_cell, seed=args.seed, full=args.full,
                             progress=not args.no_progress, workers=args.workers)
    except RuntimeError as exc:  # the workers stopped (see render_twin)
        return _fail(parser, str(exc))
    with open(labels, newline="", encoding="utf-8") as handle:
        count = sum(1 for _ in csv.DictReader(handle))
    print(f"wrote {count} images and {labels} in {time.perf_counter() - start:.1f} s")
    return 0


def _detect(args, parser) -> int:
    from wirenet.data import DataError
    from wirenet.detect import run_detect

    camera = _camera_argument(args, parser)
    if args.engine == "torch":
        import torch

        torch.set_num_threads(args.threads)
    preset = args.preset
    if args.params is not None:
        from wirenet.learn import load_params

        try:
            preset = load_params(args.params).get("name") or preset  # names the rows' preset column
        except ValueError as exc:
            return _fail(parser, str(exc))
    plumb = None
    if args.plumb is not None:
        from wirenet.plumb import PlumbParams, plumb_overrides

        try:
            plumb = PlumbParams(**plumb_overrides(args.plumb))
        except ValueError as exc:
            return _fail(parser, f"--plumb {exc}")
    start = time.perf_counter()
    try:
        summary = run_detect(args.paths, out=args.out, preset=preset, engine=args.engine, device=args.device,
                             camera=camera, view=args.view, batch_size=args.batch_size, workers=args.workers,
                             overlays=args.overlays, overlay_which=args.overlay_which,
                             progress=not args.no_progress, log=lambda m: print(m, file=sys.stderr),
                             params=args.params, track=not args.no_track, segments=args.segments, plumb=plumb)
    except (DataError, ValueError) as exc:
        return _fail(parser, str(exc))
    seconds = time.perf_counter() - start
    if not summary.ran:  # a decode worker importing the caller's script (see run_detect)
        return 0
    print(f"{summary.files} files in {seconds:.1f} s ({summary.files / seconds if seconds else 0:.2f} img/s): "
          f"{summary.found} found, {summary.errors} unreadable, {summary.skipped} already done -> {args.out}"
          + (f"; {summary.overlays} overlays in {args.overlays}" if args.overlays else ""))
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


def _report(args, parser) -> int:
    from wirenet.report import ReportError, write_report

    if args.overlays < 0:
        return _fail(parser, f"--overlays must be 0 or more, got {args.overlays}")
    camera = _camera_argument(args, parser)
    start = time.perf_counter()
    try:
        out = write_report(args.files, out=args.out, labels=args.labels, overlays=args.overlays, worst=args.worst,
                           camera=camera, title=args.title)
    except ReportError as exc:
        return _fail(parser, str(exc))
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB) in {time.perf_counter() - start:.1f} s")
    return 0


def _learn(args, parser) -> int:
    import torch

    from wirenet.learn import train

    camera = _camera_argument(args, parser)
    torch.set_num_threads(args.threads)
    try:
        result = train(args.train, args.val, out=args.out, preset=args.preset, view=args.view,
                       frontend=args.frontend, search=args.search, epochs=args.epochs, patience=args.patience,
                       batch_size=args.batch_size, lr_scale=args.lr_scale, seed=args.seed, camera=camera,
                       augment=args.augment, canny_width=args.canny_width, ridge_weight=args.ridge_weight,
                       end_to_end=args.end_to_end, canny_units=args.canny_units,
                       device=args.device, restart=args.restart, progress=not args.no_progress, plot=args.plot,
                       log=lambda m: print(m, file=sys.stderr))
    except ValueError as exc:
        return _fail(parser, str(exc))
    for view, info in result["training"].items():
        print(f"{result['name']} {view}: validation rate {info['hand_set_val_rate']:.1f}% hand-set -> "
              f"{info['val_rate']:.1f}% (epoch {info['best_epoch']}, {info['evaluations']} evaluations)")
    print(f"wrote {args.out}")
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
