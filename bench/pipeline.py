"""The paper's methods end to end: the torch pipeline on batches against the reference OpenCV loop.

    python bench/pipeline.py                                  # 4000x3000, all presets, 2 images, batch 2
    python bench/pipeline.py --sizes 1000x750 --images 8 --batches 1 4 8
    python bench/pipeline.py --device cuda --images 8 --batches 8
    python bench/pipeline.py --segments tensor                # only the faster, not bit-exact segments

Every implementation runs in its own subprocess on the same synthetic-twin frames (rendered once,
before any timing), so that each process's peak resident memory (``getrusage`` max RSS) is its
own; on CUDA the torch figure is ``torch.cuda.max_memory_allocated``. Prints a table and writes
JSON records ``{preset, impl, segments, size, batch, ms_per_image, ratio_vs_opencv,
peak_memory_mb, first_call_ms}``: ``ms_per_image`` is the best of ``--repeats`` runs over all the images
(``ratio_vs_opencv > 1`` means the torch pipeline is faster), ``first_call_ms`` the first run,
which includes any kernel compilation. ``opencv`` is :func:`wirenet.reference.detect` one image at
a time, as the paper ran it; ``torch-<device>`` is :func:`wirenet.pipeline.detect_batch` with each
of ``--segments``: ``opencv`` (``cv2.HoughLinesP`` bit for bit, the presets' default) and
``tensor`` (:func:`wirenet.ops.segments.hough_segments`, not bit-exact).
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

def render(view: str, width: int, height: int, count: int, folder: Path) -> Path:
    from wirenet import synth

    scale = width / paper.PAPER_IMAGE_SIZE[0]
    frames = [synth.render_frame(view, 1 + k % 4, 40 + 97 * k, scale=scale)[0] for k in range(count)]
    if frames[0].shape != (height, width):
        raise SystemExit(f"--sizes {width}x{height}: the twin renders {frames[0].shape[1]}x{frames[0].shape[0]} "
                         f"at that width; use a 4:3 size")
    path = folder / f"frames_{view}_{width}x{height}.npy"
    np.save(path, np.stack(frames))
    return path


def worker(args: argparse.Namespace) -> None:
    """One implementation, one preset, one batch size: time it and report one JSON line."""
    import cv2
    import torch

    from wirenet import synth
    from wirenet.pipeline import build_pipeline, detect_batch

    if args.threads:
        torch.set_num_threads(args.threads)
        cv2.setNumThreads(args.threads)
    frames = np.load(args.frames)
    camera = synth.view_camera(args.view)
    device = torch.device(args.device)
    if args.impl == "opencv":
        run = opencv_loop(args.preset, args.view, frames)

        sync = lambda: None  # noqa: E731
    else:
        if args.preset == "cnn":  # the learned front-end (weights untrained: its speed does not depend on them)
            from wirenet.learn import build_learnable

            pipeline = build_learnable("gch", args.view, camera, frontend="cnn", device=device).eval()
        else:
            pipeline = build_pipeline(args.preset, args.view, camera, device=device, segments=args.segments)
        batches = [torch.from_numpy(frames[i:i + args.batch]).to(device) for i in range(0, len(frames), args.batch)]
        sync = (lambda: torch.cuda.synchronize()) if device.type == "cuda" else (lambda: None)  # noqa: E731

        def run() -> None:
            for batch in batches:
                detect_batch(pipeline, batch)

    peak = None
    if args.impl != "opencv" and device.type == "cuda":
        peak = lambda: torch.cuda.max_memory_allocated(device) / 2**20  # noqa: E731
    report_best_of(run, args.repeats, len(frames), sync=sync, peak_memory_mb=peak)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["4000x3000"], help="WxH, 4:3 (e.g. 1000x750)")
    parser.add_argument("--presets", nargs="+", default=list(paper.METHODS), choices=list(paper.METHODS) + ["cnn"],
                        help="the paper's methods, and cnn: wirenet.frontends' CNN front-end with the soft "
                             "vote head of wirenet.learn (no OpenCV run; its ratio is against the last opencv run)")
    parser.add_argument("--view", choices=list(paper.VIEWS), default="RtoR",
                        help="the twin's view to render (RtoR: the cleanest; LtoR: ropes and clutter)")
    parser.add_argument("--images", type=int, default=2, help="frames per run (the same for every impl)")
    parser.add_argument("--batches", nargs="+", type=int, default=[2], help="torch batch sizes")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--segments", nargs="+", default=["opencv", "tensor"], choices=["opencv", "tensor"],
                        help="the torch presets' segments algorithms to time (default both)")
    parser.add_argument("--threads", type=int, default=None, help="torch and cv2 threads (default: all cores)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench/results/pipeline.json")
    # internal: run one implementation in this process
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--impl", help=argparse.SUPPRESS)
    parser.add_argument("--preset", help=argparse.SUPPRESS)
    parser.add_argument("--batch", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--segment", dest="segments_one", help=argparse.SUPPRESS)
    parser.add_argument("--frames", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        args.segments = args.segments_one
        worker(args)
        return
    if args.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise SystemExit(f"--device {args.device}: CUDA is not available on this machine")
    records = []
    opencv_ms = None  # the cnn rows compare with the opencv run before them
    print(f"{'preset':6s} {'size':>10s} {'impl':>10s} {'segments':>8s} {'batch':>5s} {'ms/img':>9s} {'ratio':>7s} "
          f"{'peak MB':>8s} {'first ms':>9s}")
    with tempfile.TemporaryDirectory() as folder:
        for size in args.sizes:
            width, height = map(int, size.lower().split("x"))
            frames = render(args.view, width, height, args.images, Path(folder))
            for preset in args.presets:
                torch_impl = f"torch-{args.device.split(':')[0]}"
                segment_modes = args.segments if preset != "cnn" else ["-"]
                runs = [("opencv", "-", 1)] * (preset != "cnn") + [(torch_impl, mode, b) for mode in segment_modes
                                                                   for b in args.batches]
                opencv_ms = None if preset != "cnn" else opencv_ms
                for impl, mode, batch in runs:
                    command = [sys.executable, __file__, "--worker", "--impl", impl, "--preset", preset,
                               "--batch", str(batch), "--frames", str(frames), "--device", args.device,
                               "--repeats", str(args.repeats), "--segment", mode, "--view", args.view]
                    if args.threads:
                        command += ["--threads", str(args.threads)]
                    done = subprocess.run(command, capture_output=True, text=True)
                    if done.returncode != 0:  # e.g. out of memory at a large batch: report, go on
                        print(f"{preset:6s} {size:>10s} {impl:>10s} {mode:>8s} {batch:5d}   failed: "
                              f"{done.stderr.strip()[-300:]}")
                        continue
                    result = json.loads(done.stdout.strip().splitlines()[-1])
                    if impl == "opencv":
                        opencv_ms = result["ms_per_image"]
                    ratio = opencv_ms / result["ms_per_image"] if opencv_ms else float("nan")
                    records.append(dict(preset=preset, impl=impl, segments=None if mode == "-" else mode, size=size,
                                        batch=batch, ratio_vs_opencv=ratio, **result))
                    print(f"{preset:6s} {size:>10s} {impl:>10s} {mode:>8s} {batch:5d} {result['ms_per_image']:9.1f} "
                          f"{ratio:7.2f} {result['peak_memory_mb']:8.0f} {result['first_call_ms']:9.0f}", flush=True)
    import cv2
    import torch

    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = dict(torch=torch.__version__, cv2=cv2.__version__, threads=args.threads or torch.get_num_threads(),
                images=args.images, repeats=args.repeats, view=args.view, machine=platform.machine(),
                processor=platform.processor(), device=args.device,
                cuda=torch.cuda.get_device_name(0) if args.device.startswith("cuda") else None)
    args.out.write_text(json.dumps({"meta": meta, "records": records}, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
