"""Timing shared by the benchmarks' worker processes."""

from __future__ import annotations

import json
import resource
import time
from collections.abc import Callable


def best_ms(run: Callable[[], None], repeats: int) -> float:
    """The best of ``repeats`` timed calls of ``run``, in ms, after one untimed call (which pays
    any compilation or first build)."""
    run()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - start)
    return best * 1000


def report_best_of(run: Callable[[], None], repeats: int, count: int, *, sync: Callable[[], None] = lambda: None,
                   peak_memory_mb: Callable[[], float] | None = None) -> None:
    """Run ``run`` once (the first call, with any compilation), then ``repeats`` times, and print one
    JSON line ``{ms_per_image, first_call_ms, peak_memory_mb}`` for ``count`` images per run.

    ``peak_memory_mb`` defaults to the process's peak resident memory (``getrusage`` max RSS).
    """
    start = time.perf_counter()
    run()
    sync()
    first = time.perf_counter() - start
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        sync()
        best = min(best, time.perf_counter() - start)
    peak = peak_memory_mb() if peak_memory_mb else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(dict(ms_per_image=best * 1000 / count, first_call_ms=first * 1000 / count,
                          peak_memory_mb=peak)))


def opencv_loop(preset: str, view: str, frames) -> Callable[[], None]:
    """The reference: the paper's OpenCV pipeline (:func:`wirenet.reference.detect`), one frame at a time."""
    from wirenet import reference, synth

    camera, params = synth.view_camera(view), reference.paper_params(preset, view)

    def run() -> None:
        for frame in frames:
            reference.detect(frame, camera, params)
    return run
