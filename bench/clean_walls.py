"""wirenet's detector on clean walls: painted walls and straight steps, with and without a wire.

    python bench/clean_walls.py                          # 48 scenes of each kind, seed 1, 4000 x 3000
    python bench/clean_walls.py --seed 2 --plumb line_z_min=16

A clean wall is where a detector that counts answers in the frame's own noise is most exposed:
any trace that lines up over the height stands out, however faint. Each scene is drawn here, not
by the twin, as a 4000 x 3000 frame of one of two kinds:

- ``flat``: a painted wall, 20-200 grey levels with gentle shading, noise of 0.3-3 levels;
- ``step``: a straight step of 15-150 levels (a rail, a door frame, the edge of a dark opening,
  clipped to black or white where it goes past), 0.2-2 px soft, on such a wall;

then JPEG at quality 70-97, once without a wire and once with one drawn in by
:func:`wirenet.synth.add_wire` (0.40-0.50 px, 2-60 grey levels where it covers a pixel, anywhere
but within 20 px of the step), through the camera of the scene's view. Prints, per kind, the
false detections on the frames without a wire and the wires found within 3 px, and writes the
per-scene rows as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from real_texture import plumb_overrides  # noqa: E402  (beside this script)
from wirenet import paper  # noqa: E402  (after the path set-up, so the checkout is used)
from wirenet.plumb import PlumbParams, detect_plumb  # noqa: E402
from wirenet.synth import add_wire, view_camera  # noqa: E402

KINDS = ("flat", "step")


def render_scene(seed: int, kind: str, index: int) -> tuple[np.ndarray, np.ndarray, float, dict]:
    """One scene without and with its wire (``(H, W)`` uint8, JPEG round-tripped), the wire's
    x at the middle row of the undistorted frame, and what was drawn."""
    rng = np.random.default_rng([seed, KINDS.index(kind), index])
    view = paper.VIEWS[index % 4]
    camera = view_camera(view)
    width, height = camera.size
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    base = rng.uniform(20, 200)
    shade = 1 + 0.2 * np.cos(xx / width * rng.uniform(1, 3) + rng.uniform(0, 6)) * np.cos(
        yy / height * rng.uniform(1, 3))
    wall = base * shade
    info = dict(view=view, kind=kind, base=round(base, 1))
    step_x = None
    if kind == "step":
        jump = float(rng.choice([-1, 1]) * rng.uniform(15, 150))
        soft = rng.uniform(0.2, 2.0)
        step_x = rng.choice([rng.uniform(0.2, 0.8) * width, 8 * rng.integers(100, 400) + rng.uniform(-0.5, 0.5)])
        tilt = rng.uniform(-0.002, 0.002)
        edge = step_x + tilt * (yy - height / 2)
        wall = wall + jump * 0.5 * (1 + np.tanh((xx - edge) / soft))
        info.update(jump=round(jump, 1), soft=round(soft, 2), step_x=round(float(step_x), 1))
    sigma = rng.uniform(0.3, 3.0)
    quality = int(rng.integers(70, 98))
    noise = rng.normal(0, sigma, wall.shape)
    contrast = float(rng.choice([-1, 1]) * np.exp(rng.uniform(np.log(2.0), np.log(60.0))))
    while True:
        x = float(rng.uniform(0.1, 0.9) * width)
        if step_x is None or abs(x - step_x) > 20:
            break
    info.update(sigma=round(sigma, 2), quality=quality, contrast=round(contrast, 1))

    def shot(image: np.ndarray) -> np.ndarray:
        u8 = np.clip(np.rint(image + noise), 0, 255).astype(np.uint8)
        return cv2.imdecode(cv2.imencode(".jpg", u8, [cv2.IMWRITE_JPEG_QUALITY, quality])[1], cv2.IMREAD_GRAYSCALE)

    with_wire = add_wire(wall.astype(np.float32), camera, x, contrast=contrast, tilt=float(rng.uniform(-0.004, 0.004)),
                         width_px=float(rng.uniform(0.40, 0.50)))
    return shot(wall), shot(with_wire.astype(np.float64)), x, info


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--scenes", type=int, default=48, help="scenes of each kind")
    parser.add_argument("--plumb", nargs="*", default=[], metavar="NAME=VALUE",
                        help="override fields of wirenet.plumb.PlumbParams, e.g. line_z_min=16")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "clean_walls.json")
    args = parser.parse_args()
    if args.scenes < 1:
        parser.error("--scenes must be at least 1")
    params = PlumbParams(**plumb_overrides(parser, args.plumb))
    torch.set_num_threads(2)
    rows = []
    for kind in KINDS:
        for index in range(args.scenes):
            bare, wired, x, info = render_scene(args.seed, kind, index)
            camera = view_camera(info["view"])
            without, with_ = detect_plumb(np.stack([bare, wired]), camera, params)
            rows.append(dict(info, index=index, truth=round(x, 2), false_detection=without.found,
                             false_z=round(without.score, 1), found=with_.found,
                             right=with_.found and abs(with_.x - x) <= 3, z=round(with_.score, 1)))
            print(f"{kind} {index:3d} {info['view']}: without a wire {'FOUND' if without.found else 'none'} "
                  f"(z {without.score:.1f}); wire of {info['contrast']:+.1f} "
                  f"{'right' if rows[-1]['right'] else 'found elsewhere' if with_.found else 'missed'}", flush=True)
    print(f"seed {args.seed}, {args.scenes} scenes of each kind at 4000 x 3000")
    print(f"{'kind':6s} {'frames':>6s} {'false det.':>10s} {'wire right':>10s} {'wrong line':>10s}")
    for kind in KINDS:
        mine = [r for r in rows if r["kind"] == kind]
        wrong = sum(r["found"] and not r["right"] for r in mine)
        print(f"{kind:6s} {len(mine):6d} {sum(r['false_detection'] for r in mine):10d} "
              f"{sum(r['right'] for r in mine):10d} {wrong:10d}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(dict(seed=args.seed, plumb=args.plumb, rows=rows), indent=1) + "\n")
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
