"""False detections of wirenet's detector on twin frames rendered without a wire.

    python bench/no_wire.py                          # seeds 150-169, every view and session: 320 frames
    python bench/no_wire.py --seeds 100 130 --index 200 600

Each frame is :func:`wirenet.synth.render_frame` with ``with_wire=False`` (the same wall, ropes,
cracks, cables, bars, glare and noise as the frame with its wire), encoded as the twin's JPEG
(quality 92) and decoded again, then given to the default detector (:func:`wirenet.plumb.detect_plumb`,
no sequence prior; ``--plumb NAME=VALUE`` changes its settings). Every "found" is a false detection.
``--column-noise SD`` adds a sensor's column fixed-pattern noise before the JPEG: every pixel
column offset by its own N(0, SD) grey levels, the same in every row. Prints the count per view and session and
each false detection's z, and writes JSON ``{seeds, index, frames, false_detections, by_cell,
detections: [{seed, view, session, index, x, z}]}`` (``bench/results/no_wire.json`` by default).
Rendering and detection run in ``--workers`` processes.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from real_texture import plumb_overrides  # noqa: E402  (beside this script)
from wirenet import paper  # noqa: E402  (after the path set-up, so the checkout is used)


def one_frame(job: tuple[int, str, int, int, float, dict]) -> dict:
    import cv2
    import numpy as np
    import torch

    from wirenet.plumb import PlumbParams, detect_plumb
    from wirenet.synth import render_frame, view_camera

    torch.set_num_threads(1)
    seed, view, session, index, column_noise, overrides = job
    image, _ = render_frame(view, session, index, seed=seed, with_wire=False)
    if column_noise:
        offsets = np.random.default_rng([seed, index, 2]).normal(0.0, column_noise, image.shape[1])
        image = np.clip(np.rint(image + offsets), 0, 255).astype(np.uint8)
    ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 92])
    if not ok:
        raise RuntimeError(f"JPEG encoding failed for seed {seed} {view} session {session} frame {index}")
    image = cv2.imdecode(encoded, cv2.IMREAD_GRAYSCALE)
    detection, = detect_plumb(torch.from_numpy(image)[None], view_camera(view), PlumbParams(**overrides))
    return {"seed": seed, "view": view, "session": session, "index": index, "found": detection.found,
            "x": detection.x, "z": detection.score}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", nargs=2, type=int, default=[150, 170], metavar=("FIRST", "END"),
                        help="twin seeds FIRST .. END - 1")
    parser.add_argument("--index", nargs="+", type=int, default=[200], help="frame numbers of each sequence")
    parser.add_argument("--column-noise", type=float, default=0.0, metavar="SD",
                        help="a sensor's column fixed-pattern noise: every pixel column offset by N(0, SD) grey "
                             "levels before the JPEG (default 0)")
    parser.add_argument("--plumb", nargs="*", default=[], metavar="NAME=VALUE",
                        help="override fields of wirenet.plumb.PlumbParams, e.g. column_pattern_stripes=None")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "no_wire.json")
    args = parser.parse_args()
    if args.seeds[1] <= args.seeds[0]:
        parser.error(f"--seeds {args.seeds[0]} {args.seeds[1]}: END must be above FIRST")
    if not (math.isfinite(args.column_noise) and args.column_noise >= 0):
        parser.error(f"--column-noise must be a finite standard deviation >= 0, got {args.column_noise}")
    # every sequence is a session's length: a frame past the shortest would fail inside a worker
    shortest = min(paper.IMAGES_PER_SESSION.values())
    bad = [index for index in args.index if not 0 <= index < shortest]
    if bad:
        parser.error(f"--index {' '.join(map(str, bad))}: frame numbers run from 0 to {shortest - 1} in every "
                     f"session (sessions hold {', '.join(map(str, paper.IMAGES_PER_SESSION.values()))} frames)")
    overrides = plumb_overrides(parser, args.plumb)
    jobs = [(seed, view, session, index, args.column_noise, overrides) for seed in range(*args.seeds)
            for view in paper.VIEWS for session in paper.SESSIONS for index in args.index]
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        rows = list(pool.map(one_frame, jobs))
    found = [r for r in rows if r["found"]]
    by_cell = {f"{view} session {session}": sum(1 for r in found if r["view"] == view and r["session"] == session)
               for view in paper.VIEWS for session in paper.SESSIONS}
    print(f"{len(found)} false detections on {len(rows)} frames without a wire "
          f"(seeds {args.seeds[0]}-{args.seeds[1] - 1}, frames {', '.join(map(str, args.index))})")
    for cell, count in by_cell.items():
        if count:
            print(f"  {cell}: {count}")
    for r in found:
        print(f"  seed {r['seed']} {r['view']} session {r['session']} frame {r['index']}: x {r['x']:.1f}, z {r['z']:.2f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"seeds": args.seeds, "index": args.index, "column_noise": args.column_noise,
                                    "plumb": args.plumb, "frames": len(rows),
                                    "false_detections": len(found), "by_cell": by_cell,
                                    "detections": [{k: r[k] for k in ("seed", "view", "session", "index", "x", "z")}
                                                   for r in found]}, indent=1) + "\n", encoding="utf-8")
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
