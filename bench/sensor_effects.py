"""wirenet's detector on a labelled folder's frames with one camera effect added that the twin lacks.

    wirenet synth twin123 --per-cell 8 --seed 123
    python bench/sensor_effects.py twin123 --effects none defocus:1 hot:0.0005 defect-centre:2 --every 2

Each ``--effects`` item is ``NAME[:VALUE]``, applied to every decoded frame before it is encoded
as a JPEG again (quality 92, as the twin's own; ``jpeg:Q`` encodes it at quality Q instead):

- ``none``: the frame as it is, encoded again;
- ``defocus:S``: a Gaussian blur of S px (a wire out of focus);
- ``motion:N``: an N-px box blur across x (the camera moving sideways during the exposure);
- ``row-noise:SD``: every row offset by N(0, SD) grey levels;
- ``hot:P``, ``dead:P``: a share P of the pixels stuck at 255, or at 0;
- ``mosaic``, ``mosaic-hot:P``: the frame seen through a colour camera's Bayer mosaic, as a grey
  scene: sampled on RGGB sites (with a share P of them stuck at 255), demosaiced bilinearly and
  taken back to grey (``cv2.cvtColor``), so that a stuck site spreads over its 3 x 3 neighbours;
- ``defect:A``, ``defect-centre:A``: one raw pixel column A grey levels brighter, anywhere, or
  within 40 px of the frame's middle (near the principal point, where a column is a plumb line);
- ``odd-even:G``: the even and odd columns scaled by 1 + G and 1 - G;
- ``column-gain:SD``: every column scaled by 1 + N(0, SD);
- ``gamma:E``: grey levels mapped by 255 (v / 255) ** E (a tone curve on 8-bit frames, which
  also stretches their quantisation in the dark).

Prints right (found within 3 px at 4000 px width), wrong lines, not found and false detections per
effect, and writes JSON ``{args, summary, frames}`` (``bench/results/sensor_effects.json``).
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from wirenet import metrics  # noqa: E402  (after the path set-up, so the checkout is used)
from real_texture import plumb_overrides  # noqa: E402  (bench/, beside this script)

EFFECTS = ("none", "defocus", "motion", "row-noise", "hot", "dead", "mosaic", "mosaic-hot", "defect",
           "defect-centre", "odd-even", "column-gain", "gamma", "jpeg")


def parse_effect(item: str) -> tuple[str, float]:
    name, _, value = item.partition(":")
    if name not in EFFECTS:
        raise ValueError(f"--effects {item!r}: unknown effect {name!r}; one of {', '.join(EFFECTS)}")
    try:
        amount = float(value) if value else 0.0
    except ValueError:
        raise ValueError(f"--effects {item!r}: {value!r} is not a number") from None
    if name not in ("none", "mosaic") and not (np.isfinite(amount) and amount > 0):
        raise ValueError(f"--effects {item!r}: {name} needs a value > 0, e.g. {name}:1")
    return name, amount


def apply_effect(image: np.ndarray, name: str, amount: float, rng: np.random.Generator) -> np.ndarray:
    """``image`` ``(H, W)`` uint8 with the effect, encoded as a JPEG and decoded again."""
    import cv2

    pixels = image.astype(np.float32)
    height, width = pixels.shape
    if name == "defocus":
        pixels = cv2.GaussianBlur(pixels, (0, 0), amount)
    elif name == "motion":
        pixels = cv2.blur(pixels, (int(amount), 1))
    elif name == "row-noise":
        pixels += rng.normal(0.0, amount, (height, 1)).astype(np.float32)
    elif name in ("hot", "dead"):
        pixels[rng.random(pixels.shape) < amount] = 255 if name == "hot" else 0
    elif name in ("mosaic", "mosaic-hot"):
        sites = np.clip(np.rint(pixels), 0, 255).astype(np.uint8)
        if name == "mosaic-hot":
            sites[rng.random(sites.shape) < amount] = 255
        colour = cv2.cvtColor(sites, cv2.COLOR_BayerBG2BGR)  # OpenCV's BG names the RGGB layout
        pixels = cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY).astype(np.float32)
    elif name in ("defect", "defect-centre"):
        x = int(rng.integers(width)) if name == "defect" else width // 2 + int(rng.integers(-40, 41))
        pixels[:, x] += amount
    elif name == "odd-even":
        pixels *= (1 + amount * (-1.0) ** np.arange(width)).astype(np.float32)
    elif name == "column-gain":
        pixels *= (1 + rng.normal(0.0, amount, width)).astype(np.float32)
    elif name == "gamma":
        pixels = 255 * (np.clip(pixels, 0, 255) / 255) ** amount
    quality = int(amount) if name == "jpeg" else 92
    ok, encoded = cv2.imencode(".jpg", np.clip(np.rint(pixels), 0, 255).astype(np.uint8),
                               [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.imdecode(encoded, cv2.IMREAD_GRAYSCALE)


def one_frame(job: tuple[str, float | None, str, float, int, dict]) -> dict:
    import torch

    from wirenet import paper
    from wirenet.camera import CameraModel
    from wirenet.data import infer_view, read_gray
    from wirenet.plumb import PlumbParams, detect_plumb

    torch.set_num_threads(1)
    path, x, name, amount, seed, overrides = job
    image = apply_effect(read_gray(Path(path)), name, amount, np.random.default_rng(seed))
    view = infer_view(Path(path)) or "RtoR"  # as wirenet detect: from the folder, else RtoR
    camera = CameraModel.preset(paper.VIEW_CAMERA[view]).for_image(image.shape[1], image.shape[0])
    detection, = detect_plumb(torch.from_numpy(image)[None], camera, PlumbParams(**overrides))
    if x is None:
        outcome = "false detection" if detection.found else "right"
    elif not detection.found:
        outcome = "not found"
    else:
        outcome = "right" if abs(detection.x - x) <= 3 * image.shape[1] / 4000 else "wrong line"
    return {"file": path, "view": view, "x": x, "found": detection.found, "found_x": detection.x,
            "z": detection.score, "outcome": outcome}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", type=Path, nargs="+", help="labelled folders (labels.csv), e.g. from wirenet synth")
    parser.add_argument("--effects", nargs="+", default=["none"], metavar="NAME[:VALUE]")
    parser.add_argument("--every", type=int, default=1, help="take every N-th labelled frame (default 1: all)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the effects' draws (frame k draws seed + k)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--plumb", nargs="*", default=[], metavar="NAME=VALUE",
                        help="override fields of wirenet.plumb.PlumbParams, e.g. hot_pixel_min=None")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "sensor_effects.json")
    args = parser.parse_args()
    try:
        effects = [parse_effect(item) for item in args.effects]
    except ValueError as error:
        parser.error(str(error))
    overrides = plumb_overrides(parser, args.plumb)
    if args.every < 1:
        parser.error(f"--every must be >= 1, got {args.every}")
    labels = []
    for folder in args.folders:
        if not (folder / "labels.csv").is_file():
            parser.error(f"{folder}: no labels.csv (a labelled folder, e.g. from wirenet synth)")
        labels += [(folder, label) for label in list(metrics.load_labels(folder / "labels.csv").values())[::args.every]]
    wires = sum(1 for _, label in labels if label.x is not None)
    print(f"{len(labels)} frames ({wires} with a wire) of {', '.join(str(f) for f in args.folders)}")
    summary, frames = {}, {}
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        for item, (name, amount) in zip(args.effects, effects):
            jobs = [(str(folder / label.file), label.x, name, amount, args.seed + k, overrides)
                    for k, (folder, label) in enumerate(labels)]
            rows = list(pool.map(one_frame, jobs))
            counts = {kind: sum(1 for r in rows if r["outcome"] == kind and r["x"] is not None)
                      for kind in ("right", "wrong line", "not found")}
            counts["false detection"] = sum(1 for r in rows if r["outcome"] == "false detection")
            summary[item], frames[item] = counts, rows
            print(f"  {item:<18} right {counts['right']} of {wires}, wrong lines {counts['wrong line']}, "
                  f"not found {counts['not found']}; false detections {counts['false detection']} of "
                  f"{len(rows) - wires}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "summary": summary,
                                    "frames": frames}, indent=1) + "\n", encoding="utf-8")
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
