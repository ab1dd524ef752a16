"""The whole job end to end: ``wirenet detect`` over a dataset against the reference OpenCV loop.

    python bench/full_run.py                       # 12,980 twin images at 0.25 and 256 at 4000x3000
    python bench/full_run.py --small-scale 0.1 --full-count 32      # a quick look

Two datasets, rendered once into ``--data`` (reused when already there, never timed):

- ``small``: the paper's whole dataset (12,980 images: 828/801/805/811 per camera per session) at
  ``--small-scale`` (default 0.25, 1000 x 750);
- ``full``: ``--full-count`` images at 4000 x 3000 (default 256: 16 per session and view).

On each, in this run: ``wirenet detect DATASET --out ...`` as a user runs it (a subprocess: file
discovery, decoding in workers, the default preset on torch, the CSV written per batch), and the
reference: the paper's loop, ``cv2.imread`` then :func:`wirenet.reference.detect` (``--reference``
preset, default GCH) one file at a time in one process. Peak memory is the largest sum of the
resident memory of the run's processes (main and decode workers), sampled every 0.2 s.

Prints a table and writes JSON records ``{dataset, impl, images, size, seconds, images_per_s,
ratio_vs_reference, peak_memory_mb, detection_rate}`` (``ratio_vs_reference > 1``: wirenet is
faster), plus for ``full`` the minutes the 12,980 images would take at that rate.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from wirenet import paper  # noqa: E402  (after the path set-up, so the checkout is used)

DATASET_SIZE = 12_980


def render(folder: Path, *, scale: float, per_cell: int | None, seed: int) -> Path:
    """The twin in ``folder`` (reused when its labels say it was made with these settings)."""
    stamp = folder / "bench-settings.json"
    settings = {"scale": scale, "per_cell": per_cell, "seed": seed}
    labels = folder / "labels.csv"
    if labels.exists() and stamp.exists() and json.loads(stamp.read_text()) == settings:
        return labels
    from wirenet.synth import render_twin

    start = time.perf_counter()
    labels = render_twin(folder, scale=scale, per_cell=per_cell or 1, full=per_cell is None, seed=seed)
    stamp.write_text(json.dumps(settings))
    print(f"rendered {folder} in {time.perf_counter() - start:.0f} s", flush=True)
    return labels


def _tree_rss_mb(root_pid: int) -> float:
    """Resident memory of ``root_pid`` and every process in its session (the decode workers)."""
    total = 0
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            with open(f"/proc/{entry.name}/stat") as handle:
                fields = handle.read().rsplit(")", 1)[1].split()
            if int(fields[3]) != root_pid and int(entry.name) != root_pid:  # fields[3]: session id
                continue
            with open(f"/proc/{entry.name}/statm") as handle:
                total += int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
        except (OSError, IndexError, ValueError):
            continue
    return total / 2**20


def timed(command: list[str]) -> tuple[float, float]:
    """Run ``command`` in its own session; its wall time and peak memory (MB, all its processes)."""
    start = time.perf_counter()
    process = subprocess.Popen(command, cwd=ROOT, start_new_session=True, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
    peak = 0.0
    try:
        while process.poll() is None:
            peak = max(peak, _tree_rss_mb(process.pid))
            time.sleep(0.2)
    except KeyboardInterrupt:
        os.killpg(process.pid, signal.SIGKILL)
        raise
    seconds = time.perf_counter() - start
    output = process.stdout.read()
    if process.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({process.returncode}):\n{output}")
    return seconds, peak


def reference_loop(argv: list[str]) -> None:
    """The paper's loop (a subprocess of this script): read, detect, write one row, per file."""
    parser = argparse.ArgumentParser()
    parser.add_argument("root", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--preset", default="gch")
    args = parser.parse_args(argv)
    import cv2

    from wirenet import reference
    from wirenet.camera import CameraModel
    from wirenet.data import infer_view, iter_image_files

    params = {view: reference.paper_params(args.preset, view) for view in paper.VIEWS}
    cameras = {view: CameraModel.preset(paper.VIEW_CAMERA[view]) for view in paper.VIEWS}
    with open(args.out, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["path", "found", "x", "score", "error", "view", "preset"])  # as wirenet detect writes them
        for file in iter_image_files([args.root]):
            view = infer_view(file) or "RtoR"
            image = cv2.imread(str(file), cv2.IMREAD_GRAYSCALE)
            camera = cameras[view].for_image(image.shape[1], image.shape[0])
            d = reference.detect(image, camera, params[view])
            writer.writerow([os.fspath(file), "true" if d.found else "false", "" if d.x is None else f"{d.x:.4f}",
                             "" if d.score is None else f"{d.score:.6g}", "", view, args.preset])


def detection_rate(results: Path, labels: Path) -> float:
    from wirenet import metrics

    pairs = metrics.match_labels(metrics.load_results(results), metrics.load_labels(labels),
                                 labels_root=labels.parent)
    cells = metrics.score_cells(pairs)
    hits = sum(c.right for c in cells)
    total = sum(c.images for c in cells)
    return 100.0 * hits / total if total else float("nan")


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--reference-loop":
        return reference_loop(sys.argv[2:])
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=ROOT / "bench" / "data",
                        help="where the twins are rendered and kept (default bench/data, git-ignored)")
    parser.add_argument("--small-scale", type=float, default=0.25)
    parser.add_argument("--full-count", type=int, default=256, help="4000x3000 images (a multiple of 16)")
    parser.add_argument("--seed", type=int, default=5150)
    parser.add_argument("--reference", default="gch", choices=paper.METHODS)
    parser.add_argument("--workers", type=int, default=None, help="wirenet detect --workers (default: its own)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--skip", nargs="*", default=[], choices=["small", "full"], help="datasets to leave out")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "full_run.json")
    args = parser.parse_args()
    if args.full_count % 16:
        raise SystemExit("--full-count must be a multiple of 16 (sessions x views)")

    datasets = []
    if "small" not in args.skip:
        datasets.append(("small", render(args.data / f"twin-{args.small_scale:g}-full", scale=args.small_scale,
                                         per_cell=None, seed=args.seed)))
    if "full" not in args.skip:
        datasets.append(("full", render(args.data / f"twin-1-{args.full_count}", scale=1.0,
                                        per_cell=args.full_count // 16, seed=args.seed)))
    records = []
    print(f"{'dataset':8s} {'impl':22s} {'images':>7s} {'size':>10s} {'s':>8s} {'img/s':>7s} {'ratio':>6s} "
          f"{'peak MB':>8s} {'rate %':>7s}", flush=True)
    for name, labels in datasets:
        root = labels.parent
        with open(labels, newline="", encoding="utf-8") as handle:
            rows = list(csv.DictReader(handle))
        import cv2

        first = cv2.imread(str(root / rows[0]["file"]), cv2.IMREAD_GRAYSCALE)
        size = f"{first.shape[1]}x{first.shape[0]}"
        results_dir = args.out.parent / f"full_run-{name}"
        results_dir.mkdir(parents=True, exist_ok=True)
        runs = []
        ref_out = results_dir / f"reference-{args.reference}.csv"
        runs.append((f"opencv-{args.reference}-loop", ref_out,
                     [sys.executable, __file__, "--reference-loop", str(root), str(ref_out), "--preset", args.reference]))
        ours = results_dir / "wirenet.csv"
        command = [sys.executable, "-m", "wirenet", "detect", str(root), "--out", str(ours), "--no-progress",
                   "--device", args.device]
        if args.workers is not None:
            command += ["--workers", str(args.workers)]
        runs.append((f"wirenet-detect-{args.device}", ours, command))
        reference_rate = None
        for impl, out, command in runs:
            out.unlink(missing_ok=True)  # a fresh run, not a resume
            seconds, peak = timed(command)
            rate = len(rows) / seconds
            if reference_rate is None:
                reference_rate = rate
            record = dict(dataset=name, impl=impl, images=len(rows), size=size, seconds=round(seconds, 2),
                          images_per_s=round(rate, 3), ratio_vs_reference=round(rate / reference_rate, 3),
                          peak_memory_mb=round(peak, 1), detection_rate=round(detection_rate(out, labels), 2),
                          cpus=os.cpu_count(), machine=platform.processor() or platform.machine())
            if name == "full":
                record["minutes_for_12980"] = round(DATASET_SIZE / rate / 60, 1)
            records.append(record)
            print(f"{name:8s} {impl:22s} {len(rows):7d} {size:>10s} {seconds:8.1f} {rate:7.2f} "
                  f"{record['ratio_vs_reference']:6.2f} {peak:8.0f} {record['detection_rate']:7.2f}"
                  + (f"   12,980 in {record['minutes_for_12980']} min" if name == "full" else ""), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(records, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
