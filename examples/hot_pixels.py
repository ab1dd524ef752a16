"""A camera's hot and dead pixels: how many a frame has, and what the detector's repair of them changes.

    python examples/hot_pixels.py                                 # twin frames of sessions 2 and 3, 0.2 % stuck
    python examples/hot_pixels.py --share 0.0005 --sessions 1 2 3 4 --per-view 4
    python examples/hot_pixels.py --folder my_frames/             # one's own frames, as they are

Renders ``--per-view`` full-resolution twin frames of each view and session, sticks a share
``--share`` of their pixels (two thirds at 255, a third at 0) before a JPEG of quality 92, as a
sensor with hot and dead pixels would, and prints per frame how many stuck pixels
(:func:`wirenet.ops.impulse_pixels.impulse_pixels`) and spots (``impulse_spots``, a colour
camera's stuck sites after demosaicing) it holds, and what the detector answers with its repair
off (``PlumbParams(hot_pixel_min=None, hot_spot_min=None)``) and on (the default). With ``--folder`` it reads
a folder of one's own frames instead (with a ``labels.csv`` of contract 4, each answer is marked
right or wrong; without one, the x found is printed), adding nothing to them: a quick look at how
many such pixels one's camera has. About 25 s for the default's 24 frames on two cores, where the
repair finds one wire more (RtoR session 3, frame 402: not found without it); the twin's wires
are mostly strong, and those that stuck pixels drown are the faint or sparse ones
(docs/detector.md, "Hot and dead pixels").
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import torch

from wirenet import metrics, paper, synth
from wirenet.camera import CameraModel
from wirenet.data import ImageError, infer_view, read_gray
from wirenet.ops.impulse_pixels import impulse_pixels, impulse_spots
from wirenet.plumb import PlumbParams, detect_plumb

WITHOUT_REPAIR = PlumbParams(hot_pixel_min=None, hot_spot_min=None)


def with_stuck_pixels(image: np.ndarray, share: float, rng: np.random.Generator) -> np.ndarray:
    """``image`` with a ``share`` of its pixels stuck (two thirds at 255, a third at 0), through a JPEG of quality 92."""
    stuck = rng.random(image.shape) < share
    out = image.copy()
    out[stuck] = np.where(rng.random(int(stuck.sum())) < 2 / 3, 255, 0)
    ok, encoded = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, 92])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.imdecode(encoded, cv2.IMREAD_GRAYSCALE)


def twin_frames(args: argparse.Namespace):
    rng = np.random.default_rng(args.seed)
    for session in args.sessions:
        for view in paper.VIEWS:
            for index in synth.frame_indices(session, per_cell=args.per_view):
                image, truth = synth.render_frame(view, session, index, seed=args.seed)
                camera = synth.view_camera(view)
                yield f"{view} s{session} #{index}", with_stuck_pixels(image, args.share, rng), camera, truth["x"]


def folder_frames(folder: Path):
    labels = metrics.load_labels(folder / "labels.csv") if (folder / "labels.csv").is_file() else {}
    files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in (".jpg", ".jpeg", ".png", ".bmp", ".tif"))
    if not files:
        raise SystemExit(f"{folder}: no image files")
    for path in files:
        name = path.relative_to(folder).as_posix()
        try:
            image = read_gray(path)
        except ImageError as error:  # one bad file is reported and skipped, never the end of the run
            print(f"{name}: skipped, {error}")
            continue
        camera = CameraModel.preset(paper.VIEW_CAMERA[infer_view(path) or "RtoR"]).for_image(image.shape[1],
                                                                                               image.shape[0])
        label = labels.get(name)
        yield name, image, camera, (label.x if label is not None else "unlabelled")


def answer(image: np.ndarray, camera: CameraModel, x, params: PlumbParams) -> str:
    detection, = detect_plumb(torch.from_numpy(image)[None], camera, params)
    found = f"x {detection.x:.2f}" if detection.found else "not found"
    if x == "unlabelled":
        return found
    if x is None:
        return f"false detection: {found}" if detection.found else "right: no wire"
    if not detection.found:
        return found
    return f"{'right' if abs(detection.x - x) <= 3 * image.shape[1] / 4000 else 'wrong line'}: {found}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--folder", type=Path, help="one's own frames (with or without labels.csv), as they are")
    parser.add_argument("--sessions", type=int, nargs="+", default=[2, 3], choices=[1, 2, 3, 4])
    parser.add_argument("--per-view", type=int, default=3, help="twin frames per view and session")
    parser.add_argument("--share", type=float, default=0.002, help="share of the twin's pixels stuck")
    parser.add_argument("--seed", type=int, default=2718, help="the twin's seed")
    args = parser.parse_args()
    if not 0 <= args.share < 1 or args.per_view < 1:
        parser.error("--share must be in [0, 1) and --per-view at least 1")
    if args.folder and not args.folder.is_dir():
        parser.error(f"--folder {args.folder}: not a folder")
    torch.set_num_threads(1)
    frames = folder_frames(args.folder) if args.folder else twin_frames(args)
    rights, labelled = {"off": 0, "on": 0}, 0
    print(f"{'frame':<28} {'stuck':>8}  {'repair off':<24} {'repair on (default)':<24}")
    for name, image, camera, x in frames:
        tensor = torch.from_numpy(image)[None, None]
        count = int((impulse_pixels(tensor) | impulse_spots(tensor)).sum())
        off, on = answer(image, camera, x, WITHOUT_REPAIR), answer(image, camera, x, PlumbParams())
        labelled += x != "unlabelled"
        rights["off"] += off.startswith("right")
        rights["on"] += on.startswith("right")
        print(f"{name:<28} {count:>8}  {off:<24} {on:<24}", flush=True)
    if labelled:
        print(f"right: {rights['off']} of {labelled} with the repair off, {rights['on']} with it on")


if __name__ == "__main__":
    main()
