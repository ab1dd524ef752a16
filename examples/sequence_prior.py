"""What the sequence prior adds: one stretch of consecutive twin frames, detected with and without it.

    python examples/sequence_prior.py --view LtoL --session 3 --seed 2024 --frames 24 --dir seq-eval

Renders ``--frames`` consecutive full-resolution frames of one view and session (the stretch
around the sequence's first run of frames without a wire), runs ``wirenet detect`` on them twice,
with the default sequence prior and with ``--no-track``, and prints frame by frame what each found
next to the truth. Frames are named by their number, as a camera writes them, which is what the
prior reads (see ``wirenet/track.py``). About a minute on two cores for 24 frames.
"""

import argparse
import csv
import tempfile
from pathlib import Path

import cv2

from wirenet import paper, synth
from wirenet.detect import run_detect


def render(folder: Path, view: str, session: int, seed: int, frames: int) -> dict[str, float | None]:
    """Frames around the first run without a wire; returns the true x per file (None: no wire)."""
    count = paper.IMAGES_PER_SESSION[session]
    absent = synth.frames_without_wire(view, session, seed=seed)
    start = max(0, min(absent[0] - frames // 2, count - frames)) if absent else 0
    truth = {}
    sequence = folder / view  # the folder names the view, so detect picks its camera
    sequence.mkdir(parents=True, exist_ok=True)
    for index in range(start, start + frames):
        image, info = synth.render_frame(view, session, index, seed=seed)
        path = sequence / f"{index:05d}.jpg"
        cv2.imwrite(str(path), image, [cv2.IMWRITE_JPEG_QUALITY, 92])
        truth[str(path)] = info["x"]
    return truth


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--view", default="LtoL", choices=paper.VIEWS)
    parser.add_argument("--session", type=int, default=3, choices=(1, 2, 3, 4))
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--dir", type=Path, default=None, help="keep the frames and results here")
    args = parser.parse_args()
    if args.dir is not None:
        compare(args, args.dir)
        print(f"frames and results in {args.dir}")
        return
    with tempfile.TemporaryDirectory(prefix="wirenet-sequence-") as folder:
        compare(args, Path(folder))
    print("(rendered in a temporary folder, now removed; pass --dir to keep the frames and results)")


def compare(args: argparse.Namespace, folder: Path) -> None:
    """Render the stretch into ``folder``, detect it with and without the prior, print both."""
    truth = render(folder, args.view, args.session, args.seed, args.frames)
    runs = {}
    for name, track in (("prior", True), ("alone", False)):
        out = folder / f"results-{name}.csv"
        out.unlink(missing_ok=True)
        run_detect([folder / args.view], out=out, track=track, progress=False, log=lambda m: None)
        with open(out, newline="", encoding="utf-8") as handle:
            runs[name] = {row["path"]: row for row in csv.DictReader(handle)}
    print(f"{'frame':>7} {'true x':>9} {'with prior':>11} {'frame alone':>12}")
    right = {"prior": 0, "alone": 0}
    for path, x in truth.items():
        cells = []
        for name in ("prior", "alone"):
            row = runs[name][path]
            found = row["found"] == "true"
            ok = found == (x is not None) and (not found or abs(float(row["x"]) - x) <= 2)
            right[name] += ok
            cells.append((f"{float(row['x']):.2f}" if found else "-") + ("" if ok else " x"))
        print(f"{Path(path).stem:>7} {('-' if x is None else f'{x:.2f}'):>9} {cells[0]:>11} {cells[1]:>12}")
    print(f"right (wire within 2 px, or no wire reported where there is none): with the prior "
          f"{right['prior']}/{len(truth)}, frame by frame {right['alone']}/{len(truth)}  (x: wrong)")


if __name__ == "__main__":
    main()
