"""wirenet's detector stage by stage, against the paper's GCH through OpenCV on the same twin frames.

    python bench/plumb.py                                    # 4000 x 3000, sessions 1 and 3, 2 frames per cell
    python bench/plumb.py --sessions 3 --per-cell 4 --repeats 3
    python bench/plumb.py --stuck-pixels 0.0005              # with hot and dead pixels to replace

The frames are :func:`wirenet.synth.render_frame` of every view, JPEG round-tripped as the twin's
files are, timed one session at a time on one torch thread (best of ``--repeats``, after one
untimed run):

- ``row_blocks``: the rows averaged in 16-row blocks (``wirenet detect`` runs this in its decode
  workers), with the check for hot and dead pixels, which ``--stuck-pixels P`` gives a share P of
  the pixels to replace (two thirds at 255, a third at 0, before the JPEG);
- ``votes``: :func:`wirenet.plumb.plumb_line_from_blocks` with the second look off
  (``line_z_min=None``): ridge points, votes, and the checks of faint and sparse lines of votes;
- ``second_look``: :func:`wirenet.plumb.line_sum_look` on the frames whose votes found no wire
  (its ms are per such frame);
- ``detector``: :func:`wirenet.plumb.plumb_line_from_blocks` as ``wirenet detect`` runs it, votes
  and then the second look where they miss;
- ``opencv_gch``: :func:`wirenet.reference.detect` with the paper's GCH for the frame's view
  (undistortion, blur, Canny, ``HoughLinesP``, the head), one frame at a time.

Prints ms per frame for each session and stage, and the ratio of OpenCV's GCH to wirenet's
``row_blocks`` + ``detector`` (> 1: wirenet is faster); writes JSON records ``{session, stage,
frames, ms_per_frame, ratio_vs_opencv_gch, peak_memory_mb}`` (the process's peak resident memory
after the stage) to ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import resource
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from wirenet import paper, reference, synth  # noqa: E402  (after the path set-up, so the checkout is used)
from wirenet.plumb import PlumbParams, line_sum_look, plumb_line_from_blocks, row_blocks  # noqa: E402
from _timing import best_ms  # noqa: E402  (beside this script)


def frames_of(session: int, *, per_cell: int, seed: int, scale: float,
              stuck_pixels: float = 0.0) -> list[tuple[str, np.ndarray]]:
    """``per_cell`` frames of each view of ``session`` (with their wires), as decoded from JPEG files."""
    out = []
    rng = np.random.default_rng([seed, session])
    for view in paper.VIEWS:
        for index in synth.frame_indices(session, per_cell=per_cell):
            image, _ = synth.render_frame(view, session, index, scale=scale, seed=seed)
            if stuck_pixels:
                stuck = rng.random(image.shape) < stuck_pixels
                image[stuck] = np.where(rng.random(int(stuck.sum())) < 2 / 3, 255, 0)
            ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 92])
            if not ok:
                raise RuntimeError(f"JPEG encoding failed for {view} session {session} frame {index}")
            out.append((view, cv2.imdecode(encoded, cv2.IMREAD_GRAYSCALE)))
    return out


def peak_memory_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", nargs="+", type=int, default=[1, 3], choices=[1, 2, 3, 4])
    parser.add_argument("--per-cell", type=int, default=2, help="frames per view and session")
    parser.add_argument("--seed", type=int, default=8128, help="the twin's seed")
    parser.add_argument("--scale", type=float, default=1.0, help="1.0: 4000 x 3000")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--stuck-pixels", type=float, default=0.0, metavar="P",
                        help="a share P of the pixels stuck, two thirds at 255 and a third at 0 (default 0)")
    parser.add_argument("--out", default=str(ROOT / "bench" / "results" / "plumb.json"))
    args = parser.parse_args()
    if args.per_cell < 1 or args.repeats < 1:
        parser.error("--per-cell and --repeats must be at least 1")
    if not 0 <= args.stuck_pixels < 1:
        parser.error(f"--stuck-pixels must be a share in [0, 1), got {args.stuck_pixels}")
    torch.set_num_threads(1)
    params = PlumbParams()
    votes_only = dataclasses.replace(params, line_z_min=None)
    records = []
    print(f"{'session':>7} {'stage':>12} {'frames':>6} {'ms/frame':>9}")
    for session in args.sessions:
        frames = frames_of(session, per_cell=args.per_cell, seed=args.seed, scale=args.scale,
                           stuck_pixels=args.stuck_pixels)
        cameras = [synth.view_camera(view, scale=args.scale) for view, _ in frames]
        images = [torch.from_numpy(image)[None, None] for _, image in frames]
        height = frames[0][1].shape[0]
        blocks = [row_blocks(image) for image in images]
        missed = [i for i, (b, camera) in enumerate(zip(blocks, cameras))
                  if not bool(plumb_line_from_blocks(b, height=height, camera=camera, params=votes_only)["found"][0])]
        gch = [reference.paper_params("gch", view) for view, _ in frames]
        stages = {
            "row_blocks": (len(frames), lambda: [row_blocks(image) for image in images]),
            "votes": (len(frames), lambda: [plumb_line_from_blocks(b, height=height, camera=c, params=votes_only)
                                            for b, c in zip(blocks, cameras)]),
            "second_look": (len(missed), lambda: [line_sum_look(blocks[i], height=height, camera=cameras[i])
                                                  for i in missed]),
            "detector": (len(frames), lambda: [plumb_line_from_blocks(b, height=height, camera=c)
                                               for b, c in zip(blocks, cameras)]),
            "opencv_gch": (len(frames), lambda: [reference.detect(image, camera, p)
                                                 for (_, image), camera, p in zip(frames, cameras, gch)]),
        }
        timed = {}
        with torch.no_grad():
            for stage, (count, run) in stages.items():
                if count == 0:
                    continue
                timed[stage] = best_ms(run, args.repeats) / count
                records.append({"session": session, "stage": stage, "frames": count,
                                "ms_per_frame": round(timed[stage], 2), "peak_memory_mb": round(peak_memory_mb(), 1)})
                print(f"{session:>7} {stage:>12} {count:>6} {timed[stage]:>9.1f}", flush=True)
        wirenet_ms = timed["row_blocks"] + timed["detector"]
        ratio = timed["opencv_gch"] / wirenet_ms
        for record in records:
            if record["session"] == session:
                record["ratio_vs_opencv_gch"] = round(ratio, 3)
        print(f"session {session}: wirenet {wirenet_ms:.1f} ms per frame (row blocks + detector), "
              f"OpenCV GCH {timed['opencv_gch']:.1f} ms: ratio {ratio:.2f}; "
              f"the votes missed {len(missed)} of {len(frames)} frames", flush=True)
    meta = {"torch": torch.__version__, "opencv": cv2.__version__, "machine": platform.machine(),
            "cpu_capability": torch.backends.cpu.get_cpu_capability(), "args": vars(args)}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"meta": meta, "records": records}, indent=1))
    print(f"-> {out}")


if __name__ == "__main__":
    main()
