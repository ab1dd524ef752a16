"""Learn a paper preset's parameters on some sessions of a twin, test on the others; beside hand-set and random search.

    python examples/learn_thresholds.py                          # gch, RtoR, scale 0.25: a few minutes
    python examples/learn_thresholds.py --presets gch fch --views LtoL LtoR RtoL RtoR --both-ways --dir runs/learn

Renders a twin (``--scale``, ``--per-cell`` images per session and view), then per direction
(train on sessions 1, 2, 4 and test on 3; with ``--both-ways`` also train on 3 and test on 1, 2, 4):
splits the training sessions' images of each cell into training (the first two thirds) and
validation (the rest), runs ``wirenet learn`` (gradient) and ``wirenet learn --search random``
(the same number of pipeline evaluations; both with ``--augment exposure`` unless told otherwise), writes the hand-set values as a params file too, and
runs each on the test sessions as ``wirenet detect --params`` does (:func:`wirenet.learn.params_engine`). Prints the before/after table
(validation and test detection rates per view) and the test sessions in the Table IX layout.

One random search is a draw of a few candidates, and which of them the validation set picks is
luck too: ``--random-seeds N`` runs it N times (seeds ``--learn-seed``, ``+ 1``, ...; by default
``--learn-seed`` is ``--seed``, the twin's) and prints
the mean, lowest and highest test rate (the Table IX rows of ``*-random`` pool the N runs, i.e.
their mean). ``--searches random`` runs that baseline alone.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch

from wirenet import learn, metrics, paper
from wirenet.camera import CameraModel
from wirenet.cli import main as wirenet
from wirenet.data import infer_view, read_gray
from wirenet.synth import render_twin


def detect_rows(folder: Path, params_file: Path) -> list[dict[str, str]]:
    """What ``wirenet detect FOLDER --params FILE`` computes, as result rows, one image at a time in this process."""
    engine = learn.params_engine(params_file)
    name = learn.load_params(params_file)["name"]
    rows = []
    for label in metrics.load_labels(folder / "labels.csv").values():
        path = folder / label.file
        image = read_gray(path)
        view = infer_view(path)
        camera = CameraModel.preset(paper.VIEW_CAMERA[view]).for_image(image.shape[1], image.shape[0])
        d = engine([image], camera, view)[0]
        rows.append({"path": str(path), "found": "true" if d.found else "false", "x": "" if d.x is None else str(d.x),
                     "score": str(d.score), "error": "", "view": view, "preset": name, "width": str(image.shape[1])})
    return rows


def hand_set_params(preset: str, views: list[str], out: Path) -> Path:
    """The paper's values in the learnable pipeline (the gradient run's epoch 0), as a params file."""
    entries = {v: learn.get_values(learn.build_learnable(preset, v, CameraModel.preset(paper.VIEW_CAMERA[v])))
               for v in views}
    learn.save_params(out, {"format": learn.PARAMS_FORMAT, "name": f"{preset}-hand", "preset": preset,
                            "frontend": "paper", "views": entries})
    return out


def run(args: argparse.Namespace, root: Path) -> None:
    twin = root / "twin"
    if not (twin / "labels.csv").exists():
        render_twin(twin, scale=args.scale, per_cell=args.per_cell, seed=args.seed, views=args.views, workers=1,
                    progress=False)
    directions = [((1, 2, 4), (3,))] + ([((3,), (1, 2, 4))] if args.both_ways else [])
    n_train = max(1, round(args.per_cell * 2 / 3))
    summary = []
    for train_sessions, test_sessions in directions:
        tag = "train" + "".join(map(str, train_sessions))
        split = root / tag
        train_dir = learn.split_twin(twin, split / "train", sessions=train_sessions, keep=lambda k: k < n_train)
        val_dir = learn.split_twin(twin, split / "val", sessions=train_sessions, keep=lambda k: k >= n_train)
        test_dir = learn.split_twin(twin, split / "test", sessions=test_sessions)
        results = []
        for preset in args.presets:
            files = {"hand": hand_set_params(preset, args.views, split / f"{preset}-hand.json")}
            runs = [("gradient", 0)] if "gradient" in args.searches else []
            runs += [("random", k) for k in range(args.random_seeds)] if "random" in args.searches else []
            for search, k in runs:
                learn_seed = args.seed if args.learn_seed is None else args.learn_seed
                learn_seed += k
                units = "" if args.canny_units == "gradient" else f" {args.canny_units}"
                kind = (search if learn_seed == args.seed else f"{search} seed {learn_seed}") + units
                out = split / (f"{preset}-{kind.replace(' ', '-')}.json".replace("-seed-", "-seed"))
                start = time.perf_counter()
                code = wirenet(["learn", "--train", str(train_dir), "--val", str(val_dir), "--preset", preset,
                                "--out", str(out), "--search", search, "--epochs", str(args.epochs),
                                "--batch-size", str(args.batch_size), "--seed", str(learn_seed), "--no-progress",
                                "--augment", args.augment, "--lr-scale", str(args.lr_scale),
                                "--canny-units", args.canny_units])
                if code:
                    raise SystemExit(code)
                print(f"[{tag}] {preset} {kind}: {time.perf_counter() - start:.0f} s", flush=True)
                files[kind] = out
            for kind, params_file in files.items():
                rows = detect_rows(test_dir, params_file)
                results.append(rows)
                info = learn.load_params(params_file).get("training", {})
                summary.append((tag, preset, kind, info, rows, test_dir))
        labels = metrics.load_labels(test_dir / "labels.csv")
        pairs = []
        for rows in results:
            pairs += metrics.match_labels(rows, labels, labels_root=test_dir)
        cells = metrics.score_cells(pairs)
        print(f"\n### trained on sessions {', '.join(map(str, train_sessions))}, tested on "
              f"{', '.join(map(str, test_sessions))} (scale {args.scale:g}, {args.per_cell} images per cell, "
              f"{n_train} of them for training, {args.per_cell - n_train} for validation)\n")
        print(metrics.table_ix_markdown(cells))
    print("\n### before / after (validation rate during learning; test rate on the held-out sessions)\n")
    print("| split | preset | params | view | val rate % | test rate % | evaluations | best epoch |")
    print("|---|---|---|---|---|---|---|---|")
    random_rates: dict[tuple[str, str, str], list[float]] = {}
    for tag, preset, kind, info, rows, test_dir in summary:
        by_view = {}
        pairs = metrics.match_labels(rows, metrics.load_labels(test_dir / "labels.csv"), labels_root=test_dir)
        for cell in metrics.score_cells(pairs):
            right, images = by_view.get(cell.view, (0, 0))
            by_view[cell.view] = (right + cell.right, images + cell.images)
        for view in args.views:
            right, images = by_view.get(view, (0, 0))
            t = info.get(view, {})
            val = t.get("val_rate", t.get("hand_set_val_rate"))
            rate = 100 * right / images if images else float("nan")
            print(f"| {tag} | {preset} | {kind} | {view} | {'' if val is None else f'{val:.1f}'} | "
                  f"{rate:.1f} | {t.get('evaluations', 0)} | {t.get('best_epoch', 0)} |")
            if kind.startswith("random"):
                random_rates.setdefault((tag, preset, view), []).append(rate)
    if args.random_seeds > 1:
        print(f"\n### random search over {args.random_seeds} seeds: test rate % (mean, lowest, highest)\n")
        print("| split | preset | view | mean | lowest | highest |")
        print("|---|---|---|---|---|---|")
        for (tag, preset, view), rates in random_rates.items():
            print(f"| {tag} | {preset} | {view} | {sum(rates) / len(rates):.1f} | {min(rates):.1f} | {max(rates):.1f} |")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, help="keep the twin, params and results here (default: a temporary folder)")
    parser.add_argument("--scale", type=float, default=0.25)
    parser.add_argument("--per-cell", type=int, default=6)
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--presets", nargs="+", default=["gch"], choices=paper.METHODS)
    parser.add_argument("--views", nargs="+", default=["RtoR"], choices=paper.VIEWS)
    parser.add_argument("--epochs", type=int, default=4)
    parser.add_argument("--batch-size", type=int, default=2)
    parser.add_argument("--both-ways", action="store_true", help="also train on session 3 and test on 1, 2, 4")
    parser.add_argument("--augment", choices=learn.AUGMENTS, default="exposure",
                        help="wirenet learn --augment, for both searches (default exposure)")
    parser.add_argument("--lr-scale", type=float, default=1.0, help="wirenet learn --lr-scale")
    parser.add_argument("--canny-units", choices=("gradient", "mean_gradient"), default="gradient",
                        help="wirenet learn --canny-units, for both searches (default gradient, the paper's)")
    parser.add_argument("--searches", nargs="+", choices=learn.SEARCHES, default=list(learn.SEARCHES),
                        help="which searches to run (default both; the hand-set values are always tested)")
    parser.add_argument("--learn-seed", type=int,
                        help="wirenet learn --seed (data order, augmentation, random draws; default --seed, "
                             "which also renders the twin)")
    parser.add_argument("--random-seeds", type=int, default=1,
                        help="run random search this many times, with seeds --seed, --seed + 1, ...: one run's "
                             "result is a lottery ticket, their mean is what the method can be expected to give")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.dir:
        args.dir.mkdir(parents=True, exist_ok=True)
        run(args, args.dir)
    else:
        with tempfile.TemporaryDirectory(prefix="wirenet-learn-") as folder:
            run(args, Path(folder))
    sys.exit(0)
