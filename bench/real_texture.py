"""wirenet's detector and the paper's GCH on photographs of real textures, not the twin's walls.

    python bench/real_texture.py                         # seed 1, 64 scenes, each with and without a wire
    python bench/real_texture.py --seed 2 --scenes 96 --scale 0.5

The twin's walls, ropes, cracks and noise are one generator's; a detector tuned on them may have
learnt that generator. Here every scene is built from something else: scikit-image's photographs
(brick, gravel and grass textures, and the camera, moon, coffee, rocket, retina, astronaut, clock
and cell pictures), their coarse structure scaled up to the frame and their fine grain laid over
it at its own scale in softly blended patches (no straight seams), under a random light cone and
exposure (a quarter of the scenes as dark as the paper's session 3), with distractors drawn here
and not by :mod:`wirenet.synth`: a sagging cable, a straight step edge (a rail or a door frame),
a rope of twisted strands, a thin crack over part of the height. The wire is the twin's physical
wire (:func:`wirenet.synth.add_wire`: 0.40-0.50 px, through the camera's distortion, exact
coverage) with a contrast that changes down the height (4-120 grey levels where it covers a
whole pixel, log-uniform, times the exposure in dark scenes; the twin's wires have 40-115 in its
bright sessions and 2-45 in the dark one); then shot and read noise of other levels
than the twin's and a JPEG of quality 80-95. Each scene is rendered twice, with and without its
wire (everything else identical), so the false detections are counted on the same walls.

Prints the detection rate (right: found within 3 px at 4000 px width) and false detections, for
wirenet's detector and the reference GCH, overall and by wire contrast, background, exposure and
distractor; writes JSON ``{args, summary, frames: [...]}`` (``bench/results/real_texture.json``).
``--column-noise SD`` adds a sensor's column fixed-pattern noise before the JPEG (every raw pixel
column offset by its own N(0, SD) grey levels, the same in both frames of a scene), and
``--column-gain G`` two readout channels' gains (even and odd columns scaled by 1 + G and 1 - G),
and ``--stuck-pixels P`` a share P of hot and dead pixels,
which the walls otherwise lack. Pass ``--save DIR`` to keep the frames as PNG with a ``labels.csv`` (contract 4) for
``wirenet detect`` and ``wirenet evaluate``.
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import math
import sys
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from wirenet import paper  # noqa: E402  (after the path set-up, so the checkout is used)

BACKGROUNDS = ("brick", "gravel", "grass", "camera", "moon", "coffee", "rocket", "retina", "astronaut", "clock",
               "cell")
DISTRACTORS = ("cable", "step", "rope", "crack")


@functools.lru_cache(maxsize=None)
def _photograph(name: str) -> np.ndarray:
    import skimage.data

    image = getattr(skimage.data, name)()
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return image.astype(np.float32)


@functools.lru_cache(maxsize=None)
def _grain(name: str, patch: int) -> np.ndarray:
    """The photograph less its structure coarser than an eighth of a patch."""
    photo = _photograph(name)
    return photo - cv2.GaussianBlur(photo, (0, 0), patch / 8)


def _wall(rng: np.random.Generator, name: str, shape: tuple[int, int]) -> np.ndarray:
    """Coarse structure of the photograph over the whole frame times its fine grain at its own scale."""
    height, width = shape
    photo = _photograph(name)
    ph, pw = photo.shape
    # Coarse layer: a random crop, flipped at random, stretched over the frame.
    ch, cw = int(ph * rng.uniform(0.5, 1.0)), int(pw * rng.uniform(0.5, 1.0))
    y0, x0 = rng.integers(0, ph - ch + 1), rng.integers(0, pw - cw + 1)
    crop = photo[y0:y0 + ch, x0:x0 + cw]
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    coarse = cv2.resize(np.ascontiguousarray(crop), (width, height), interpolation=cv2.INTER_CUBIC)
    # Fine layer: native-scale patches on a jittered grid, each under a Gaussian window, so the
    # blend has no seams (a tiled texture would add straight vertical lines of its own).
    patch = min(256, ph, pw)
    step = patch // 2
    grain = _grain(name, patch)
    accum = np.zeros(shape, np.float32)
    weight = np.zeros(shape, np.float32)
    window = np.outer(*(2 * [cv2.getGaussianKernel(patch, patch / 5).ravel()])).astype(np.float32)
    for gy in range(-step, height, step):
        for gx in range(-step, width, step):
            sy, sx = rng.integers(0, ph - patch + 1), rng.integers(0, pw - patch + 1)
            piece = grain[sy:sy + patch, sx:sx + patch]
            ty, tx = gy + int(rng.integers(-step // 4, step // 4 + 1)), gx + int(rng.integers(-step // 4, step // 4 + 1))
            a0, b0 = max(ty, 0), max(tx, 0)
            a1, b1 = min(ty + patch, height), min(tx + patch, width)
            if a1 <= a0 or b1 <= b0:
                continue
            sl = (slice(a0 - ty, a1 - ty), slice(b0 - tx, b1 - tx))
            accum[a0:a1, b0:b1] += piece[sl] * window[sl]
            weight[a0:a1, b0:b1] += window[sl]
    fine = accum / np.maximum(weight, 1e-6)
    return coarse + rng.uniform(0.5, 1.5) * fine


def _light(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """A light cone from a random point, times a mild vertical falloff."""
    height, width = shape
    y, x = np.ogrid[:height, :width]
    cy, cx = rng.uniform(-0.2, 1.2) * height, rng.uniform(0.1, 0.9) * width
    r = np.hypot((y - cy) / height, (x - cx) / width).astype(np.float32)
    return (0.35 + 0.65 * np.exp(-(r / rng.uniform(0.4, 1.2)) ** 2)) * (1 - 0.3 * rng.random() * y / height)


def _vertical_curve(rng: np.random.Generator, shape: tuple[int, int], avoid: float) -> np.ndarray:
    """x per row of a near-vertical curve (slight tilt and sag), at least 80 px from ``avoid``."""
    height, width = shape
    while True:
        x0 = rng.uniform(0.05, 0.95) * width
        if abs(x0 - avoid) > 80 * width / 4000:
            break
    t = np.arange(height) / height - 0.5
    return x0 + rng.uniform(-0.02, 0.02) * height * t + rng.uniform(-1, 1) * 0.01 * width * (1 - 4 * t * t)


def _band(image: np.ndarray, xc: np.ndarray, half: float, profile, rows: slice) -> None:
    """Add ``profile(d)`` (d: signed distance in px from the curve) over a band of rows, anti-aliased."""
    width = image.shape[1]
    reach = int(math.ceil(half)) + 3
    for row in range(rows.start, rows.stop):
        c = xc[row]
        lo, hi = max(int(c) - reach, 0), min(int(c) + reach + 1, width)
        if hi <= lo:
            continue
        d = np.arange(lo, hi, dtype=np.float32) - c
        image[row, lo:hi] += profile(d, row)


def _distract(rng: np.random.Generator, wall: np.ndarray, kind: str, avoid: float) -> float:
    """Draw one distractor into ``wall``; returns its x at the middle row."""
    height, width = wall.shape
    s = width / 4000
    xc = _vertical_curve(rng, wall.shape, avoid)
    if kind == "cable":      # a round cable: dark, with a highlight along it
        half = rng.uniform(3, 12) * s
        depth = rng.uniform(20, 80)
        _band(wall, xc, half, lambda d, row: -depth * np.clip(1.2 - np.abs(d) / half, 0, 1)
              + 0.3 * depth * np.exp(-((d + 0.4 * half) / (0.2 * half + 0.5)) ** 2), slice(0, height))
    elif kind == "step":     # a rail or a door frame: one straight step over the whole height
        xs = xc[height // 2] + rng.uniform(-0.002, 0.002) * (np.arange(height) - height / 2)
        jump = rng.choice([-1, 1]) * rng.uniform(10, 60)
        soft = rng.uniform(0.5, 2.0)
        d = np.arange(width, dtype=np.float32)[None, :] - xs[:, None].astype(np.float32)
        wall += jump * 0.5 * (1 + np.tanh(d / soft))
    elif kind == "rope":     # twisted strands: a band whose brightness runs diagonally
        half = rng.uniform(8, 25) * s
        pitch = rng.uniform(0.8, 1.6) * half
        tone = rng.uniform(-40, 40)
        _band(wall, xc, half, lambda d, row: np.where(np.abs(d) <= half, tone + 25 * np.sin(
            2 * math.pi * (row + d) / pitch), 0.0), slice(0, height))
    elif kind == "crack":    # a thin dark wandering line over part of the height
        length = int(rng.uniform(0.15, 0.6) * height)
        start = int(rng.integers(0, height - length))
        wander = np.cumsum(rng.normal(0, 0.3, height))
        path = xc + wander - wander[start]
        depth = rng.uniform(5, 30)
        _band(wall, path, 1.5, lambda d, row: -depth * np.exp(-(d / 0.6) ** 2), slice(start, start + length))
    return float(xc[height // 2])


def render_scene(seed: int, scene: int, *, scale: float = 1.0, column_noise: float = 0.0,
                 column_gain: float = 0.0, stuck_pixels: float = 0.0) -> tuple[np.ndarray, np.ndarray, dict]:
    """One scene rendered with and without its wire (both ``(H, W)`` uint8, JPEG round-tripped) and its truth.

    ``column_noise``: the standard deviation, in grey levels, of a column offset added to every raw
    pixel column before the JPEG (a sensor's column fixed-pattern noise), drawn from a generator
    of its own so that the scene is otherwise the same as without it. ``column_gain``: the even
    and odd raw pixel columns scaled by ``1 + column_gain`` and ``1 - column_gain`` before the JPEG
    (two readout channels' gains). ``stuck_pixels``: that share of the raw pixels stuck, two
    thirds at 255 (hot) and a third at 0 (dead), at the same places in both frames.
    """
    from wirenet.synth import add_wire, view_camera

    rng = np.random.default_rng([seed, scene])
    view = paper.VIEWS[scene % 4]
    camera = view_camera(view, scale=scale)
    width, height = camera.size
    shape = (height, width)
    background = BACKGROUNDS[int(rng.integers(len(BACKGROUNDS)))]
    dark = rng.random() < 0.25
    exposure = rng.uniform(0.12, 0.3) if dark else rng.uniform(0.6, 1.1)
    x = float(rng.uniform(0.1, 0.9) * width)
    tilt = float(rng.uniform(-0.004, 0.004))
    wall = _wall(rng, background, shape)
    distractors = [kind for kind in DISTRACTORS if rng.random() < 0.4]
    raw_x = float(camera.distort_pixels(np.array([x]), np.array([(height - 1) / 2]))[0][0])
    distractor_x = [round(_distract(rng, wall, kind, raw_x), 1) for kind in distractors]
    wall = np.clip(wall, 0, None) * _light(rng, shape) * exposure
    # Wire contrast in final grey levels where it covers a pixel, changing down the height.
    peak = float(np.exp(rng.uniform(np.log(4.0), np.log(120.0)))) * (exposure / 0.8 if dark else 1.0)
    sign = 1.0 if rng.random() < 0.6 else -1.0
    knots = rng.uniform(0.3, 1.0, 7)
    profile = sign * peak * np.interp(np.arange(height) / height, np.linspace(0, 1, 7), knots)
    with_wire = add_wire(wall, camera, x, contrast=profile.astype(np.float32), tilt=tilt,
                         width_px=float(rng.uniform(0.40, 0.50)) * scale,
                         psf_sigma=float(rng.uniform(0.35, 0.7) * scale))
    shot = rng.uniform(0.02, 0.4)
    read = rng.uniform(0.5, 3.0)
    quality = int(rng.integers(80, 96))
    noise = rng.standard_normal(shape).astype(np.float32)
    columns = (np.random.default_rng([seed, scene, 2]).standard_normal(width) * column_noise).astype(np.float32)
    stuck_rng = np.random.default_rng([seed, scene, 3])
    stuck = stuck_rng.random(shape) < stuck_pixels if stuck_pixels else None
    stuck_values = np.where(stuck_rng.random(int(stuck.sum())) < 2 / 3, 255.0, 0.0) if stuck_pixels else None
    frames = []
    for radiance in (with_wire, wall):
        sd = np.sqrt(np.maximum(radiance, 0) * shot * scale * scale + (read * scale) ** 2)
        signal = radiance + sd * noise + columns
        if column_gain:
            signal = signal * (1 + column_gain * (-1.0) ** np.arange(width, dtype=np.float32))
        if stuck_pixels:
            signal[stuck] = stuck_values
        image = np.clip(np.rint(signal), 0, 255).astype(np.uint8)
        ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
        if not ok:
            raise RuntimeError(f"JPEG encoding failed for scene {scene} of seed {seed}")
        frames.append(cv2.imdecode(encoded, cv2.IMREAD_GRAYSCALE))
    truth = {"seed": seed, "scene": scene, "view": view, "camera": camera.name, "x": x, "tilt": tilt,
             "background": background, "dark": bool(dark), "distractors": distractors, "distractor_x": distractor_x,
             "contrast": float(np.mean(np.abs(profile))), "noise": float(np.mean(sd)), "jpeg": quality,
             "column_noise": column_noise, "column_gain": column_gain, "stuck_pixels": stuck_pixels}
    return frames[0], frames[1], truth


def one_scene(job: tuple[int, int, float, float, float, float, bool, str | None, dict]) -> list[dict]:
    import torch

    from wirenet import reference
    from wirenet.plumb import PlumbParams, detect_plumb
    from wirenet.synth import view_camera

    torch.set_num_threads(1)
    seed, scene, scale, column_noise, column_gain, stuck_pixels, with_gch, save, overrides = job
    params = PlumbParams(**overrides)
    wired, bare, truth = render_scene(seed, scene, scale=scale, column_noise=column_noise, column_gain=column_gain,
                                      stuck_pixels=stuck_pixels)
    camera = view_camera(truth["view"], scale=scale)
    tolerance = 3 * camera.size[0] / 4000
    rows = []
    for image, has_wire in ((wired, True), (bare, False)):
        name = f"s{seed}-{scene:04d}-{'wire' if has_wire else 'bare'}.png"
        if save:
            cv2.imwrite(str(Path(save) / truth["view"] / name), image)
        detections = {"wirenet": detect_plumb(torch.from_numpy(image)[None], camera, params)[0]}
        if with_gch:
            detections["gch"] = reference.detect(image, camera, reference.paper_params("gch", truth["view"]))
        row = {**truth, "file": f"{truth['view']}/{name}", "has_wire": has_wire}
        for method, d in detections.items():
            error = abs(d.x - truth["x"]) if d.found and has_wire else None
            row[method] = {"found": d.found, "x": d.x, "score": d.score, "error": error,
                           "right": (d.found and error <= tolerance) if has_wire else not d.found}
        rows.append(row)
    return rows


def _contrast_bin(c: float) -> str:
    return "< 8" if c < 8 else "8-16" if c < 16 else "16-32" if c < 32 else ">= 32"


def summarise(rows: list[dict], methods: list[str]) -> dict:
    groups: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        if not r["has_wire"]:
            continue
        groups["all"].append(r)
        groups[f"contrast {_contrast_bin(r['contrast'])}"].append(r)
        groups[f"background {r['background']}"].append(r)
        groups["dark" if r["dark"] else "bright"].append(r)
        for kind in r["distractors"] or ["none"]:
            groups[f"distractor {kind}"].append(r)
    order = (["all"] + [f"contrast {c}" for c in ("< 8", "8-16", "16-32", ">= 32")] + ["bright", "dark"]
             + [f"distractor {k}" for k in ("none", *DISTRACTORS)] + [f"background {b}" for b in BACKGROUNDS])
    out = {}
    for name in sorted(groups, key=order.index):
        members = groups[name]
        out[name] = {"frames": len(members)}
        for m in methods:
            errors = [r[m]["error"] for r in members if r[m]["right"]]
            out[name][m] = {"right": sum(r[m]["right"] for r in members),
                            "wrong_line": sum(r[m]["found"] and not r[m]["right"] for r in members),
                            "median_error": float(np.median(errors)) if errors else None}
    bare = [r for r in rows if not r["has_wire"]]
    out["no wire"] = {"frames": len(bare), **{m: {"false_detections": sum(r[m]["found"] for r in bare)}
                                              for m in methods}}
    return out


def plumb_overrides(parser: argparse.ArgumentParser, items: list[str]) -> dict:
    """``--plumb NAME=VALUE`` items as :class:`wirenet.plumb.PlumbParams` fields
    (:func:`wirenet.plumb.plumb_overrides`), a bad one a usage error."""
    from wirenet.plumb import plumb_overrides as read_overrides

    try:
        return read_overrides(items)
    except ValueError as exc:
        parser.error(f"--plumb {exc}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--scenes", type=int, default=64)
    parser.add_argument("--scale", type=float, default=1.0, help="resolution relative to 4000 x 3000")
    parser.add_argument("--column-noise", type=float, default=0.0, metavar="SD",
                        help="a sensor's column fixed-pattern noise: every raw pixel column offset by N(0, SD) "
                             "grey levels before the JPEG (default 0)")
    parser.add_argument("--column-gain", type=float, default=0.0, metavar="G",
                        help="two readout channels' gains: the even and odd raw pixel columns scaled by 1 + G and "
                             "1 - G before the JPEG (default 0)")
    parser.add_argument("--stuck-pixels", type=float, default=0.0, metavar="P",
                        help="a share P of the raw pixels stuck before the JPEG, two thirds at 255 (hot) and a "
                             "third at 0 (dead) (default 0)")
    parser.add_argument("--no-gch", action="store_true", help="run wirenet's detector only")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--plumb", nargs="*", default=[], metavar="NAME=VALUE",
                        help="override fields of wirenet.plumb.PlumbParams, e.g. point_concentration=0")
    parser.add_argument("--save", type=Path, help="also write the frames and labels.csv here")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "real_texture.json")
    args = parser.parse_args()
    if args.scenes < 1 or not 0 < args.scale <= 1:
        parser.error("--scenes must be >= 1 and --scale in (0, 1]")
    if not (math.isfinite(args.column_noise) and args.column_noise >= 0):
        parser.error(f"--column-noise must be a finite standard deviation >= 0, got {args.column_noise}")
    if not (math.isfinite(args.column_gain) and 0 <= args.column_gain < 1):
        parser.error(f"--column-gain must be a gain difference in [0, 1), got {args.column_gain}")
    if not 0 <= args.stuck_pixels < 1:
        parser.error(f"--stuck-pixels must be a share in [0, 1), got {args.stuck_pixels}")
    if args.save:
        for view in paper.VIEWS:
            (args.save / view).mkdir(parents=True, exist_ok=True)
    overrides = plumb_overrides(parser, args.plumb)
    methods = ["wirenet"] + ([] if args.no_gch else ["gch"])
    jobs = [(args.seed, scene, args.scale, args.column_noise, args.column_gain, args.stuck_pixels, not args.no_gch,
             str(args.save) if args.save else None, overrides) for scene in range(args.scenes)]
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        rows = [row for pair in pool.map(one_scene, jobs) for row in pair]
    if args.save:
        with open(args.save / "labels.csv", "w", newline="", encoding="utf-8") as f:
            writer = csv.writer(f)
            writer.writerow(["file", "x"])
            for r in rows:
                writer.writerow([r["file"], f"{r['x']:.4f}" if r["has_wire"] else ""])
    summary = summarise(rows, methods)
    noise = f", column noise {args.column_noise:g} grey levels" if args.column_noise else ""
    noise += f", odd and even columns' gains 1 -+ {args.column_gain:g}" if args.column_gain else ""
    noise += f", {args.stuck_pixels:g} of the pixels stuck" if args.stuck_pixels else ""
    print(f"seed {args.seed}, {args.scenes} scenes at {args.scale:g} x 4000 x 3000, each with and without its wire{noise}")
    print(f"{'group':<24} {'frames':>6} " + " ".join(f"{m + ' right %':>15} {m + ' wrong':>12}" for m in methods))
    for name, g in summary.items():
        if name == "no wire":
            continue
        print(f"{name:<24} {g['frames']:>6} " + " ".join(
            f"{100 * g[m]['right'] / g['frames']:>15.1f} {g[m]['wrong_line']:>12}" for m in methods))
    g = summary["no wire"]
    print(f"{'no wire: false det.':<24} {g['frames']:>6} " + " ".join(
        f"{g[m]['false_detections']:>15} {'':>12}" for m in methods))
    errors = [r["wirenet"]["error"] for r in rows if r["has_wire"] and r["wirenet"]["right"]]
    if errors:
        print(f"wirenet median |error| {np.median(errors):.3f} px, p95 {np.percentile(errors, 95):.3f} px")
    for r in rows:
        if r["has_wire"] and not r["wirenet"]["right"] or not r["has_wire"] and r["wirenet"]["found"]:
            d = r["wirenet"]
            print(f"  miss: scene {r['scene']} {r['view']} {r['background']} {'dark' if r['dark'] else 'bright'} "
                  f"contrast {r['contrast']:.1f} noise {r['noise']:.1f} {'+'.join(r['distractors']) or '-'} "
                  f"{'wire' if r['has_wire'] else 'bare'}: found {d['found']} x {d['x']} truth {r['x']:.1f} "
                  f"z {d['score']:.2f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "summary": summary,
                                    "frames": rows}, indent=1) + "\n", encoding="utf-8")
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
