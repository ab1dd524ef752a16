"""Train the small CNN front-end on sessions 1, 2, 4 of a twin and test it on session 3, beside the classical default.

    python examples/train_cnn_frontend.py                            # RtoR, scale 0.25: about 7 minutes
    python examples/train_cnn_frontend.py --views LtoL LtoR RtoL RtoR --dir runs/cnn   # about 25 minutes

Renders a twin, splits sessions 1, 2, 4 into training and validation images (two thirds / one
third of each cell), adds each of them rendered again without its wire (``--no-bare-copies``
leaves them out; without them the learnt found threshold never sees a frame to stay silent on,
and the net reported a wire on 90 of 96 frames without one), trains ``wirenet learn --frontend
cnn`` (the weights go next to the params file, as ``cnn.VIEW.cnn.pt``), and runs it and the classical default (the ``--preset`` front-end
with its hand-set values, the same accumulator and head) on session 3, beside wirenet's own
detector (untrained) for scale. Prints the detection rate and error of each in the Table IX
layout and a before/after table.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from learn_thresholds import detect_rows, hand_set_params  # the sibling example

from wirenet import learn, metrics, paper
from wirenet.cli import main as wirenet
from wirenet.synth import render_frame, render_twin


def add_bare_copies(folder: Path, *, scale: float, seed: int) -> None:
    """Add to a labelled twin folder each wire frame rendered again without its wire (``bare/...``, no label x).

    A twin holds a frame without a wire in about 3 % of its frames, so a few dozen training frames
    give the head's found threshold next to no example of what to stay below.
    """
    with open(folder / "labels.csv", newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        fields, rows = reader.fieldnames, list(reader)
    bare_rows = []
    for row in rows:
        if not row["x"] or row["file"].startswith("bare/"):
            continue
        image, _ = render_frame(row["view"], int(row["session"]), int(row["index"]), scale=scale, seed=seed,
                                with_wire=False)
        file = f"bare/{row['file']}"
        (folder / file).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(folder / file), image, [cv2.IMWRITE_JPEG_QUALITY, 92])  # as render_twin encodes
        bare_rows.append({**row, "file": file, "x": "", "tilt": "", "wire_contrast": ""})
    with open(folder / "labels.csv", "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows + bare_rows)


def run(args: argparse.Namespace, root: Path) -> None:
    twin = root / "twin"
    if not (twin / "labels.csv").exists():
        render_twin(twin, scale=args.scale, per_cell=args.per_cell, seed=args.seed, views=args.views, workers=1,
                    progress=False)
    n_train = max(1, round(args.per_cell * 2 / 3))
    train_dir = learn.split_twin(twin, root / "train", sessions=(1, 2, 4), keep=lambda k: k < n_train)
    val_dir = learn.split_twin(twin, root / "val", sessions=(1, 2, 4), keep=lambda k: k >= n_train)
    test_dir = learn.split_twin(twin, root / "test", sessions=(3,))
    if args.bare_copies:
        for folder in (train_dir, val_dir):
            add_bare_copies(folder, scale=args.scale, seed=args.seed)
    out = root / "cnn.json"
    start = time.perf_counter()
    code = wirenet(["learn", "--train", str(train_dir), "--val", str(val_dir), "--frontend", "cnn",
                    "--preset", args.preset, "--out", str(out), "--epochs", str(args.epochs), "--patience", str(args.patience),
                    "--batch-size", str(args.batch_size), "--seed", str(args.seed), "--augment", args.augment,
                    "--no-progress"])
    if code:
        raise SystemExit(code)
    print(f"trained in {time.perf_counter() - start:.0f} s -> {out}", flush=True)
    files = {"classical": hand_set_params(args.preset, args.views, root / f"{args.preset}-hand.json"), "cnn": out}
    labels = metrics.load_labels(test_dir / "labels.csv")
    pairs, timing = [], {}
    for kind, params_file in files.items():
        start = time.perf_counter()
        rows = detect_rows(test_dir, params_file)
        timing[kind] = (time.perf_counter() - start) / len(rows)
        pairs += metrics.match_labels(rows, labels, labels_root=test_dir)
    # and wirenet's own detector (no training), for scale: `wirenet detect` with its default preset
    start = time.perf_counter()
    if wirenet(["detect", str(test_dir), "--out", str(root / "wirenet-test.csv"), "--no-progress"]):
        raise SystemExit("wirenet detect failed")
    rows = metrics.load_results(root / "wirenet-test.csv")
    timing["wirenet"] = (time.perf_counter() - start) / len(rows)
    pairs += metrics.match_labels(rows, labels, labels_root=test_dir)
    cells = metrics.score_cells(pairs)
    print(f"\n### session 3 (trained on 1, 2, 4; scale {args.scale:g}, {args.per_cell} images per cell, "
          f"{n_train} for training)\n")
    print(metrics.table_ix_markdown(cells))
    info = learn.load_params(out)["training"]
    print("| view | front-end | val rate % | test rate % | median err px | s/img (decode+detect) |")
    print("|---|---|---|---|---|---|")
    for view in args.views:
        for kind, name in (("classical", f"{args.preset}-hand"), ("cnn", "cnn"), ("wirenet", "wirenet")):
            c = [c for c in cells if c.view == view and c.method == name]
            val = {"classical": f"{info[view]['hand_set_val_rate']:.1f}", "cnn": f"{info[view]['val_rate']:.1f}",
                   "wirenet": "–"}[kind]
            rate = 100 * sum(x.right for x in c) / max(1, sum(x.images for x in c))
            errors = [e for x in c for e in x.errors_px]
            median = f"{statistics.median(errors):.2f}" if errors else "–"
            label = {"classical": f"{args.preset} (hand-set)", "cnn": "cnn", "wirenet": "wirenet (default, untrained)"}[kind]
            print(f"| {view} | {label} | {val} | {rate:.1f} | {median} | {timing[kind]:.2f} |")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, help="keep the twin, weights and results here (default: a temporary folder)")
    parser.add_argument("--scale", type=float, default=0.25)
    parser.add_argument("--per-cell", type=int, default=6)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--preset", default="gch", choices=paper.METHODS,
                        help="the classical front-end to compare with, and the head's starting values")
    parser.add_argument("--views", nargs="+", default=["RtoR"], choices=paper.VIEWS)
    parser.add_argument("--epochs", type=int, default=16)
    parser.add_argument("--patience", type=int, default=6,
                        help="epochs without a better validation rate or loss before stopping (the network starts slowly)")
    parser.add_argument("--batch-size", type=int, default=2)
    parser.add_argument("--bare-copies", action=argparse.BooleanOptionalAction, default=True,
                        help="also train and validate on each wire frame rendered again without its wire, so "
                             "that the head learns when to say 'no wire' (default: on)")
    parser.add_argument("--augment", choices=learn.AUGMENTS, default="none",
                        help="exposure: train and validate on darker and brighter copies too (wirenet learn --augment)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.dir:
        args.dir.mkdir(parents=True, exist_ok=True)
        run(args, args.dir)
    else:
        with tempfile.TemporaryDirectory(prefix="wirenet-cnn-") as folder:
            run(args, Path(folder))
