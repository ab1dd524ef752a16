"""What one evaluation costs when learning a preset: OpenCV's pipeline, the torch forward, a gradient step.

    python bench/learn.py                                     # 2000x1500 (the learning example's size), all presets
    python bench/learn.py --sizes 1000x750 --presets gch --images 4 --view RtoR
    python bench/learn.py --canny-units mean_gradient           # thresholds in each frame's mean gradient

A random search (the paper's way of setting thresholds) pays one pipeline run per candidate and
image: with OpenCV that is :func:`wirenet.reference.detect`, in torch the learnable pipeline's
forward pass without gradients (what ``wirenet learn --search random`` runs). A gradient search
pays a training step per image: the forward pass with the ops' surrogates, the loss, the backward
pass, Adam's step and the projection into the valid ranges (what ``wirenet learn`` runs).

Each is timed in its own subprocess on the same synthetic-twin frames (rendered once, before any
timing), so that each process's peak resident memory is its own. Prints a table and writes JSON
records ``{preset, impl, size, batch, ms_per_image, ratio_vs_opencv, peak_memory_mb,
first_call_ms}``: ``impl`` is ``opencv``, ``torch-forward`` or ``torch-step``; ``ms_per_image``
the best of ``--repeats`` passes over all the images; ``ratio_vs_opencv > 1`` means faster than
OpenCV's pipeline; ``first_call_ms`` the first pass, with any kernel compilation.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _timing import opencv_loop, report_best_of  # noqa: E402  (beside this script)
from wirenet import paper  # noqa: E402  (after the path set-up, so the checkout is used)

IMPLS = ("opencv", "torch-forward", "torch-step")


def render(view: str, width: int, height: int, count: int, folder: Path) -> tuple[Path, Path]:
    """Twin frames of sessions 1-4 and their labelled x (the wire's x at the middle row)."""
    from wirenet import synth

    scale = width / paper.PAPER_IMAGE_SIZE[0]
    frames, xs = [], []
    for k in range(count):
        frame, truth = synth.render_frame(view, 1 + k % 4, 40 + 97 * k, scale=scale)
        frames.append(frame)
        xs.append(truth["x"] if truth["x"] is not None else float("nan"))
    if frames[0].shape != (height, width):
        raise SystemExit(f"--sizes {width}x{height}: the twin renders {frames[0].shape[1]}x{frames[0].shape[0]} "
                         f"at that width; use a 4:3 size")
    path = folder / f"frames_{view}_{width}x{height}.npy"
    np.save(path, np.stack(frames))
    truth_path = folder / f"x_{view}_{width}x{height}.npy"
    np.save(truth_path, np.array(xs, dtype=np.float64))
    return path, truth_path


def worker(args: argparse.Namespace) -> None:
    """One implementation and preset: time it and report one JSON line."""
    import cv2
    import torch

    from wirenet import learn, synth

    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    frames = np.load(args.frames)
    truth = torch.from_numpy(np.load(args.truth))
    camera = synth.view_camera(args.view)
    if args.impl == "opencv":
        run = opencv_loop(args.preset, args.view, frames)
    else:
        pipeline = learn.build_learnable(args.preset, args.view, camera, canny_units=args.canny_units)
        if args.canny_units == "mean_gradient":  # the paper's thresholds over a typical frame's mean gradient
            learn.set_values_(pipeline, {"canny_low": 1.0 / 15, "canny_high": 100.0 / 15})
        learn._freeze_fixed(pipeline)
        pipeline.front_end.canny.relative_temperature = learn.DEFAULT_CANNY_WIDTH
        optimizer = learn._optimizer(pipeline, 1.0)
        batches = [(torch.from_numpy(frames[i:i + args.batch])[:, None], truth[i:i + args.batch])
                   for i in range(0, len(frames), args.batch)]

        def run() -> None:
            for batch, x in batches:
                if args.impl == "torch-forward":
                    with torch.no_grad():
                        learn.forward_parts(pipeline, batch)
                    continue
                out, acc, grid, frame = learn.forward_parts(pipeline, batch)
                loss, _ = learn.detection_loss(out, acc, grid, frame, x, pipeline.head.min_votes_at(frame.width))
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                learn.project_(pipeline)

    report_best_of(run, args.repeats, len(frames))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["2000x1500"], help="WxH, 4:3 (e.g. 1000x750)")
    parser.add_argument("--presets", nargs="+", default=list(paper.METHODS), choices=list(paper.METHODS))
    parser.add_argument("--view", choices=list(paper.VIEWS), default="LtoR",
                        help="the twin's view to render (LtoR: ropes and clutter, the most edges)")
    parser.add_argument("--images", type=int, default=2, help="frames per pass (the same for every impl)")
    parser.add_argument("--batch", type=int, default=2, help="torch batch size (wirenet learn's --batch-size)")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1,
                        help="torch and cv2 threads (default 1, as wirenet learn's --threads)")
    parser.add_argument("--canny-units", choices=("gradient", "mean_gradient"), default="gradient",
                        help="the torch pipeline's Canny threshold units (wirenet learn --canny-units); "
                             "OpenCV's pipeline is the paper's either way")
    parser.add_argument("--out", type=Path, default=ROOT / "bench/results/learn.json")
    # internal: run one implementation in this process
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--impl", help=argparse.SUPPRESS)
    parser.add_argument("--preset", help=argparse.SUPPRESS)
    parser.add_argument("--frames", help=argparse.SUPPRESS)
    parser.add_argument("--truth", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args)
        return
    records = []
    print(f"{'preset':6s} {'size':>10s} {'impl':>14s} {'ms/img':>9s} {'ratio':>7s} {'peak MB':>8s} {'first ms':>9s}")
    with tempfile.TemporaryDirectory() as folder:
        for size in args.sizes:
            width, height = map(int, size.lower().split("x"))
            frames, truth = render(args.view, width, height, args.images, Path(folder))
            for preset in args.presets:
                opencv_ms = None
                for impl in IMPLS:
                    command = [sys.executable, __file__, "--worker", "--impl", impl, "--preset", preset,
                               "--batch", str(args.batch), "--frames", str(frames), "--truth", str(truth),
                               "--repeats", str(args.repeats), "--view", args.view, "--threads", str(args.threads),
                               "--canny-units", args.canny_units]
                    done = subprocess.run(command, capture_output=True, text=True)
                    if done.returncode != 0:  # e.g. out of memory: report, go on
                        print(f"{preset:6s} {size:>10s} {impl:>14s}   failed: {done.stderr.strip()[-300:]}")
                        continue
                    result = json.loads(done.stdout.strip().splitlines()[-1])
                    if impl == "opencv":
                        opencv_ms = result["ms_per_image"]
                    ratio = opencv_ms / result["ms_per_image"] if opencv_ms else float("nan")
                    records.append(dict(preset=preset, impl=impl, size=size, batch=args.batch,
                                        ratio_vs_opencv=ratio, **result))
                    print(f"{preset:6s} {size:>10s} {impl:>14s} {result['ms_per_image']:9.1f} {ratio:7.2f} "
                          f"{result['peak_memory_mb']:8.0f} {result['first_call_ms']:9.0f}", flush=True)
    import cv2
    import torch

    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = dict(torch=torch.__version__, cv2=cv2.__version__, threads=args.threads, images=args.images,
                batch=args.batch, repeats=args.repeats, view=args.view, canny_units=args.canny_units,
                machine=platform.machine(),
                processor=platform.processor())
    args.out.write_text(json.dumps({"meta": meta, "records": records}, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
