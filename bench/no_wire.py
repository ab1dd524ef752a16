"""False detections of wirenet's detector on twin frames rendered without a wire.

    python bench/no_wire.py                          # seeds 150-169, every view and session: 320 frames
    python bench/no_wire.py --seeds 100 130 --index 200 600

Each frame is :func:`wirenet.synth.render_frame` with ``with_wire=False`` (the same wall, ropes,
cracks, cables, bars, glare and noise as the frame with its wire), encoded as the twin's JPEG
(quality 92) and decoded again, then given to the default detector (:func:`wirenet.plumb.detect_plumb`,
no sequence prior). Every "found" is a false detection. Prints the count per view and session and
each false detection's z, and writes JSON ``{seeds, index, frames, false_detections, by_cell,
detections: [{seed, view, session, index, x, z}]}`` (``bench/results/no_wire.json`` by default).
Rendering and detection run in ``--workers`` processes.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from wirenet import paper  # noqa: E402  (after the path set-up, so the checkout is used)


def one_frame(job: tuple[int, str, int, int]) -> dict:
    import cv2
    import torch

    from wirenet.plumb import detect_plumb
    from wirenet.synth import render_frame, view_camera

    torch.set_num_threads(1)
    seed, view, session, index = job
    image, _ = render_frame(view, session, index, seed=seed, with_wire=False)
    ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 92])
    if not ok:
        raise RuntimeError(f"JPEG encoding failed for seed {seed} {view} session {session} frame {index}")
    image = cv2.imdecode(encoded, cv2.IMREAD_GRAYSCALE)
    detection, = detect_plumb(torch.from_numpy(image)[None], view_camera(view))
    return {"seed": seed, "view": view, "session": session, "index": index, "found": detection.found,
            "x": detection.x, "z": detection.score}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", nargs=2, type=int, default=[150, 170], metavar=("FIRST", "END"),
                        help="twin seeds FIRST .. END - 1")
    parser.add_argument("--index", nargs="+", type=int, default=[200], help="frame numbers of each sequence")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "no_wire.json")
    args = parser.parse_args()
    if args.seeds[1] <= args.seeds[0]:
        parser.error(f"--seeds {args.seeds[0]} {args.seeds[1]}: END must be above FIRST")
    jobs = [(seed, view, session, index) for seed in range(*args.seeds) for view in paper.VIEWS
            for session in paper.SESSIONS for index in args.index]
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
    args.out.write_text(json.dumps({"seeds": args.seeds, "index": args.index, "frames": len(rows),
                                    "false_detections": len(found), "by_cell": by_cell,
                                    "detections": [{k: r[k] for k in ("seed", "view", "session", "index", "x", "z")}
                                                   for r in found]}, indent=1) + "\n", encoding="utf-8")
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
