"""Train the small CNN front-end on sessions 1, 2, 4 of a twin and test it on session 3, beside the classical default.

    python examples/train_cnn_frontend.py                            # RtoR, scale 0.25: a few minutes
    python examples/train_cnn_frontend.py --views LtoL LtoR RtoL RtoR --dir runs/cnn   # about 15 minutes

Renders a twin, splits sessions 1, 2, 4 into training and validation images (two thirds / one
third of each cell), trains ``wirenet learn --frontend cnn`` (the weights go next to the params
file, as ``cnn.VIEW.cnn.pt``), and runs it and the classical default (the ``--preset`` front-end
with its hand-set values, the same accumulator and head) on session 3, beside wirenet's own
detector (untrained) for scale. Prints the detection rate and error of each in the Table IX
layout and a before/after table.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from learn_thresholds import detect_rows, hand_set_params  # the sibling example

from wirenet import learn, metrics, paper
from wirenet.cli import main as wirenet
from wirenet.synth import render_twin


def run(args: argparse.Namespace, root: Path) -> None:
    twin = root / "twin"
    if not (twin / "labels.csv").exists():
        render_twin(twin, scale=args.scale, per_cell=args.per_cell, seed=args.seed, views=args.views, workers=1,
                    progress=False)
    n_train = max(1, round(args.per_cell * 2 / 3))
    train_dir = learn.split_twin(twin, root / "train", sessions=(1, 2, 4), keep=lambda k: k < n_train)
    val_dir = learn.split_twin(twin, root / "val", sessions=(1, 2, 4), keep=lambda k: k >= n_train)
    test_dir = learn.split_twin(twin, root / "test", sessions=(3,))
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
